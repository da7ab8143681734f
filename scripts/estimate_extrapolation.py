"""Why the feed-forward controller holds the EE stiller at rest with per-slot updates
than with per-cycle ones (issue 14, docs/tracking.md "Each diode when its slot ends"):
the camera and the object-motion estimator alone, object and EE at rest, default
camera noise; every 10 ms control period from 2 s on, the estimate at the diodes'
centroid at its own time, and extrapolated at constant velocity to the instant the
predicted target asks for (t + lead_time, as ``feedforward_target`` does). RMS about
the mean (the static bias taken out), per camera seed and update timing.

    .venv/bin/python scripts/estimate_extrapolation.py [--seeds 0 1 2 3] [--out results/estimate_extrapolation.json]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import optiguide  # noqa: F401  (thread settings before numpy work)
from optiguide.benchmarking import machine_info, write_json


def _run(updates: str, seed: int, duration: float, lead_time: float) -> dict:
    from optiguide.experiments.camera_stationary import estimator_at_rest, reference_camera
    from optiguide.systems.object_motion import object_motion_from_vector

    config, X_BE, X_BO = reference_camera()
    X_OE = np.linalg.inv(X_BO) @ X_BE
    rest = estimator_at_rest(config, X_BE, X_BO, seed=seed, updates=updates, start_time=0.2)
    centroid = (config.p_EL @ X_OE[:3, :3].T + X_OE[:3, 3]).mean(axis=0)
    own, extrapolated = [], []
    for k in range(200, int(round(duration / 0.01))):
        t = k * 0.01
        rest.simulator.AdvanceTo(t)
        motion = object_motion_from_vector(rest.object_motion())
        at_own_time = motion.R @ centroid + motion.p
        own.append(at_own_time)
        extrapolated.append(at_own_time + motion.v * (t + lead_time - motion.time))

    def rms(points):
        points = np.asarray(points)
        return round(float(np.sqrt(np.mean(np.sum((points - points.mean(axis=0)) ** 2, axis=1)))) * 1e3, 3)

    return {"updates": updates, "camera_seed": seed, "own_time_rms_mm": rms(own),
            "extrapolated_rms_mm": rms(extrapolated)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    parser.add_argument("--duration", type=float, default=6.0, help="simulated time [s] (the first 2 s skipped)")
    parser.add_argument("--lead-time", type=float, default=0.02, help="visual.feedforward.lead_time [s]")
    parser.add_argument("--out", type=Path, default=Path("results/estimate_extrapolation.json"))
    args = parser.parse_args()
    if args.duration <= 2.0:
        parser.error("--duration must exceed the 2 s skipped")
    rows = []
    for seed in args.seeds:
        for updates in ("cycle", "slot"):
            row = _run(updates, seed, args.duration, args.lead_time)
            rows.append(row)
            print(f"camera seed {seed}, {updates} updates: estimate at its own time {row['own_time_rms_mm']} mm RMS, "
                  f"extrapolated to t + {args.lead_time} s {row['extrapolated_rms_mm']} mm RMS", flush=True)
    write_json(args.out, {"machine": machine_info(), "lead_time_s": args.lead_time, "runs": rows})
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
