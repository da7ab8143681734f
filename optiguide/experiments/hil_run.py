"""The hardware-in-the-loop run (issue: CAN interface): the control diagram of Fig. 2.3
with the PowerCube modules over CAN as the robot block, the camera model fed from the
measured joint angles and the simulated slide.

Stepped (``realtime=False``; deterministic, for tests): driver and
:class:`PowerCubeEmulator` in this process on a private python-can ``virtual`` channel;
after each 1 ms tick of the diagram the emulator is advanced through the next interval.

Real time: the driver runs in a process of its own (:class:`DriverProcess`), pinned to
the last CPU and spinning between its 1 ms ticks, and meets the diagram in shared memory;
the diagram here paces its 1 ms steps by the wall clock.
- ``interface="virtual"``: the emulator beside the driver in the driver's process,
  polled while the driver spins.
- Any other python-can interface (``socketcan``, ``pcan``, ``kvaser``, ...): real modules.

Times: the start-up (scan, checks, limits) runs at negative times, the run starts at 0.
The driver measures each tick's lateness and period. Whatever ends the run (its end, a
HALT, Ctrl-C, SIGTERM, an exception), every module is HALTed, the frame log closed and
``hil_report.json`` written.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import itertools
import json
import os
import time
from pathlib import Path

import can
import numpy as np

from optiguide.control_diagram import build_control_diagram
from optiguide.errors import ConfigurationError
from optiguide.kinematics import AMTEC_R7
from optiguide.powercube.clocks import SteppedClock
from optiguide.powercube.driver import PowerCubeBusDriver
from optiguide.powercube.driver_process import DriverProcess
from optiguide.powercube.emulator import FaultyBus, PowerCubeEmulator
from optiguide.powercube.limits import BUS_TICK, MAX_ACCELERATION, MAX_VELOCITY, WATCHDOG_TIMEOUT
from optiguide.powercube.robot_driver import SHUTDOWN_REASON, StartupRefused
from optiguide.stop_signals import Terminated, ignore_stop_signals, install_stop_signals
from optiguide.stop_signals import scope as stop_signals_scope
from optiguide.scenario import Scenario
from optiguide.robot_blocks import PowerCubeCan, as_robot_block

STARTUP_WINDOW = 0.5  # [s] before t = 0 for the start-up exchange
EMULATED_INTERFACES = ("virtual",)
TICK = BUS_TICK  # the diagram steps at the driver's tick
_channels = itertools.count()


def start_ramp_percent(scenario: Scenario) -> tuple[float, float]:
    """The modules' Vel%, Acc% the driver sets at start-up (``robot.velocity_percent``,
    ``robot.acceleration_percent``: the simulated robot block's too)."""
    return scenario.robot.velocity_percent, scenario.robot.acceleration_percent


def _with_can_block(scenario: Scenario) -> Scenario:
    """The scenario with the modules over CAN as its robot block (already it, or the
    simulated block's Vel%/Acc% on a default bus)."""
    return dataclasses.replace(scenario, robot=as_robot_block(scenario.robot, PowerCubeCan))


def run_hil(scenario: Scenario, out_dir: Path, *, realtime: bool = True, faults=(),
            log_frames: str | Path | None = None, progress: bool = True,
            end_time: float | None = None, announce: bool = False, emulator_watchdog_timeout: float | None = None,
            _warm_up_run: bool = False) -> dict:
    """Runs the scenario against the modules of ``scenario.robot.can`` (the emulator on
    the ``virtual`` interface). Returns the report (also written
    to ``out_dir/hil_report.json``); never raises for a fault of the modules or the bus:
    the report's ``outcome`` says what ended the run and ``message`` why. ``announce``: a
    line on stdout once the modules are started and the run is under way.
    ``emulator_watchdog_timeout``: the emulated modules' watchdog [s] (default
    :data:`~optiguide.powercube.limits.WATCHDOG_TIMEOUT`; tests of the plumbing widen it
    with ``robot.can.stale_command_limit``, so that a machine busy with other work does
    not end them)."""
    # Ctrl-C, SIGTERM and SIGHUP unwind the run through the driver's shutdown, and are
    # ignored while it shuts down; afterwards the handlers from before are back.
    with stop_signals_scope():
        return _run_hil(scenario, out_dir, realtime=realtime, faults=faults, log_frames=log_frames,
                        progress=progress, end_time=end_time, announce=announce,
                        emulator_watchdog_timeout=emulator_watchdog_timeout, _warm_up_run=_warm_up_run)


