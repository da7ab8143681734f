"""How soon the camera's data show that the slide has started, to a detector that knows
everything but the start time (issue 14; docs/tracking.md "What the camera tells a follower, and when").

:mod:`optiguide.analysis.tracking_bound` bounds the lag of a follower whose modules
leave rest a delay d after the slide, from the arm's limits alone. This module measures
the other side: how soon the camera's own data show the start. The detector it runs is
better informed than the loop's estimator:

* it knows the move's direction and acceleration a, and that the slide starts from rest
  with s(t) = a (t - t0)^2 / 2 (the slide's trapezoidal profile, :mod:`optiguide.slide`);
* it knows the object's position at rest exactly (no estimate of it), and the EE rests;
* only the start time t0 is unknown.

With the EE at rest and O moving by s along the slide, a diode's stereo point in O
moves by s against the slide's direction (in O). So each measurement k is
y_k = s_k(t0) + n_k: s_k the mean of s over the measurement's settled samples, n_k the
camera model's own noise on that component, processed as the camera does:

* time multiplexing, one measurement per diode slot (:func:`slot_noise`, each slot
  against the previous cycle's pause, `process_slot`), each diode its own variance;
* colour, one per lit A/D sample, the four diodes combined with inverse-variance weights
  (:func:`colour_noise`, :func:`combine_diodes`; each cycle's background estimate is
  shared by its samples, as in the camera).

The detector is the generalised likelihood ratio over t0 (Gaussian n_k):

    Lambda_n = max_{t0} sum_{k <= n} [y_k s_k(t0) - s_k(t0)^2 / 2] / sigma_k^2,

raised when it passes a threshold h. h is set from the statistic over the camera's noise
at rest, for a stated interval between false alarms. The delay D = (the instant
measurement n's result appears) - t0 is how long after the start this detector knows
of it. The loop's modules move one IK period after that at the earliest (the IK follows
its target one control period late, docs/loop_stability.md §1).

Not a theorem, and not a bound on every follower: this detector takes only the
component along the slide, and its Gaussian model ignores the noise's correlation
between a cycle's slots (lag 1: 0.2, through the shared pause) and between a colour
cycle's samples (the shared background). Its threshold is calibrated on the noise
generated here, so its false-alarm rates hold for that noise. One difference from the
camera: :func:`colour_noise` draws each cycle's background window afresh, where the
camera's window (16 dark samples, two per cycle) spans eight cycles, so consecutive
cycles' backgrounds share most of their samples; the background is about 2.5 % of the
noise's variance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from optiguide.analysis.camera_noise import colour_background, cycle_slot_means, first_full_background_cycle
from optiguide.camera.colour_camera import process_colour_sample
from optiguide.camera.cycle_processing import process_slot
from optiguide.camera.light_model import colour_sample
from optiguide.camera.multiplexing import NUM_DIODES, PAUSE_SLOT
from optiguide.camera.parameters import NUM_CAMERAS

# How far back the detector looks for the start [s]: longer than any delay it reaches
# (the statistic's weight is in the newest slots: s grows as (t - t0)^2).
SEARCH_WINDOW = 0.3
# The start-time grid [s]: the A/D's sample period.
START_GRID = 0.001


@dataclass(frozen=True)
class MeasurementSchedule:
    """The camera's measurements of one cycle, from the cycle's start: each measurement's
    settled sample instants (M, n) [s], the instant its result appears (M,) [s] (plus the
    camera's evaluation delay, half a sample period) and its noise channel (M,) (an index
    into the detector's sigma)."""

    sample_times: np.ndarray
    result_times: np.ndarray
    channel: np.ndarray
    cycle_duration: float


def slot_schedule(multiplexing) -> MeasurementSchedule:
    """The time-multiplexed camera: one measurement per diode slot, each diode its own
    noise channel."""
    if multiplexing.colour:
        raise ValueError("the colour camera has no diode slots: use colour_schedule")
    dt = multiplexing.sample_period
    samples = np.array([[s * dt for s in multiplexing.settled_slot_samples(i)] for i in range(NUM_DIODES)])
    results = np.array([(i + 1) * multiplexing.slot_duration + 0.5 * dt for i in range(NUM_DIODES)])
    return MeasurementSchedule(samples, results, np.arange(NUM_DIODES), multiplexing.cycle_duration)


def colour_schedule(multiplexing) -> MeasurementSchedule:
    """The colour camera: one measurement per lit A/D sample (its four diodes combined,
    :func:`combine_diodes`), one noise channel."""
    if not multiplexing.colour:
        raise ValueError("the time-multiplexed camera's measurements are its slots: use slot_schedule")
    dt = multiplexing.sample_period
    lit = np.arange(multiplexing.dark_samples, multiplexing.samples_per_cycle) * dt
    return MeasurementSchedule(lit[:, None], lit + 0.5 * dt, np.zeros(len(lit), dtype=int),
                               multiplexing.cycle_duration)


def slot_noise(config, X_OE: np.ndarray, direction_O: np.ndarray, cycles: int, seed: int = 12345) -> np.ndarray:
    """The camera's noise (cycles, 4) [m] on each diode slot's stereo point along the unit
    vector ``direction_O`` (in O), the EE still at X_OE: each cycle's samples with the
    camera model's noise, each diode slot compensated against the previous cycle's pause
    and triangulated (`process_slot`, as the camera does), minus the noise-free point.
    Cycle 0 only supplies the first pause."""
    X_OE = np.asarray(X_OE, dtype=float)
    direction_O = _unit(direction_O)
    if cycles < 1:
        raise ValueError(f"cycles must be at least 1, not {cycles}")
    per_cycle = config.multiplexing.samples_per_cycle
    clean = cycle_slot_means(config, X_OE, 1, np.zeros((per_cycle, NUM_CAMERAS, 3)))
    reference = np.array([process_slot(clean[:, i], clean[:, PAUSE_SLOT], config) for i in range(NUM_DIODES)])
    if not np.all(np.isfinite(reference)):
        raise ValueError("the camera does not see every diode at this pose: no slot noise")
    rng = np.random.default_rng(seed)
    previous_pause = cycle_slot_means(config, X_OE, 0, rng.standard_normal((per_cycle, NUM_CAMERAS, 3)))[:, PAUSE_SLOT]
    out = np.empty((cycles, NUM_DIODES))
    for cycle in range(1, cycles + 1):
        noisy = cycle_slot_means(config, X_OE, cycle, rng.standard_normal((per_cycle, NUM_CAMERAS, 3)))
        for i in range(NUM_DIODES):
            out[cycle - 1, i] = (process_slot(noisy[:, i], previous_pause, config) - reference[i]) @ direction_O
        previous_pause = noisy[:, PAUSE_SLOT]
    return out


def colour_noise(config, X_OE: np.ndarray, direction_O: np.ndarray, cycles: int, seed: int = 12345) -> np.ndarray:
    """The colour camera's noise (cycles, lit samples, 4) [m] on each diode's stereo point
    along the unit vector ``direction_O`` (in O), the EE still at X_OE: every lit sample
    of each cycle against that cycle's background estimate (its dark samples' noise
    shared by the cycle's lit samples, as in the camera; the window drawn afresh for each
    cycle, where the camera's overlaps the previous cycles': the module docstring),
    minus the noise-free point."""
    X_OE = np.asarray(X_OE, dtype=float)
    direction_O = _unit(direction_O)
    if cycles < 1:
        raise ValueError(f"cycles must be at least 1, not {cycles}")
    schedule = config.multiplexing
    per_cycle = schedule.samples_per_cycle
    lit = range(schedule.dark_samples, per_cycle)
    first = first_full_background_cycle(config)
    clean = np.zeros((NUM_CAMERAS, NUM_DIODES, 3))
    reference = process_colour_sample(colour_sample(first * per_cycle + lit[0], X_OE, config, clean),
                                      colour_background(config, X_OE, first, None), config, with_pose=False).p_OL
    if not np.all(np.isfinite(reference)):
        raise ValueError("the camera does not see every diode at this pose: no sample noise")
    rng = np.random.default_rng(seed)
    out = np.empty((cycles, len(lit), NUM_DIODES))
    for c in range(cycles):
        cycle = first + c
        background = colour_background(config, X_OE, cycle, rng)
        for j, index in enumerate(lit):
            values = colour_sample(cycle * per_cycle + index, X_OE, config,
                                   rng.standard_normal((NUM_CAMERAS, NUM_DIODES, 3)))
            p_OL = process_colour_sample(values, background, config, with_pose=False).p_OL
            out[c, j] = (p_OL - reference) @ direction_O
    return out


def combine_diodes(noise: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The four diodes of each colour sample combined with inverse-variance weights (each
    diode's variance over ``noise`` (..., 4)): returns the weights (4,) and the combined
    noise (...). The combination sees the slide's motion whole (every diode moves with
    it); it is the best linear one for independent diodes."""
    weights = 1.0 / np.var(noise.reshape(-1, NUM_DIODES), axis=0)
    weights /= weights.sum()
    return weights, noise @ weights


def _unit(direction_O) -> np.ndarray:
    direction_O = np.asarray(direction_O, dtype=float)
    if direction_O.shape != (3,) or not math.isclose(np.linalg.norm(direction_O), 1.0, rel_tol=1e-9):
        raise ValueError(f"direction_O must be a unit 3-vector, not {direction_O!r}")
    return direction_O


def measurement_times(schedule: MeasurementSchedule, cycles: int) -> tuple[np.ndarray, np.ndarray]:
    """The settled sample instants (cycles * M, n) [s] and the result instants (cycles * M,)
    of the measurements of ``cycles`` cycles from t = 0, in time order."""
    starts = np.arange(cycles)[:, None] * schedule.cycle_duration
    samples = (starts[:, :, None] + schedule.sample_times[None]).reshape(-1, schedule.sample_times.shape[1])
    return samples, (starts + schedule.result_times[None]).ravel()


def start_signal(sample_times: np.ndarray, t0, acceleration: float) -> np.ndarray:
    """s_k(t0) (len(t0), measurements): each measurement's mean of a (t - t0)^2 / 2 over
    its settled sample instants ``sample_times`` (measurements, n) (0 before t0)."""
    t0 = np.atleast_1d(np.asarray(t0, dtype=float))
    elapsed = np.clip(np.asarray(sample_times)[None] - t0[:, None, None], 0.0, None)
    return 0.5 * acceleration * np.mean(elapsed ** 2, axis=2)


def likelihood_ratio(y: np.ndarray, schedule: MeasurementSchedule, sigma, acceleration: float,
                     search_window: float = SEARCH_WINDOW) -> np.ndarray:
    """Lambda_n (len(y),): the statistic after each measurement of ``y`` (whole cycles of
    the schedule's measurements, in time order from t = 0), the start searched over
    ``search_window`` before each result on a START_GRID grid. ``sigma``: each noise
    channel's standard deviation [m]."""
    y = np.asarray(y, dtype=float)
    sigma = np.atleast_1d(np.asarray(sigma, dtype=float))
    per_cycle = len(schedule.result_times)
    if y.ndim != 1 or len(y) % per_cycle:
        raise ValueError(f"y must hold whole cycles of {per_cycle} measurements, not {y.shape}")
    if sigma.shape != (int(schedule.channel.max()) + 1,) or np.any(~(sigma > 0.0)):
        raise ValueError(f"sigma must be {int(schedule.channel.max()) + 1} positive values, not {sigma!r}")
    if not search_window >= START_GRID:
        raise ValueError(f"search_window must be at least {START_GRID} s, not {search_window!r}")
    samples, results = measurement_times(schedule, len(y) // per_cycle)
    lattice = (results - results[0]) / START_GRID
    if np.any(np.abs(lattice - np.round(lattice)) > 1e-6):
        raise ValueError(f"the measurements' results must lie on the start grid ({START_GRID} s) from the first: "
                         "the compiled statistic keeps its candidates on that lattice")
    weights = np.tile(1.0 / sigma[schedule.channel] ** 2, len(y) // per_cycle)
    grid = START_GRID * np.arange(1, int(round(search_window / START_GRID)) + 1)
    out = np.empty(len(y))
    _statistic_into(y, weights, np.ascontiguousarray(samples), results, grid, float(acceleration), out)
    return out


@njit(cache=True, nogil=True)
def _statistic_into(y, weights, samples, results, grid, acceleration, out):
    """The loop of :func:`likelihood_ratio`, compiled and recursive: the candidate starts
    lie on one lattice, t0_i = results[0] + i G (G the grid's step; every result lies on
    it, checked by the caller, so r_n - grid_j is on it for every n). Each
    candidate keeps its running sum of (y s - s^2 / 2) w over the measurements since it
    (a candidate after measurement n-1's result has nothing before it: those samples
    precede it); measurement n adds its term to the candidates within the window before
    its result and takes their maximum."""
    step = grid[0]
    live = len(grid)
    n_samples = samples.shape[1]
    ring = np.zeros(live + 1)
    newest_index = -(1 << 60)
    for n in range(len(y)):
        # Candidates r_n - j step, j = 1 .. live: lattice indices newest - live + 1 .. newest.
        newest = int(round((results[n] - results[0]) / step)) - 1
        for i in range(max(newest_index + 1, newest - live + 1), newest + 1):
            ring[i % (live + 1)] = 0.0  # a new candidate: nothing before it
        newest_index = newest
        best = -np.inf
        for i in range(newest - live + 1, newest + 1):
            t0 = results[0] + i * step
            mean = 0.0
            for m in range(n_samples):
                elapsed = samples[n, m] - t0
                if elapsed > 0.0:
                    mean += elapsed * elapsed
            s_n = 0.5 * acceleration * mean / n_samples
            slot = i % (live + 1)
            ring[slot] += (y[n] * s_n - 0.5 * s_n * s_n) * weights[n]
            if ring[slot] > best:
                best = ring[slot]
        out[n] = best


def threshold_for(false_alarm_interval: float, statistic_at_rest: np.ndarray, rate: float) -> float:
    """The threshold h at which the statistic over the camera's noise at rest exceeds h on
    a fraction 1 / (false_alarm_interval x rate) of its measurements (``rate`` per
    second; every measurement over h is counted as an alarm: a conservative count, alarms
    come in runs)."""
    fraction = 1.0 / (false_alarm_interval * rate)
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"a false alarm every {false_alarm_interval} s is not below the rate {rate}/s")
    if len(statistic_at_rest) * fraction < 5.0:
        raise ValueError(f"{len(statistic_at_rest)} measurements at rest cannot resolve one alarm in "
                         f"{1.0 / fraction:.0f}: give at least {int(math.ceil(5.0 / fraction))}")
    return float(np.quantile(statistic_at_rest, 1.0 - fraction))


def detection_delays(noise: np.ndarray, schedule: MeasurementSchedule, sigma, acceleration: float,
                     threshold: float, starts: int, seed: int = 0, lead_cycles: int = 4,
                     follow_cycles: int = 4, search_window: float = SEARCH_WINDOW) -> np.ndarray:
    """D (starts,) [s]: for ``starts`` starts at uniformly random instants within a cycle,
    each over its own stretch of ``noise`` (cycles, M) (``lead_cycles`` of rest before,
    ``follow_cycles`` after), the time from the start to the result of the first
    measurement after it whose statistic passes ``threshold``; NaN when none does within
    the stretch. Alarms before the start are not counted (the false-alarm rate is the
    threshold's)."""
    rng = np.random.default_rng(seed)
    cycles = lead_cycles + follow_cycles
    if len(noise) < cycles:
        raise ValueError(f"the noise holds {len(noise)} cycles, fewer than a stretch of {cycles}")
    delays = np.full(starts, np.nan)
    samples, results = measurement_times(schedule, cycles)
    for j in range(starts):
        t0 = (lead_cycles + rng.uniform()) * schedule.cycle_duration
        offset = int(rng.integers(0, len(noise) - cycles + 1))
        y = start_signal(samples, t0, acceleration)[0] + noise[offset:offset + cycles].ravel()
        statistic = likelihood_ratio(y, schedule, sigma, acceleration, search_window)
        after = np.flatnonzero((results > t0) & (statistic > threshold))
        if len(after):
            delays[j] = results[after[0]] - t0
    return delays
