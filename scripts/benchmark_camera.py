#!/usr/bin/env python
"""Cost of the stereo camera model per simulated second (the LeafSystem alone, default
disturbances, fixed poses), so the closed loop's real-time factor can be budgeted.
Writes JSON (default results/benchmark_camera.json)."""

import optiguide  # noqa: F401  (first: one BLAS thread, see optiguide/__init__.py)
import argparse
import itertools
import json

import numpy as np

from optiguide.benchmarking import machine_info, mean_call_microseconds, write_json
from optiguide.camera.cycle_processing import process_cycle
from optiguide.camera.light_model import accumulate_samples
from optiguide.experiments.camera_stationary import reference_camera, run_stationary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--duration", type=float, default=20.0, help="simulated time [s]")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default="results/benchmark_camera.json")
    arguments = parser.parse_args()
    config, X_BE, X_BO = reference_camera()
    run_stationary(0.2, config, X_BE, X_BO)  # untimed: compiles or loads the kernels
    seconds = [run_stationary(arguments.duration, config, X_BE, X_BO).wall_time / arguments.duration
               for _ in range(arguments.repeats)]
    # The pieces: one cycle's 100 A/D samples (one compiled call) and the cycle's
    # processing (background compensation, triangulation, pose).
    per_cycle = config.multiplexing.samples_per_cycle
    X_OE = np.repeat((np.linalg.inv(X_BO) @ X_BE)[None], per_cycle, 0)
    noise = np.zeros((per_cycle, 2, 3))
    cycles = itertools.count()

    def one_cycle_samples():
        sums, counts = np.zeros((2, 5, 3)), np.zeros(5)
        accumulate_samples(next(cycles) * per_cycle, X_OE, noise, config, sums, counts, np.zeros(5))
        return sums, counts

    samples_us = mean_call_microseconds(one_cycle_samples, 2000)
    sums, counts = one_cycle_samples()
    means = sums / counts[None, :, None]
    cycle_us = mean_call_microseconds(lambda: process_cycle(means, config), 2000)
    result = {
        "what": "StereoCameraSystem alone, default noise, fixed pose: each 100 ms cycle's 100 A/D "
                "samples (1 ms apart) evaluated at once, 0.5 ms after the cycle's end; the pieces: "
                "cycle_samples_us (the 100 samples, one compiled call) and process_cycle_us",
        "wall_seconds_per_simulated_second": seconds,
        "median_wall_seconds_per_simulated_second": float(np.median(seconds)),
        "microseconds_per_simulated_millisecond": float(np.median(seconds) * 1e3),
        "cycle_samples_us": samples_us,
        "process_cycle_us": cycle_us,
        "machine": machine_info(),
    }
    write_json(arguments.out, result)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
