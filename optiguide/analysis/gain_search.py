"""k_crit found by simulation, to set beside the linear model's (docs/loop_stability.md).

The runs of the comparison: object at rest, camera noise off, deadband 0, the loop
started from a known error (``visual.initial_offset`` = START_OFFSET: 2 mm along
(1, 1, 1)/sqrt(3) and 1 deg spread over the three angles), judged by the stability
verdict of :mod:`optiguide.analysis.verdict`. The simulated k_crit is bisected between a
stable and an unstable gain.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from optiguide.analysis.verdict import OSCILLATION_FLOOR_DEG, OSCILLATION_FLOOR_MM, RHO_UNSTABLE
from optiguide.scenario import Scenario

START_OFFSET = tuple([2.0e-3 / math.sqrt(3.0)] * 3 + [math.radians(1.0) / math.sqrt(3.0)] * 3)
# Simulated time of one comparison run [s]: about 6 s of loop after TG1's 2 mm approach
# and the settle time.
RUN_DURATION = 8.0


def comparison_scenario(scenario: Scenario, gain: float, duration: float = RUN_DURATION,
                        rest_at: float | None = None, offset_scale: float = 1.0) -> Scenario:
    """``scenario`` as a run of the k_crit comparison at gain ``gain``: object at rest at
    ``rest_at`` (default: C) [m along the slide], camera noise off, deadband 0, started
    from START_OFFSET times ``offset_scale`` (0.1: 0.2 mm / 0.1 deg, where the robot's
    response stays near the small-signal one; docs/loop_stability.md §4)."""
    position = scenario.slide.position_c if rest_at is None else float(rest_at)
    slide = dataclasses.replace(scenario.slide, position_c=position, position_b=position, position_a=position)
    visual = dataclasses.replace(scenario.visual, gain=float(gain), deadband_position=0.0, deadband_angle=0.0,
                                 initial_offset=[offset_scale * value for value in START_OFFSET])
    camera = dataclasses.replace(scenario.camera, disturbances="none")
    return dataclasses.replace(scenario, slide=slide, visual=visual, camera=camera, duration=duration,
                               name=f"{scenario.name}_k{gain:g}").validate()


def judge_gain(scenario: Scenario, gain: float, duration: float = RUN_DURATION, offset_scale: float = 1.0) -> dict:
    """One comparison run at ``gain``: its summary's stability verdict."""
    from optiguide.experiments.closed_loop import run_closed_loop

    summary = run_closed_loop(comparison_scenario(scenario, gain, duration, offset_scale=offset_scale), None,
                              progress=False)
    return {"gain": float(gain), **summary["stability"]}


def simulated_critical_gain(scenario: Scenario, low: float, high: float, tolerance: float = 0.02,
                            duration: float = RUN_DURATION, log=print, offset_scale: float = 1.0) -> dict:
    """Bisects k between ``low`` (must judge stable) and ``high`` (must judge unstable)
    until the bracket is narrower than ``tolerance`` (relative). Returns the bracket,
    its midpoint and every run's verdict; raises ValueError when the ends are not a
    bracket (then say which end failed). It assumes one switch from stable to unstable
    along k: where the verdict alternates (docs/loop_stability.md §4, the runs from 2 mm;
    `scripts/loop_gain_scan.py` scans a grid), the bracket it returns is a switch, not
    necessarily the first one above ``low``."""
    runs = []

    def judged(gain):
        result = judge_gain(scenario, gain, duration, offset_scale)
        runs.append(result)
        if log is not None:
            log(f"  k = {gain:.4f}: {result['reason']}")
        return result["stable"]

    if not judged(low):
        raise ValueError(f"k = {low} is not stable: no bracket (lower the low end)")
    if judged(high):
        raise ValueError(f"k = {high} is stable: no bracket (raise the high end)")
    while (high - low) > tolerance * 0.5 * (high + low):
        middle = 0.5 * (low + high)
        if judged(middle):
            low = middle
        else:
            high = middle
    return {"stable_gain": low, "unstable_gain": high, "critical_gain": 0.5 * (low + high),
            "runs": runs}


# The identification's angle steps, in proportion to its position steps [deg per mm].
ANGLE_STEP_DEG_PER_MM = 0.5


def identification_steps(amplitude: float) -> np.ndarray:
    """The step sizes (6,) the robot's response is identified at for a translation step of
    ``amplitude`` [m per axis]: that on x, y, z, and angles in proportion
    (ANGLE_STEP_DEG_PER_MM) [rad]."""
    return np.r_[np.full(3, amplitude), np.full(3, amplitude * math.radians(ANGLE_STEP_DEG_PER_MM) / 1e-3)]

# The smallest oscillation the verdict counts, as a step size of the model [m per
# translation axis]. The verdict counts a component whose per-cycle first difference has
# an RMS of at least its floor (verdict.OSCILLATION_FLOOR_MM / _DEG); a sinusoid of
# amplitude a and a period of P camera cycles has a first-difference RMS of
# sqrt(2) a sin(pi / P). At the seed timing's margin period, P = 6 (z^2 - z + k, §2 of
# docs/loop_stability.md), that is 0.707 a, so the floor is reached at a = 0.028 mm (the
# smaller of the position floor's and the angle floor's at ANGLE_STEP_DEG_PER_MM; both
# give 0.028 mm today).
FLOOR_PERIOD_CYCLES = 6.0
FLOOR_AMPLITUDE = (min(OSCILLATION_FLOOR_MM, OSCILLATION_FLOOR_DEG / ANGLE_STEP_DEG_PER_MM) * 1e-3
                   / (math.sqrt(2.0) * math.sin(math.pi / FLOOR_PERIOD_CYCLES)))

