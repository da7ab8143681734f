#!/usr/bin/env python
"""The simulated modules' acceleration, scaled: the rest jitter without a deadband
against the seed's Fig. 7.3, and the verdicts of the seed's experiments
(docs/loop_stability.md §6.2).

The modules' maximum accelerations (`optiguide/powercube/limits.py`) are assumptions,
not data. This diagnostic multiplies them by ``--scale`` for the simulated modules' FRAMP
ramps only (`optiguide.robot_blocks`, the only reader when the seed's controller runs:
the IK's step bound is a velocity bound; the feed-forward controller's limits are not
touched, so run it with `visual.controller: seed` scenarios only). Each value of
``--scale`` runs in its own process, which patches the constant before it builds the
diagram.

Part 1 (``--rest``): `stationary_no_deadband` (k = 1, deadband 0, the default camera
noise, 20 s) at each scale: the true EE error over the last second and the measured
Delta P_o after 2 s (its largest component and 95th percentile, in mm and deg; the seed's
Fig. 7.3 is Delta P_o: "under 1 mm", orientation up to 2.1 deg).

Part 2 (``--scenarios``): each named scenario on camera seed 0 judged with its noise-free
twin (the verdict of §5), at each scale.

    .venv/bin/python scripts/module_acceleration.py --scale 1 2 4 8 10 20 50 --rest \\
        [--timing seed] [--percent 25] [--scenarios model_error_d5_303 experiment1 ...] \\
        [--out results/module_acceleration.json] [--workers 2]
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

DIAGRAMS = Path(__file__).resolve().parents[1] / "diagrams"
# Delta P_o is read from this instant on: TG1's approach and the loop's first second left
# out (the loop goes on at about 1 s).
DELTA_FROM_S = 2.0


def _scaled_modules(scale: float) -> None:
    import optiguide.robot_blocks as robot_blocks
    from optiguide.powercube.limits import MAX_ACCELERATION

    robot_blocks.MAX_ACCELERATION = tuple(a * scale for a in MAX_ACCELERATION)


def _rest(scale: float, timing: str, percent: float) -> dict:
    _scaled_modules(scale)
    from optiguide.experiments.closed_loop import run_closed_loop_with_signals
    from optiguide.scenario import load_scenario

    scenario = load_scenario(DIAGRAMS / "stationary_no_deadband.yaml", [
        f"visual.timing={timing}", f"robot.velocity_percent={percent}", f"robot.acceleration_percent={percent}"])
    start = time.perf_counter()
    summary, signals = run_closed_loop_with_signals(scenario, progress=False, twin=False)
    after = signals["cycle_time"] > DELTA_FROM_S
    delta = signals["delta_pose"][after]
    position_mm, angle_deg = np.abs(delta[:, :3]) * 1e3, np.degrees(np.abs(delta[:, 3:]))
    final = summary["tracking_error"]["final_second"]
    return {"part": "rest", "scale": scale, "timing": timing, "percent": percent,
            "final_second_rms_mm": final["rms_position_mm"], "final_second_rms_deg": final["rms_angle_deg"],
            "loop_on_max_mm": summary["tracking_error"]["loop_on"]["max_position_mm"],
            "delta_p_o_max_mm": float(position_mm.max()), "delta_p_o_p95_mm": float(np.percentile(position_mm, 95)),
            "delta_p_o_max_deg": float(angle_deg.max()), "delta_p_o_p95_deg": float(np.percentile(angle_deg, 95)),
            "verdict_without_twin": summary["stability"]["reason"], "wall_time_s": time.perf_counter() - start}


def _verdict(scale: float, name: str, timing: str) -> dict:
    _scaled_modules(scale)
    from optiguide.experiments.closed_loop import run_closed_loop
    from optiguide.scenario import load_scenario

    scenario = load_scenario(DIAGRAMS / f"{name}.yaml", [f"visual.timing={timing}"])
    if scenario.visual.controller != "seed":
        raise SystemExit(f"{name}: the feed-forward controller reads the modules' limits itself; not scaled here")
    start = time.perf_counter()
    summary = run_closed_loop(scenario, None, progress=False)
    error = summary["tracking_error"]
    return {"part": "verdict", "scale": scale, "scenario": name, "timing": timing,
            "stable": bool(summary["stable"]), "reason": summary["stability"]["reason"],
            "loop_on_max_mm": error["loop_on"]["max_position_mm"],
            "final_second_rms_mm": error["final_second"]["rms_position_mm"],
            "wall_time_s": time.perf_counter() - start}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", type=float, nargs="+", required=True,
                        help="factors on the modules' maximum accelerations (> 0)")
    parser.add_argument("--rest", action="store_true", help="part 1: the rest jitter without a deadband")
    parser.add_argument("--scenarios", nargs="*", default=[], help="part 2: scenarios judged with their twin")
    parser.add_argument("--timing", default="seed", choices=("seed", "per_diode"))
    parser.add_argument("--percent", type=float, default=25.0, help="Vel%% = Acc%% of part 1")
    parser.add_argument("--out", type=Path, default=Path("results/module_acceleration.json"))
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    if any(not (s > 0.0 and np.isfinite(s)) for s in args.scale):
        parser.error("--scale values must be finite and > 0")
    if not args.rest and not args.scenarios:
        parser.error("nothing to run: give --rest and/or --scenarios")
    missing = [n for n in args.scenarios if not (DIAGRAMS / f"{n}.yaml").is_file()]
    if missing:
        parser.error(f"no scenario {missing[0]!r} in {DIAGRAMS}")
    jobs = ([(_rest, (s, args.timing, args.percent)) for s in args.scale] if args.rest else [])
    jobs += [(_verdict, (s, n, args.timing)) for n in args.scenarios for s in args.scale]
    rows = []
    # spawn: each run patches the constant in a fresh interpreter, none inherits another's.
    with concurrent.futures.ProcessPoolExecutor(max_workers=args.workers, max_tasks_per_child=1,
                                                mp_context=multiprocessing.get_context("spawn")) as executor:
        futures = [executor.submit(function, *job) for function, job in jobs]
        for done, future in enumerate(concurrent.futures.as_completed(futures), 1):
            row = future.result()
            rows.append(row)
            if row["part"] == "rest":
                print(f"[{done}/{len(jobs)}] rest, acceleration x{row['scale']:g}: Delta P_o max "
                      f"{row['delta_p_o_max_mm']:.2f} mm / {row['delta_p_o_max_deg']:.2f} deg (p95 "
                      f"{row['delta_p_o_p95_mm']:.2f} / {row['delta_p_o_p95_deg']:.2f}), true error last second "
                      f"{row['final_second_rms_mm']:.2f} mm RMS", flush=True)
            else:
                print(f"[{done}/{len(jobs)}] {row['scenario']}, acceleration x{row['scale']:g}: "
                      f"{'stable' if row['stable'] else 'unstable'} ({row['reason'][:100]})", flush=True)
    rows.sort(key=lambda r: (r["part"], r.get("scenario", ""), r["scale"]))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    from optiguide.resources import code_fingerprint

    args.out.write_text(json.dumps({"timing": args.timing, "code_fingerprint": code_fingerprint(), "rows": rows},
                                   indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
