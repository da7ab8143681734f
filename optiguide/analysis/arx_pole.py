"""The dominant pole of one error component, from a least-squares ARX fit of its
per-camera-cycle samples (the pole rule of :mod:`optiguide.analysis.verdict`; derivation
and the record behind each threshold in docs/loop_stability.md §5).

e(n) = a_1 e(n-1) + ... + a_na e(n-na) + b_1 v(n-1) + ... + b_nb v(n-nb) + c, v the
object's signed velocity along the slide; the orders chosen by BIC; the dominant root of
z^na - a_1 z^(na-1) - ... - a_na is the loop's slowest mode in that component.

Pure numpy. Units: error in mm or deg, velocity in m/s, one sample per camera cycle.
"""

from __future__ import annotations

import math

import numpy as np

# ARX orders, the maxima (the orders used are chosen by BIC, see component_pole).
# NA: the loop holds an oscillatory pair (gain against the camera delay) plus up to two
# real poles (one cycle of image processing/transport delay and the robot's trajectory
# lag within a cycle); four poles cover that, more would fit a few hundred samples with
# spurious roots. NB: the object's velocity reaches the error through up to two cycles
# of delay plus one lag, so three lagged inputs.
ARX_AR_ORDER = 4
ARX_INPUT_ORDER = 3

# A fit needs at least this many regression rows (per-cycle samples after the lags):
# 40 rows for at most 8 parameters, i.e. >= 5 rows per parameter.
ARX_MIN_ROWS = 40

# Condition number (columns scaled to unit RMS) above which a regressor set counts as
# collinear: the data then hold fewer modes than the model order (e.g. a clean sinusoid
# spans only two lags), so that order is not a candidate; if no order is left the fit
# is ill-conditioned and the envelope check decides.
ARX_CONDITION_MAX = 1e6

# An object velocity whose per-cycle variation in the fit window is below this [m/s] is
# constant there: its lags would be collinear with the constant term, so it is dropped.
SPEED_VARIATION_FLOOR_M_PER_S = 1e-6


# A fitted root outside the unit circle claims growth by |z| per cycle. Least squares
# (unlike Yule-Walker) may put one there to absorb what the linear input model cannot
# explain, e.g. the few cycles of a stop's overshoot: measured, fast_short with the
# colour camera at 100 mm/s, noise-free, x: AR(2) with the velocity input gave a root
# at -1.238 (period 2, 24 % growth per cycle) on an error that goes from a steady
# 1.2 mm lag to 0.002 mm at rest, with no alternation anywhere in it. So a candidate
# fit whose dominant root z lies outside the circle, oscillatory (period below
# MODE_CHECK_MAX_PERIOD_CYCLES), is not admitted when the record contradicts that mode's
# growth decisively: the mode's own amplitude (the component demodulated at z's angle,
# per 1 s window, each window linearly detrended) in the last window below this fraction
# of its median over the earlier ones (the mirror of ENVELOPE_RATIO_UNSTABLE). The
# mode's amplitude, not the component's envelope: a program that ends at rest has a
# quiet last window whatever grows at a frequency of its own (found in review: an
# alternating mode growing 3 % per cycle on top of the record above was hidden by the
# envelope, not by its own amplitude). A sustained limit cycle (ratio ~1) and a growing
# mode (ratio > 1) are admitted; a real root outside the circle (a growing trend, which
# demodulation cannot isolate) always is. (Added 2026-12-16, after the comparisons of
# docs/loop_stability.md §4 and §7; §5 says what it changed.)
GROWTH_CONTRADICTED_RATIO = 0.5
# Up to two windows (20 cycles): a 1 s window then holds at least half a period, whose
# curvature survives the window's linear detrend; a slower mode is mostly removed by it,
# so its amplitude cannot be read per window and its root is admitted unchecked.
MODE_CHECK_MAX_PERIOD_CYCLES = 20.0

