"""The ``optiguide`` command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from optiguide.errors import ConfigurationError, OptiGuideError
from optiguide.servers import is_loopback, make_meshcat

_SET_HELP = "override a scenario field, e.g. --set slide.dwell=1.0 (repeatable)"
_HOST_HELP = ("address to serve Meshcat on (default: localhost, this machine only; 0.0.0.0: every "
              "interface, reachable from the network without authentication)")


def _network_note(what: str, host: str | None) -> None:
    if not is_loopback(host):
        print(f"optiguide: note: {what} listens on {host}: reachable from the network, without "
              f"authentication", file=sys.stderr)


def _simulate(arguments) -> int:
    from optiguide.experiments.closed_loop import run_closed_loop
    from optiguide.scenario import load_scenario

    scenario = load_scenario(arguments.scenario, arguments.set)
    meshcat = None
    if not arguments.no_replay:
        _network_note("Meshcat", arguments.host)
        meshcat = make_meshcat(arguments.host)
        print(f"Meshcat (live while the run lasts): {meshcat.web_url()}")
    summary = run_closed_loop(scenario, Path(arguments.out), meshcat=meshcat,
                              progress=not arguments.quiet)
    error = summary["tracking_error"]
    print(f"\n{summary['scenario']}: closed loop ({summary['visual_timing']} timing), "
          f"{summary['stability']['reason']}")
    print(f"  simulated {summary['simulated_time_s']:.2f} s in {summary['wall_time_s']:.2f} s "
          f"(real-time factor {summary['real_time_factor']:.2f})")
    # The colour camera's frames are its 1 ms A/D samples (dark ones and TG1's approach
    # among the invalid), the time-multiplexed camera's its 100 ms cycles.
    frames = "camera samples" if summary.get("camera_multiplexing") == "colour" else "camera cycles"
    without = "without a pose, the dark intervals included" if frames == "camera samples" else "invalid"
    print(f"  {frames} {summary['camera_cycles']} ({without} {summary['invalid_camera_cycles']}), "
          f"corrections applied {summary['corrections_applied']}, IK max iterations "
          f"{summary['ik_max_iterations']}, not converged {summary['ik_not_converged_cycles']} "
          f"({summary.get('ik_step_limited_cycles', 0)} of them with the step cut to the modules' Vel%)")
    print(f"  {'tracking error':14s} {'max mm':>9s} {'rms mm':>9s} {'max deg':>9s} {'rms deg':>9s}")
    rows = {"loop on": error["loop_on"], **error["per_segment"], "constant speed": error.get("constant_speed"),
            "accelerating": error.get("accelerating"), "at rest": error.get("at_rest"),
            "last second": error["final_second"]}
    for label, stats in rows.items():
        if stats is None:
            continue
        print(f"  {label:14s} {stats['max_position_mm']:9.3f} {stats['rms_position_mm']:9.3f} "
              f"{stats['max_angle_deg']:9.3f} {stats['rms_angle_deg']:9.3f}")
    print(f"  wrote {', '.join(summary['files'])} to {arguments.out}")
    if arguments.meshcat and meshcat is not None:
        try:
            input(f"Meshcat is live at {meshcat.web_url()} (the replay is loaded); press Enter to quit. ")
        except EOFError:  # no terminal on stdin (found in review: a traceback after the run)
            print("\nstandard input is closed: Meshcat stops (the replay.html of --out keeps the run)")
    return 0


def _preview(arguments) -> int:
    from optiguide.experiments.kinematic_preview import run_kinematic_preview
    from optiguide.scenario import load_scenario

    scenario = load_scenario(arguments.scenario, arguments.set)
    if not arguments.no_replay:
        _network_note("Meshcat", arguments.host)
    summary = run_kinematic_preview(scenario, Path(arguments.out), progress=not arguments.quiet,
                                    host=arguments.host, replay=not arguments.no_replay)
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


def _experiments(arguments) -> int:
    from optiguide.experiments.seed_experiments import run_seed_experiments

    try:
        results = run_seed_experiments(Path(arguments.out), arguments.only or None,
                                       progress=not arguments.quiet, timings=tuple(arguments.timings),
                                       seeds=arguments.seeds, workers=arguments.workers,
                                       overrides=tuple(arguments.set))
    except KeyboardInterrupt:
        from optiguide.experiments.seed_experiments import RUNS_FILE

        print(f"\nexperiments: interrupted; the runs finished so far are kept in "
              f"{Path(arguments.out) / RUNS_FILE}: the same command runs only what is missing", file=sys.stderr)
        return 130
    from optiguide.experiments.seed_experiments import PER_SEED_HEADING

    path = Path(arguments.out) / "report.md"
    text = path.read_text()
    print(text.split(PER_SEED_HEADING)[0].rstrip())
    if PER_SEED_HEADING in text:
        print(f"\nWhat decided each verdict, per scenario, timing and camera seed: {path}")
    return 0 if results else 1


def _render_diagrams(arguments) -> int:
    from optiguide.diagram_files import render_diagrams

    render_diagrams(arguments.scenario, Path(arguments.out))
    return 0


def _calibrate(arguments) -> int:
    from optiguide.experiments.calibration_run import default_designs, run_calibration

    intrinsic, _, _ = default_designs(arguments.noise, arguments.fit_k2, arguments.cycles_per_point,
                                      arguments.trajectory_cycles_per_point)
    summary = run_calibration(arguments.scenario, arguments.out, noise=arguments.noise,
                              seed=arguments.seed, repeats=arguments.repeats,
                              intrinsic_design=intrinsic, fit_k2=arguments.fit_k2,
                              settling_time=arguments.settling_time, plan=not arguments.no_plan,
                              progress=not arguments.quiet)
    verdict = "all criteria pass" if summary["targets"]["all_pass"] else "some criteria fail"
    print(f"wrote calibration.json and report.md to {arguments.out} ({verdict})")
    return 0


def _sweep(arguments) -> int:
    from optiguide.experiments.sweep import records_for, run_sweep
    from optiguide.experiments.sweep_grid import make_grid, parse_range
    from optiguide.experiments.sweep_map import write_maps, write_report
    from optiguide.scenario import load_scenario

    scenario = load_scenario(arguments.scenario, arguments.set)
    try:
        gains = parse_range(arguments.gain, "gain") if arguments.gain else [scenario.visual.gain]
        positions = (parse_range(arguments.deadband_position, "deadband-position")
                     if arguments.deadband_position else [scenario.visual.deadband_position])
        angles = (parse_range(arguments.deadband_angle, "deadband-angle")
                  if arguments.deadband_angle else [scenario.visual.deadband_angle])
        seeds = [scenario.camera.seed + i for i in range(arguments.seeds)]
        _check_grid(scenario, gains, positions, angles)
        points = make_grid(gains, positions, angles, seeds)
        out = Path(arguments.out)
        summary = run_sweep(scenario, points, out, workers=arguments.workers,
                            scheduler=arguments.scheduler, progress=not arguments.quiet,
                            scenario_source=str(arguments.scenario), overrides=tuple(arguments.set))
    except KeyboardInterrupt:
        return 130
    rows = records_for(points, summary["records"])
    if not rows:
        # Every run was lost (the message above says how): no map or report to draw.
        print(f"sweep: no run of the grid is recorded in {out}; nothing to map", file=sys.stderr)
        return 1
    from optiguide.experiments.sweep_map import analytic_boundary, verdict_counts

    if not arguments.quiet:  # 10-20 s (found in review: without a word after the bar)
        print("sweep: the loop model's boundary (the robot's step responses, per deadband) ...", flush=True)
    boundary = analytic_boundary(scenario, positions, angles)
    maps = write_maps(rows, out, boundary)
    report = write_report(rows, out, summary, maps, f"{scenario.name} ({arguments.scenario})", boundary)
    print(f"sweep: {len(rows)} runs ({summary['ran']} run now, {summary['skipped']} recorded before): "
          f"{verdict_counts(rows)}; {summary['wall_time_s']:.1f} s")
    print(f"  wrote results.csv, {', '.join(maps)} and {report.name} to {out}")
    return 1 if summary["lost"] else 0


def _check_grid(scenario, gains, positions, angles) -> None:
    """Every grid value is one the scenario accepts (k > 0, deadbands >= 0), before any run;
    and the scenario's controller uses them."""
    import dataclasses

    from optiguide.scenario import ScenarioError

    if scenario.visual.controller != "seed":
        # (found in review: a feed-forward sweep ran the same run at every grid point)
        raise ScenarioError(f"the sweep varies the seed controller's gain and deadband; this scenario's "
                            f"visual.controller is {scenario.visual.controller!r}, which has neither: "
                            f"add --set visual.controller=seed, or compare feed-forward settings with "
                            f"scripts/benchmark_tracking.py")

    for option, field, values in (("--gain", "gain", gains), ("--deadband-position", "deadband_position", positions),
                                  ("--deadband-angle", "deadband_angle", angles)):
        for value in values:
            try:
                dataclasses.replace(scenario, visual=dataclasses.replace(scenario.visual, **{field: value})).validate()
            except ScenarioError as error:
                raise ScenarioError(f"{option} value {value:g}: {error}") from None


