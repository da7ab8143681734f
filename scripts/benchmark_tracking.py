"""How fast each visual controller tracks the object (issue 14): for each path (the
slide programs of diagrams/fast_long.yaml and diagrams/fast_short.yaml, the modules at
the scenario's Vel/Acc, 100 %) and each controller, in one run of this script:

* the arm's kinematic limit along the path with each controller's IK
  (optiguide.tracking_limits, the slowest point; a slide faster than that cannot be
  followed by that controller; the IK's resolution of the redundancy moves it);
* the highest slide speed judged stable, bisected between ``--low`` and the kinematic
  limit with the stability verdict of docs/loop_stability.md §5 (the run's own data and
  its noise-free twin);
* the errors at 100, 200 and 400 mm/s where those are below the kinematic limit: the
  verdict and the max EE position error during constant-speed stretches and during the
  slide's accelerations (summary ``tracking_error.constant_speed`` / ``.accelerating``).

Controllers: ``seed`` (deadband, P gain, accumulating correction: SPEC §8; with the
path scenario's ``visual.timing``, per_diode, and the seed's IK), ``feedforward`` (issue 14: object-motion
estimator, predicted target, online TG2; the 100 ms time-multiplexed camera, each
diode taken when its slot ends), ``feedforward_cycle`` (the same with the diodes taken
when their cycle ends, ``visual.feedforward.updates: cycle``) and
``feedforward_colour`` (the same with ``camera.multiplexing: colour``; reported as not
available when the scenario refuses it) and ``feedforward_colour_ca`` (the colour
camera with the constant-acceleration model of the object, its acceleration fed
forward: ``visual.feedforward.motion_model: constant_acceleration``) and
``feedforward_imm`` (the 100 ms camera, per slot, with the two-model estimator,
``visual.feedforward.noise_adaptation: imm``). Writes
``results/benchmark_tracking.json`` and a Markdown table beside it.

    .venv/bin/python scripts/benchmark_tracking.py [--out results/benchmark_tracking.json]
        [--controllers seed feedforward feedforward_cycle feedforward_colour feedforward_colour_ca
                       feedforward_imm]
        [--paths fast_long fast_short]
        [--iterations 4] [--speeds 0.1 0.2 0.4] [--workers 1]
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import time
from pathlib import Path

import optiguide  # noqa: F401  (thread settings before numpy)
from optiguide.benchmarking import machine_info, write_json

# Each controller: the scenario overrides that make it (load_scenario's FIELD=VALUE).
CONTROLLER_SETTINGS = {
    # The seed's controller with the seed's IK, whatever the path scenario's resolution of
    # the redundancy (fast_short's feed-forward controller spends it on speed).
    "seed": ["visual.controller=seed", "controller.inverse_kinematics.redundancy=least_squares"],
    "feedforward": ["visual.controller=feedforward"],
    "feedforward_cycle": ["visual.controller=feedforward", "visual.feedforward.updates=cycle"],
    "feedforward_colour": ["visual.controller=feedforward", "camera.multiplexing=colour"],
    "feedforward_colour_ca": ["visual.controller=feedforward", "camera.multiplexing=colour",
                              "visual.feedforward.motion_model=constant_acceleration"],
    "feedforward_imm": ["visual.controller=feedforward", "visual.feedforward.noise_adaptation=imm"],
}
CONTROLLERS = tuple(CONTROLLER_SETTINGS)
PATHS = ("fast_long", "fast_short")


def _scenario(path: str, controller: str, speed: float):
    """The path's scenario with ``controller`` and both moves at ``speed`` [m/s]."""
    from optiguide.resources import resolve_scenario
    from optiguide.scenario import load_scenario

    moves = len(load_scenario(resolve_scenario(path)).slide.speeds)
    return load_scenario(resolve_scenario(path),
                         [*CONTROLLER_SETTINGS[controller], f"slide.speeds={[float(speed)] * moves}"])