# A component whose error stands still (per-cycle change at most this, mm or deg) while
# the object's velocity does too is held: inside its deadband its channel is open (the
# describing function per component, docs/loop_stability.md §8.2), the robot does not
# move for it, and the held value is not a mode of the loop. Regression rows whose
# target and lags all lie in such a stretch are left out of the ARX fit: fitted, they
# are evidence only of e(n) = e(n-1), a root at 1. Found on issue 14's benchmark: the
# seed's controller on fast_long at 148 mm/s, noise-free, held beta at -1.38 deg at A
# and +1.09 deg at C (inside the 1.5 deg band) between moves that lag +-5 deg; the fit
# read a real root of 0.971, "unstable". 1e-6: a held error changes by 1e-11...3e-7 per
# cycle there (the joint PD holding still), the loop's smallest moves by >= 1e-5. The
# verdict reads the true error, which stands still whenever the deadband holds the
# robot while the object rests, camera noise or not: so this acts on noisy runs too.
# When fewer than ARX_MIN_ROWS rows would be left, all are fitted (component_pole).
HELD_TOLERANCE = 1e-6


def scaled_condition_number(regressors):
    """Condition number with each column scaled to unit RMS (so units do not matter)."""
    scale = np.sqrt(np.mean(regressors**2, axis=0))
    if np.any(scale == 0):
        return math.inf
    singular_values = np.linalg.svd(regressors / scale, compute_uv=False)
    if singular_values[-1] == 0:
        return math.inf
    return float(singular_values[0] / singular_values[-1])


def held_rows(sequence, speed, lags):
    """Per regression row (targets lags .. n-1): whether the error, and the object's
    velocity when given, stand still (HELD_TOLERANCE) from the row's oldest lag to its
    target: a held stretch, no dynamics in it."""
    still = np.abs(np.diff(sequence)) <= HELD_TOLERANCE
    if speed is not None:
        still &= np.abs(np.diff(speed)) <= SPEED_VARIATION_FLOOR_M_PER_S
    # Row r covers samples r ... r + lags (its oldest lag to its target), whose
    # differences are still[r : r + lags].
    window = np.lib.stride_tricks.sliding_window_view(still, lags)
    return window.all(axis=1)[:len(sequence) - lags]


def arx_candidate(sequence, speed, lags, ar_order, input_order, used=None):
    """One least-squares ARX fit on the rows after ``lags`` samples (the same rows for
    every candidate order, so their residuals compare; ``used``, a mask over those rows,
    leaves some out); returns (a_1..a_na, residual sum of squares, parameter count) or
    None when the regressors are collinear (condition number above ARX_CONDITION_MAX).
    The sequence and speed are mean-centred first (the constant c absorbs the offset,
    the roots are unchanged) so that an error offset does not make the lags collinear
    with the constant."""
    rows = len(sequence) - lags
    centred = sequence - sequence.mean()
    columns = [centred[lags - i:lags - i + rows] for i in range(1, ar_order + 1)]
    if input_order:
        centred_speed = speed - speed.mean()
        columns += [centred_speed[lags - j:lags - j + rows] for j in range(1, input_order + 1)]
    columns.append(np.ones(rows))
    regressors = np.column_stack(columns)
    target = centred[lags:]
    if used is not None:
        regressors, target = regressors[used], target[used]
    condition = scaled_condition_number(regressors)
    if not math.isfinite(condition) or condition > ARX_CONDITION_MAX:
        return None
    solution, *_ = np.linalg.lstsq(regressors, target, rcond=None)
    residual_sum = float(np.sum((target - regressors @ solution) ** 2))
    return solution[:ar_order], residual_sum, regressors.shape[1]


def dominant_root(ar_coefficients):
    """Largest-modulus root of z^na - a_1 z^(na-1) - ... - a_na: (radius, period in cycles)."""
    roots = np.roots(np.concatenate([[1.0], -np.asarray(ar_coefficients)]))
    if roots.size == 0:
        return 0.0, math.inf
    dominant = roots[np.argmax(np.abs(roots))]
    angle = abs(float(np.angle(dominant)))
    period = math.inf if angle < 1e-9 else 2 * math.pi / angle
    return float(abs(dominant)), period