def _run_hil(scenario: Scenario, out_dir: Path, *, realtime: bool, faults, log_frames, progress: bool,
             end_time: float | None, announce: bool, emulator_watchdog_timeout: float | None,
             _warm_up_run: bool) -> dict:
    """:func:`run_hil`, inside its signal scope. ``_warm_up_run``: the run is
    :func:`warm_up`'s own (no warm-up before it, and no signals, summary or plot written)."""
    scenario = _with_can_block(scenario).validate()
    can_config = scenario.robot.can
    faults = tuple(faults)
    if can_config.interface != "virtual" and not realtime:
        raise ConfigurationError("stepped runs need the in-process emulator (--interface virtual)")
    if can_config.interface not in EMULATED_INTERFACES and any(f.kind != "send_raises" for f in faults):
        raise ConfigurationError("faults other than send_raises need the emulator (--interface virtual)")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if realtime and not _warm_up_run:
        warm_up(scenario)
    report: dict = {"scenario": scenario.name, "interface": can_config.interface,
                    "bit_rate": can_config.bit_rate, "realtime": realtime,
                    "faults": [fault.describe() for fault in faults]}
    outcome, summary, emulator, driver = "error", None, None, None
    with contextlib.ExitStack() as stack:
        try:
            # Ctrl-C, SIGTERM and SIGHUP unwind the run through the driver's shutdown.
            install_stop_signals()
            if realtime:
                driver, emulator = real_time_can_side(scenario, faults, log_frames, stack, emulator_watchdog_timeout)
            else:
                driver, emulator, clock = stepped_can_side(scenario, faults, log_frames, stack,
                                                           emulator_watchdog_timeout)
            stack.callback(driver.shutdown, SHUTDOWN_REASON)  # HALT, whatever ends the run, from here on
            control = build_control_diagram(scenario, robot_driver=driver)
            if realtime:
                # No cyclic garbage collection during the run: a full collection holds
                # the GIL for milliseconds. What the run leaves is collected after it.
                gc.collect()
                gc.disable()
                stack.callback(gc.enable)
                driver.start()  # the run's time 0 is STARTUP_WINDOW after the start-up began
                if announce:
                    print("hil: modules started, running in real time (Ctrl-C HALTs every module)", flush=True)
            else:
                driver.start()
                clock.wait_until(0.0)  # the emulator idles to the start of the run
            summary = run_closed_loop_on(control, scenario, None if _warm_up_run else out_dir, driver.clock,
                                         emulator, realtime, progress, end_time, driver)
            outcome = "halted" if driver.halted else "completed"
        except StartupRefused as error:
            outcome = "refused"
            report["message"] = f"start-up refused: {error}"
        except KeyboardInterrupt:
            outcome = "interrupted"
            report["message"] = "interrupted (Ctrl-C)"
        except Terminated as error:
            outcome = "interrupted"
            report["message"] = f"terminated ({error.signal_name})"
        except Exception as error:  # noqa: BLE001 -- halt, log and report whatever went wrong
            import traceback

            outcome = "error"
            last = traceback.extract_tb(error.__traceback__)[-1]
            # (found in review: a bus that never opened was reported as halting modules)
            report["message"] = f"{type(error).__name__}: {error} (at {Path(last.filename).name}:{last.lineno})"
            if driver is None:
                report["message"] += "; no bus opened, no module started"
            report["traceback"] = traceback.format_exc()
        finally:
            ignore_stop_signals()
    # The ExitStack has halted the modules and closed log, emulator, driver and bus.
    late_message = None
    if driver is not None:
        driver_report = driver.report()
        confirmed = driver_report.get("halted") is not None
        # A run cut short says what became of the modules, once the driver's own report
        # is in (found in review: a driver process that died was reported as having
        # halted them), and "all modules halted" only with every module's
        # acknowledgement (said after a bus failure that let no HALT out).
        cut_short = outcome in ("interrupted", "error")
        outcome, late_message = final_outcome(outcome, driver.halt_reason, confirmed=confirmed)
        if cut_short:
            acknowledged = sorted(driver_report.get("halt_acknowledged_by") or [])
            if confirmed and acknowledged == sorted(can_config.module_ids):
                report["message"] += "; all modules halted"
            elif confirmed:
                report["message"] += (f"; HALT acknowledged by modules {acknowledged} only: "
                                      f"{driver_report.get('halt_reason') or driver.halt_reason}")
            else:
                report["message"] += f"; {driver_report.get('halt_reason') or 'HALT not confirmed'}"
    report["outcome"] = outcome
    if driver is not None:
        report.update(driver_report)
        if late_message is not None:
            report["message"] = late_message
        elif outcome == "halted":
            # (found under load: a driver process that halted the modules and then died
            # left its reason in the report it never sent; "HALT: " said nothing)
            report["message"] = f"HALT: {driver.halt_reason or driver_report.get('halt_reason')}"
    if emulator is not None:
        report["emulator"] = {"counters": emulator.counters, "all_modules_halted": emulator.all_halted(),
                              "process": "this"}
    if log_frames is not None:
        report["frame_log"] = str(log_frames)
    if summary is not None:
        report["closed_loop"] = {key: summary[key] for key in (
            "stable", "tracking_error", "camera_cycles", "invalid_camera_cycles", "simulated_time_s",
            "wall_time_s", "real_time_factor", "stopped_early_at_s")}
        report["closed_loop"]["verdict"] = (summary.get("stability") or {}).get("reason", "")
    (out_dir / "hil_report.json").write_text(json.dumps(report, indent=2, default=_json) + "\n")
    return report


