"""The PSD stereo camera of the seed (ch. 3, 6): what both chips see at one A/D sample,
and what one 100 ms camera cycle makes of its samples. Pure numpy and numba; the
LeafSystem (:mod:`optiguide.systems.stereo_camera`) evaluates each cycle's samples at
once and keeps the last cycle's result in its Context.

Timing (seed §3, §6.4; SPEC §5.2; :mod:`optiguide.camera.multiplexing` owns it): the
diodes are lit one after another for 20 ms each, then a 20 ms pause: a 100 ms cycle. The
A/D samples every 1 ms; a slot's value is the mean of its settled samples (those after
the settling time, skipping the previous diode's afterglow). The EE moves during the
cycle, so the four diodes are seen at four different times; each slot keeps the mean
time stamp of its samples.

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

The multi-colour camera (``Multiplexing(mode="colour")``, issue 14 item 5) is at the end
of the module: four wavelength channels per chip, all diodes at every sample, a dark
interval per cycle for the background (COLOUR_CAMERA_NOTES holds its decisions).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from optiguide.camera.multiplexing import NUM_DIODES, NUM_SLOTS, PAUSE_SLOT, Multiplexing
from optiguide.camera.optics import Intrinsics, project_point
from optiguide.camera.pose_estimation import (_triangulate_into, check_diode_layout, pose_linear, pose_svd,
                                              triangulate)
from optiguide.camera.psd import FULL_SCALE_VOLTS, PsdConfig, background_compensation, volts_to_chip

NUM_CAMERAS = 2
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
    # The diode schedule, the A/D's sample period and the settled-sample rule (time or
    # colour multiplexing): the camera's whole timing, owned there.
    multiplexing: Multiplexing = field(default_factory=Multiplexing)
    # S_i - S_0 below this makes a diode invalid in that camera [V].
    minimum_signal: float = 0.5
    # "linear" (eq. 6.73, needs all four diodes) or "svd" (needs three).
    estimator: str = "linear"
    # Colour only: the background of a lit sample is the mean of the last
    # ``background_samples`` settled dark samples (Multiplexing.measures_background).
    background_samples: int = 16

    def __post_init__(self):
        if not isinstance(self.multiplexing, Multiplexing):
            raise TypeError(f"multiplexing must be an optiguide.camera.multiplexing.Multiplexing "
                            f"(e.g. Multiplexing(mode='colour')), got {self.multiplexing!r}")
        object.__setattr__(self, "p_EL", check_diode_layout(self.p_EL))
        object.__setattr__(self, "packed", _packed(self))
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, got {self.estimator!r}")
        if self.multiplexing.colour and (int(self.background_samples) != self.background_samples
                                         or self.background_samples < 1):
            raise ValueError(f"background_samples must be a whole number >= 1, got {self.background_samples}")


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
        config.nominal_distance, config.multiplexing.sample_period, config.psd.active_length,
        config.psd.sum_gain, float(config.psd.adc_bits), FULL_SCALE_VOLTS,
    ])
    return X_OK, intrinsics, np.ascontiguousarray(config.p_EL), background, parameters


def sample(t: float, sample_index: int, X_OE: np.ndarray, config: "StereoCameraConfig",
           noise: np.ndarray) -> np.ndarray:
    """The A/D values (X, Y, S) [V] of both cameras at sample ``sample_index`` (time t),
    with the EE at X_OE (the true pose of E in O at that instant); ``noise`` (2, 3) are
    standard-normal draws. Returns (2, 3)."""
    slot, within = config.multiplexing.slot_of_sample(sample_index)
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
                     np.ascontiguousarray(noise, dtype=float), config.multiplexing.samples_per_slot,
                     config.multiplexing.first_settled_sample, *config.packed, sums, counts, time_sums)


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
    power_drift = parameters[2]
    drift_x, drift_y, reflection = parameters[3], parameters[4], parameters[5]
    afterglow, tau, nominal_distance = parameters[6], parameters[7], parameters[8]
    sample_period = parameters[9]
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
        _readout(total, moment_x, moment_y, noise[k, 0], noise[k, 1], noise[k, 2], parameters, values)
        for c in range(3):
            out[k, c] = values[c]


@njit(cache=True, nogil=True)
def _readout(total, moment_x, moment_y, noise_x, noise_y, noise_s, parameters, out):
    """One PSD channel's A/D values (X, Y, S) [V] into ``out`` (3): the centroid and sum
    of the light on the chip (total power, its first moments), the OT-301 outputs
    (saturating at +-10 V), Gaussian noise (standard-normal draws scaled by noise_xy,
    noise_sum) and the A/D's quantisation."""
    noise_xy, noise_sum = parameters[0], parameters[1]
    active_length, sum_gain = parameters[10], parameters[11]
    adc_bits, full_scale = parameters[12], parameters[13]
    half = active_length / 2.0
    if total > 0.0:
        out[0] = full_scale * min(max(moment_x / total / half, -1.0), 1.0)
        out[1] = full_scale * min(max(moment_y / total / half, -1.0), 1.0)
        out[2] = min(full_scale, sum_gain * total)
    else:
        out[:] = 0.0
    out[0] += noise_xy * noise_x
    out[1] += noise_xy * noise_y
    out[2] += noise_sum * noise_s
    step = 2.0 * full_scale / 2.0**adc_bits
    for c in range(3):
        v = min(max(out[c], -full_scale), full_scale)
        out[c] = round(v / step) * step if adc_bits > 0 else v