def mode_amplitudes(sequence, angle, cycles_per_window) -> np.ndarray:
    """The amplitude of the mode at ``angle`` [rad per cycle] per window of
    ``cycles_per_window`` (back to back, aligned to the end of the sequence). Per window,
    a least-squares fit of a + b n + c cos(angle n) + d sin(angle n), amplitude
    hypot(c, d): unlike demodulating a detrended window, it does not depend on the mode's
    phase in the window (found in review: demodulation read a sustained mode of period
    2.05 cycles at as little as 0.07 of itself, and a growing one of period 18 as
    decaying)."""
    count = len(sequence) // cycles_per_window
    if count < 1:
        return np.empty(0)
    windows = np.asarray(sequence[len(sequence) - count * cycles_per_window:], dtype=float)
    windows = windows.reshape(count, cycles_per_window)
    steps = np.arange(cycles_per_window, dtype=float)
    basis = np.column_stack([np.ones(cycles_per_window), steps - steps.mean(),
                             np.cos(angle * steps), np.sin(angle * steps)])
    # lstsq: at angle = pi the sine column is zero, and the minimum-norm solution gives
    # it no weight.
    coefficients, *_ = np.linalg.lstsq(basis, windows.T, rcond=None)
    return np.hypot(coefficients[2], coefficients[3])


def mode_amplitude_ratio(sequence, angle, cycles_per_window):
    """The mode's amplitude (:func:`mode_amplitudes`) in the last window against its
    median over the earlier windows. NaN when there are fewer than two windows."""
    amplitudes = mode_amplitudes(sequence, angle, cycles_per_window)
    if len(amplitudes) < 2:
        return math.nan
    earlier = float(np.median(amplitudes[:-1]))
    if earlier <= 0.0:
        return math.inf if amplitudes[-1] > 0.0 else 1.0
    return float(amplitudes[-1] / earlier)


def free_mode_peak(sequence, speed, angle, cycles_per_window):
    """The mode's largest amplitude (:func:`mode_amplitudes`) over the windows in which
    only the loop drives the error, and has been driven before:

    * after the object's velocity first changed (the first start): before it a
      noise-free loop is quiet whether it is stable or not (found in review: a record
      with a 3 s initial rest hid an alternation growing 4 % per cycle);
    * the object's velocity still (within SPEED_VARIATION_FLOOR_M_PER_S) over the
      window and the one before it, which holds the transient of a start or a stop
      (with the window's own velocity only, a stop's overshoot still ringing after the
      velocity had settled counted as free: Exp. 1's, 0.14 mm).

    With ``speed`` None every window counts. NaN without such a window."""
    amplitudes = mode_amplitudes(sequence, angle, cycles_per_window)
    count = len(amplitudes)
    if count == 0:
        return math.nan
    free = np.ones(count, dtype=bool)
    if speed is not None:
        speed = np.asarray(speed, dtype=float)
        moved = np.flatnonzero(np.abs(np.diff(speed)) > SPEED_VARIATION_FLOOR_M_PER_S)
        if count < 2 or moved.size == 0:
            return math.nan
        offset = len(speed) - count * cycles_per_window
        windows = speed[offset:]
        # Window k with window k - 1 before it: one still velocity over both.
        pairs = np.lib.stride_tricks.sliding_window_view(windows, 2 * cycles_per_window)[::cycles_per_window]
        still = np.zeros(count, dtype=bool)
        still[1:] = np.ptp(pairs, axis=1) <= SPEED_VARIATION_FLOOR_M_PER_S
        starts = offset + cycles_per_window * np.arange(count)
        free &= still & (starts > moved[0])
    return float(amplitudes[free].max()) if free.any() else math.nan