def _emulator_arguments(scenario: Scenario, faults, watchdog_timeout: float | None = None) -> dict:
    return dict(module_ids=tuple(scenario.robot.can.module_ids), q_initial=list(scenario.q_start),
                joint_limit=list(AMTEC_R7.joint_limit), max_velocity=list(MAX_VELOCITY),
                max_acceleration=list(MAX_ACCELERATION), bit_rate=scenario.robot.can.bit_rate,
                faults=tuple(faults), watchdog_timeout=WATCHDOG_TIMEOUT if watchdog_timeout is None else watchdog_timeout)


def stepped_can_side(scenario, faults, log_frames, stack,
                     emulator_watchdog_timeout=None) -> tuple[PowerCubeBusDriver, PowerCubeEmulator, SteppedClock]:
    """Driver and emulator in this process on a private virtual channel, one clock."""
    can_config = scenario.robot.can
    clock = SteppedClock(start=-STARTUP_WINDOW)
    # A channel of its own per run: two runs in one process never share a bus.
    channel = f"{can_config.channel}-{os.getpid()}-{next(_channels)}"
    emulator = PowerCubeEmulator(can.Bus(interface="virtual", channel=channel, preserve_timestamps=True),
                                 **_emulator_arguments(scenario, faults, emulator_watchdog_timeout))
    emulator.time = clock.now()
    stack.callback(emulator.close)
    clock.hardware = emulator.advance_to
    bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    stack.callback(bus.shutdown)
    for fault in faults:
        if fault.kind == "send_raises":
            bus = FaultyBus(bus, fault.at, clock.now)
            stack.callback(bus.shutdown)
    logger = None
    if log_frames is not None:
        logger = can.Logger(str(log_frames))
        stack.callback(logger.stop)
    driver = PowerCubeBusDriver(bus, can_config, clock, ramp_percent=start_ramp_percent(scenario), frame_log=logger)
    return driver, emulator, clock


def real_time_can_side(scenario, faults, log_frames, stack,
                       emulator_watchdog_timeout=None) -> tuple[DriverProcess, None]:
    """The driver in a process of its own (:class:`DriverProcess`); on ``virtual`` the
    emulator beside it there, else real modules."""
    can_config = scenario.robot.can
    emulator_arguments = None
    if can_config.interface == "virtual":
        bus_arguments = dict(interface="virtual", channel=f"{can_config.channel}-{os.getpid()}",
                             preserve_timestamps=True)
        emulator_arguments = _emulator_arguments(scenario, faults, emulator_watchdog_timeout)
    else:
        bus_arguments = dict(interface=can_config.interface, channel=can_config.channel,
                             bitrate=can_config.bit_rate)
    driver = DriverProcess(bus_arguments, can_config, start_ramp_percent(scenario), STARTUP_WINDOW,
                           emulator_arguments=emulator_arguments, faults=faults, log_frames=log_frames)
    return driver, None


