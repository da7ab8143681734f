"""The ``optiguide`` command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _simulate(arguments) -> int:
    from optiguide.experiments.kinematic_preview import run_kinematic_preview
    from optiguide.scenario import load_scenario

    scenario = load_scenario(arguments.scenario, arguments.set)
    print(
        "Note: the closed-loop diagram is not built yet; this runs the kinematic preview "
        "(TG -> IK -> FK, Fig. 5.12) of the scenario's EE path, and the IK's joint commands "
        "through the simulated cell, open loop."
    )
    summary = run_kinematic_preview(scenario, Path(arguments.out), progress=not arguments.quiet)
    errors = summary["errors"]
    print(f"\n{summary['scenario']}: {summary['mode']}")
    print(f"  simulated {summary['simulated_time_s']:.2f} s in {summary['wall_time_s']:.2f} s "
          f"(real-time factor {summary['real_time_factor']:.1f})")
    print(f"  IK: converged on {summary['ik_converged_fraction'] * 100:.2f} % of "
          f"{summary['steps']} cycles, max {summary['ik_max_iterations']} iterations, "
          f"median {summary['ik_solve_time_us']['median']:.1f} us per cycle")
    print(f"  {'segment':8s} {'max mm':>10s} {'rms mm':>10s} {'max deg':>10s} {'rms deg':>10s}")
    for label, stats in errors.items():
        print(f"  {label:8s} {stats['max_position_mm']:10.4f} {stats['rms_position_mm']:10.4f} "
              f"{stats['max_orientation_deg']:10.5f} {stats['rms_orientation_deg']:10.5f}")
    if "plant" in summary:
        plant = summary["plant"]
        print(f"  simulated cell (open loop, real-time factor {plant['real_time_factor']:.1f}): "
              f"true EE max error {plant['errors']['all']['max_position_mm']:.2f} mm, "
              f"{plant['errors']['all']['max_orientation_deg']:.3f} deg")
    print(f"  wrote {', '.join(summary['files'])} to {arguments.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="optiguide", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    simulate = commands.add_parser(
        "simulate", help="run a scenario headless and write plots, signals and a summary"
    )
    simulate.add_argument("--scenario", required=True, help="scenario YAML file (diagrams/*.yaml)")
    simulate.add_argument("--out", required=True, help="output directory")
    simulate.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE",
        help="override a scenario field, e.g. --set slide.dwell=1.0 (repeatable)",
    )
    simulate.add_argument("--quiet", action="store_true", help="no progress bar")
    simulate.set_defaults(handler=_simulate)
    return parser


def main(argv: list[str] | None = None) -> int:
    from optiguide.scenario import ScenarioError

    arguments = build_parser().parse_args(argv)
    try:
        return arguments.handler(arguments)
    except ScenarioError as error:
        print(f"optiguide: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
