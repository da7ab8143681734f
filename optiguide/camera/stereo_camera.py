"""The PSD stereo camera of the seed (ch. 3, 6): what both chips see at one A/D sample,
and what one 100 ms camera cycle makes of its samples. Pure numpy; the LeafSystem
(:mod:`optiguide.systems.stereo_camera`) only keeps the slot sums in its Context.

Timing (seed §3, §6.4; SPEC §5.2): the diodes are lit one after another for 20 ms each,
then a 20 ms pause: a 100 ms cycle. The A/D samples every 1 ms; a slot's value is the
mean of its samples after ``settling_time`` (skipping the previous diode's afterglow).
The EE moves during the cycle, so the four diodes are seen at four different times;
each slot keeps the mean time stamp of its samples.

Light model (SPEC §5.3; each part switchable, all randomness from the caller's
generator):
* diode spot: power (d_0 / d)^2 cos(theta_E) cos(theta_K), d the diode-camera distance,
  theta_E the angle off the diode's axis (E's z; the diffusers make it Lambertian),
  theta_K the angle off the camera's axis; zero when the spot is off the chip;
* background: a broad distribution seen through its centroid and power, optionally
  drifting linearly in time (power and position);
* reflection: a weak second spot at the diode's mirror image in the flange plane;
* afterglow: the previous diode, decaying exponentially after it is switched off;
* Gaussian noise on X, Y, S and A/D quantisation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from optiguide.camera.optics import Intrinsics, project
from optiguide.camera.pose_estimation import check_diode_layout, pose_linear, pose_svd, triangulate
from optiguide.camera.psd import (
    PsdConfig,
    amplifier_outputs,
    background_compensation,
    centroid_and_sum,
    quantise,
    volts_to_chip,
)

NUM_CAMERAS = 2
NUM_DIODES = 4
NUM_SLOTS = NUM_DIODES + 1  # four diodes, then the pause
PAUSE_SLOT = NUM_DIODES
ESTIMATORS = ("linear", "svd")


@dataclass(frozen=True)
class Disturbances:
    """SPEC §5.3. Powers are relative to a nominal diode spot; volts are at the A/D."""

    # Gaussian noise of one A/D sample on X and Y, and on S [V].
    noise_xy: float = 0.006
    noise_sum: float = 0.004
    # Background: power, chip centroid [m] (per camera), drift of power [1/s] and of the
    # centroid [m/s].
    background_power: float = 0.05
    background_centroid: tuple[tuple[float, float], tuple[float, float]] = (
        (0.004, -0.003), (-0.002, 0.005),
    )
    background_power_drift: float = 0.0
    background_centroid_drift: tuple[float, float] = (0.0, 0.0)
    # Reflection of the lit diode (relative power of its mirror image in the flange).
    reflection_power: float = 0.01
    # Afterglow of the previous diode: relative power at switch-off, time constant [s].
    afterglow_power: float = 0.3
    afterglow_time_constant: float = 0.0015

    @staticmethod
    def none() -> "Disturbances":
        """Everything off: an ideal camera (the A/D still quantises unless told not to)."""
        return Disturbances(
            noise_xy=0.0, noise_sum=0.0, background_power=0.0, reflection_power=0.0,
            afterglow_power=0.0,
        )


@dataclass(frozen=True)
class StereoCameraConfig:
    """Everything the camera model needs; SI units."""

    intrinsics: tuple[Intrinsics, Intrinsics]
    # Camera poses in the object frame, X_OK1 and X_OK2 (4x4).
    X_OK: tuple[np.ndarray, np.ndarray]
    # Diode positions in the EE frame (4x3) [m]; must not be coplanar (eq. 6.73).
    p_EL: np.ndarray
    psd: PsdConfig = field(default_factory=PsdConfig)
    disturbances: Disturbances = field(default_factory=Disturbances)
    # Distance at which a diode on the camera axis gives a nominal spot [m].
    nominal_distance: float = 0.12
    sample_period: float = 0.001
    slot_duration: float = 0.020
    # Samples at the start of each slot that are skipped (afterglow) [s].
    settling_time: float = 0.004
    # S_i - S_0 below this makes a diode invalid in that camera [V].
    minimum_signal: float = 0.5
    # "linear" (eq. 6.73, needs all four diodes) or "svd" (needs three).
    estimator: str = "linear"

    def __post_init__(self):
        object.__setattr__(self, "p_EL", check_diode_layout(self.p_EL))
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, got {self.estimator!r}")
        samples = self.slot_duration / self.sample_period
        if abs(samples - round(samples)) > 1e-9 or samples < 1:
            raise ValueError("slot_duration must be a whole number of sample periods")
        if not 0.0 <= self.settling_time < self.slot_duration:
            raise ValueError(
                f"settling_time must lie in [0, slot_duration), got {self.settling_time}"
            )

    @property
    def cycle_duration(self) -> float:
        return NUM_SLOTS * self.slot_duration

    @property
    def samples_per_slot(self) -> int:
        return int(round(self.slot_duration / self.sample_period))

    @property
    def samples_per_cycle(self) -> int:
        return NUM_SLOTS * self.samples_per_slot


def slot_of_sample(sample_index: int, config: StereoCameraConfig) -> tuple[int, int]:
    """(slot 0..4, sample index within the slot) of A/D sample ``sample_index``."""
    within_cycle = sample_index % config.samples_per_cycle
    return within_cycle // config.samples_per_slot, within_cycle % config.samples_per_slot


def is_settled(within_slot: int, config: StereoCameraConfig) -> bool:
    return within_slot * config.sample_period >= config.settling_time - 1e-12


def _diode_spots(X_OE: np.ndarray, config: StereoCameraConfig, points_E: np.ndarray):
    """Chip points and powers of points in E (n x 3) as seen by each camera:
    arrays (2, n) of x_s, y_s and power (0 where the spot misses the chip)."""
    p_O = points_E @ X_OE[:3, :3].T + X_OE[:3, 3]
    emission_axis_O = X_OE[:3, 2]
    xs = np.zeros((NUM_CAMERAS, len(points_E)))
    ys = np.zeros_like(xs)
    powers = np.zeros_like(xs)
    for k in range(NUM_CAMERAS):
        X_OK = config.X_OK[k]
        p_K = (p_O - X_OK[:3, 3]) @ X_OK[:3, :3]  # R^T (p - t), row-wise
        x_s, y_s, on_chip = project(p_K, config.intrinsics[k])
        distance = np.linalg.norm(p_K, axis=1)
        cos_K = p_K[:, 2] / distance
        to_camera_O = (X_OK[:3, 3] - p_O) / distance[:, None]
        cos_E = to_camera_O @ emission_axis_O
        power = (config.nominal_distance / distance) ** 2 * np.clip(cos_K, 0, None) * np.clip(cos_E, 0, None)
        powers[k] = np.where(on_chip, power, 0.0)
        xs[k] = np.where(on_chip, x_s, 0.0)
        ys[k] = np.where(on_chip, y_s, 0.0)
    return xs, ys, powers


def sample(t: float, sample_index: int, X_OE: np.ndarray, config: StereoCameraConfig,
           noise: np.ndarray) -> np.ndarray:
    """The A/D values (X, Y, S) [V] of both cameras at sample ``sample_index`` (time t),
    with the EE at X_OE (the true pose of E in O at that instant); ``noise`` (2, 3) are
    standard-normal draws. Returns (2, 3)."""
    disturbances = config.disturbances
    slot, within = slot_of_sample(sample_index, config)
    p_EL = config.p_EL
    mirrored = p_EL * np.array([1.0, 1.0, -1.0])  # image in the flange plane z_E = 0
    points = [p_EL, mirrored]
    xs, ys, powers = _diode_spots(X_OE, config, np.vstack(points))
    out = np.zeros((NUM_CAMERAS, 3))
    for k in range(NUM_CAMERAS):
        spot_power, spot_x, spot_y = [], [], []
        if disturbances.background_power > 0.0:
            drift = 1.0 + disturbances.background_power_drift * t
            bx, by = disturbances.background_centroid[k]
            spot_power.append(max(disturbances.background_power * drift, 0.0))
            spot_x.append(bx + disturbances.background_centroid_drift[0] * t)
            spot_y.append(by + disturbances.background_centroid_drift[1] * t)
        if slot != PAUSE_SLOT:
            spot_power.append(powers[k, slot])
            spot_x.append(xs[k, slot])
            spot_y.append(ys[k, slot])
            if disturbances.reflection_power > 0.0:
                spot_power.append(disturbances.reflection_power * powers[k, NUM_DIODES + slot])
                spot_x.append(xs[k, NUM_DIODES + slot])
                spot_y.append(ys[k, NUM_DIODES + slot])
        previous = slot - 1
        if 0 <= previous < NUM_DIODES and disturbances.afterglow_power > 0.0:
            since_off = within * config.sample_period
            glow = disturbances.afterglow_power * math.exp(-since_off / disturbances.afterglow_time_constant)
            spot_power.append(glow * powers[k, previous])
            spot_x.append(xs[k, previous])
            spot_y.append(ys[k, previous])
        x, y, total = centroid_and_sum(spot_power, spot_x, spot_y)
        X, Y, S = amplifier_outputs(x, y, total, config.psd)
        X += disturbances.noise_xy * noise[k, 0]
        Y += disturbances.noise_xy * noise[k, 1]
        S += disturbances.noise_sum * noise[k, 2]
        out[k] = quantise([X, Y, S], config.psd.adc_bits)
    return out


@dataclass
class CycleResult:
    """What one camera cycle delivers (SPEC §5.2, §8 step 1)."""

    # X_OE estimated from the diodes (4x4), or None when the cycle is invalid.
    X_OE: np.ndarray | None
    valid: bool
    # Per camera and slot: the mean (X, Y, S) [V] of the settled samples (2, 5, 3).
    raw: np.ndarray
    # Per camera and diode: background-corrected chip point [m] (2, 4, 2), nan if invalid.
    corrected: np.ndarray
    # Per camera and diode: seen well enough (S_i - S_0 >= minimum) (2, 4).
    diode_valid: np.ndarray
    # Diode positions in O triangulated from both cameras (4, 3), nan if not seen by both.
    p_OL: np.ndarray
    # Why the cycle is invalid ("" when valid).
    reason: str = ""


def process_cycle(slot_means: np.ndarray, config: StereoCameraConfig) -> CycleResult:
    """Background compensation (eq. 6.15), stereo triangulation (eq. 6.63-6.65) and the
    pose from the diodes (eq. 6.73 or the SVD fit) for one cycle's slot means (2, 5, 3)."""
    corrected = np.full((NUM_CAMERAS, NUM_DIODES, 2), np.nan)
    diode_valid = np.zeros((NUM_CAMERAS, NUM_DIODES), dtype=bool)
    for k in range(NUM_CAMERAS):
        X0, Y0, S0 = slot_means[k, PAUSE_SLOT]
        x0, y0 = volts_to_chip(X0, Y0, config.psd)
        for i in range(NUM_DIODES):
            Xi, Yi, Si = slot_means[k, i]
            xi, yi = volts_to_chip(Xi, Yi, config.psd)
            x, y, ok = background_compensation(xi, yi, Si, x0, y0, S0, config.minimum_signal)
            corrected[k, i] = (x, y)
            diode_valid[k, i] = ok
    seen = diode_valid.all(axis=0)
    p_OL = np.full((NUM_DIODES, 3), np.nan)
    for i in np.flatnonzero(seen):
        p_OL[i], _ = triangulate(corrected[0, i], corrected[1, i], config.intrinsics, config.X_OK)
    needed = NUM_DIODES if config.estimator == "linear" else 3
    if seen.sum() < needed:
        missing = [i + 1 for i in range(NUM_DIODES) if not seen[i]]
        return CycleResult(None, False, slot_means, corrected, diode_valid, p_OL,
                           f"diodes {missing} not seen by both cameras ({config.estimator} needs {needed})")
    if config.estimator == "linear":
        X_OE = pose_linear(config.p_EL, p_OL)
    else:
        X_OE = pose_svd(config.p_EL[seen], p_OL[seen])
    return CycleResult(X_OE, True, slot_means, corrected, diode_valid, p_OL)
