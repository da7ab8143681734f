"""Does the linear model's robot hold for the loop's own corrections?

The model of docs/loop_stability.md takes the EE's motion as the sum of its step
responses, E(t) = sum_j H(t - t_j) u_j, H identified one axis and one step at a time.
This runs the k_crit comparison (object at rest, noise off, deadband 0) at one gain from
the 2 mm / 1 deg start offset and from a tenth of it, and compares the EE's actual motion
(FK of the joints) with that sum, for H identified at the small-signal step (0.1 mm) and
at 1 mm. Writes a JSON of the residuals and a figure per run.

    .venv/bin/python scripts/loop_superposition.py [--gain 0.9] [--velocity-percent 25 50 100]
        [--out results/loop_superposition]
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import optiguide  # noqa: F401  (thread settings before numpy)
import numpy as np

SCALE = np.r_[[1e3] * 3, [math.degrees(1.0)] * 3]  # to mm and deg
AXES = ("x", "y", "z", "alpha", "beta", "gamma")


def main() -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from optiguide.analysis.gain_search import comparison_scenario, identification_steps
    from optiguide.analysis.loop_model import robot_step_responses, superposed_response
    from optiguide.experiments.closed_loop import run_closed_loop_with_signals
    from optiguide.kinematics import AMTEC_R7, forward_kinematics, pose_difference, pose_vector
    from optiguide.scenario import load_scenario

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--gain", type=float, default=0.9)
    parser.add_argument("--velocity-percent", type=float, nargs="+", default=[25.0, 50.0, 100.0])
    parser.add_argument("--offset-scales", type=float, nargs="+", default=[1.0, 0.1])
    parser.add_argument("--scenario", default="stationary_no_deadband")
    parser.add_argument("--out", default="results/loop_superposition")
    arguments = parser.parse_args()
    out = Path(arguments.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for percent in arguments.velocity_percent:
        base = load_scenario(arguments.scenario, [f"robot.velocity_percent={percent}",
                                                  f"robot.acceleration_percent={percent}"])
        configured = comparison_scenario(base, 1.0)
        sizes = (1e-4, 1e-3)
        responses = dict(zip(sizes, robot_step_responses(
            configured, [identification_steps(step) for step in sizes], duration=1.5)))
        for scale in arguments.offset_scales:
            scenario = comparison_scenario(base, arguments.gain, 16.0, offset_scale=scale)
            summary, signals = run_closed_loop_with_signals(scenario, progress=False, twin=False)
            times, correction = signals["time"], signals["correction"]
            poses = np.array([pose_vector(forward_kinematics(q, AMTEC_R7)) for q in signals["joints"]])
            first = int(np.flatnonzero(np.any(np.diff(correction, axis=0) != 0.0, axis=1))[0])
            moved = np.array([pose_difference(p, poses[first]) for p in poses])[first:]
            entry = {"velocity_percent": percent, "offset_scale": scale, "gain": arguments.gain,
                     "verdict": summary["stability"]["reason"], "stable": summary["stability"]["stable"],
                     "motion_rms": dict(zip(AXES, (np.sqrt(np.mean(moved ** 2, axis=0)) * SCALE).tolist()))}
            figure, axes = plt.subplots(3, 2, figsize=(12, 8), sharex=True)
            for j in range(6):
                axes[j % 3, j // 3].plot(times[first:], moved[:, j] * SCALE[j], label="EE (simulated)")
            for step, (tau, H) in responses.items():
                predicted = superposed_response(times, correction - correction[first], tau, H,
                                                scenario.controller.period)[first:]
                residual = moved - predicted
                entry[f"residual_rms_H_{step * 1e3:g}mm"] = dict(zip(
                    AXES, (np.sqrt(np.mean(residual ** 2, axis=0)) * SCALE).tolist()))
                entry[f"residual_fraction_H_{step * 1e3:g}mm"] = float(
                    np.linalg.norm(residual * SCALE) / np.linalg.norm(moved * SCALE))
                for j in range(6):
                    axes[j % 3, j // 3].plot(times[first:], predicted[:, j] * SCALE[j], "--",
                                             label=f"sum of step responses (H at {step * 1e3:g} mm)")
            for j in range(6):
                axes[j % 3, j // 3].set_ylabel(f"{AXES[j]} [{'mm' if j < 3 else 'deg'}]")
            axes[0, 0].legend(fontsize=8)
            figure.suptitle(f"Vel/Acc {percent:g} %, k = {arguments.gain:g}, start offset x{scale:g}: "
                            f"{summary['stability']['reason'][:90]}", fontsize=9)
            name = f"superposition_{percent:g}pct_offset{scale:g}.png"
            figure.savefig(out / name, dpi=80)
            plt.close(figure)
            entry["figure"] = name
            results.append(entry)
            print(f"Vel/Acc {percent:5.1f} %, offset x{scale:g}: EE motion RMS "
                  + " ".join(f"{v:.3f}" for v in entry["motion_rms"].values())
                  + " | residual / motion: "
                  + ", ".join(f"H at {s * 1e3:g} mm {entry[f'residual_fraction_H_{s * 1e3:g}mm']:.2f}"
                              for s in responses)
                  + f" | {entry['verdict'][:60]}", flush=True)
    (out / "superposition.json").write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {out / 'superposition.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