def growth_contradicted(sequence, coefficients, cycles_per_window, speed=None, oscillation_floor=None) -> bool:
    """Whether the record contradicts the growth a candidate's dominant root claims (only
    oscillatory roots outside the unit circle): the mode's amplitude in the last window
    below GROWTH_CONTRADICTED_RATIO of its median before; or, with ``oscillation_floor``
    (the component's per-cycle first-difference RMS floor, verdict._OSCILLATION_FLOORS),
    the mode below that floor in every window in which only the loop drives the error
    (:func:`free_mode_peak`; the mode's amplitude A at angle theta has a first-difference
    RMS of 2 A sin(theta / 2) at theta = pi, where cos(pi n) = (-1)^n, and sqrt(2) A
    sin(theta / 2) elsewhere: the threshold floor / (2 sin(theta / 2)) is exact at a
    period of 2 cycles and the stricter one elsewhere; found in review, the first
    version had sqrt(2) and let a sustained 0.012 mm alternation pass): a growing mode of the loop,
    excited by every start and stop, would show where nothing else drives the error, as
    the rest of the record does not (found on issue 14's Exp. 1 with the colour camera,
    noise-free: a fitted root at -1.21, the mode at 1e-4 mm wherever the object's
    velocity had stood still for a window and up to 0.14 mm only in the windows of the
    moves' starts and stops and just after them)."""
    radius, period = dominant_root(coefficients)
    if radius <= 1.0 or not period < MODE_CHECK_MAX_PERIOD_CYCLES:
        return False
    angle = 2.0 * math.pi / period
    if mode_amplitude_ratio(sequence, angle, cycles_per_window) < GROWTH_CONTRADICTED_RATIO:
        return True
    if oscillation_floor is None:
        return False
    floor_amplitude = oscillation_floor / (2.0 * math.sin(angle / 2.0))
    return bool(free_mode_peak(sequence, speed, angle, cycles_per_window) < floor_amplitude)


def component_pole(sequence, speed, cycles_per_window: int | None = None, oscillation_floor=None):
    """(status, radius, period, ar_order, input_order) for one component.

    Candidates na = 1..ARX_AR_ORDER (times nb in (ARX_INPUT_ORDER, 1) when the speed
    varies) are fitted on common rows; collinear ones are skipped (a clean sinusoid only
    supports na = 2), and so, with ``cycles_per_window`` given, are those whose growing
    oscillatory root the record contradicts (:func:`growth_contradicted`, with the
    component's ``oscillation_floor`` when given); the one with
    the least BIC is kept ("growth contradicted" when every candidate was, and the
    envelope check decides). Why BIC: an over-fitted AR(4) of a noise-driven AR(2) loop
    adds spurious roots that scatter the dominant radius by +-0.1 over seeds; BIC picks
    the parsimonious order and keeps it steady.
    """
    use_speed = speed is not None and np.std(speed) > SPEED_VARIATION_FLOOR_M_PER_S
    input_orders = (ARX_INPUT_ORDER, 1) if use_speed else (0,)
    lags = max(ARX_AR_ORDER, max(input_orders))
    if len(sequence) - lags < ARX_MIN_ROWS:
        return "too few samples", math.nan, math.nan, 0, 0
    # Held stretches (HELD_TOLERANCE) carry no dynamics: their rows are left out, unless
    # too few rows would be left; then all are fitted, as before the rule (found in
    # review: fast_short's short runs of the seed's controller, held at every rest, lost
    # every component to "too few samples" and left the verdict to the envelope alone).
    used = ~held_rows(sequence, speed if use_speed else None, lags)
    if int(used.sum()) < ARX_MIN_ROWS:
        used = None
    rows = len(sequence) - lags if used is None else int(used.sum())
    target_scale = float(np.sum((sequence - sequence.mean()) ** 2))
    # Residual floor: an exact fit (a noise-free sinusoid) must not give log(0).
    residual_floor = max(target_scale, 1e-30) * 1e-24
    best = None
    contradicted = False
    for ar_order in range(1, ARX_AR_ORDER + 1):
        for input_order in input_orders:
            candidate = arx_candidate(sequence, speed, lags, ar_order, input_order, used)
            if candidate is None:
                continue
            coefficients, residual_sum, parameters = candidate
            if cycles_per_window is not None and growth_contradicted(
                    sequence, coefficients, cycles_per_window, speed if use_speed else None, oscillation_floor):
                contradicted = True
                continue
            bic = rows * math.log(max(residual_sum, residual_floor) / rows) + parameters * math.log(rows)
            if best is None or bic < best[0]:
                best = (bic, coefficients, ar_order, input_order)
    if best is None:
        return ("growth contradicted" if contradicted else "ill-conditioned"), math.nan, math.nan, 0, 0
    _bic, coefficients, ar_order, input_order = best
    radius, period = dominant_root(coefficients)
    return "fitted", radius, period, ar_order, input_order
