"""A closed-loop run's stability verdict judged from the loop's dynamics, not its level.

Why: the rule it replaces (the tracking error's RMS over the last second below 3 mm)
mixed noise-driven jitter with real oscillation and flipped for runs near the
threshold. The visual loop is a sampled-data loop at the
camera cycle (100 ms), so its stability is a property of the poles of the per-cycle
error dynamics: an undamped or growing oscillation has a pole on or outside the unit
circle, a noise-driven stable loop shows its (inside) closed-loop poles, a decaying
transient a pole with |z| < 1. This module estimates that dominant pole from the run's
data by a least-squares ARX fit per error component and decides on its radius; a
divergence bound and an envelope check in successive 1 s windows complement it.

Pure numpy (no scipy). Units: error positions in mm, angles in degrees, time in s,
object velocity (signed, along the slide) in m/s.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from optiguide.analysis.arx_pole import (
    ARX_AR_ORDER,
    ARX_CONDITION_MAX,
    ARX_INPUT_ORDER,
    ARX_MIN_ROWS,
    GROWTH_CONTRADICTED_RATIO,
    HELD_TOLERANCE,
    MODE_CHECK_MAX_PERIOD_CYCLES,
    SPEED_VARIATION_FLOOR_M_PER_S,
    component_pole,
)
from optiguide.analysis.envelope import envelope, rest_decay, window_amplitudes

# ---------------------------------------------------------------------------------------
# Thresholds (fixed here once, from the loop's structure; not to be tuned to any
# expected experiment outcome). The ARX fit's own (orders, conditioning, held rows, the
# growth check) are in optiguide/analysis/arx_pole.py.
# ---------------------------------------------------------------------------------------

# Divergence: the same bounds as the documented closed-loop rule (closed_loop.py), far
# beyond any tracking error a working loop produces (mm / deg) - past them the run is lost.
DIVERGENCE_POSITION_MM = 100.0
DIVERGENCE_ANGLE_DEG = 20.0

# Settling window skipped after loop-on [s]: 5 camera cycles, the switch-on transient
# (the first corrections of a pre-loop offset) is not the loop's steady dynamics.
SETTLING_SKIP_S = 0.5

# Dominant pole radius at or above which the loop counts as undamped: |z| = 0.97 is an
# oscillation that decays by less than 3 % per cycle (time constant > 33 cycles = 3.3 s,
# so it outlasts the object motions it should follow): practically a limit cycle. The
# least-squares fit of a sustained, noise-driven oscillation lands at 0.98-1.0 (noise
# entering the loop makes the phase wander, which reads as slight damping); 0.97 leaves
# that margin while noise-driven stable loops with |z| <= ~0.9 stay clearly below.
RHO_UNSTABLE = 0.97


# Oscillation floors: per-cycle first-difference RMS below which a component does not
# count (a loop resting in its deadband, or numeric jitter). 20 um and 0.01 deg per
# camera cycle are motions far below the millimetre / degree scale of the loop's errors,
# too small to identify poles from reliably.
OSCILLATION_FLOOR_MM = 0.02
OSCILLATION_FLOOR_DEG = 0.01

# Envelope windows [s] (10 camera cycles each).
ENVELOPE_WINDOW_S = 1.0
# Envelope check, deciding only when the ARX fit cannot (ill-conditioned or too few
# samples): the last window's amplitude at least twice the median of the earlier ones
# *and* a positive log-linear growth rate. The RMS of ten samples of a stationary
# signal rarely doubles by chance; requiring both guards against one loud window. (An
# envelope cannot tell a constant-amplitude limit cycle from stationary noise - only
# the pole can - hence it is secondary.)
ENVELOPE_RATIO_UNSTABLE = 2.0

# Runs without an external excitation (camera noise off: the k_crit comparison of
# docs/loop_stability.md, and the noise-free twin every closed-loop run is judged with):
# once the object has come to rest, a stable loop's error decays to nothing. In the
# final rest stretch (from REST_SETTLE_S after the object's last motion, or from the
# settling window when it never moves) the oscillation's amplitude is taken in 1 s
# windows every 0.5 s; the first window (the stop's own transient) is left out and the
# log-linear decay of the others gives a decay factor per camera cycle. An oscillation
# that decays by less than RHO_UNSTABLE per cycle (the pole rule's threshold) and is
# still above SUSTAINED_FLOOR in the last window is self-sustained: a limit cycle of the
# nonlinear loop, which an ARX fit can read as a damped process when it is irregular.
# (First version, replaced 2026-12-16 before the final runs: "last window >= 0.5 of the
# first" was fooled by a large stop transient above a lasting 0.9 mm oscillation.)
# 0.05 mm / 0.02 deg: 2.5 and 2 times the oscillation floors, far above the micrometre
# residue of a converged noise-free run.
REST_SETTLE_S = 0.5
SUSTAINED_WINDOW_HOP_S = 0.5
SUSTAINED_FLOOR_MM = 0.05
SUSTAINED_FLOOR_DEG = 0.02

# The shortest loop-on stretch after the settling window that gets a verdict [s]: two
# envelope windows (a diverged run gets its verdict regardless).
MIN_ANALYSIS_S = 2.0

COMPONENT_NAMES = ("x", "y", "z", "alpha", "beta", "gamma")
COMPONENT_UNITS = ("mm", "mm", "mm", "deg", "deg", "deg")
_OSCILLATION_FLOORS = np.array([OSCILLATION_FLOOR_MM] * 3 + [OSCILLATION_FLOOR_DEG] * 3)

RULE = (
    "Stability verdict from the loop's dynamics, judged on the tracking error resampled "
    "once per camera cycle after the visual loop is switched on: (1) unstable if the "
    f"position error ever exceeds {DIVERGENCE_POSITION_MM:g} mm (norm of x, y, z) or an "
    f"angle component {DIVERGENCE_ANGLE_DEG:g} deg after loop-on (divergence); (2) after "
    f"skipping {SETTLING_SKIP_S:g} s of settling, each component whose per-cycle first "
    f"difference has an RMS of at least {OSCILLATION_FLOOR_MM:g} mm / "
    f"{OSCILLATION_FLOOR_DEG:g} deg is fitted by least squares with an ARX model "
    f"e(n) = sum_i a_i e(n-i) + sum_j b_j v(n-j) + c (na = {ARX_AR_ORDER}, "
    f"nb = {ARX_INPUT_ORDER} lags of the object's signed velocity v along the slide "
    "when given, at most; the orders "
    f"are chosen by BIC among those whose regressors are not collinear, condition number "
    f"<= {ARX_CONDITION_MAX:g}; rows whose error, and velocity, stand still within "
    f"{HELD_TOLERANCE:g} from the oldest lag to the target, an error held inside its "
    "deadband, are left out); the "
    "largest root modulus of z^na - a_1 z^(na-1) - ... - a_na is the dominant pole "
    "radius rho (a candidate whose dominant root lies outside the unit circle with a "
    f"period below {MODE_CHECK_MAX_PERIOD_CYCLES:g} cycles is not admitted when the record "
    "contradicts that mode's growth: the mode's amplitude (a least-squares fit at the root's "
    f"angle per {ENVELOPE_WINDOW_S:g} s window) is, in the last window, less than "
    f"{GROWTH_CONTRADICTED_RATIO:g} of its median over the earlier ones, or below the "
    "component's floor in every window after the first start in which the object's "
    "velocity has stood still for two windows), and the loop is "
    "unstable if the worst counted component has "
    f"rho >= {RHO_UNSTABLE:g} (an oscillation decaying by less than "
    f"{100 * (1 - RHO_UNSTABLE):.0f} % per cycle counts as undamped); components below "
    "the floor (a loop resting in its deadband) do not count; (3) amplitudes (RMS of the "
    f"linearly detrended signal) in successive {ENVELOPE_WINDOW_S:g} s windows give the "
    "ratio of the last window to the median of the earlier ones and a log-linear growth "
    "rate; they are reported, and decide only when no ARX fit is possible (fewer than "
    f"{ARX_MIN_ROWS} rows or ill-conditioned): unstable if the ratio is >= "
    f"{ENVELOPE_RATIO_UNSTABLE:g} and the growth rate positive; (4) in a run without "
    "external excitation (camera noise off), an oscillation in the final rest stretch "
    f"({REST_SETTLE_S:g} s after the object's last motion on) whose amplitude, in "
    f"{ENVELOPE_WINDOW_S:g} s windows every {SUSTAINED_WINDOW_HOP_S:g} s after the first, "
    f"decays by less than {RHO_UNSTABLE:g} per cycle and ends at "
    f"{SUSTAINED_FLOOR_MM:g} mm / {SUSTAINED_FLOOR_DEG:g} deg or more is self-sustained: "
    "unstable; (5) otherwise stable. "
    f"Runs with less than {MIN_ANALYSIS_S:g} s of loop-on data after settling get no "
    "verdict unless they diverged; a run whose error is not finite (NaN or inf) diverged."
)


@dataclass(frozen=True)
class ComponentFit:
    """The dynamics found in one error component (x, y, z in mm; alpha, beta, gamma in deg).

    ``counted`` is False when the component's oscillation is below its floor; then no
    pole is fitted (``pole_radius`` NaN). ``fit_status`` says which way the fit went:
    "fitted", "below floor", "too few samples", "ill-conditioned" or "growth contradicted".
    """

    component: str
    unit: str
    first_difference_rms: float
    counted: bool
    fit_status: str
    pole_radius: float
    pole_period_cycles: float
    ar_order: int
    input_order: int
    amplitude: float
    envelope_ratio: float
    growth_rate_per_s: float


@dataclass(frozen=True)
class StabilityVerdict:
    """The verdict on one run, with the numbers that decided it.

    ``decided_by`` is one of "divergence", "dominant pole", "envelope" or "no
    oscillation". ``pole_radius`` / ``pole_period_cycles`` are of the worst counted
    component (NaN when no component was fitted; the period is inf for a real root),
    ``amplitude`` its oscillation RMS (mm or deg, see ``unit``) in the analysis window,
    ``envelope_ratio`` / ``growth_rate_per_s`` its envelope check.
    """

    stable: bool
    verdict: str
    reason: str
    decided_by: str
    pole_radius: float
    pole_period_cycles: float
    component: str
    unit: str
    amplitude: float
    envelope_ratio: float
    growth_rate_per_s: float
    diverged: bool
    max_position_error_mm: float
    max_angle_error_deg: float
    analysis_cycles: int
    components: tuple[ComponentFit, ...] = ()

    def to_dict(self) -> dict:
        """A JSON-ready dict: plain floats, inf as the string "inf" (or "-inf"), NaN as None."""
        return _json_ready(asdict(self))


def _json_ready(value):
    if isinstance(value, dict):
        return {key: _json_ready(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(item) for item in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        number = float(value)
        if math.isnan(number):
            return None
        if math.isinf(number):
            return "inf" if number > 0 else "-inf"
        return number
    return value


# ---------------------------------------------------------------------------------------
# Input checks and resampling
# ---------------------------------------------------------------------------------------

def _validated_inputs(time, error, loop_on_time, object_velocity, cycle_period):
    """Arrays checked for shape and finiteness; raises ValueError saying what is wrong."""
    time = np.asarray(time, dtype=float)
    error = np.asarray(error, dtype=float)
    if time.ndim != 1:
        raise ValueError(f"time must be a 1-D array of seconds, got shape {time.shape}")
    if error.ndim != 2 or error.shape[1] != 6:
        raise ValueError(f"error must have shape (n, 6) (x, y, z mm; alpha, beta, gamma deg), "
                         f"got {error.shape}")
    if error.shape[0] != time.shape[0]:
        raise ValueError(f"time has {time.shape[0]} samples but error has {error.shape[0]}")
    if time.shape[0] < 2:
        raise ValueError("the run is too short: fewer than 2 samples")
    if not np.all(np.isfinite(time)):
        raise ValueError("time contains non-finite values")
    if not np.all(np.isfinite(error)):
        raise ValueError("error contains non-finite values (NaN or inf)")
    if np.any(np.diff(time) <= 0):
        raise ValueError("time must be strictly increasing")
    if object_velocity is not None:
        object_velocity = np.asarray(object_velocity, dtype=float)
        if object_velocity.shape != time.shape:
            raise ValueError(f"object_velocity must have shape {time.shape} like time, "
                             f"got {object_velocity.shape}")
        if not np.all(np.isfinite(object_velocity)):
            raise ValueError("object_velocity contains non-finite values")
    cycle_period = float(cycle_period)
    if not (math.isfinite(cycle_period) and cycle_period > 0):
        raise ValueError(f"cycle_period must be a positive number of seconds, got {cycle_period}")
    loop_on_time = float(loop_on_time)
    if not math.isfinite(loop_on_time):
        raise ValueError("loop_on_time must be finite")
    if loop_on_time < time[0] - cycle_period or loop_on_time > time[-1]:
        raise ValueError(f"loop_on_time {loop_on_time:g} s lies outside the run "
                         f"[{time[0]:g}, {time[-1]:g}] s")
    # One sample per camera cycle is what the resampling takes. (Found in review: the
    # bound was half a cycle, so the valid control periods of 50 and 100 ms were never
    # judged, a diverging run included; 50 ms by rounding, 0.05000000000000002 > 0.05.)
    sample_interval = float(np.median(np.diff(time)))
    if sample_interval > cycle_period * (1.0 + 1e-9):
        raise ValueError(f"the error is sampled every {sample_interval:g} s, too coarse to "
                         f"resample once per camera cycle of {cycle_period:g} s")
    return time, error, loop_on_time, object_velocity, cycle_period


def _per_cycle_indices(time, start_time, cycle_period):
    """Indices of the samples nearest start_time + k * cycle_period, k = 0, 1, ... up to
    the run's end (the loop only acts once per camera cycle, so its dynamics live there)."""
    count = int(math.floor((time[-1] - start_time) / cycle_period + 1e-9)) + 1
    if count <= 0:
        return np.zeros(0, dtype=int)
    targets = start_time + cycle_period * np.arange(count)
    right = np.clip(np.searchsorted(time, targets), 1, len(time) - 1)
    left = right - 1
    nearest = np.where(np.abs(time[left] - targets) <= np.abs(time[right] - targets), left, right)
    return nearest