def warm_up(scenario: Scenario, duration: float = 0.2) -> None:
    """A stepped run of the same diagram against a private emulator for ``duration``:
    the first call of each compiled kernel (IK, FK, camera) loads it from numba's cache
    and the first frames through python-can set up its objects, costs (~5 ms each) that
    the first real-time ticks could not afford. It writes no signals, summary or plot
    (the real-time run writes its own after its ticks; without them in the warm-up
    "hil: modules started" came 4.2 s after launch instead of 6.9 s, 2026-12-17)."""
    import tempfile

    can_config = dataclasses.replace(scenario.robot.can, interface="virtual", channel="optiguide-warm-up")
    quiet = dataclasses.replace(scenario, robot=dataclasses.replace(scenario.robot, can=can_config))
    with tempfile.TemporaryDirectory() as directory:
        run_hil(quiet, Path(directory), realtime=False, progress=False, end_time=duration, _warm_up_run=True)
    # The triangulation runs only once a diode is seen by both cameras, seconds into a
    # run (~5 ms for its first call): load it now.
    from optiguide.camera.optics import TABLE_6_1
    from optiguide.camera.pose_estimation import triangulate
    from optiguide.cell import camera_poses_in_object

    triangulate(np.zeros((4, 2)), np.zeros((4, 2)), TABLE_6_1, camera_poses_in_object())


def final_outcome(outcome: str, halt_reason: str, confirmed: bool = True) -> tuple[str, str | None]:
    """The run's outcome once the modules are halted, and a message when what happened
    after the diagram's last step changes the story. For a run that completed:

    * the driver halted the modules for another reason than the run's own shutdown (a
      fault the driver process saw after the diagram's last step, which the diagram
      could no longer see): "halted";
    * the driver's HALT is not confirmed (``confirmed`` False: the driver process ended
      without its report, e.g. it died after the last step): "error" (the modules'
      watchdog halts them, but nobody saw it);
    * the run's own shutdown could not send its HALT to every module (its reason then
      goes on "; HALT could not be sent ..."): still "completed", with that said.

    Any other outcome is kept."""
    if outcome != "completed":
        return outcome, None
    if not confirmed:
        return "error", ("the driver process ended without its report after the diagram's last step: the "
                         "modules' HALT is not confirmed (their watchdog halts them)")
    head, _, rest = halt_reason.partition(";")
    if halt_reason and head != SHUTDOWN_REASON:
        return "halted", (f"HALT: {halt_reason} (reported after the diagram's last step: the driver halted the "
                          f"modules before the run's own shutdown)")
    if rest:
        return "completed", f"the run's shutdown: {rest.strip()}"
    return "completed", None


def _json(value):
    if isinstance(value, np.generic):
        return value.item()
    return str(value)


def step_ticks(simulator, t_target: float, hardware=None, wait_until=None, step_times=None,
               stop=lambda: False) -> None:
    """Advances ``simulator`` to ``t_target`` one 1 ms tick at a time. Drake handles the
    discrete updates at time t at the start of the step that leaves t, so the tick at t
    runs in ``AdvanceTo(t + 1 ms)``: in real time ``wait_until(t)`` comes first; stepped,
    ``hardware(t + 1 ms)`` (the emulator) runs the modules through [t, t + 1 ms] after it.
    ``step_times`` collects each step's wall time; ``stop()`` ends early."""
    k = round(simulator.get_context().get_time() / TICK)
    while k * TICK < t_target - 1e-9 and not stop():
        if wait_until is not None:
            wait_until(k * TICK)
        started = time.perf_counter()
        simulator.AdvanceTo((k + 1) * TICK)
        if step_times is not None:
            step_times.append(time.perf_counter() - started)
        if hardware is not None:
            hardware((k + 1) * TICK)
        k += 1