@dataclass
class CycleResult:
    """What one camera frame delivers (SPEC §5.2, §8 step 1): a time-multiplexed cycle
    (:func:`process_cycle`) or one colour A/D sample (:func:`process_colour_sample`)."""

    # X_OE estimated from the diodes (4x4), or None when the frame is invalid (colour:
    # also when not asked for).
    X_OE: np.ndarray | None
    valid: bool
    # Time multiplexing: per camera and slot, the mean (X, Y, S) [V] of the settled
    # samples (2, 5, 3). Colour: per camera and channel, the sample's (X, Y, S) (2, 4, 3).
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


# ---------------------------------------------------------------------------------------
# The multi-colour camera (``multiplexing: "colour"``, issue 14 item 5).

COLOUR_CAMERA_NOTES = """\
Multi-colour diode camera (issue 14 item 5; the seed's outlook, ch. 7.3).

Sensor. The four diodes emit at four wavelengths; each camera's chip is a
wavelength-separating PSD, modelled as four PSD channels on the same optics (one per
wavelength, each with its own electrodes, OT-301 outputs X, Y, S and A/D channels). At
every 1 ms A/D sample each channel sees its own diode's spot and that diode's reflection
(the same wavelength), so all four diodes are seen at once and a pose comes every
sample, all four diodes at the same instant (the time-multiplexed camera sees them 20 ms
apart). Cross-talk between channels is not modelled (ideal separation).

**Decision, background.** Each channel sees the whole modelled background (power and
centroid as the time-multiplexed PSD): conservative, a real filter passes only its band
of a broadband background. With the diodes lit continuously there is no pause slot, so:
at the start of every 100 ms cycle all four diodes switch off for ``dark_duration``
(6 ms: 6 % of the samples give no pose); its first ``settling_time`` (4 ms, as the
seed's slots) is skipped for the diodes' afterglow, its remaining samples (2) measure
the background (S_0, x_0) of every channel, and a lit sample is compensated (eq. 6.15,
unchanged) against the mean of the last ``background_samples`` (16) dark samples, i.e.
of the last 8 dark intervals (0.8 s): their mean S_0 and the centroid of their mean
light (``background_estimate``). Why averaged: the compensation's error from S_0's
noise is S_i (x_i - x_0) / (S_i - S_0)^2 sigma_S per sample, up to ~33 um on the chip for one
dark sample at the set pose (the background centroid 5 mm from the spot), common to
every lit sample until the next dark interval; 16 samples bring it to the seed's pause
slot mean (16 samples, ~8 um). Why a dark interval, not a running estimate from the lit
samples: a lit channel's (S, x) mixes the spot and the background and does not
separate them. Exact for a constant background (as the seed's pause slot); a drifting
background is followed with a lag of about half the window (0.4 s; the seed's pause
lags 0.05 s). The first 6 ms of a run give no pose (no background yet).

**Decision, afterglow and settling.** The diodes stay lit between dark intervals, so no
lit sample carries a previous diode's afterglow and none is skipped (the seed's
settling within each slot does not apply). The afterglow does apply at the start of a
dark interval: each channel sees its own diode decaying (afterglow_power,
afterglow_time_constant as the time-multiplexed model), hence the dark interval's
settling. The model has no rise time at switch-on, so the first lit sample after a
dark interval is used. What the settling leaves: the dark interval's two measured
samples still carry 2.1 % and 1.1 % of each diode's spot (exp(-4/1.5), exp(-5/1.5)
of 0.3), in its own channel at its own position, so the background estimate holds
~1.6 % of the spot where it was during the dark intervals. With the EE at rest relative
to O this cancels exactly in eq. 6.15; with the EE moved by d on the chip since then it
biases the corrected spot by ~1.6 % of d (the EE moves relative to O only by the
tracking error: microns on the chip). The time-multiplexed slot's settled samples carry
the *previous* diode's afterglow (2.1 % of its spot in the first, 0.27 % over the slot
mean), pulling the centroid towards the other diode: measured 0.28 mm in space,
noise-free, at rest, against 0 for the colour camera (reflection off in both).

**Decision, per-sample noise.** The PSD noise model is unchanged: noise_xy = 45 mV on X
and Y and noise_sum = 30 mV on S per A/D sample and channel, i.e. 45 um on the 20 mm
chip per sample (a 20 ms slot's mean of 16 settled samples: 11 um). A single sample's
triangulated diode is therefore noisier than a slot mean by sqrt(16) = 4 in its lit
part; at the reference home pose (``predicted_sample_covariances``, checked against the
model's own scatter in tests/test_colour_camera.py) the standard deviation per diode and
sample is 0.36-0.50 mm in x, 0.48-0.55 mm in y and 0.52-0.89 mm in z of O, against
0.10-0.16 / 0.13-0.17 / 0.13-0.25 mm for a slot mean of the time-multiplexed camera
(ratio 2.9-4.2, mean 3.5: the slot mean also carries its pause slot's noise). Per
diode and 100 ms the filter gets 94 samples of ~12x a slot mean's variance instead of
one slot mean: ~8x the information. Of the per-sample variance the background
estimate's error is ~2 % (0.03-0.14 mm per diode and axis, with 16 dark samples; one
would give 0.12-0.55 mm), but it is shared by every sample of its window: a slowly
varying offset (correlation ~0.8 s) that the filter does not average away (64 dark
samples would halve it, at a 3.2 s window).
"""


