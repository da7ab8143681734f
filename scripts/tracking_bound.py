#!/usr/bin/env python
"""What the arm allows a follower that starts late (issue 14, docs/tracking.md "What the
arm allows a follower that starts late"): for every move of the issue's tracking
scenarios, the lower bound on the EE's lag during the move's constant-speed stretch for
a follower that leaves rest a given delay after the slide (optiguide/analysis/
tracking_bound.py: the fastest motion the modules allow, the path's curvature term
included), for the arm with the scenario's resolution of the redundancy and for the
elbow alone (a bound for every resolution); the longest start delay that still meets
the issue's bounds; and, from closed-loop runs (camera seed 0), each controller's
constant-speed maximum per move read as the delay at which a time-optimal follower would
lag that much (its "equivalent start delay").

    .venv/bin/python scripts/tracking_bound.py [--out results/tracking_bound.json] [--no-runs] [--workers 2]

Writes the JSON, a figure beside it (``.png``) and prints a Markdown table. About 1 min
with the runs on two workers.
"""

from __future__ import annotations

import optiguide  # noqa: F401  (thread settings before numpy)
import argparse
import concurrent.futures
import json
import math
import time
from pathlib import Path

import numpy as np

from optiguide.benchmarking import machine_info

FULL_SPEED = ["visual.controller=feedforward", "visual.timing=per_diode",
              "robot.velocity_percent=100", "robot.acceleration_percent=100"]
# (label, scenario, overrides, the issue's constant-speed bounds [m]: 100 ms camera, colour)
SCENARIOS = (
    ("fast_long", "diagrams/fast_long.yaml", [], (0.010, 0.003)),
    ("fast_short", "diagrams/fast_short.yaml", [], (0.010, 0.003)),
    ("experiment1, Vel/Acc 100 %", "diagrams/experiment1.yaml", FULL_SPEED, (0.005, 0.003)),
)
CONTROLLERS = {
    "feedforward, 100 ms camera": [],
    "feedforward, colour camera": ["camera.multiplexing=colour"],
    "oracle (exact pose and velocity)": ["visual.feedforward.object_motion=oracle"],
}
DELAYS = np.arange(0.0, 0.2001, 0.005)


def _run(label: str, path: str, overrides: list[str], controller: str) -> dict:
    from optiguide.experiments.closed_loop import run_closed_loop_with_signals
    from optiguide.resources import resolve_scenario
    from optiguide.scenario import load_scenario

    scenario = load_scenario(resolve_scenario(path), overrides + CONTROLLERS[controller] + ["camera.seed=0"])
    _, signals = run_closed_loop_with_signals(scenario, progress=False, twin=False)
    error = np.linalg.norm(signals["error"][:, :3], axis=1)  # mm
    cruising = signals["motion_phase"] == "constant_speed"
    per_move = {}
    for move in sorted(set(signals["segment"][cruising].tolist())):
        rows = cruising & (signals["segment"] == move)
        per_move[move] = round(float(error[rows].max()), 2)
    return {"scenario": label, "controller": controller, "constant_speed_max_mm": per_move}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("results/tracking_bound.json"))
    parser.add_argument("--no-runs", action="store_true", help="the bounds only, no closed-loop runs")
    parser.add_argument("--workers", type=int, default=2)
    arguments = parser.parse_args()
    if arguments.workers < 1:
        parser.error("--workers must be >= 1")
    from optiguide.analysis.tracking_bound import move_bounds
    from optiguide.resources import resolve_scenario
    from optiguide.scenario import load_scenario

    started = time.perf_counter()
    runs = []
    pool = None if arguments.no_runs else concurrent.futures.ProcessPoolExecutor(max_workers=arguments.workers)
    futures = [] if pool is None else [pool.submit(_run, label, path, overrides, controller)
                                       for label, path, overrides, _ in SCENARIOS for controller in CONTROLLERS]
    scenarios = []
    for label, path, overrides, issue_bounds in SCENARIOS:
        scenario = load_scenario(resolve_scenario(path), overrides)
        moves = []
        # 101 postures along the path: with 51 the latest starts moved by up to 0.7 ms.
        for bound in move_bounds(scenario, DELAYS, samples=101):
            moves.append({
                "move": bound.label, "speed_mm_s": round(bound.speed * 1e3, 1),
                "acceleration_m_s2": bound.acceleration, "cruise_s": round(bound.cruise_duration, 3),
                "delay_ms": [round(d * 1e3, 1) for d in DELAYS],
                "lag_bound_arm_mm": [round(x * 1e3, 3) for x in bound.arm],
                "lag_bound_elbow_mm": [round(x * 1e3, 3) for x in bound.elbow],
                "latest_start_ms": {f"{lag * 1e3:g} mm": {"arm": round(bound.latest_start(lag) * 1e3, 1),
                                                          "elbow": round(bound.latest_start(lag, "elbow") * 1e3, 1)}
                                    for lag in issue_bounds},
                # A latest start or equivalent delay equal to this is "at least this".
                "longest_delay_searched_ms": round(bound.longest_delay_searched * 1e3, 1),
                "_bound": bound,
            })
            print(f"{label}, {bound.label}: bounds done ({time.perf_counter() - started:.0f} s)", flush=True)
        scenarios.append({"scenario": label, "issue_bounds_mm": [b * 1e3 for b in issue_bounds], "moves": moves})
    if pool is not None:
        for k, future in enumerate(concurrent.futures.as_completed(futures), 1):
            runs.append(future.result())
            print(f"[{k}/{len(futures)}] {runs[-1]['scenario']}, {runs[-1]['controller']}: "
                  f"{runs[-1]['constant_speed_max_mm']}", flush=True)
        pool.shutdown()
    for entry in scenarios:
        for move in entry["moves"]:
            bound = move.pop("_bound")
            move["runs"] = {}
            for run in runs:
                if run["scenario"] == entry["scenario"] and move["move"] in run["constant_speed_max_mm"]:
                    measured = run["constant_speed_max_mm"][move["move"]]
                    delay = bound.equivalent_delay(measured * 1e-3)
                    beats = math.isnan(delay)  # below the bound of an immediate start: the bound is wrong
                    move["runs"][run["controller"]] = {
                        "constant_speed_max_mm": measured,
                        "equivalent_start_delay_ms": None if beats else round(delay * 1e3, 1),
                        "beats_the_bound": beats,
                        # At the search's end: "at least".
                        "equivalent_delay_at_search_end": (not beats
                                                           and delay >= bound.longest_delay_searched - 1e-9)}
    result = {"machine": machine_info(), "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"),
              "wall_time_s": round(time.perf_counter() - started, 1), "scenarios": scenarios}
    arguments.out.parent.mkdir(parents=True, exist_ok=True)
    arguments.out.write_text(json.dumps(result, indent=2) + "\n")
    figure = arguments.out.with_suffix(".png")
    _plot(figure, scenarios)
    print(f"wrote {arguments.out} and {figure} ({result['wall_time_s']} s)\n")
    _print_table(scenarios)
    return 0


