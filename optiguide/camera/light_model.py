"""What both PSD chips' A/D converters read at one sample (seed ch. 3, 6; SPEC §5.3):
the light model and the readout, as compiled (numba) kernels, for the time-multiplexed
camera (one diode per slot, :func:`sample`, and a cycle's settled samples summed per slot,
:func:`accumulate_samples`) and the colour camera (a channel per diode, all lit at once,
:func:`colour_sample`). Pure numpy and numba; the kernels take the flat arrays of
``StereoCameraParameters.packed`` (:mod:`optiguide.camera.parameters`).

Timing (seed §3, §6.4; SPEC §5.2; :mod:`optiguide.camera.multiplexing` owns it): the
diodes are lit one after another for 20 ms each, then a 20 ms pause: a 100 ms cycle. The
A/D samples every 1 ms; a slot's value is the mean of its settled samples (those after
the settling time, skipping the previous diode's afterglow). The EE moves during the
cycle, so the four diodes are seen at four different times; each slot keeps the mean
time stamp of its samples.

Light model (SPEC §5.3; each part switchable, all randomness from the caller's
standard-normal draws):
* diode spot: power (d_0 / d)^2 cos(theta_E) cos(theta_K), d the diode-camera distance,
  theta_E the angle off the diode's axis (E's z; the diffusers make it Lambertian),
  theta_K the angle off the camera's axis; zero when the spot is off the chip;
* background: a broad distribution seen through its centroid and power, optionally
  drifting linearly in time (power and position);
* reflection: a weak second spot at the diode's mirror image in the flange plane;
* afterglow: the previous diode, decaying exponentially after it is switched off;
* Gaussian noise on X, Y, S and A/D quantisation.

What a cycle's slot means (or a colour sample's values) become, a pose, is
:mod:`optiguide.camera.cycle_processing` (and :mod:`optiguide.camera.colour_camera`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from optiguide.camera.multiplexing import NUM_DIODES, NUM_SLOTS
from optiguide.camera.optics import project_point
from optiguide.camera.parameters import NUM_CAMERAS, StereoCameraParameters


def sample(t: float, sample_index: int, X_OE: np.ndarray, config: StereoCameraParameters,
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
                       config: StereoCameraParameters, sums: np.ndarray, counts: np.ndarray,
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


def colour_sample(sample_index: int, X_OE: np.ndarray, config: StereoCameraParameters,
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
