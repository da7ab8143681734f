#!/usr/bin/env python
"""Cost of the stereo camera model per simulated second (the LeafSystem alone, default
disturbances, fixed poses), so the closed loop's real-time factor can be budgeted.
Writes JSON (default results/benchmark_camera.json)."""

import optiguide  # noqa: F401  (first: one BLAS thread, see optiguide/__init__.py)
import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from optiguide.camera.stereo_camera import accumulate_samples, process_cycle
from optiguide.experiments.camera_stationary import reference_camera_config, run_stationary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--duration", type=float, default=20.0, help="simulated time [s]")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default="results/benchmark_camera.json")
    arguments = parser.parse_args()
    config, X_BE, X_BO = reference_camera_config()
    run_stationary(0.2, config, X_BE, X_BO)  # untimed: compiles or loads the kernels
    seconds = [run_stationary(arguments.duration, config, X_BE, X_BO).wall_time / arguments.duration
               for _ in range(arguments.repeats)]
    # The pieces: one cycle's 100 A/D samples (one compiled call) and the cycle's
    # processing (background compensation, triangulation, pose).
    per_cycle = config.multiplexing.samples_per_cycle
    X_OE = np.repeat((np.linalg.inv(X_BO) @ X_BE)[None], per_cycle, 0)
    noise = np.zeros((per_cycle, 2, 3))
    n = 2000
    start = time.perf_counter()
    for k in range(n):
        sums, counts = np.zeros((2, 5, 3)), np.zeros(5)
        accumulate_samples(k * per_cycle, X_OE, noise, config, sums, counts, np.zeros(5))
    samples_us = (time.perf_counter() - start) / n * 1e6
    means = sums / counts[None, :, None]
    start = time.perf_counter()
    for _ in range(2000):
        process_cycle(means, config)
    cycle_us = (time.perf_counter() - start) / 2000 * 1e6
    result = {
        "what": "StereoCameraSystem alone, default noise, fixed pose: each 100 ms cycle's 100 A/D "
                "samples (1 ms apart) evaluated at once, 0.5 ms after the cycle's end; the pieces: "
                "cycle_samples_us (the 100 samples, one compiled call) and process_cycle_us",
        "wall_seconds_per_simulated_second": seconds,
        "median_wall_seconds_per_simulated_second": float(np.median(seconds)),
        "microseconds_per_simulated_millisecond": float(np.median(seconds) * 1e3),
        "cycle_samples_us": samples_us,
        "process_cycle_us": cycle_us,
        "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count()},
    }
    out = Path(arguments.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
