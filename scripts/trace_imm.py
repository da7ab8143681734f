#!/usr/bin/env python
"""The two-model estimator's state once per camera cycle in a closed-loop run: the
steady model's probability, each model's and the mixture's velocity along the slide's
direction (base y) and the slide's position (``visual.feedforward.noise_adaptation:
imm``; docs/tracking.md). Prints one line per cycle between --start and --end.

    .venv/bin/python scripts/trace_imm.py --scenario diagrams/experiment1.yaml --start 25.6 --end 27 \\
        --set visual.controller=feedforward --set visual.timing=per_diode \\
        --set robot.velocity_percent=100 --set robot.acceleration_percent=100
"""

import optiguide  # noqa: F401  (first: one BLAS thread, see optiguide/__init__.py)
import argparse


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", required=True)
    parser.add_argument("--start", type=float, required=True, help="first time printed [s]")
    parser.add_argument("--end", type=float, required=True, help="last time printed [s]")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario overrides")
    arguments = parser.parse_args()
    if not 0.0 <= arguments.start < arguments.end:
        raise SystemExit("trace_imm: need 0 <= --start < --end")
    from optiguide.control_diagram import build_control_diagram
    from optiguide.estimation_imm import ImmState
    from optiguide.experiments.closed_loop import start_simulator
    from optiguide.scenario import load_scenario

    scenario = load_scenario(arguments.scenario, [*arguments.set, "visual.feedforward.noise_adaptation=imm"])
    if scenario.visual.controller != "feedforward":
        raise SystemExit("trace_imm: the IMM is the feed-forward controller's (--set visual.controller=feedforward)")
    control = build_control_diagram(scenario)
    simulator = start_simulator(control)
    context = simulator.get_mutable_context()
    estimator = control.systems["object_motion_estimator"]
    station = control.station.diagram
    period = control.systems["stereo_camera"].config.multiplexing.cycle_duration
    simulator.AdvanceTo(arguments.start)
    while context.get_time() < arguments.end - 1e-9:
        simulator.AdvanceTo(context.get_time() + period)
        imm = ImmState.unpack(estimator.GetMyContextFromRoot(context).get_discrete_state(
            estimator._imm_state).get_value())
        mixture = imm.combined()
        slide = station.GetOutputPort("slide.position").Eval(station.GetMyContextFromRoot(context))[0]
        print(f"t {context.get_time():6.2f} s  steady {imm.probabilities[0]:.3f}  v_y steady "
              f"{imm.models[0].v[1] * 1e3:7.1f}, manoeuvre {imm.models[1].v[1] * 1e3:7.1f}, mixture "
              f"{mixture.v[1] * 1e3:7.1f} mm/s  slide {slide * 1e3:7.1f} mm")


if __name__ == "__main__":
    main()