# The step sizes the robot's response is identified at [m per translation axis; the
# angles in proportion, 0.5 deg per mm]: from the verdict's floor (FLOOR_AMPLITUDE; the
# IK's 10 um convergence tolerance already distorts it by ~30 %; 0.1 mm,
# DEFAULT_STEP_POSITION, is the small-signal step) up to the start offset's per-axis size
# (2 mm / sqrt(3)). The ramps' limits make the response depend on the size, so the loop
# is linearised at each; a run from the offset passes through them all on its way to
# rest (the describing-function reading of docs/loop_stability.md §4.1).
AMPLITUDES = (FLOOR_AMPLITUDE, 1e-4, 3e-4, 1e-3, START_OFFSET[0])


def model_critical_gain(scenario: Scenario, amplitudes=AMPLITUDES, rest_at: float | None = None,
                        keep_models: bool = False, start_amplitude: float | None = None) -> dict:
    """The linear model's k_crit for ``scenario`` (the object resting at ``rest_at``,
    default C) at each identification amplitude (``per_amplitude``; the small-signal one
    is at DEFAULT_STEP_POSITION, also returned as ``small_signal_critical_gain``; NaN when
    that step is not among ``amplitudes``), and the
    smallest of those between the verdict's floor (FLOOR_AMPLITUDE) and
    ``start_amplitude`` [m per axis; None: every amplitude], with its amplitude, the
    oscillation period at the margin and the model's ``cycle_period`` [s]. That minimum is
    the boundary a noise-free run started at ``start_amplitude`` and judged by the
    verdict should find (docs/loop_stability.md §4.1: on its way to rest the run passes
    through every size down to the floor, and at the first size where k exceeds the
    model's k_crit it is caught in a limit cycle the verdict counts).
    ``judged_critical_gain``: the gain at which the model's dominant pole reaches the
    verdict's RHO_UNSTABLE (0.97) instead. ``keep_models``: each ``per_amplitude`` entry
    also holds its :class:`~optiguide.analysis.loop_model.LoopModel` under ``"model"``
    (not JSON-serialisable)."""
    from optiguide.analysis.loop_model import DEFAULT_STEP_POSITION, loop_model, robot_step_responses

    if start_amplitude is not None and not (start_amplitude >= FLOOR_AMPLITUDE * (1.0 - 1e-9)):
        raise ValueError(f"start_amplitude {start_amplitude!r} m is below the verdict's floor "
                         f"({FLOOR_AMPLITUDE:.3g} m): a run started there is never judged")

    def within_start(amplitude: float) -> bool:
        return ((start_amplitude is None or amplitude <= start_amplitude * (1.0 + 1e-9))
                and amplitude >= FLOOR_AMPLITUDE * (1.0 - 1e-9))

    configured = comparison_scenario(scenario, 1.0, rest_at=rest_at)
    if configured.visual.timing != "per_diode" and not any(within_start(a) for a in amplitudes):
        raise ValueError(f"no identification amplitude between the floor ({FLOOR_AMPLITUDE:.3g} m) and the "
                         f"start ({start_amplitude!r} m) among {list(amplitudes)}")
    if configured.visual.timing == "per_diode":
        responses = [(None, None)]  # the per-diode loop does not see the robot's response
    else:
        responses = robot_step_responses(configured, [identification_steps(amplitude) for amplitude in amplitudes])
    per_amplitude = []
    for amplitude, response in zip(amplitudes, responses):
        model = loop_model(configured, response)
        k_crit = model.critical_gain()
        k_judged = model.critical_gain(radius=RHO_UNSTABLE)
        period = model.period_cycles(k_crit) if math.isfinite(k_crit) else math.inf
        pole = model.dominant_pole(k_crit) if math.isfinite(k_crit) else complex(np.nan)
        per_amplitude.append({"amplitude_m": float(amplitude), "critical_gain": k_crit,
                              "judged_critical_gain": k_judged, "period_cycles": period,
                              "pole_at_margin": [pole.real, pole.imag]})
        if keep_models:
            per_amplitude[-1]["model"] = model
        if configured.visual.timing == "per_diode":
            break  # independent of the amplitude
    within = per_amplitude if configured.visual.timing == "per_diode" else [
        item for item in per_amplitude if within_start(item["amplitude_m"])]
    deciding = min(within, key=lambda item: item["critical_gain"])
    # per_diode has one entry (its k_crit does not depend on the step).
    small = next((item for item in per_amplitude if abs(item["amplitude_m"] - DEFAULT_STEP_POSITION) < 1e-12),
                 per_amplitude[0] if configured.visual.timing == "per_diode" else None)
    # Not identified at the small-signal step: NaN (found in review: the first amplitude
    # was reported as the small-signal one without a word).
    small = small or {"critical_gain": math.nan, "judged_critical_gain": math.nan}
    return {**deciding, "per_amplitude": per_amplitude, "small_signal_critical_gain": small["critical_gain"],
            "small_signal_judged_critical_gain": small["judged_critical_gain"], "cycle_period": model.cycle_period}