def _print_table(scenarios) -> None:
    controllers = list(CONTROLLERS)
    print("| scenario, move | speed | latest start for the issue's bounds, arm / elbow [ms] | "
          + " | ".join(f"{c}: max mm (equivalent delay ms)" for c in controllers) + " |")
    print("|---|---|---|" + "---|" * len(controllers))
    for entry in scenarios:
        for move in entry["moves"]:
            latest = "; ".join(f"{lag}: {v['arm']:g} / {v['elbow']:g}" for lag, v in move["latest_start_ms"].items())
            cells = []
            for controller in controllers:
                run = move["runs"].get(controller)
                if run is None:
                    cells.append("-")
                elif run["beats_the_bound"]:
                    cells.append(f"{run['constant_speed_max_mm']} (below the bound: the bound is wrong here)")
                else:
                    at_end = ">= " if run["equivalent_delay_at_search_end"] else ""
                    cells.append(f"{run['constant_speed_max_mm']} ({at_end}{run['equivalent_start_delay_ms']:g})")
            print(f"| {entry['scenario']}, {move['move']} | {move['speed_mm_s']:g} mm/s | {latest} | "
                  + " | ".join(cells) + " |")
    print("\n(a latest start equal to the move's longest delay searched, "
          + ", ".join(f"{m['move']} {m['longest_delay_searched_ms']:g} ms" for e in scenarios for m in e["moves"])
          + ": at least that)")


def _plot(path: Path, scenarios) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    markers = dict(zip(CONTROLLERS, ("o", "s", "^")))
    fig, axes = plt.subplots(1, len(scenarios), figsize=(5.2 * len(scenarios), 4.2), squeeze=False)
    for ax, entry in zip(axes[0], scenarios):
        for k, move in enumerate(entry["moves"]):
            colour = f"C{k}"
            ax.plot(move["delay_ms"], move["lag_bound_arm_mm"], color=colour,
                    label=f"{move['move']} ({move['speed_mm_s']:g} mm/s): arm")
            ax.plot(move["delay_ms"], move["lag_bound_elbow_mm"], color=colour, linestyle="--", linewidth=1,
                    label=f"{move['move']}: elbow alone")
            for controller, run in move["runs"].items():
                if run["beats_the_bound"]:
                    continue
                ax.plot(run["equivalent_start_delay_ms"], run["constant_speed_max_mm"], markers[controller],
                        color=colour, markerfacecolor="none")
        for bound in entry["issue_bounds_mm"]:
            ax.axhline(bound, color="grey", linestyle=":", linewidth=1)
        ax.set_title(entry["scenario"])
        ax.set_xlabel("follower's start delay after the slide [ms]")
        ax.set_ylabel("constant-speed lag, lower bound [mm]")
        ax.set_ylim(0.0, 30.0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    handles = [plt.Line2D([], [], linestyle="none", marker=m, color="k", markerfacecolor="none", label=c)
               for c, m in markers.items()]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8,
               title="closed loop, camera seed 0: measured max at its equivalent delay")
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