def _hil(arguments) -> int:
    from optiguide.experiments.hil_run import print_report, run_hil
    from optiguide.powercube.emulator import Fault
    from optiguide.robot_blocks import PowerCubeCan
    from optiguide.scenario import load_scenario

    overrides = list(arguments.set)
    if arguments.interface is not None:
        overrides.append(f"robot.can.interface={arguments.interface}")
    if arguments.channel is not None:
        overrides.append(f"robot.can.channel={arguments.channel}")
    if arguments.bitrate is not None:
        overrides.append(f"robot.can.bit_rate={arguments.bitrate}")
    if arguments.strict:
        overrides.append("robot.can.strict_deadlines=true")
    scenario = load_scenario(arguments.scenario, overrides, robot_block=PowerCubeCan)
    faults = [Fault.parse(text) for text in arguments.fault]
    modules = scenario.robot.can.module_ids
    for fault in faults:  # before the start-up (found in review: refused only after it, exit 1)
        if fault.module is not None and fault.module not in modules:
            raise _UsageError(f"--fault {fault.describe()}: no module {fault.module} on this bus "
                              f"(robot.can.module_ids: {list(modules)})")
    report = run_hil(scenario, Path(arguments.out), realtime=not arguments.stepped, faults=faults,
                     log_frames=arguments.log_frames, progress=not arguments.quiet,
                     end_time=arguments.duration, announce=not arguments.stepped)
    print_report(report)
    print(f"  wrote hil_report.json{' and the frame log ' + str(arguments.log_frames) if arguments.log_frames else ''}"
          f" to {arguments.out}")
    return {"completed": 0, "halted": 3, "refused": 4, "interrupted": 130}.get(report["outcome"], 1)


