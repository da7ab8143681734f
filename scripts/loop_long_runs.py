#!/usr/bin/env python
"""How long the k_crit comparison's oscillations live (docs/loop_stability.md §4, "how
long a run must be").

Runs the comparison of ``optiguide.analysis.gain_search`` (object at rest, camera noise
off, deadband 0, started from the 2 mm / 1 deg offset times ``--offset-scale``) at each
gain for ``--duration`` seconds and reports, per run: the verdict on the whole record and
on its first 8 and 16 s (the durations the comparisons used), the EE position error's RMS
in 2 s windows, when the position error last exceeded 0.1 mm (the large oscillation's
end; the angles are not looked at), and how far the joints moved from the first sample to
the last (the IK's null-space walk, plus where an oscillation left them). Writes a JSON
and a figure of |error| over time, one curve per gain.

    .venv/bin/python scripts/loop_long_runs.py --velocity-percent 50 --gain 0.8 0.84 0.88 \\
        [--duration 60] [--timing seed] [--offset-scale 1] [--set FIELD=VALUE ...] \\
        [--out results/loop_long_runs_50.json] [--workers 2]
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import multiprocessing
import time
from pathlib import Path

import optiguide  # noqa: F401  (thread settings before numpy)
import numpy as np

WINDOW_S = 2.0
# The error below which the loop counts as at rest for "the oscillation ended" [mm].
REST_MM = 0.1
# The record lengths the comparisons used before (8 s: gain_search.RUN_DURATION and the
# tests; 16 s: scripts/loop_stability.py).
PREFIXES_S = (8.0, 16.0)


def _one(percent: float, timing: str, offset_scale: float, gain: float, duration: float,
         overrides: tuple[str, ...]) -> dict:
    import dataclasses

    from optiguide.analysis.gain_search import comparison_scenario
    from optiguide.camera.multiplexing import scenario_multiplexing
    from optiguide.experiments.closed_loop import judge_record, run_closed_loop_with_signals
    from optiguide.scenario import load_scenario

    scenario = load_scenario(Path(__file__).resolve().parents[1] / "diagrams" / "stationary_no_deadband.yaml",
                             list(overrides))
    scenario = dataclasses.replace(
        scenario, robot=dataclasses.replace(scenario.robot, velocity_percent=percent, acceleration_percent=percent),
        visual=dataclasses.replace(scenario.visual, timing=timing))
    configured = comparison_scenario(scenario, gain, duration=duration, offset_scale=offset_scale)
    cycle_period = scenario_multiplexing(configured).cycle_duration
    start = time.perf_counter()
    summary, signals = run_closed_loop_with_signals(configured, progress=False, twin=False)
    times, errors = signals["time"], signals["error"]
    position = np.linalg.norm(errors[:, :3], axis=1)
    enable = summary["visual_loop_on_at_s"]
    edges = np.arange(0.0, times[-1] + 1e-9, WINDOW_S)
    windows = [float(np.sqrt(np.mean(position[(times >= a) & (times < a + WINDOW_S)] ** 2)))
               for a in edges if np.any((times >= a) & (times < a + WINDOW_S))]
    above = np.nonzero((times >= enable) & (position > REST_MM))[0]
    joints = np.degrees(signals["joints"])
    # Each first part judged as a run of that length would be (the comparison's camera is
    # noise-free, its object at rest).
    velocity = np.gradient(signals["slide"], times)
    prefixes = {f"{end:g}": judge_record(times[keep], errors[keep], enable, velocity[keep], cycle_period,
                                         noise_free=True)["verdict"]
                for end in PREFIXES_S if end < times[-1] for keep in [times <= end]}
    return {
        "velocity_percent": percent, "timing": timing, "offset_scale": offset_scale, "gain": gain,
        "duration_s": duration, "overrides": list(overrides),
        "verdict": summary["stability"]["verdict"], "reason": summary["stability"]["reason"],
        "verdict_of_first_s": prefixes,
        "window_s": WINDOW_S, "window_rms_position_mm": windows,
        "last_above_rest_s": float(times[above[-1]]) if above.size else None,
        # How far the joints moved from the first sample to the last (the walk, plus
        # wherever an oscillation left them at the end).
        "joint_walk_deg": float(np.max(np.abs(joints[-1] - joints[0]))),
        "time_s": times[::10].tolist(), "position_error_mm": position[::10].tolist(),
        "wall_time_s": time.perf_counter() - start,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--gain", type=float, nargs="+", required=True)
    parser.add_argument("--velocity-percent", type=float, default=50.0)
    parser.add_argument("--timing", default="seed", choices=("seed", "per_diode"))
    parser.add_argument("--offset-scale", type=float, default=1.0)
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE")
    parser.add_argument("--out", default="results/loop_long_runs.json")
    parser.add_argument("--workers", type=int, default=2)
    arguments = parser.parse_args()
    if arguments.duration <= max(PREFIXES_S):
        parser.error(f"--duration must exceed {max(PREFIXES_S):g} s (the prefixes it judges)")
    jobs = [(arguments.velocity_percent, arguments.timing, arguments.offset_scale, gain, arguments.duration,
             tuple(arguments.overrides)) for gain in arguments.gain]
    results = []
    out = Path(arguments.out)
    with concurrent.futures.ProcessPoolExecutor(arguments.workers, mp_context=multiprocessing.get_context("spawn")) \
            as executor:
        for result in executor.map(_one, *zip(*jobs)):
            results.append(result)
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(json.dumps(results, indent=1) + "\n")  # each run as it arrives
            end = result["last_above_rest_s"]
            print(f"k {result['gain']:.3f}: {result['verdict']:8s} over {result['duration_s']:g} s "
                  f"(first 8 s: {result['verdict_of_first_s'].get('8', '-')}, first 16 s: "
                  f"{result['verdict_of_first_s'].get('16', '-')}); |e| > {REST_MM} mm last at "
                  f"{'never' if end is None else f'{end:.1f} s'}; joints moved {result['joint_walk_deg']:.2f} deg; "
                  f"RMS per {WINDOW_S:g} s [mm]: " + " ".join(f"{v:.3f}" for v in result["window_rms_position_mm"]),
                  flush=True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(10, 4.5))
    for result in results:
        axis.semilogy(result["time_s"], np.maximum(result["position_error_mm"], 1e-4), lw=0.8,
                      label=f"k = {result['gain']:g}: {result['verdict']}")
    for end in PREFIXES_S:
        axis.axvline(end, color="grey", ls=":", lw=1)
    axis.set_xlabel("t [s]")
    axis.set_ylabel("|EE position error| [mm]")
    axis.set_title(f"k_crit comparison runs, {arguments.timing} timing, Vel/Acc {arguments.velocity_percent:g} %, "
                   f"start offset x{arguments.offset_scale:g}" + (f", {' '.join(arguments.overrides)}"
                                                                 if arguments.overrides else ""), fontsize=9)
    axis.legend(fontsize=8, loc="lower left")
    figure.tight_layout()
    figure.savefig(out.with_suffix(".png"), dpi=110)
    print(f"wrote {out} and {out.with_suffix('.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
