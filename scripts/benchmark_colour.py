#!/usr/bin/env python
"""What the colour camera costs against the time-multiplexed one, in one run, and where
the time goes.

Two closed-loop diagrams of the same scenario (default ``fast_long``, its whole
program), one with ``camera.multiplexing: colour`` and one with ``time``, no Meshcat,
no noise-free twin, advance in turns of ``--chunk`` simulated seconds, alternately,
each turn timed on its own (wall and process CPU time): both see the same load, so
their ratio is stable where the real-time factors of separate runs (this machine's
load varies them 2-3x) are not. Each repeat builds both afresh.

Then one profile per mode (cProfile, ``--profile-seconds`` simulated from the visual
loop's switch-on, after an unprofiled run up to it): the top entries by cumulative and
by own time. cProfile slows Python calls, so its times overstate Python against Drake's
C++; its call counts are exact.

Writes JSON (default results/benchmark_colour.json) and prints a summary."""

import optiguide  # noqa: F401  (first: one BLAS thread, see optiguide/__init__.py)
import argparse
import cProfile
import io
import os
import pstats
import time
from pathlib import Path

from optiguide.benchmarking import advance_in_turns, closed_loop_simulator, machine_info, median_of, write_json
from optiguide.scenario import load_scenario

REPOSITORY = Path(__file__).resolve().parents[1]
MODES = ("colour", "time")


def _top(stats: pstats.Stats, key: str, count: int) -> list[dict]:
    stats.sort_stats(key)
    rows = []
    for function in stats.fcn_list[:count]:
        calls, primitive, own, cumulative, _ = stats.stats[function]
        filename, line, name = function
        where = name if filename == "~" else f"{os.path.relpath(filename, REPOSITORY) if filename.startswith(str(REPOSITORY)) else Path(filename).name}:{line}({name})"
        rows.append({"function": where, "calls": calls, "own_s": round(own, 4), "cumulative_s": round(cumulative, 4)})
    return rows


def _profile(scenario, start: float, seconds: float, count: int) -> dict:
    simulator, control = closed_loop_simulator(scenario)
    simulator.AdvanceTo(start)
    profiler = cProfile.Profile()
    wall = time.perf_counter()
    profiler.enable()
    simulator.AdvanceTo(start + seconds)
    profiler.disable()
    wall = time.perf_counter() - wall
    stats = pstats.Stats(profiler, stream=io.StringIO())
    total = sum(own for _, _, own, _, _ in stats.stats.values())
    return {"from_s": start, "simulated_s": seconds, "wall_s_profiled": wall, "profiled_own_time_total_s": total,
            "by_cumulative": _top(stats, "cumulative", count), "by_own": _top(stats, "tottime", count)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scenario", default=str(REPOSITORY / "diagrams" / "fast_long.yaml"))
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="scenario overrides for both modes")
    parser.add_argument("--duration", type=float, default=None,
                        help="simulated time [s] (default: the slide program's whole length)")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--chunk", type=float, default=0.1, help="simulated seconds per turn")
    parser.add_argument("--profile-seconds", type=float, default=1.0,
                        help="simulated seconds profiled per mode (0: no profile)")
    parser.add_argument("--top", type=int, default=25, help="profile entries kept per ordering")
    parser.add_argument("--out", default="results/benchmark_colour.json")
    arguments = parser.parse_args()
    if arguments.repeats < 1 or not arguments.chunk > 0 or arguments.profile_seconds < 0:
        raise SystemExit("benchmark_colour: --repeats >= 1, --chunk > 0, --profile-seconds >= 0")
    scenarios = {mode: load_scenario(arguments.scenario, [*arguments.set, f"camera.multiplexing={mode}"])
                 for mode in MODES}
    # Untimed: compiles or loads the numba kernels of both modes, up to just after the
    # visual loop's switch-on (the estimator's kernels run only from TG1's arrival; a
    # first run after a checkout compiles them, seconds that would count as the run's).
    for scenario in scenarios.values():
        simulator, control = closed_loop_simulator(scenario)
        simulator.AdvanceTo(control.enable_time + 0.05)
    repeats = []
    for repeat in range(arguments.repeats):
        built = {mode: closed_loop_simulator(scenario) for mode, scenario in scenarios.items()}
        control = built["colour"][1]
        duration = arguments.duration if arguments.duration is not None else control.station.slide_trajectory.end_time
        times = advance_in_turns({mode: simulator for mode, (simulator, _) in built.items()}, duration,
                                 arguments.chunk)
        simulated, wall, cpu = times.simulated_s, times.wall_s, times.cpu_s
        r = {"simulated_s": simulated,
             **{f"{mode}_wall_s": wall[mode] for mode in MODES},
             **{f"{mode}_cpu_s": cpu[mode] for mode in MODES},
             **{f"{mode}_real_time_factor": simulated / wall[mode] for mode in MODES},
             "colour_over_time_wall": wall["colour"] / wall["time"],
             "colour_over_time_cpu": cpu["colour"] / cpu["time"]}
        repeats.append(r)
        print(f"repeat {repeat + 1}: {simulated:.1f} s simulated; real-time factors colour "
              f"{r['colour_real_time_factor']:.2f}, time {r['time_real_time_factor']:.2f}; colour/time wall "
              f"{r['colour_over_time_wall']:.3f}, CPU {r['colour_over_time_cpu']:.3f}")
        enable_time = control.enable_time
        del built, control
    profiles = {}
    if arguments.profile_seconds > 0:
        for mode, scenario in scenarios.items():
            profiles[mode] = _profile(scenario, enable_time, arguments.profile_seconds, arguments.top)
            print(f"profile {mode} ({arguments.profile_seconds} s from {enable_time:.2f} s, "
                  f"{profiles[mode]['wall_s_profiled']:.2f} s wall profiled), top by own time:")
            for row in profiles[mode]["by_own"][:12]:
                print(f"  {row['own_s']:8.3f} s own {row['cumulative_s']:8.3f} s cum {row['calls']:8d} calls  "
                      f"{row['function']}")

    result = {
        "what": "closed-loop diagrams of one scenario with the colour and the time-multiplexed camera, "
                "advanced alternately in turns (same load), no Meshcat, no noise-free twin; then a cProfile "
                "of each from the visual loop's switch-on",
        "scenario": scenarios["colour"].name,
        "overrides": arguments.set,
        "turn_s": arguments.chunk,
        "repeats": repeats,
        "median_colour_over_time_wall": median_of(repeats, "colour_over_time_wall"),
        "median_colour_over_time_cpu": median_of(repeats, "colour_over_time_cpu"),
        "median_real_time_factors": {mode: median_of(repeats, f"{mode}_real_time_factor") for mode in MODES},
        "profiles": profiles,
        "machine": machine_info(),
    }
    out = write_json(arguments.out, result)
    print(f"medians: colour/time wall {result['median_colour_over_time_wall']:.3f}, CPU "
          f"{result['median_colour_over_time_cpu']:.3f}; real-time factors colour "
          f"{result['median_real_time_factors']['colour']:.2f}, time {result['median_real_time_factors']['time']:.2f}; "
          f"wrote {out}")


if __name__ == "__main__":
    main()
