#!/usr/bin/env python
"""Wall time of a 6 x 6 Exp. 1 stability sweep (k x deadband position) with 1 and with 2
local worker processes, measured in one run, and the parallel efficiency
T1 / (2 * T2) beside the single-run real-time factor. Each sweep writes into a fresh
directory under --out; the numbers go to JSON (default results/benchmark_sweep.json).

    scripts/benchmark_sweep.py [--gain 0.6:1.4:6] [--deadband-position 0:2.5mm:6]
"""

import optiguide  # noqa: F401  (first: one BLAS thread, see optiguide/__init__.py)
import argparse
import shutil
import time
from pathlib import Path

from optiguide.benchmarking import machine_info, median_of, write_json
from optiguide.experiments.sweep import records_for, run_sweep
from optiguide.experiments.sweep_grid import make_grid, parse_range
from optiguide.scenario import load_scenario

REPOSITORY = Path(__file__).resolve().parents[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default=str(REPOSITORY / "diagrams" / "experiment1.yaml"))
    parser.add_argument("--gain", default="0.6:1.4:6")
    parser.add_argument("--deadband-position", default="0:2.5mm:6")
    parser.add_argument("--workers", default="1,2", help="comma-separated worker counts to time")
    parser.add_argument("--out", default=str(REPOSITORY / "results" / "benchmark_sweep"))
    parser.add_argument("--json", default=str(REPOSITORY / "results" / "benchmark_sweep.json"))
    arguments = parser.parse_args()

    scenario = load_scenario(arguments.scenario)
    points = make_grid(parse_range(arguments.gain, "gain"),
                       parse_range(arguments.deadband_position, "deadband-position"),
                       [scenario.visual.deadband_angle], [scenario.camera.seed])
    out = Path(arguments.out)
    timings = {}
    for workers in (int(w) for w in arguments.workers.split(",")):
        directory = out / f"workers_{workers}"
        shutil.rmtree(directory, ignore_errors=True)
        start = time.perf_counter()
        summary = run_sweep(scenario, points, directory, workers=workers, progress=True,
                            scenario_source=arguments.scenario)
        wall = time.perf_counter() - start
        rows = records_for(points, summary["records"])
        ok = [row for row in rows if row["status"] == "ok"]
        timings[workers] = {
            "wall_time_s": wall,
            "runs": len(rows),
            "failed": len(rows) - len(ok),
            "stable": sum(row["stable"] for row in ok),
            "single_run_real_time_factor_median": median_of(ok, "real_time_factor"),
            "single_run_wall_time_s_median": median_of(ok, "wall_time_s"),
            "simulated_time_per_run_s": median_of(ok, "simulated_time_s"),
        }
        print(f"{workers} worker(s): {len(rows)} runs in {wall:.1f} s")
    result = {
        "scenario": scenario.name,
        "grid": {"gain": arguments.gain, "deadband_position": arguments.deadband_position, "points": len(points)},
        "machine": machine_info(),
        "timings": timings,
    }
    if 1 in timings and 2 in timings:
        result["parallel_efficiency_2_workers"] = timings[1]["wall_time_s"] / (2.0 * timings[2]["wall_time_s"])
        result["speedup_2_workers"] = timings[1]["wall_time_s"] / timings[2]["wall_time_s"]
        result["identical_records"] = _identical(out / "workers_1", out / "workers_2")
        print(f"parallel efficiency on 2 workers: {result['parallel_efficiency_2_workers']:.3f} "
              f"(speed-up {result['speedup_2_workers']:.2f}); single-run RTF "
              f"{timings[1]['single_run_real_time_factor_median']:.2f} (1 worker), "
              f"{timings[2]['single_run_real_time_factor_median']:.2f} (2 workers)")
    write_json(arguments.json, result)
    print(f"wrote {arguments.json}")
    return 0


def _identical(first: Path, second: Path) -> bool:
    import csv

    from optiguide.experiments.sweep_records import WALL_CLOCK_COLUMNS

    def load(directory):
        with open(directory / "results.csv", newline="") as handle:
            return {row["key"]: {k: v for k, v in row.items() if k not in WALL_CLOCK_COLUMNS}
                    for row in csv.DictReader(handle)}

    return load(first) == load(second)


if __name__ == "__main__":
    raise SystemExit(main())
