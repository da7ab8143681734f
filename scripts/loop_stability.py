"""k_crit of the visual loop, predicted by its linear model and found by a simulated k
sweep, for both measurement timings and the robot at several Vel%/Acc% (the table of
docs/loop_stability.md).

    .venv/bin/python scripts/loop_stability.py [--out results/loop_stability.json]
        [--velocity-percent 25 50 100] [--timings seed per_diode] [--workers 2]
        [--offset-scale 1.0] [--set FIELD=VALUE ...]

Each simulated k_crit is bisected (to 3 %) between a stable and an unstable gain with
runs of the object at rest, noise off, deadband 0, the loop started from a 2 mm / 1 deg
offset (optiguide.analysis.gain_search; ``--offset-scale 0.1``: from 0.2 mm / 0.1 deg,
where the robot's response stays near the small-signal one), judged by the stability
verdict. The model's boundary for a start is the smallest of its k_crit (|z| = 1) over
the identification amplitudes from the verdict's floor (0.028 mm) to the start's size per
axis (docs/loop_stability.md §4.1); the small-signal k_crit (0.1 mm steps) is given
beside it, at |z| = 1 and where the dominant pole reaches the verdict's 0.97 ("judged").
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import math
import multiprocessing
import time
from pathlib import Path

import optiguide  # noqa: F401  (thread settings before numpy)


def _one(name: str, timing: str, percent: float, tolerance: float, duration: float, offset_scale: float,
         overrides: tuple[str, ...] = ()) -> dict:
    import dataclasses

    from optiguide.analysis.gain_search import START_OFFSET, model_critical_gain, simulated_critical_gain
    from optiguide.scenario import load_scenario

    scenario = load_scenario(Path(__file__).resolve().parents[1] / "diagrams" / f"{name}.yaml", list(overrides))
    scenario = dataclasses.replace(
        scenario, robot=dataclasses.replace(scenario.robot, velocity_percent=percent, acceleration_percent=percent),
        visual=dataclasses.replace(scenario.visual, timing=timing))
    start = time.perf_counter()
    # The model's boundary for a run from this start: the smallest k_crit between the
    # verdict's floor and the start's size (docs/loop_stability.md §4.1).
    start_amplitude = offset_scale * START_OFFSET[0]
    model = model_critical_gain(scenario, start_amplitude=start_amplitude)
    k_model = model["critical_gain"]
    lines = []
    low, high = 0.7 * model["small_signal_judged_critical_gain"], 1.3 * k_model
    found = None
    for _ in range(4):
        try:
            found = simulated_critical_gain(scenario, low, high, tolerance=tolerance, duration=duration,
                                            log=lines.append, offset_scale=offset_scale)
            break
        except ValueError as error:
            lines.append(f"  bracket [{low:.3f}, {high:.3f}] failed: {error}")
            if "not stable" in str(error):
                low *= 0.7
            else:
                high *= 1.3
    result = {
        "scenario": name, "overrides": list(overrides), "timing": timing, "velocity_percent": percent,
        "offset_scale": offset_scale,
        "model_critical_gain": k_model, "model_period_cycles": model["period_cycles"],
        "model_pole_at_margin": model["pole_at_margin"], "model_deciding_amplitude_m": model["amplitude_m"],
        "start_amplitude_m": start_amplitude,
        "model_per_amplitude": model["per_amplitude"],
        "simulated": None if found is None else {k: v for k, v in found.items() if k != "runs"},
        "runs": [] if found is None else found["runs"],
        "log": lines, "wall_time_s": time.perf_counter() - start,
    }
    small = model["small_signal_critical_gain"]
    result["model_small_signal_critical_gain"] = small
    judged = model["small_signal_judged_critical_gain"]
    result["model_small_signal_judged_critical_gain"] = judged
    if found is not None:
        result["relative_difference"] = found["critical_gain"] / k_model - 1.0
        result["relative_difference_small_signal"] = found["critical_gain"] / small - 1.0
        result["relative_difference_judged"] = found["critical_gain"] / judged - 1.0
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="results/loop_stability.json")
    parser.add_argument("--scenario", default="stationary_no_deadband")
    parser.add_argument("--velocity-percent", type=float, nargs="+", default=[25.0, 50.0, 100.0])
    parser.add_argument("--timings", nargs="+", default=["seed", "per_diode"])
    parser.add_argument("--tolerance", type=float, default=0.03)
    parser.add_argument("--duration", type=float, default=16.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--offset-scale", type=float, default=1.0,
                        help="start offset as a multiple of 2 mm / 1 deg (default 1)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                        help="override a field of the scenario (repeatable), e.g. "
                             "controller.inverse_kinematics.null_space_rate_limit=0")
    arguments = parser.parse_args()
    from optiguide.analysis.gain_search import FLOOR_AMPLITUDE, START_OFFSET

    if not arguments.offset_scale * START_OFFSET[0] >= FLOOR_AMPLITUDE:
        parser.error(f"--offset-scale {arguments.offset_scale:g} starts below the verdict's floor "
                     f"({FLOOR_AMPLITUDE * 1e3:.3f} mm per axis, --offset-scale "
                     f"{FLOOR_AMPLITUDE / START_OFFSET[0]:.4f}): such a run is never judged")
    jobs = [(arguments.scenario, timing, percent, arguments.tolerance, arguments.duration,
             arguments.offset_scale, tuple(arguments.overrides))
            for timing in arguments.timings for percent in arguments.velocity_percent]
    results = []
    with concurrent.futures.ProcessPoolExecutor(arguments.workers, mp_context=multiprocessing.get_context("spawn")) \
            as executor:
        for result in executor.map(_one, *zip(*jobs)):
            results.append(result)
            simulated = result["simulated"]
            print(f"{result['timing']:9s} Vel/Acc {result['velocity_percent']:5.1f} %: model k_crit "
                  f"{result['model_critical_gain']:.3f} (period {result['model_period_cycles']:.1f} cycles, at "
                  f"{result['model_deciding_amplitude_m'] * 1e3:.3g} mm; per amplitude "
                  + ", ".join(f"{a['amplitude_m'] * 1e3:.3g} mm: {a['critical_gain']:.3f}"
                              for a in result["model_per_amplitude"]) + "), "
                  + (f"simulated {simulated['critical_gain']:.3f} in [{simulated['stable_gain']:.3f}, "
                     f"{simulated['unstable_gain']:.3f}], {100 * result['relative_difference']:+.1f} % against the "
                     f"model's boundary for this start, {100 * result['relative_difference_small_signal']:+.1f} % against the small "
                     f"signal ({result['model_small_signal_critical_gain']:.3f}), "
                     f"{100 * result['relative_difference_judged']:+.1f} % against the small signal at |z| = 0.97 "
                     f"({result['model_small_signal_judged_critical_gain']:.3f})"
                     if simulated else "simulated: no bracket found"), flush=True)
            for line in result["log"]:
                print(line)
    out = Path(arguments.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2, default=lambda v: None if isinstance(v, float) and math.isnan(v)
                              else str(v)) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