def run_closed_loop_on(control, scenario, out_dir, clock, emulator, realtime, progress, end_time, driver):
    """The closed loop of :func:`run_closed_loop`, ticking at 1 ms (:func:`step_ticks`):
    in real time paced by the wall clock, with each diagram step's time recorded;
    stepped, with the emulator advanced after each tick."""
    from optiguide.experiments.closed_loop import run_closed_loop

    # The run's end, as run_closed_loop would choose it: at its last step the driver is told
    # that the targets are final (the summary and plots after it take seconds, and a command
    # no longer refreshed is not stale then).
    if end_time is None:
        end_time = scenario.duration if scenario.duration > 0.0 else control.station.slide_trajectory.end_time

    def advance(simulator, t_target):
        if realtime:
            step_ticks(simulator, t_target, wait_until=clock.wait_until, step_times=driver.tick_compute_times,
                       stop=lambda: driver.halted)
        else:
            step_ticks(simulator, t_target, hardware=emulator.advance_to, stop=lambda: driver.halted)
        if simulator.get_context().get_time() >= end_time - 1e-9:
            driver.finish()

    return run_closed_loop(scenario, out_dir, progress=progress, end_time=end_time, control=control,
                           advance=advance, should_stop=lambda: driver.halted)


def print_report(report: dict) -> None:
    """The timing report on the terminal."""
    print(f"\nhil {report['scenario']}: {report['outcome']} on {report['interface']} at "
          f"{report['bit_rate']} bit/s ({'real time' if report['realtime'] else 'stepped'})")
    if report.get("message"):
        print(f"  {report['message']}")
    if "counters" in report:
        c = report["counters"]
        print(f"  bus load: computed {report['bus_load_computed'] * 100:.1f} %"
              + (f", measured {report['bus_load_measured'] * 100:.1f} %" if report.get("bus_load_measured") else "")
              + f" ({report['modules_per_tick']} modules per tick, each every {report['ticks_per_round']} ms)")
        print(f"  ticks {c['ticks']}, frames sent {c['frames_sent']}, received {c['frames_received']}, "
              f"replies missed {c['replies_missed']}, ignored {c['ignored_frames']}, malformed "
              f"{c['malformed_frames']}, unexpected replies {c['unexpected_replies']}, "
              f"missed deadlines {c['missed_deadlines']}"
              + (f", ticks skipped (the driver held up past them) {c['skipped_ticks']}"
                 if c.get("skipped_ticks") else ""))
    timing = report.get("timing")
    if timing and "tick_period_ms" in timing:  # none before the first ticks (an early Ctrl-C)
        period, jitter, late = timing["tick_period_ms"], timing["tick_jitter_ms"], timing["tick_lateness_ms"]
        print(f"  tick period ms: p50 {period['p50']:.3f}, p99 {period['p99']:.3f}, max {period['max']:.3f}; "
              f"jitter p99 {jitter['p99']:.3f} ms; lateness p99 {late['p99']:.3f} ms, max {late['max']:.3f} ms")
        later = ", ".join(f"> {limit}: {count}" for limit, count in timing["ticks_later_than"].items())
        stale = timing.get("stale_command_ms")
        print(f"  late ticks ({'strict: HALT' if timing['strict_deadlines'] else 'measured only'} beyond "
              f"{timing['deadline_margin_ms']:g} ms): {later}; host held up max "
              f"{timing['host_held_up_ms']['max']:.2f} ms"
              + (f"; command age max {stale['max']:.1f} ms (HALT beyond {timing['stale_command_limit_ms']:g} ms)"
                 if stale else ""))
    if report.get("halted"):
        acknowledged = report.get("halt_acknowledged_by", [])
        print(f"  HALT acknowledged by modules {acknowledged or 'none'}"
              + (f"; module states {report['module_state_after_halt']}" if report.get("module_state_after_halt") else ""))
    loop = report.get("closed_loop")
    if loop:
        if loop.get("verdict"):  # (found in review: a run too short for the loop to come on said nothing)
            print(f"  visual loop: {loop['verdict']}")
        error = loop["tracking_error"]["loop_on"]
        if error:
            print(f"  tracking error (loop on): max {error['max_position_mm']:.2f} mm, RMS "
                  f"{error['rms_position_mm']:.2f} mm, max {error['max_angle_deg']:.2f} deg; "
                  f"simulated {loop['simulated_time_s']:.2f} s in {loop['wall_time_s']:.2f} s")


__all__ = ["print_report", "run_hil", "start_ramp_percent"]
