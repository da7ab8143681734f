"""Both visual controllers on one scenario, in the manner of the seed's Fig. 7.6 (issue
14): the object along the slide and the EE's position error relative to it, over time,
for the seed's controller (deadband, P gain, accumulating correction), the feed-forward
one (object-motion estimator, predicted target, online TG2) with the 100 ms camera, and
the feed-forward one with the colour camera; the same scenario, camera noise and seed
otherwise. Writes the PNG and a JSON of the numbers.

    .venv/bin/python scripts/plot_tracking_comparison.py [--scenario fast_short]
        [--out docs/figures/tracking_fast_short.png]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

import optiguide  # noqa: F401  (thread settings before numpy work)


def _run(scenario, controller: str, multiplexing: str) -> tuple[dict, dict]:
    from optiguide.experiments.closed_loop import run_closed_loop_with_signals

    controller_config = scenario.controller
    if controller == "seed":  # the seed's controller with the seed's IK (fast_short's spends the redundancy)
        controller_config = dataclasses.replace(controller_config, inverse_kinematics=dataclasses.replace(
            controller_config.inverse_kinematics, redundancy="least_squares"))
    scenario = dataclasses.replace(scenario, visual=dataclasses.replace(scenario.visual, controller=controller),
                                   camera=dataclasses.replace(scenario.camera, multiplexing=multiplexing),
                                   controller=controller_config).validate()
    return run_closed_loop_with_signals(scenario, progress=False)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="fast_short")
    parser.add_argument("--out", default="docs/figures/tracking_fast_short.png")
    args = parser.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from optiguide.resources import resolve_scenario
    from optiguide.scenario import load_scenario

    scenario = load_scenario(resolve_scenario(args.scenario))
    numbers = {"scenario": scenario.name, "controllers": {}}
    figure, axes = plt.subplots(3, 1, figsize=(10, 10), sharex=True)
    for controller, multiplexing, colour in (("seed", "time", "tab:red"), ("feedforward", "time", "tab:blue"),
                                             ("feedforward", "colour", "tab:green")):
        print(f"running {scenario.name}: {controller} controller, {multiplexing} camera ...", flush=True)
        summary, signals = _run(scenario, controller, multiplexing)
        name = controller if multiplexing == "time" else f"{controller}, colour camera"
        t = signals["time"]
        position_error = np.linalg.norm(signals["error"][:, :3], axis=1)
        label = f"{name}: {summary['stability']['verdict']}"
        if controller == "seed":
            axes[0].plot(t, signals["slide"] * 1e3, color="k", linewidth=2, label="object (true slide)")
        axes[0].plot(t, signals["object_estimate_along"] * 1e3, "--", color=colour,
                     label=f"object, visually determined ({name})")
        axes[1].plot(t, signals["error"][:, 0], color=colour, label=label)
        axes[2].plot(t, position_error, color=colour, label=label)
        errors = summary["tracking_error"]
        numbers["controllers"][name] = {
            "verdict": summary["stability"]["verdict"], "reason": summary["stability"]["reason"],
            "loop_on_max_mm": errors["loop_on"]["max_position_mm"],
            "constant_speed_max_mm": (errors["constant_speed"] or {}).get("max_position_mm"),
            "accelerating_max_mm": (errors["accelerating"] or {}).get("max_position_mm"),
        }
    axes[0].set_ylabel("object along slide [mm]")
    axes[0].set_title(f"{scenario.name}: {scenario.description} (cf. seed Fig. 7.6)", fontsize=10)
    axes[1].set_ylabel("EE error along the slide [mm]")
    axes[2].set_ylabel("|EE position error| [mm]")
    axes[2].set_yscale("symlog", linthresh=10.0)
    axes[2].set_xlabel("time [s]")
    for axis in axes:
        axis.grid(alpha=0.3)
        axis.legend(loc="best", fontsize=8)
    figure.tight_layout()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=100)
    out.with_suffix(".json").write_text(json.dumps(numbers, indent=2) + "\n")
    print(json.dumps(numbers, indent=2))
    print(f"wrote {out} and {out.with_suffix('.json')}")


if __name__ == "__main__":
    main()