def _console(arguments) -> int:
    from optiguide.experiments.console_run import SIMULATED, check_operator_host, run_console
    from optiguide.robot_blocks import PowerCubeCan, SimulatedPowerCubes
    from optiguide.scenario import load_scenario

    # Before the scenario, any bus or Meshcat; run_console prints the warning.
    check_operator_host(arguments.host, arguments.interface, arguments.allow_remote_operator,
                        warn=lambda message: None)
    on_can = arguments.interface != SIMULATED
    overrides = list(arguments.set)
    if arguments.channel is not None:
        if not on_can:
            raise _UsageError("console --channel goes with --interface (the modules over CAN)")
        overrides.append(f"robot.can.channel={arguments.channel}")
    # The console runs on the robot block --interface names: the modules over CAN, or
    # the simulated cell (a scenario written for the bus keeps its Vel%/Acc% there).
    scenario = load_scenario(arguments.scenario, overrides,
                             robot_block=PowerCubeCan if on_can else SimulatedPowerCubes)
    return run_console(scenario, Path(arguments.out), duration=arguments.duration,
                       realtime_rate=arguments.realtime_rate, interface=arguments.interface,
                       host=arguments.host, allow_remote_operator=arguments.allow_remote_operator)


SCENARIO_HELP = ("a scenario YAML file, or the name of a packaged one (experiment1, stationary, ...: "
                 "the seed's diagrams/*.yaml)")


