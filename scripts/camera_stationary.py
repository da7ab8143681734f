#!/usr/bin/env python
"""The seed's Fig. 7.1-7.2 for the simulated camera: object and robot still, loop open,
the visual EE pose error P_e - P_e* (position in mm, orientation in degrees) over time,
with the seed's band (1 mm, 1.5 deg). Writes a PNG and a JSON summary."""

import optiguide  # noqa: F401  (first: one BLAS thread, see optiguide/__init__.py)
import argparse
import json
from pathlib import Path

import numpy as np

from optiguide.experiments.camera_stationary import reference_camera, run_stationary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--duration", type=float, default=60.0, help="simulated time [s]")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="results/camera_stationary", help="output directory")
    arguments = parser.parse_args()
    if arguments.duration < 0.1:
        raise SystemExit("camera_stationary: --duration must be at least one camera cycle (0.1 s)")
    config, X_BE, X_BO = reference_camera()
    run = run_stationary(arguments.duration, config, X_BE, X_BO, seed=arguments.seed)
    out = Path(arguments.out)
    out.mkdir(parents=True, exist_ok=True)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, (top, bottom) = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    for i, label in enumerate(["x", "y", "z"]):
        top.plot(run.times, run.errors[:, i], label=f"Δ{label}")
    for i, label in enumerate(["α", "β", "γ"]):
        bottom.plot(run.times, run.errors[:, 3 + i], label=f"Δ{label}")
    for axis, bound, unit in ((top, 1.0, "mm"), (bottom, 1.5, "deg")):
        axis.axhline(bound, color="k", linestyle=":", linewidth=1)
        axis.axhline(-bound, color="k", linestyle=":", linewidth=1, label="seed's band")
        axis.set_ylabel(f"ΔP_o [{unit}]")
        axis.legend(loc="upper right", ncol=4)
        axis.grid(alpha=0.3)
    top.set_title("Visual EE pose error, object and robot still, loop open (cf. seed Fig. 7.1-7.2)")
    bottom.set_xlabel("time [s]")
    figure.tight_layout()
    figure.savefig(out / "camera_stationary.png", dpi=110)

    summary = {
        "duration_s": arguments.duration,
        "seed": arguments.seed,
        "cycles": len(run.times),
        "invalid_cycles": int((~run.valid).sum()),
        "max_abs_error": dict(zip(["x_mm", "y_mm", "z_mm", "alpha_deg", "beta_deg", "gamma_deg"],
                                  np.abs(run.errors).max(axis=0).round(4).tolist())),
        "mean_error": dict(zip(["x_mm", "y_mm", "z_mm", "alpha_deg", "beta_deg", "gamma_deg"],
                               run.errors.mean(axis=0).round(4).tolist())),
        "seed_band": {"position_mm": 1.0, "orientation_deg": 1.5},
        "wall_time_s": run.wall_time,
    }
    (out / "camera_stationary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