def _run(path: str, controller: str, speed: float) -> dict:
    """One closed-loop run (and its noise-free twin): the verdict and the errors [mm]."""
    from optiguide.experiments.closed_loop import run_closed_loop
    from optiguide.scenario import ScenarioError

    try:
        scenario = _scenario(path, controller, speed)
    except (ScenarioError, ValueError) as error:
        return {"path": path, "controller": controller, "speed_mm_s": speed * 1e3, "available": False,
                "reason": str(error)}
    start = time.perf_counter()
    summary = run_closed_loop(scenario, progress=False)
    errors = summary["tracking_error"]

    def phase(name):
        stats = errors.get(name)
        return None if not stats else round(stats["max_position_mm"], 2)

    return {"path": path, "controller": controller, "speed_mm_s": round(speed * 1e3, 1), "available": True,
            "stable": bool(summary["stable"]), "reason": summary["stability"]["reason"],
            "constant_speed_max_mm": phase("constant_speed"), "accelerating_max_mm": phase("accelerating"),
            "loop_on_max_mm": round(errors["loop_on"]["max_position_mm"], 2),
            "final_second_rms_mm": round(errors["final_second"]["rms_position_mm"], 3),
            "wall_time_s": round(time.perf_counter() - start, 1)}


def _kinematic_limit(path: str, controller: str | None = None) -> dict:
    """The arm's limit along the path, with ``controller``'s IK (its resolution of the
    redundancy sets how fast the joints let the EE move; None: the path scenario's)."""
    from optiguide.resources import resolve_scenario
    from optiguide.scenario import load_scenario
    from optiguide.slide import program_waypoints
    from optiguide.tracking_limits import kinematic_speed_limit

    scenario = load_scenario(resolve_scenario(path), [] if controller is None else CONTROLLER_SETTINGS[controller])
    waypoints = program_waypoints(scenario.slide)[1]
    limit = kinematic_speed_limit(scenario, min(waypoints), max(waypoints), samples=21)
    return {"speed_mm_s": round(limit.minimum * 1e3, 1), "at_slide_mm": round(limit.minimum_at * 1e3, 1),
            "velocity_percent": scenario.robot.velocity_percent,
            "redundancy": scenario.controller.inverse_kinematics.redundancy,
            "acceleration_limit_min_m_s2": round(float(min(limit.acceleration_limits)), 3),
            "slide_acceleration_m_s2": scenario.slide.acceleration}


def _bisect(pool, path: str, controller: str, low: float, high: float, iterations: int, log) -> dict:
    """The highest stable speed in [low, high] [m/s], to (high - low) / 2^iterations."""
    runs = []

    def judge(speed):
        result = pool.submit(_run, path, controller, speed).result()
        runs.append(result)
        log(result)
        return result

    top = judge(high)
    if not top.get("available", True):
        return {"available": False, "reason": top["reason"], "runs": runs}
    if top["stable"]:
        return {"available": True, "highest_stable_mm_s": round(high * 1e3, 1), "bracket_mm_s": None,
                "note": "stable at the arm's kinematic limit", "runs": runs}
    bottom = judge(low)
    if not bottom["stable"]:
        return {"available": True, "highest_stable_mm_s": None, "bracket_mm_s": None,
                "note": f"unstable already at {low * 1e3:.0f} mm/s", "runs": runs}
    for _ in range(iterations):
        middle = 0.5 * (low + high)
        if judge(middle)["stable"]:
            low = middle
        else:
            high = middle
    return {"available": True, "highest_stable_mm_s": round(low * 1e3, 1),
            "bracket_mm_s": [round(low * 1e3, 1), round(high * 1e3, 1)], "note": "", "runs": runs}


