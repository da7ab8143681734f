#!/usr/bin/env python
"""The feed-forward controller's chain, stage by stage, in a closed-loop run (issue 14,
docs/tracking.md "What decides the errors"): per control period between --start and
--end, along the slide's direction and relative to where each stage stood at --start
[mm, mm/s]: the slide (truth), the object-motion estimate (at its own time, the time of
its last accepted diode, and its velocity), the predicted target and its rate
(``FeedforwardTarget``, at t + lead_time), TG2's output, and the EE's error (true EE
relative to the true object against the set pose). Shows where a lag arises: in the
estimate, in the target's rate, or in TG2 and the modules behind it.

    .venv/bin/python scripts/trace_feedforward.py --scenario diagrams/experiment1.yaml --start 19.55 --end 20.0 \\
        --set visual.controller=feedforward --set visual.timing=per_diode \\
        --set robot.velocity_percent=100 --set robot.acceleration_percent=100

Prints one line per control period (``--every`` periods) and, with ``--out FILE``,
writes the rows as JSON.
"""

import optiguide  # noqa: F401  (first: one BLAS thread, see optiguide/__init__.py)
import argparse
import json
from pathlib import Path

import numpy as np

COLUMNS = ("t_s", "slide_mm", "slide_velocity_mm_s", "estimate_time_s", "estimate_mm", "estimate_velocity_mm_s",
           "target_mm", "target_rate_mm_s", "tg2_mm", "tg2_minus_slide_mm", "ee_error_mm")


def trace(scenario, start: float, end: float) -> list[dict]:
    """The rows of the table, one per control period in [start, end]."""
    from optiguide.control_diagram import build_control_diagram
    from optiguide.experiments.closed_loop import start_simulator
    from optiguide.kinematics import pose_difference, pose_vector

    if scenario.visual.controller != "feedforward":
        raise SystemExit("trace_feedforward: the scenario's visual.controller must be 'feedforward' "
                         "(add --set visual.controller=feedforward)")
    control = build_control_diagram(scenario, logging=False)
    simulator = start_simulator(control)
    context = simulator.get_mutable_context()
    systems, station = control.systems, control.station
    estimator, target, tg2 = (systems[name] for name in ("object_motion_estimator", "correction",
                                                           "trajectory_generator_2"))
    cell = station.cell
    direction = cell.X_BO_at_origin[:3, 0]
    period = scenario.controller.period
    station_system = station.diagram
    ee_port, object_port = (station_system.GetOutputPort(name) for name in ("robot.end_effector_pose",
                                                                            "slide.object_pose"))
    slide_ports = [station_system.GetOutputPort(name) for name in ("slide.position", "slide.velocity")]
    rows, origin = [], None
    for k in range(int(np.ceil(start / period - 1e-9)), int(np.floor(end / period + 1e-9)) + 1):
        t = k * period
        simulator.AdvanceTo(t)
        motion = estimator.GetOutputPort("object_motion").Eval(estimator.GetMyContextFromRoot(context))
        target_context = target.GetMyContextFromRoot(context)
        set_pose = target.GetOutputPort("correction_target").Eval(target_context)
        rate = target.GetOutputPort("correction_rate").Eval(target_context)
        tg2_out = tg2.get_output_port(0).Eval(tg2.GetMyContextFromRoot(context))
        station_context = station_system.GetMyContextFromRoot(context)
        X_BE = ee_port.Eval(station_context).GetAsMatrix4()
        X_BO = object_port.Eval(station_context).GetAsMatrix4()
        s, v = (float(port.Eval(station_context)[0]) for port in slide_ports)
        # The true EE relative to the true object against the set pose (the summary's
        # tracking error), its position part.
        error = pose_difference(pose_vector(np.linalg.inv(X_BO) @ X_BE), pose_vector(cell.X_OE_desired))[:3]
        here = {"slide": s, "estimate": float(direction @ motion[1:4]), "target": float(direction @ set_pose[:3]),
                "tg2": float(direction @ tg2_out[:3])}
        if origin is None:
            origin = dict(here)
        along = {key: (value - origin[key]) * 1e3 for key, value in here.items()}
        rows.append(dict(zip(COLUMNS, (
            round(t, 6), along["slide"], v * 1e3, float(motion[0]), along["estimate"],
            float(direction @ motion[13:16]) * 1e3, along["target"], float(direction @ rate[:3]) * 1e3,
            along["tg2"], along["tg2"] - along["slide"], float(np.linalg.norm(error)) * 1e3))))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", required=True)
    parser.add_argument("--start", type=float, required=True, help="first time printed [s]")
    parser.add_argument("--end", type=float, required=True, help="last time printed [s]")
    parser.add_argument("--every", type=int, default=1, help="print every N-th control period (default 1)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario overrides")
    parser.add_argument("--out", type=Path, default=None, help="also write the rows as JSON to this file")
    arguments = parser.parse_args()
    if not 0.0 <= arguments.start < arguments.end or arguments.every < 1:
        raise SystemExit("trace_feedforward: need 0 <= --start < --end and --every >= 1")
    from optiguide.scenario import load_scenario

    scenario = load_scenario(arguments.scenario, arguments.set)
    rows = trace(scenario, arguments.start, arguments.end)
    print("along the slide, relative to --start: slide | estimate (own time) | target, rate | TG2 | EE error")
    for row in rows[::arguments.every]:
        print(f"{row['t_s']:7.2f} slide {row['slide_mm']:7.2f} v {row['slide_velocity_mm_s']:5.0f} | "
              f"est@{row['estimate_time_s']:.3f} {row['estimate_mm']:7.2f} v {row['estimate_velocity_mm_s']:5.0f} | "
              f"target {row['target_mm']:7.2f} rate {row['target_rate_mm_s']:5.0f} | "
              f"TG2 {row['tg2_mm']:7.2f} ({row['tg2_minus_slide_mm']:+6.2f}) | EE error {row['ee_error_mm']:5.2f}")
    if arguments.out is not None:
        arguments.out.parent.mkdir(parents=True, exist_ok=True)
        arguments.out.write_text(json.dumps({"scenario": scenario.name, "overrides": arguments.set,
                                             "rows": rows}, indent=1) + "\n")
        print(f"wrote {arguments.out}")


if __name__ == "__main__":
    main()
