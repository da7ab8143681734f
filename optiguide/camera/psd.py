"""The PSD sensor, its amplifier and A/D converter, the light it sees, and background
compensation (seed ch. 3 and §6.2.2; SPEC §5.1-5.3). Pure numpy.

Physics. A PSD reports the centroid of *all* light on its active area: with spots of
power P_j at chip points x_j, the electrode currents of a duo-lateral PSD are
I_1,2 = S/2 (1 +- 2 x / L) with S = sum P_j, so (I_1 - I_2)/(I_1 + I_2) = 2 x / L
(eq. 3.1-3.2) with x the power-weighted centroid. The OT-301 amplifier turns the ratios
into X, Y = 10 V (I_1 - I_2)/(I_1 + I_2) and the sum into S [V] (Table 1.1: +-10 V), and
the A/D converter samples them. What is on the chip besides the lit diode: background
light (a broad, possibly drifting distribution, seen through its centroid and power),
the diode's reflection on robot surfaces (a weak second spot), and the afterglow of the
diode before. Background compensation (eq. 6.13-6.15) subtracts the pause slot's
(S_0, x_0) and is exact for a constant background.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

FULL_SCALE_VOLTS = 10.0


@dataclass(frozen=True)
class PsdConfig:
    """One PSD channel chain. Powers are in units of the nominal diode spot."""

    # Edge of the square active area, L [m] (SiTek 2L20).
    active_length: float = 0.020
    # Sum output per unit of spot power [V] (a nominal diode spot gives this many volts).
    sum_gain: float = 5.0
    # A/D converter resolution [bits] over +-10 V; 0 switches quantisation off.
    adc_bits: int = 16


def centroid_and_sum(powers, x, y):
    """Power-weighted centroid (x, y) [m] and total power of spots on one chip.

    Spots with zero power (off the chip, or switched off) do not count. With no light at
    all the centroid is undefined: (nan, nan, 0).
    """
    powers = np.asarray(powers, dtype=float)
    total = float(powers.sum())
    if total <= 0.0:
        return math.nan, math.nan, 0.0
    return float(powers @ np.asarray(x)) / total, float(powers @ np.asarray(y)) / total, total


def amplifier_outputs(x, y, total_power, config: PsdConfig):
    """OT-301 outputs (X, Y, S) [V] of a spot centroid and total power, saturated at +-10 V."""
    if total_power <= 0.0:
        return 0.0, 0.0, 0.0
    half = config.active_length / 2.0
    X = FULL_SCALE_VOLTS * np.clip(x / half, -1.0, 1.0)
    Y = FULL_SCALE_VOLTS * np.clip(y / half, -1.0, 1.0)
    S = min(FULL_SCALE_VOLTS, config.sum_gain * total_power)
    return float(X), float(Y), float(S)


def quantise(volts, bits: int):
    """A/D conversion of +-10 V signals to ``bits`` bits (0: no quantisation)."""
    volts = np.clip(np.asarray(volts, dtype=float), -FULL_SCALE_VOLTS, FULL_SCALE_VOLTS)
    if bits <= 0:
        return volts
    step = 2.0 * FULL_SCALE_VOLTS / 2**bits
    return np.round(volts / step) * step


def volts_to_chip(X, Y, config: PsdConfig):
    """Chip coordinates [m] of amplifier outputs X, Y [V] (inverse of the amplifier)."""
    half = config.active_length / 2.0
    return np.asarray(X) / FULL_SCALE_VOLTS * half, np.asarray(Y) / FULL_SCALE_VOLTS * half


def background_compensation(x_i, y_i, S_i, x_0, y_0, S_0, minimum_signal: float):
    """Eq. 6.15: the diode's own centroid from the lit slot (x_i, y_i, S_i) and the pause
    slot (x_0, y_0, S_0). Returns (x, y, valid); invalid (nan) when S_i - S_0 is below
    ``minimum_signal`` [V], i.e. the diode is not (or hardly) seen."""
    difference = S_i - S_0
    if not (difference >= minimum_signal):
        return math.nan, math.nan, False
    return (S_i * x_i - S_0 * x_0) / difference, (S_i * y_i - S_0 * y_0) / difference, True