class _Parser(argparse.ArgumentParser):
    """argparse with its usage errors on one line (the usage is one --help away)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _count(text: str, least: int = 1) -> int:
    """An argparse type: an integer >= 1 (``least``)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < least:
        raise argparse.ArgumentTypeError(f"must be >= {least}, got {value}")
    return value


def _seed(text: str) -> int:
    """An argparse type: a noise seed, an integer >= 0 (found in review: -1 ended in a
    traceback from numpy)."""
    return _count(text, least=0)


def _positive(text: str) -> float:
    """An argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (0.0 < value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def _writable_directory(out: str) -> None:
    """Creates ``out`` and checks a file can be written there, before any long run: an
    unwritable --out must not surface as a traceback after the simulation."""
    import tempfile

    try:
        Path(out).mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as error:
        raise _UsageError(f"--out {out}: cannot write there ({error.strerror or error})") from None


class _UsageError(ConfigurationError):
    """Bad input found by the command line itself."""


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="optiguide", description="OptiGuide: the optically guided robot control of the seed as "
                                                   "one Drake diagram; simulate, sweep, hil, console and more "
                                                   "(README.md)")
    commands = parser.add_subparsers(dest="command", required=True)
    simulate = commands.add_parser(
        "simulate", help="run a scenario headless and write plots, signals and a summary"
    )
    simulate.add_argument("--scenario", required=True, help=SCENARIO_HELP)
    simulate.add_argument("--out", required=True, help="output directory")
    simulate.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE", help=_SET_HELP,
    )
    simulate.add_argument("--quiet", action="store_true", help="no progress bar")
    simulate.add_argument("--no-replay", action="store_true", help="no Meshcat, no replay.html")
    simulate.add_argument("--meshcat", action="store_true",
                          help="keep the live Meshcat server up after the run (until Enter)")
    simulate.add_argument("--host", default=None, metavar="ADDRESS",
                          help=_HOST_HELP)
    simulate.set_defaults(handler=_simulate)
    preview = commands.add_parser(
        "preview", help="open loop: the scenario's EE path through IK -> FK and the simulated cell"
    )
    preview.add_argument("--scenario", required=True, help=SCENARIO_HELP)
    preview.add_argument("--out", required=True, help="output directory")
    preview.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help=_SET_HELP)
    preview.add_argument("--quiet", action="store_true", help="no progress bar")
    preview.add_argument("--no-replay", action="store_true", help="no Meshcat, no replay.html (the cell still runs)")
    preview.add_argument("--host", default=None, metavar="ADDRESS",
                         help=_HOST_HELP)
    preview.set_defaults(handler=_preview)
    experiments = commands.add_parser(
        "experiments", help="run the seed's chapter-7 scenarios and write one report beside the seed"
    )
    experiments.add_argument("--out", required=True, help="output directory")
    experiments.add_argument("--only", action="append", default=[], metavar="NAME",
                             help="run only this scenario (repeatable): one of diagrams/*.yaml's seed "
                                  "experiments, e.g. experiment1 (an unknown name lists them all)")
    experiments.add_argument("--timings", nargs="+", default=["seed", "per_diode"],
                             help="visual.timing values to run each scenario with: seed, per_diode "
                                  "(default: both)")
    experiments.add_argument("--seeds", type=_count, default=5,
                             help="camera noise seeds per scenario and timing (default 5)")
    experiments.add_argument("--workers", type=_count, default=2, help="local worker processes (default 2)")
    experiments.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                             help="override a field of every scenario (repeatable)")
    experiments.add_argument("--quiet", action="store_true", help="no progress bar")
    experiments.set_defaults(handler=_experiments)
    calibrate = commands.add_parser(
        "calibrate", help="camera calibration IKP (intrinsics) and OKP (extrinsics), seed §6.3"
    )
    calibrate.add_argument("--scenario", default=None, help="scenario YAML (the cell); default: reference cell")
    calibrate.add_argument("--out", required=True, help="output directory")
    calibrate.add_argument("--noise", default="default",
                           help="the camera's light model: default (SPEC §5.3), noise_free (the same "
                                "light without the A/D noise), none (no disturbances, 16-bit A/D), ideal "
                                "(no disturbances, no A/D); off and quantised are the old spellings of "
                                "ideal and none")
    calibrate.add_argument("--seed", type=_seed, default=0, help="the first camera noise seed (default 0)")
    calibrate.add_argument("--repeats", type=_count, default=5, help="runs with seeds seed..seed+N-1")
    calibrate.add_argument("--fit-k2", action="store_true",
                           help="fit k2 (default: held at 0; the report gives its standard error)")
    calibrate.add_argument("--cycles-per-point", type=_count, default=None,
                           help="IKP camera cycles per position of steps a-b (default 200)")
    calibrate.add_argument("--trajectory-cycles-per-point", type=_count, default=None,
                           help="IKP camera cycles per trajectory position (default 400; sets sigma(k1))")
    calibrate.add_argument("--settling-time", type=_positive, default=None,
                           help="calibration camera's settling time [s] (default 0.010)")
    calibrate.add_argument("--no-plan", action="store_true", help="skip the expected standard errors")
    calibrate.add_argument("--quiet", action="store_true", help="no progress output")
    calibrate.set_defaults(handler=_calibrate)
    sweep = commands.add_parser(
        "sweep", help="stability sweep over gain and deadband: parallel, resumable, with maps"
    )
    sweep.add_argument("--scenario", required=True, help=SCENARIO_HELP)
    sweep.add_argument("--out", required=True,
                       help="output directory; re-running into it skips the runs already recorded")
    sweep.add_argument("--gain", metavar="START:STOP:N",
                       help="gains k, or one VALUE (default: the scenario's)")
    sweep.add_argument("--deadband-position", metavar="START:STOP:N",
                       help="deadband on positions, m or with a unit: 0:2mm:5 (default: the scenario's)")
    sweep.add_argument("--deadband-angle", metavar="START:STOP:N",
                       help="deadband on angles, rad or with a unit: 0:2deg:5 (default: the scenario's)")
    sweep.add_argument("--seeds", type=_count, default=1, help="camera noise seeds per grid point")
    sweep.add_argument("--workers", type=_count, default=1, help="parallel runs (local processes or Dask workers)")
    sweep.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="a Dask scheduler address, or 'local' for a Dask LocalCluster")
    sweep.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                       help="override a scenario field for every run (repeatable)")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    sweep.set_defaults(handler=_sweep)
    hil = commands.add_parser(
        "hil", help="hardware in the loop: the control diagram driving PowerCube modules over CAN"
    )
    hil.add_argument("--scenario", required=True, help=SCENARIO_HELP)
    hil.add_argument("--out", required=True, help="output directory (hil_report.json, summary, plots)")
    hil.add_argument("--interface", default=None,
                     help="python-can interface: virtual (the module emulator), socketcan, pcan, kvaser, ... "
                          "(default: the scenario's robot.can.interface, which defaults to virtual)")
    hil.add_argument("--channel", default=None, help="CAN channel, e.g. can0 (default: the scenario's)")
    hil.add_argument("--bitrate", type=int, default=None, help="bit rate [bit/s] (default: the scenario's)")
    hil.add_argument("--stepped", action="store_true",
                     help="run on the simulation's clock instead of real time (emulator only; deterministic)")
    hil.add_argument("--duration", type=_positive, default=None, help="simulated time [s] (default: the scenario's)")
    hil.add_argument("--strict", action="store_true",
                     help="HALT on any 1 ms tick later than robot.can.deadline_margin (0.5 ms) and on the diagram "
                          "lagging more than robot.can.diagram_deadline_margin: for a PREEMPT_RT control PC "
                          "(default: late ticks are measured; a stale command or a missed reply HALTs)")
    hil.add_argument("--fault", action="append", default=[], metavar="KIND[:MODULE][@TIME][+DELAY]",
                     help="inject a fault (emulator): drop_replies, late_replies, error, halt (each naming a "
                          "module), send_raises; e.g. error:4@3.0 (repeatable)")
    hil.add_argument("--log-frames", default=None, metavar="FILE",
                     help="write every frame in a python-can log format chosen by the extension "
                          "(.asc, .blf, .csv, .log, .trc), readable by can.LogReader")
    hil.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                     help="override a scenario field, e.g. --set robot.can.stale_command_limit=0.05 (repeatable)")
    hil.add_argument("--quiet", action="store_true", help="no progress bar")
    hil.set_defaults(handler=_hil)
    console = commands.add_parser(
        "console", help="the operator's control desk in Meshcat: modes, Halt/Reset/Init, Vel%%/Acc%%, diode views"
    )
    console.add_argument("--scenario", required=True, help=SCENARIO_HELP)
    console.add_argument("--out", default="results/console", help="where IKP/OKP results go")
    console.add_argument("--interface", default="simulated",
                         help="simulated (the cell), or a python-can interface for the CAN robot block: "
                              "virtual (the module emulator), socketcan, pcan, ...")
    console.add_argument("--channel", default=None, help="CAN channel (with --interface)")
    console.add_argument("--duration", type=_positive, default=None, help="simulated time [s] (default: until Ctrl-C)")
    console.add_argument("--realtime-rate", type=_positive, default=1.0,
                         help="simulated seconds per wall-clock second (default 1: real time; the simulated cell only)")
    console.add_argument("--host", default=None, metavar="ADDRESS",
                         help="address to serve the console's Meshcat page on (default: localhost, this "
                              "machine only; reach it from elsewhere through an SSH tunnel, README). "
                              "0.0.0.0 exposes it to the network, without authentication; with a CAN "
                              "--interface that needs --allow-remote-operator")
    console.add_argument("--allow-remote-operator", action="store_true",
                         help="with a CAN --interface, allow a non-loopback --host: anyone who can reach "
                              "the page can halt, reset and jog the arm")
    console.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help=_SET_HELP)
    console.set_defaults(handler=_console)
    render = commands.add_parser("render-diagrams", help="Graphviz pictures of the built diagrams")
    render.add_argument("--scenario", default="experiment1", help=SCENARIO_HELP)
    render.add_argument("--out", default="diagrams", help="output directory (default: diagrams)")
    render.set_defaults(handler=_render_diagrams)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Runs the command of ``argv`` (default: ``sys.argv[1:]``) and returns its exit code.
    Any :class:`~optiguide.errors.OptiGuideError` ends it with one line on stderr: exit
    code 2 for a :class:`~optiguide.errors.ConfigurationError` (bad input, argparse's
    code), 1 for a hardware or protocol failure."""
    arguments = build_parser().parse_args(argv)
    out = getattr(arguments, "out", None)
    # The outermost folder of --out this command creates (None: it exists).
    created = None
    if out:
        for folder in [*reversed(Path(out).parents), Path(out)]:
            if not folder.exists():
                created = folder
                break
    try:
        if out:
            _writable_directory(out)
        return arguments.handler(arguments)
    except OptiGuideError as error:
        # One line: a multi-line message (e.g. YAML's caret) is folded.
        print(f"optiguide: error: {' '.join(str(error).split())}", file=sys.stderr)
        if created is not None and isinstance(error, ConfigurationError):
            # Refused input leaves no empty --out behind, nor the folders made for it
            # (found in review).
            folder = Path(out)
            try:
                while True:
                    folder.rmdir()  # only if empty
                    if folder == created:
                        break
                    folder = folder.parent
            except OSError:
                pass
        return 2 if isinstance(error, ConfigurationError) else 1


if __name__ == "__main__":
    raise SystemExit(main())