def colour_sample(sample_index: int, X_OE: np.ndarray, config: "StereoCameraConfig",
                  noise: np.ndarray) -> np.ndarray:
    """The A/D values (X, Y, S) [V] of every camera and colour channel at sample
    ``sample_index`` with the EE at X_OE (its true pose in O at that instant);
    ``noise`` (2, 4, 3) standard-normal draws. Returns (2, 4, 3): camera, channel (=
    diode), value. A sample in the cycle's first ``dark_samples`` has the diodes off."""
    schedule = config.multiplexing
    out = np.empty((NUM_CAMERAS, NUM_DIODES, 3))
    within = int(sample_index) % schedule.samples_per_cycle
    _colour_sample_into(int(sample_index) * schedule.sample_period, within, schedule.dark_samples,
                        np.ascontiguousarray(X_OE, dtype=float), *config.packed,
                        np.ascontiguousarray(noise, dtype=float), out)
    return out


def background_estimate(dark_values) -> np.ndarray:
    """The background (X_0, Y_0, S_0) per camera and channel (2, 4, 3) from dark samples'
    values (n, 2, 4, 3): S_0 their mean sum and X_0, Y_0 the centroid of their mean light,
    mean(S X) / mean(S) (eq. 6.15 subtracts the light's first moment S_0 x_0; averaging the
    centroids instead would be biased when the dark samples' light differs, e.g. by the
    decaying afterglow)."""
    dark = np.asarray(dark_values, dtype=float)
    S = dark[..., 2].mean(axis=0)
    out = np.empty(dark.shape[1:])
    out[..., 2] = S
    safe = np.where(S != 0.0, S, 1.0)
    for c in range(2):
        out[..., c] = np.where(S != 0.0, (dark[..., 2] * dark[..., c]).mean(axis=0) / safe, dark[..., c].mean(axis=0))
    return out