# ---------------------------------------------------------------------------------------
# The verdict
# ---------------------------------------------------------------------------------------

def _format_period(period_cycles):
    return "real root" if math.isinf(period_cycles) else f"period {period_cycles:.1f} cycles"


def judge_stability(time, error, loop_on_time, object_velocity=None, *,
                    cycle_period=0.1, noise_free: bool = False) -> StabilityVerdict:
    """Judges a closed-loop run stable or unstable from its tracking-error dynamics.

    time: (n,) s, sampled every control period (10 ms); error: (n, 6) tracking error,
    x, y, z in mm and alpha, beta, gamma in deg; loop_on_time: s, when the visual loop
    was switched on; object_velocity: optional (n,) m/s, the object's *signed* velocity
    along the slide, the known exogenous input of the ARX fit (so that a
    velocity-proportional lag is not read as oscillation). Signed, because the lag
    changes sign with the motion: fed the speed |v|, a program that reverses (A -> B
    after B -> A) leaves the lag's sign flip unexplained and the fit reads it as a slow
    real root near 1 (measured: fast_short at 25 mm/s, seed controller, |z| = 0.990
    with |v|, 0.779 with v); cycle_period: s, the camera cycle at which the error is resampled;
    noise_free: the run had no external excitation (camera noise off), so an
    oscillation that does not decay once the object rests is self-sustained (RULE
    part 4).

    The rule is the module's RULE. Raises ValueError for malformed input or a run too
    short to judge (less than MIN_ANALYSIS_S of loop-on data after settling, unless it
    diverged).
    """
    time, error, loop_on_time, object_velocity, cycle_period = _validated_inputs(
        time, error, loop_on_time, object_velocity, cycle_period)

    # 1. Divergence, on every control period after loop-on.
    on = time >= loop_on_time
    position_norm = np.linalg.norm(error[on, :3], axis=1)
    angle_abs = np.abs(error[on, 3:])
    max_position = float(position_norm.max()) if position_norm.size else 0.0
    max_angle = float(angle_abs.max()) if angle_abs.size else 0.0
    diverged = max_position > DIVERGENCE_POSITION_MM or max_angle > DIVERGENCE_ANGLE_DEG

    # Per-cycle resampling of the analysis window (after settling).
    indices = _per_cycle_indices(time, loop_on_time + SETTLING_SKIP_S, cycle_period)
    cycles = error[indices]
    velocity_cycles = object_velocity[indices] if object_velocity is not None else None
    analysis_cycles = len(indices)
    cycles_per_window = max(1, int(round(ENVELOPE_WINDOW_S / cycle_period)))
    too_short = analysis_cycles * cycle_period < MIN_ANALYSIS_S - 1e-9

    if too_short and not diverged:
        raise ValueError(
            f"the run is too short to judge: {analysis_cycles * cycle_period:.2f} s of "
            f"loop-on data after the {SETTLING_SKIP_S:g} s settling window, at least "
            f"{MIN_ANALYSIS_S:g} s needed (loop on at {loop_on_time:g} s, run ends at "
            f"{time[-1]:g} s)")

    # 2./3. Per-component dominant pole and envelope.
    fits = []
    if not too_short:
        for index, (name, unit) in enumerate(zip(COMPONENT_NAMES, COMPONENT_UNITS)):
            sequence = cycles[:, index]
            difference_rms = float(np.sqrt(np.mean(np.diff(sequence) ** 2)))
            counted = difference_rms >= _OSCILLATION_FLOORS[index]
            amplitudes = window_amplitudes(sequence, cycles_per_window)
            ratio, growth = envelope(amplitudes, cycles_per_window * cycle_period)
            if counted:
                status, radius, period, ar_order, input_order = component_pole(
                    sequence, velocity_cycles, cycles_per_window, _OSCILLATION_FLOORS[index])
            else:
                status, radius, period, ar_order, input_order = "below floor", math.nan, math.nan, 0, 0
            amplitude = float(np.sqrt(np.mean(amplitudes**2))) if amplitudes.size else math.nan
            fits.append(ComponentFit(name, unit, difference_rms, bool(counted), status, radius,
                                     period, ar_order, input_order, amplitude, ratio, growth))

    counted_fits = [fit for fit in fits if fit.counted]
    fitted = [fit for fit in counted_fits if fit.fit_status == "fitted"]
    unfitted = [fit for fit in counted_fits if fit.fit_status != "fitted"]

    # The component reported: the worst fitted pole; else (ARX impossible) the fastest
    # growing envelope; else the component oscillating most relative to its floor.
    if fitted:
        worst = max(fitted, key=lambda fit: fit.pole_radius)
    elif unfitted:
        worst = max(unfitted, key=lambda fit: (fit.envelope_ratio if math.isfinite(fit.envelope_ratio)
                                               else math.inf))
    elif fits:
        worst = max(fits, key=lambda fit: fit.first_difference_rms
                    / _OSCILLATION_FLOORS[COMPONENT_NAMES.index(fit.component)])
    else:
        worst = None

    envelope_unstable = [
        fit for fit in unfitted
        if fit.envelope_ratio >= ENVELOPE_RATIO_UNSTABLE and fit.growth_rate_per_s > 0
    ]

    sustained = []
    if noise_free and not too_short:
        floors = np.array([SUSTAINED_FLOOR_MM] * 3 + [SUSTAINED_FLOOR_DEG] * 3)
        rest = np.ones(analysis_cycles, dtype=bool)
        if velocity_cycles is not None:
            moving = np.flatnonzero(np.abs(object_velocity) > SPEED_VARIATION_FLOOR_M_PER_S)
            if len(moving):
                rest = time[indices] >= time[moving[-1]] + REST_SETTLE_S
        hop = max(1, int(round(SUSTAINED_WINDOW_HOP_S / cycle_period)))
        for index, fit in enumerate(fits):
            decay, last = rest_decay(cycles[rest, index], cycles_per_window, hop)
            if last >= floors[index] and decay >= RHO_UNSTABLE:
                sustained.append((fit, decay, last))

    if diverged:
        decided_by = "divergence"
        stable = False
        if max_position > DIVERGENCE_POSITION_MM:
            reason = (f"unstable: diverged, |position error| {max_position:.1f} mm > "
                      f"{DIVERGENCE_POSITION_MM:g} mm after loop-on")
        else:
            reason = (f"unstable: diverged, |angle error| {max_angle:.1f} deg > "
                      f"{DIVERGENCE_ANGLE_DEG:g} deg after loop-on")
    elif fitted and worst.pole_radius >= RHO_UNSTABLE:
        decided_by = "dominant pole"
        stable = False
        reason = (f"unstable: dominant pole |z| = {worst.pole_radius:.3f} >= {RHO_UNSTABLE:g} "
                  f"({_format_period(worst.pole_period_cycles)}) in {worst.component}, "
                  f"oscillation {worst.amplitude:.3g} {worst.unit} RMS")
    elif sustained:
        fit, ratio, last = max(sustained, key=lambda item: item[2] / (SUSTAINED_FLOOR_MM if item[0].unit == "mm"
                                                                    else SUSTAINED_FLOOR_DEG))
        worst = fit
        decided_by = "sustained oscillation"
        stable = False
        reason = (f"unstable: self-sustained oscillation without excitation in {fit.component} at rest, "
                  f"amplitude ratio {ratio:.3f} per cycle (>= {RHO_UNSTABLE:g}: not decaying), last window "
                  f"{last:.3g} {fit.unit} RMS; dominant pole |z| = {fit.pole_radius:.3f}")
    elif envelope_unstable:
        growing = max(envelope_unstable, key=lambda fit: fit.growth_rate_per_s)
        worst = growing
        decided_by = "envelope"
        stable = False
        reason = (f"unstable: envelope of {growing.component} grows, last second "
                  f"{growing.envelope_ratio:.2f}x the earlier median, growth "
                  f"{growing.growth_rate_per_s:.3f}/s (ARX fit {growing.fit_status})")
    elif fitted:
        decided_by = "dominant pole"
        stable = True
        reason = (f"stable: dominant pole |z| = {worst.pole_radius:.3f} < {RHO_UNSTABLE:g} "
                  f"({_format_period(worst.pole_period_cycles)}) in {worst.component}, "
                  f"oscillation {worst.amplitude:.3g} {worst.unit} RMS")
        if unfitted:
            reason += f"; no ARX fit for {', '.join(fit.component for fit in unfitted)}, envelope not growing"
    elif unfitted:
        decided_by = "envelope"
        stable = True
        reason = (f"stable: no ARX fit ({worst.fit_status}), envelope of {worst.component} "
                  f"not growing (ratio {worst.envelope_ratio:.2f}, growth "
                  f"{worst.growth_rate_per_s:.3f}/s)")
    else:
        decided_by = "no oscillation"
        stable = True
        reason = (f"stable: no component oscillates above the floor ({OSCILLATION_FLOOR_MM:g} mm"
                  f" / {OSCILLATION_FLOOR_DEG:g} deg per-cycle difference RMS), loop at rest")

    return StabilityVerdict(
        stable=bool(stable),
        verdict="stable" if stable else "unstable",
        reason=reason,
        decided_by=decided_by,
        pole_radius=worst.pole_radius if worst is not None else math.nan,
        pole_period_cycles=worst.pole_period_cycles if worst is not None else math.nan,
        component=worst.component if worst is not None else "",
        unit=worst.unit if worst is not None else "",
        amplitude=worst.amplitude if worst is not None else math.nan,
        envelope_ratio=worst.envelope_ratio if worst is not None else math.nan,
        growth_rate_per_s=worst.growth_rate_per_s if worst is not None else math.nan,
        diverged=bool(diverged),
        max_position_error_mm=max_position,
        max_angle_error_deg=max_angle,
        analysis_cycles=int(analysis_cycles),
        components=tuple(fits),
    )


def combine_seed_verdicts(verdicts: list[StabilityVerdict]) -> dict:
    """One verdict over runs that differ only in their noise seed: "stable" or "unstable"
    when all seeds agree, "marginal" when they disagree (the loop sits at the border and a
    single run's verdict would be chance). Pole radii are over the runs that had one."""
    verdicts = list(verdicts)
    if not verdicts:
        raise ValueError("combine_seed_verdicts needs at least one verdict")
    stable_count = sum(1 for verdict in verdicts if verdict.stable)
    if stable_count == len(verdicts):
        combined = "stable"
    elif stable_count == 0:
        combined = "unstable"
    else:
        combined = "marginal"
    radii = [verdict.pole_radius for verdict in verdicts if math.isfinite(verdict.pole_radius)]
    return {
        "verdict": combined,
        "stable_count": int(stable_count),
        "runs": len(verdicts),
        "pole_radius_min": float(min(radii)) if radii else None,
        "pole_radius_max": float(max(radii)) if radii else None,
        "diverged_count": sum(1 for verdict in verdicts if verdict.diverged),
    }