def _markdown(report: dict) -> str:
    lines = ["| path | arm's limit mm/s | controller | highest stable mm/s | "
             + " | ".join(f"{v:.0f} mm/s: verdict, const / accel max mm" for v in report["speeds_mm_s"]) + " |",
             "|---|---|---|---|" + "---|" * len(report["speeds_mm_s"])]
    for path, entry in report["paths"].items():
        for controller, result in entry["controllers"].items():
            bisection = result["bisection"]
            limit = result.get("kinematic_limit", entry["kinematic_limit"])["speed_mm_s"]
            if not bisection["available"]:
                lines.append(f"| {path} | {limit} | {controller} | "
                             f"not available: {bisection['reason']} |" + " |" * len(report["speeds_mm_s"]))
                continue
            best = bisection["highest_stable_mm_s"]
            if best is not None:
                best = f"{best}" + (f" ({bisection['bracket_mm_s'][0]}-{bisection['bracket_mm_s'][1]})"
                                    if bisection["bracket_mm_s"] else f" ({bisection['note']})")
            else:  # what decided the slowest run
                slowest = min(bisection.get("runs", []), key=lambda run: run["speed_mm_s"], default={})
                reason = slowest.get("reason", "").split(";")[0].replace("|", "\\|")  # inside a table
                best = bisection["note"] + (f" ({reason})" if reason else "")
            cells = []
            for speed in report["speeds_mm_s"]:
                run = result["at_speeds"].get(f"{speed:.0f}")
                if run is None:
                    cells.append("above the arm's limit")
                else:
                    cells.append(f"{'stable' if run['stable'] else 'unstable'}, "
                                 f"{run['constant_speed_max_mm']} / {run['accelerating_max_mm']}")
            lines.append(f"| {path} | {limit} | {controller} | {best} | "
                         + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="results/benchmark_tracking.json")
    parser.add_argument("--controllers", nargs="+", default=list(CONTROLLERS), choices=CONTROLLERS)
    parser.add_argument("--paths", nargs="+", default=list(PATHS), choices=PATHS)
    parser.add_argument("--iterations", type=int, default=4, help="bisection steps after the two ends")
    parser.add_argument("--low", type=float, default=0.025, help="lowest slide speed tried [m/s]")
    parser.add_argument("--speeds", type=float, nargs="+", default=[0.1, 0.2, 0.4],
                        help="slide speeds [m/s] at which the errors are reported")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--table-only", action="store_true",
                        help="only (re)write the Markdown table from the JSON at --out")
    args = parser.parse_args()
    if args.table_only:
        out = Path(args.out)
        out.with_suffix(".md").write_text(_markdown(json.loads(out.read_text())))
        print(out.with_suffix(".md").read_text())
        return
    if args.iterations < 0 or args.workers < 1 or args.low <= 0.0:
        parser.error("--iterations >= 0, --workers >= 1 and --low > 0 are required")
    out = Path(args.out)
    started = time.perf_counter()
    report = {"machine": machine_info(),
              "speeds_mm_s": [round(v * 1e3, 1) for v in args.speeds], "iterations": args.iterations,
              "paths": {}}
    count = [0]

    def log(result):
        count[0] += 1
        verdict = ("not available" if not result.get("available", True)
                   else ("stable" if result["stable"] else "unstable"))
        print(f"[{count[0]:3d}, {time.perf_counter() - started:6.0f} s] {result['path']} {result['controller']} "
              f"{result['speed_mm_s']:.0f} mm/s: {verdict}"
              + (f", constant-speed max {result['constant_speed_max_mm']} mm" if result.get("available", True)
                 else ""), flush=True)

    with concurrent.futures.ProcessPoolExecutor(max_workers=args.workers) as pool:
        for path in args.paths:
            entry = {"kinematic_limit": _kinematic_limit(path), "controllers": {}}
            report["paths"][path] = entry
            for controller in args.controllers:
                limit = _kinematic_limit(path, controller)
                high = limit["speed_mm_s"] / 1e3
                bisection = _bisect(pool, path, controller, args.low, high, args.iterations, log)
                at_speeds = {}
                if bisection["available"]:
                    feasible = [v for v in args.speeds if v <= high + 1e-9]
                    futures = {v: pool.submit(_run, path, controller, v) for v in feasible}
                    for v, future in futures.items():
                        at_speeds[f"{v * 1e3:.0f}"] = future.result()
                        log(at_speeds[f"{v * 1e3:.0f}"])
                entry["controllers"][controller] = {"kinematic_limit": limit, "bisection": bisection,
                                                    "at_speeds": at_speeds}
                write_json(out, report)  # nothing lost if stopped
    report["wall_time_s"] = round(time.perf_counter() - started, 1)
    write_json(out, report)
    table = _markdown(report)
    out.with_suffix(".md").write_text(table)
    print(table)
    print(f"wrote {out} and {out.with_suffix('.md')} in {report['wall_time_s']:.0f} s")


if __name__ == "__main__":
    main()