@njit(cache=True, nogil=True)
def _colour_sample_into(t, within_cycle, dark_samples, X_OE, X_OK, intrinsics, p_EL, background,
                        parameters, noise, out):
    power_drift = parameters[2]
    drift_x, drift_y, reflection = parameters[3], parameters[4], parameters[5]
    afterglow, tau, nominal_distance = parameters[6], parameters[7], parameters[8]
    sample_period = parameters[9]
    lit = within_cycle >= dark_samples
    # At a dark sample: the afterglow of each channel's own diode, switched off at the
    # cycle's start (the time-multiplexed model's decay, counted from the switch-off).
    glow = 0.0 if lit else afterglow * math.exp(-within_cycle * sample_period / tau)
    for k in range(NUM_CAMERAS):
        background_power = background[k, 0] * (1.0 + power_drift * t)
        for i in range(NUM_DIODES):
            total = 0.0
            moment_x = 0.0
            moment_y = 0.0
            if background_power > 0.0:
                total += background_power
                moment_x += background_power * (background[k, 1] + drift_x * t)
                moment_y += background_power * (background[k, 2] + drift_y * t)
            if lit or glow > 0.0:
                weight = 1.0 if lit else glow
                x, y, power = _spot(p_EL[i, 0], p_EL[i, 1], p_EL[i, 2], X_OE, X_OK[k], intrinsics[k],
                                    nominal_distance)
                total += weight * power
                moment_x += weight * power * x
                moment_y += weight * power * y
                if reflection > 0.0:
                    x, y, power = _spot(p_EL[i, 0], p_EL[i, 1], -p_EL[i, 2], X_OE, X_OK[k], intrinsics[k],
                                        nominal_distance)
                    total += weight * reflection * power
                    moment_x += weight * reflection * power * x
                    moment_y += weight * reflection * power * y
            _readout(total, moment_x, moment_y, noise[k, i, 0], noise[k, i, 1], noise[k, i, 2], parameters,
                     out[k, i])


def seen_enough(seen: np.ndarray, config: "StereoCameraConfig") -> bool:
    """Whether the diodes seen by both cameras (4 flags) give a pose with the configured
    estimator (linear: all four; svd: three)."""
    return int(np.count_nonzero(seen)) >= (NUM_DIODES if config.estimator == "linear" else 3)


def pose_from_points(p_OL: np.ndarray, config: "StereoCameraConfig") -> np.ndarray | None:
    """X_OE from triangulated diodes (4, 3; nan rows not seen) by the configured estimator,
    or None when too few were seen."""
    seen = np.all(np.isfinite(p_OL), axis=1)
    if not seen_enough(seen, config):
        return None
    if config.estimator == "linear":
        return pose_linear(config.p_EL, p_OL)
    return pose_svd(config.p_EL[seen], p_OL[seen])


def process_colour_sample(values: np.ndarray, background: np.ndarray | None, config: "StereoCameraConfig",
                          dark: bool = False, with_pose: bool = True) -> CycleResult:
    """Background compensation (eq. 6.15, against the background estimate ``background``
    (2, 4, 3): the mean (X, Y, S) of recent dark samples per camera and channel; None
    before the first), stereo triangulation (eq. 6.63-6.65) of each channel's diode, and
    (``with_pose``) the pose from the diodes, for one colour sample's values (2, 4, 3).
    A dark sample, or one without a background estimate, is invalid."""
    if dark or background is None:
        reason = "a dark sample (the diodes are off)" if dark else "no background estimate yet"
        return CycleResult(None, False, values, np.full((NUM_CAMERAS, NUM_DIODES, 2), np.nan),
                                  np.zeros((NUM_CAMERAS, NUM_DIODES), dtype=bool), np.full((NUM_DIODES, 3), np.nan),
                                  reason)
    corrected = np.empty((NUM_CAMERAS, NUM_DIODES, 2))
    diode_valid = np.empty((NUM_CAMERAS, NUM_DIODES), dtype=np.bool_)
    p_OL = np.empty((NUM_DIODES, 3))
    seen = colour_points_into(values, background, config, corrected, diode_valid, p_OL)
    if not seen_enough(seen, config):
        missing = [i + 1 for i in range(NUM_DIODES) if not seen[i]]
        return CycleResult(None, False, values, corrected, diode_valid, p_OL,
                                  f"diodes {missing} not seen by both cameras")
    X_OE = pose_from_points(p_OL, config) if with_pose else None
    return CycleResult(X_OE, True, values, corrected, diode_valid, p_OL)


def colour_points_into(values: np.ndarray, background: np.ndarray, config: "StereoCameraConfig",
                       corrected: np.ndarray, diode_valid: np.ndarray, p_OL: np.ndarray) -> np.ndarray:
    """The compiled part of :func:`process_colour_sample` for a lit sample with a
    background estimate, into given arrays (corrected (2, 4, 2), diode_valid (2, 4)
    bool, p_OL (4, 3); the camera's update reuses its own every millisecond). Returns
    the diodes seen by both cameras (4 flags)."""
    _colour_process_into(np.ascontiguousarray(values, dtype=float), np.ascontiguousarray(background, dtype=float),
                         config.psd.active_length / 2.0, FULL_SCALE_VOLTS, config.minimum_signal, config.packed[1],
                         config.packed[0], corrected, diode_valid, p_OL)
    return diode_valid.all(axis=0)


