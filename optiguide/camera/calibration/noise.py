"""What the light model predicts a chip measurement's noise to be (issue 18), for the
calibration's weights (:mod:`.measurement`) and its plan (:mod:`.plan`). Pure numpy.

Noise of one background-compensated chip point (eq. 6.15, x = (S_i x_i - S_0 x_0) /
(S_i - S_0), D = S_i - S_0). Each slot value is the mean of the slot's n settled A/D
samples, each with Gaussian noise sigma_X on X and Y and sigma_S on S (SPEC §5.3), so to
first order, per camera cycle,

    var x = sigma_c^2 (S_i^2 + S_0^2) / D^2 + sigma_S^2 ((x_i - x)^2 + (x - x_0)^2) / D^2

with sigma_c = sigma_X / 10 V * L / 2 the X noise on the chip (and the same with y; the
S terms are shared, so x and y are correlated). At the chip's corners the second term
dominates: the pause slot's sum noise times the distance (x - x_0) from the background's
centroid, over the diode's signal D. So the informative points (k1's effect grows as
r^3) are also the noisiest, **unless they get more light**: with the flange aimed at the
lens the spot's power along a ray falls as 1/d^2, so a corner point placed nearer to the
lens, at the distance where the sum signal reaches a target below saturation, has a
~3x larger D than one at the chip centre's depth, and ~3x less noise
(:func:`.intrinsic.run_intrinsic_calibration` places them so).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from optiguide.camera.psd import FULL_SCALE_VOLTS
from optiguide.camera.multiplexing import NUM_DIODES, PAUSE_SLOT
from optiguide.camera.parameters import StereoCameraParameters


def noise_free(config: StereoCameraParameters) -> StereoCameraParameters:
    """The same camera with its Gaussian noise and A/D quantisation switched off: what
    its slot means converge to (background, reflection and afterglow stay)."""
    disturbances = dataclasses.replace(config.disturbances, noise_xy=0.0, noise_sum=0.0)
    return dataclasses.replace(config, disturbances=disturbances,
                               psd=dataclasses.replace(config.psd, adc_bits=0))


def adc_floor(config: StereoCameraParameters) -> float:
    """Standard error [m] of a chip coordinate that averaging does not remove: the A/D
    step on the chip over sqrt(12), or 1 pm without quantisation."""
    bits = config.psd.adc_bits
    if bits <= 0:
        return 1e-12
    return config.psd.active_length / 2.0**bits / np.sqrt(12.0)


def settled_samples(config: StereoCameraParameters) -> int:
    return config.multiplexing.settled_samples_per_slot


def _compensation(slot_means: np.ndarray, config: StereoCameraParameters):
    """Eq. 6.15 on a cycle's slot means (2, 5, 3) [V]: the lit slots' chip points p_i
    [m] and sums S_i, the pause slot's p_0 and S_0, the signal D = S_i - S_0 (nan below
    the camera's minimum_signal) and the compensated point p = (S_i p_i - S_0 p_0) / D."""
    half = config.psd.active_length / 2.0
    lit, pause = slot_means[:, :NUM_DIODES], slot_means[:, PAUSE_SLOT, None]
    to_chip = half / FULL_SCALE_VOLTS
    p_i, S_i = lit[..., :2] * to_chip, lit[..., 2]
    p_0, S_0 = pause[..., :2] * to_chip, pause[..., 2]
    D = S_i - S_0
    D = np.where(D >= config.minimum_signal, D, np.nan)
    p = (S_i[..., None] * p_i - S_0[..., None] * p_0) / D[..., None]
    return p_i, S_i, p_0, S_0, D, p


def chip_covariance_per_cycle(slot_means: np.ndarray, config: StereoCameraParameters) -> np.ndarray:
    """Covariance [m^2] (2, 4, 2, 2) of each camera's and diode's background-compensated
    chip point from one cycle, predicted from the cycle's noise-free slot means (2, 5, 3)
    [V] (module docstring: eq. 6.15 linearised); nan where the diode is not seen
    (S_i - S_0 below the camera's minimum_signal)."""
    half = config.psd.active_length / 2.0
    n = settled_samples(config)
    sigma_c = config.disturbances.noise_xy / FULL_SCALE_VOLTS * half / np.sqrt(n)
    sigma_S = config.disturbances.noise_sum / np.sqrt(n)
    p_i, S_i, p_0, S_0, D, p = _compensation(slot_means, config)
    a, b = p_i - p, p - p_0  # d p / d S_i = a / D, d p / d S_0 = b / D
    covariance = sigma_S**2 * (np.einsum("...i,...j->...ij", a, a)
                               + np.einsum("...i,...j->...ij", b, b)) / D[..., None, None] ** 2
    covariance += (sigma_c**2 * (S_i**2 + S_0**2) / D**2)[..., None, None] * np.eye(2)
    return covariance


def compensation_bias_per_cycle(slot_means: np.ndarray, config: StereoCameraParameters) -> np.ndarray:
    """Mean [m] (2, 4, 2) that eq. 6.15's division adds to each camera's and diode's
    compensated chip point of one cycle, from the cycle's noise-free slot means (2, 5, 3)
    [V]: to second order in the sum noise, x = (S_i x_i - S_0 x_0) / D has
    d2x/dS_i2 = -2 (x_i - x) / D^2 and d2x/dS_0^2 = 2 (x - x_0) / D^2, so

        E x - x = sigma_S^2 ((x - x_0) - (x_i - x)) / D^2

    with sigma_S^2 the variance of a slot's mean sum (the settled samples' noise and A/D
    step); outward from the background's centroid, and not reduced by averaging cycles
    (each cycle is compensated, then the cycles are averaged). nan where the diode is not
    seen."""
    n = settled_samples(config)
    bits = config.psd.adc_bits
    step = 2.0 * FULL_SCALE_VOLTS / 2.0**bits if bits > 0 else 0.0
    sum_variance = (config.disturbances.noise_sum**2 + step**2 / 12.0) / n
    p_i, _, p_0, _, D, p = _compensation(slot_means, config)
    return sum_variance * ((p - p_0) - (p_i - p)) / D[..., None] ** 2
