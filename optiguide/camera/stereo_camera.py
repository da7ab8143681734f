"""The PSD stereo camera of the seed (ch. 3, 6): what both chips see at one A/D sample,
and what one 100 ms camera cycle makes of its samples. Pure numpy and numba; the
LeafSystem (:mod:`optiguide.systems.stereo_camera`) evaluates each cycle's samples at
once and keeps the last cycle's result in its Context.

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
from numba import njit

from optiguide.camera.optics import Intrinsics, project_point
from optiguide.camera.pose_estimation import check_diode_layout, pose_linear, pose_svd, triangulate
from optiguide.camera.psd import FULL_SCALE_VOLTS, PsdConfig, background_compensation, volts_to_chip

NUM_CAMERAS = 2
NUM_DIODES = 4
NUM_SLOTS = NUM_DIODES + 1  # four diodes, then the pause
PAUSE_SLOT = NUM_DIODES
ESTIMATORS = ("linear", "svd")


@dataclass(frozen=True)
class Disturbances:
    """SPEC §5.3. Powers are relative to a nominal diode spot; volts are at the A/D."""

    # Gaussian noise of one A/D sample on X and Y, and on S [V]. **Decision** (SPEC
    # §5.3): chosen so that, object and robot still and the loop open, the visual EE pose
    # error stays within the seed's band (1 mm, 1.5 deg; Fig. 7.1-7.2) and reaches at
    # least half of it: measured over 60 s for seeds 0-3, max 0.79-0.86 mm and
    # 0.84-1.07 deg per component (tests/test_stereo_camera.py checks seed 0).
    noise_xy: float = 0.045
    noise_sum: float = 0.03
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
        object.__setattr__(self, "packed", _packed(self))
        # Derived counts, computed once (the camera's update asks for them every cycle).
        object.__setattr__(self, "samples_per_slot", int(round(self.slot_duration / self.sample_period)))
        object.__setattr__(self, "samples_per_cycle", NUM_SLOTS * self.samples_per_slot)
        # The first settled sample within a slot: the first after settling_time (the rule of
        # is_settled and of the compiled sample kernel).
        object.__setattr__(self, "first_settled_sample", next(
            (w for w in range(self.samples_per_slot)
             if w * self.sample_period >= self.settling_time - 1e-12), self.samples_per_slot))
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



def slot_of_sample(sample_index: int, config: StereoCameraConfig) -> tuple[int, int]:
    """(slot 0..4, sample index within the slot) of A/D sample ``sample_index``."""
    within_cycle = sample_index % config.samples_per_cycle
    return within_cycle // config.samples_per_slot, within_cycle % config.samples_per_slot


def is_settled(within_slot: int, config: StereoCameraConfig) -> bool:
    return within_slot >= config.first_settled_sample


def _packed(config: "StereoCameraConfig"):
    """The configuration as the flat arrays the compiled sample kernel takes."""
    d = config.disturbances
    X_OK = np.ascontiguousarray(np.stack(config.X_OK))
    intrinsics = np.array([c.as_tuple() for c in config.intrinsics])
    background = np.array(
        [[d.background_power, *d.background_centroid[k]] for k in range(NUM_CAMERAS)]
    )
    parameters = np.array([
        d.noise_xy, d.noise_sum, d.background_power_drift, *d.background_centroid_drift,
        d.reflection_power, d.afterglow_power, d.afterglow_time_constant,
        config.nominal_distance, config.sample_period, config.psd.active_length,
        config.psd.sum_gain, float(config.psd.adc_bits), FULL_SCALE_VOLTS,
    ])
    return X_OK, intrinsics, np.ascontiguousarray(config.p_EL), background, parameters


def sample(t: float, sample_index: int, X_OE: np.ndarray, config: "StereoCameraConfig",
           noise: np.ndarray) -> np.ndarray:
    """The A/D values (X, Y, S) [V] of both cameras at sample ``sample_index`` (time t),
    with the EE at X_OE (the true pose of E in O at that instant); ``noise`` (2, 3) are
    standard-normal draws. Returns (2, 3)."""
    slot, within = slot_of_sample(sample_index, config)
    out = np.empty((NUM_CAMERAS, 3))
    _sample_into(float(t), slot, within, np.ascontiguousarray(X_OE, dtype=float),
                 *config.packed, np.ascontiguousarray(noise, dtype=float), out)
    return out


def accumulate_samples(first_index: int, X_OE: np.ndarray, noise: np.ndarray,
                       config: "StereoCameraConfig", sums: np.ndarray, counts: np.ndarray,
                       time_sums: np.ndarray) -> None:
    """Adds the settled A/D samples ``first_index`` .. ``first_index + n - 1`` to the
    running sums of their slots: ``sums`` (2, 5, 3) of (X, Y, S) per camera and slot,
    ``counts`` (5) samples and ``time_sums`` (5) their times [s]. ``X_OE`` (n, 4, 4) is
    the true pose of E in O at each sample's instant and ``noise`` (n, 2, 3) its
    standard-normal draws. Exactly :func:`sample` per sample, in sample order, in one
    compiled call (a whole slot or cycle at a time)."""
    n = len(X_OE)
    if X_OE.shape != (n, 4, 4) or noise.shape != (n, NUM_CAMERAS, 3):
        raise ValueError(f"X_OE must be (n, 4, 4) and noise (n, 2, 3), got {X_OE.shape}, {noise.shape}")
    _accumulate_into(int(first_index), np.ascontiguousarray(X_OE, dtype=float),
                     np.ascontiguousarray(noise, dtype=float), config.samples_per_slot,
                     config.first_settled_sample, *config.packed, sums, counts, time_sums)


@njit(cache=True, nogil=True)
def _accumulate_into(first_index, X_OE, noise, samples_per_slot, first_settled, X_OK,
                     intrinsics, p_EL, background, parameters, sums, counts, time_sums):
    sample_period = parameters[9]
    values = np.empty((NUM_CAMERAS, 3))
    for m in range(X_OE.shape[0]):
        index = first_index + m
        within_cycle = index % (NUM_SLOTS * samples_per_slot)
        slot, within = within_cycle // samples_per_slot, within_cycle % samples_per_slot
        if within < first_settled:
            continue
        t = index * sample_period
        _sample_into(t, slot, within, X_OE[m], X_OK, intrinsics, p_EL, background, parameters,
                     noise[m], values)
        for k in range(NUM_CAMERAS):
            for c in range(3):
                sums[k, slot, c] += values[k, c]
        counts[slot] += 1.0
        time_sums[slot] += t


@njit(cache=True, nogil=True)
def _spot(x_E, y_E, z_E, X_OE, X_OK, intrinsics, nominal_distance):
    """Chip point and power of a point light at p_E = (x_E, y_E, z_E) (in E) in one camera
    (see the module docstring); power 0 when it misses the chip. Scalars only: this runs
    ~500 times per camera cycle."""
    # offset = p_O - p_OK, with p_O = X_OE p_E.
    o0 = X_OE[0, 0] * x_E + X_OE[0, 1] * y_E + X_OE[0, 2] * z_E + X_OE[0, 3] - X_OK[0, 3]
    o1 = X_OE[1, 0] * x_E + X_OE[1, 1] * y_E + X_OE[1, 2] * z_E + X_OE[1, 3] - X_OK[1, 3]
    o2 = X_OE[2, 0] * x_E + X_OE[2, 1] * y_E + X_OE[2, 2] * z_E + X_OE[2, 3] - X_OK[2, 3]
    # p_K = R_OK^T offset.
    k0 = X_OK[0, 0] * o0 + X_OK[1, 0] * o1 + X_OK[2, 0] * o2
    k1_ = X_OK[0, 1] * o0 + X_OK[1, 1] * o1 + X_OK[2, 1] * o2
    k2_ = X_OK[0, 2] * o0 + X_OK[1, 2] * o1 + X_OK[2, 2] * o2
    f, c_x, c_y, k1, k2, half = intrinsics
    x_s, y_s, on_chip = project_point(k0, k1_, k2_, f, c_x, c_y, k1, k2, half)
    if not on_chip:
        return 0.0, 0.0, 0.0
    distance = math.sqrt(k0 ** 2 + k1_ ** 2 + k2_ ** 2)
    cos_K = k2_ / distance
    # E's z axis is the diode's axis; the light leaves towards the camera (-offset).
    cos_E = -(o0 * X_OE[0, 2] + o1 * X_OE[1, 2] + o2 * X_OE[2, 2]) / distance
    if cos_K <= 0.0 or cos_E <= 0.0:
        return 0.0, 0.0, 0.0
    return x_s, y_s, (nominal_distance / distance) ** 2 * cos_K * cos_E


@njit(cache=True, nogil=True)
def _sample_into(t, slot, within, X_OE, X_OK, intrinsics, p_EL, background, parameters,
                 noise, out):
    noise_xy, noise_sum, power_drift = parameters[0], parameters[1], parameters[2]
    drift_x, drift_y, reflection = parameters[3], parameters[4], parameters[5]
    afterglow, tau, nominal_distance = parameters[6], parameters[7], parameters[8]
    sample_period, active_length, sum_gain = parameters[9], parameters[10], parameters[11]
    adc_bits, full_scale = parameters[12], parameters[13]
    half = active_length / 2.0
    values = np.empty(3)
    for k in range(NUM_CAMERAS):
        total = 0.0
        moment_x = 0.0
        moment_y = 0.0
        power = background[k, 0] * (1.0 + power_drift * t)
        if power > 0.0:
            total += power
            moment_x += power * (background[k, 1] + drift_x * t)
            moment_y += power * (background[k, 2] + drift_y * t)
        if slot < NUM_DIODES:
            x, y, power = _spot(p_EL[slot, 0], p_EL[slot, 1], p_EL[slot, 2], X_OE, X_OK[k], intrinsics[k],
                                nominal_distance)
            total += power
            moment_x += power * x
            moment_y += power * y
            if reflection > 0.0:
                # The diode's mirror image in the flange plane z_E = 0.
                x, y, power = _spot(p_EL[slot, 0], p_EL[slot, 1], -p_EL[slot, 2], X_OE, X_OK[k],
                                    intrinsics[k], nominal_distance)
                total += reflection * power
                moment_x += reflection * power * x
                moment_y += reflection * power * y
        previous = slot - 1
        if previous >= 0 and previous < NUM_DIODES and afterglow > 0.0:
            glow = afterglow * math.exp(-within * sample_period / tau)
            x, y, power = _spot(p_EL[previous, 0], p_EL[previous, 1], p_EL[previous, 2], X_OE, X_OK[k],
                                intrinsics[k], nominal_distance)
            total += glow * power
            moment_x += glow * power * x
            moment_y += glow * power * y
        # PSD centroid and sum, OT-301 outputs (saturating at +-10 V), noise, A/D.
        if total > 0.0:
            values[0] = full_scale * min(max(moment_x / total / half, -1.0), 1.0)
            values[1] = full_scale * min(max(moment_y / total / half, -1.0), 1.0)
            values[2] = min(full_scale, sum_gain * total)
        else:
            values[:] = 0.0
        values[0] += noise_xy * noise[k, 0]
        values[1] += noise_xy * noise[k, 1]
        values[2] += noise_sum * noise[k, 2]
        step = 2.0 * full_scale / 2.0**adc_bits
        for c in range(3):
            v = min(max(values[c], -full_scale), full_scale)
            out[k, c] = round(v / step) * step if adc_bits > 0 else v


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
    # Both cameras' four diode slots at once against their pause slot.
    lit, pause = slot_means[:, :NUM_DIODES], slot_means[:, PAUSE_SLOT, None]
    x_i, y_i = volts_to_chip(lit[..., 0], lit[..., 1], config.psd)
    x_0, y_0 = volts_to_chip(pause[..., 0], pause[..., 1], config.psd)
    x, y, diode_valid = background_compensation(x_i, y_i, lit[..., 2], x_0, y_0, pause[..., 2],
                                                config.minimum_signal)
    corrected = np.stack([x, y], axis=-1)
    seen = diode_valid.all(axis=0)
    p_OL = np.full((NUM_DIODES, 3), np.nan)
    if seen.any():
        p_OL[seen], _ = triangulate(corrected[0, seen], corrected[1, seen], config.intrinsics, config.X_OK)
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