@njit(cache=True, nogil=True)
def _colour_process_into(values, background, half, full_scale, minimum_signal, intrinsics, X_OK, corrected,
                         diode_valid, p_OL):
    """Eq. 6.15 per camera and channel (as :func:`~optiguide.camera.psd.background_compensation`:
    invalid when S_i - S_0 < minimum_signal) and the triangulation of every diode both
    cameras see (:func:`~optiguide.camera.pose_estimation.triangulate`; nan otherwise),
    in one compiled call (it runs every millisecond)."""
    for k in range(NUM_CAMERAS):
        for i in range(NUM_DIODES):
            S_i, S_0 = values[k, i, 2], background[k, i, 2]
            difference = S_i - S_0
            diode_valid[k, i] = difference >= minimum_signal
            for c in range(2):
                if diode_valid[k, i]:
                    x_i = values[k, i, c] / full_scale * half
                    x_0 = background[k, i, c] / full_scale * half
                    corrected[k, i, c] = (S_i * x_i - S_0 * x_0) / difference
                else:
                    corrected[k, i, c] = math.nan
    miss = np.empty(1)
    point = np.empty((1, 3))
    for i in range(NUM_DIODES):
        if diode_valid[0, i] and diode_valid[1, i]:
            _triangulate_into(corrected[0, i:i + 1], corrected[1, i:i + 1], intrinsics, X_OK, point, miss)
            for r in range(3):
                p_OL[i, r] = point[0, r]
        else:
            for r in range(3):
                p_OL[i, r] = math.nan


def predicted_sample_covariances(config: "StereoCameraConfig", X_OE: np.ndarray,
                                 background_samples: int | None = None) -> np.ndarray:
    """The PSD noise model's prediction of one colour sample's diode noise: covariance
    (4, 3, 3) [m^2] in O of each diode's triangulated p_OL with the EE still at X_OE, by
    linear propagation of the per-sample A/D noise (noise_xy on X, Y, noise_sum on S,
    plus the quantisation's step^2 / 12, independent per camera and channel) through
    eq. 6.15 and the triangulation; the background estimate (the mean of
    ``background_samples`` dark samples, the configured number by default) adds its
    own noise, the per-sample variances divided by that number. The channels are
    independent, so the diodes' errors are. (The numerical Jacobian is taken of
    :func:`process_colour_sample` itself, about the noise-free values.)"""
    K = config.background_samples if background_samples is None else int(background_samples)
    zero = np.zeros((NUM_CAMERAS, NUM_DIODES, 3))
    schedule = config.multiplexing
    lit_index = schedule.samples_per_cycle + schedule.dark_samples  # a lit sample
    dark_index = schedule.samples_per_cycle + schedule.dark_samples - 1  # a settled dark sample
    lit = colour_sample(lit_index, X_OE, config, zero)
    dark = colour_sample(dark_index, X_OE, config, zero)
    reference = process_colour_sample(lit, dark, config, with_pose=False)
    if not reference.valid:
        raise ValueError(f"the colour camera gives no pose at this X_OE: {reference.reason}")
    d = config.disturbances
    step = 2.0 * FULL_SCALE_VOLTS / 2.0**config.psd.adc_bits if config.psd.adc_bits > 0 else 0.0
    variance = np.array([d.noise_xy**2, d.noise_xy**2, d.noise_sum**2]) + step**2 / 12.0
    covariances = np.zeros((NUM_DIODES, 3, 3))
    h = 1e-4  # [V]: the map is smooth on this scale, far above rounding
    for which, base, scale in (("lit", lit, 1.0), ("background", dark, 1.0 / K)):
        for k in range(NUM_CAMERAS):
            for i in range(NUM_DIODES):
                for c in range(3):
                    plus, minus = base.copy(), base.copy()
                    plus[k, i, c] += h
                    minus[k, i, c] -= h
                    if which == "lit":
                        p_plus = process_colour_sample(plus, dark, config, with_pose=False).p_OL
                        p_minus = process_colour_sample(minus, dark, config, with_pose=False).p_OL
                    else:
                        p_plus = process_colour_sample(lit, plus, config, with_pose=False).p_OL
                        p_minus = process_colour_sample(lit, minus, config, with_pose=False).p_OL
                    column = (p_plus[i] - p_minus[i]) / (2.0 * h)  # channel i moves diode i only
                    covariances[i] += scale * variance[c] * np.outer(column, column)
    return covariances
