"""A closed-loop run of a scenario: the diagram of Fig. 2.3 on the simulated cell, logged
every control period, summarised and plotted in the style of the seed's Fig. 7.6.

Tracking error: the true EE pose relative to the true object, against the set relative
pose X_OE,desired (what the whole loop exists to hold), in mm and degrees.

Stability (**documented rule**, docs/loop_stability.md): judged from the loop's
dynamics by :func:`optiguide.analysis.verdict.judge_stability`: divergence beyond
100 mm / 20 deg, or a dominant pole of the per-camera-cycle tracking error (an ARX fit
with the object's speed as the known input) on or outside |z| = RHO_UNSTABLE, is
unstable; so is an oscillation that outlasts the object's motion in the run's
noise-free twin (:func:`run_closed_loop`; a hardware-in-the-loop run has no twin). The
seed calls a run unstable when the robot oscillates with growing or undamped amplitude;
a noise-driven jitter of a damped loop is not. The last-second RMS (the rule before
2026-12-16) is still reported.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator

from optiguide.analysis.camera_noise import camera_pose_noise
from optiguide.analysis.verdict import RULE as STABILITY_RULE
from optiguide.analysis.verdict import judge_stability
from optiguide.control_diagram import LOGGED_SIGNALS, build_control_diagram
from optiguide.experiments.run_summary import ErrorStats, RunSummary, Stability
from optiguide.kinematics import pose_difference, pose_vector
from optiguide.scenario import Scenario
from optiguide.station import object_to_end_effector

SEGMENTS = ("C->B", "B->A", "A->B")


def start_simulator(control) -> Simulator:
    """A Simulator of the built control diagram ``control``, its context set to the
    scenario's start (``control.initialize``) and initialised: the initialization events
    and first output evaluations done now, before any timed tick."""
    simulator = Simulator(control.diagram)
    control.initialize(simulator.get_mutable_context())
    simulator.Initialize()
    return simulator


def run_closed_loop_with_signals(scenario: Scenario, **options) -> tuple[RunSummary, dict]:
    """:func:`run_closed_loop` (the same ``options``), returning (summary, signals): the
    per-control-period signals it would write to signals.npz, without a round trip
    through files."""
    return _run_closed_loop(scenario, **options)


def run_closed_loop(scenario: Scenario, out_dir: Path | None = None, meshcat=None,
                    progress: bool = True, end_time: float | None = None, control=None,
                    advance=None, should_stop=None, twin="auto") -> RunSummary:
    """Simulates the scenario; writes summary.json, signals.npz, plots (and replay.html
    with ``meshcat``) into ``out_dir`` when given; returns the summary (its keys and
    types: :class:`~optiguide.experiments.run_summary.RunSummary`).

    The stability verdict (docs/loop_stability.md §5) judges the run's own data and,
    for a run with camera noise, its *noise-free twin*: the same scenario with the
    camera noise off, in which an oscillation that outlasts the object's motion is
    self-sustained (the noise only excites the loop; whether it grows or decays is the
    loop's). ``twin``: "auto" (simulate the twin when the camera is noisy and the
    diagram is simulated here), False (none), or a twin's verdict computed already (a
    dict, as ``summary["stability"]`` of a noise-free run).

    For the hardware-in-the-loop run: ``control`` is a control diagram built already
    (with the CAN station), ``advance(simulator, t)`` replaces ``simulator.AdvanceTo(t)``
    (real-time pacing, or stepping the emulator), and ``should_stop()``, asked every
    control period, ends the run early (after a HALT); the summary then says when.
    """
    return _run_closed_loop(scenario, out_dir, meshcat, progress, end_time, control, advance,
                            should_stop, twin)[0]


def _run_closed_loop(scenario: Scenario, out_dir: Path | None = None, meshcat=None,
                     progress: bool = True, end_time: float | None = None, control=None,
                     advance=None, should_stop=None, twin="auto") -> tuple[RunSummary, dict]:
    simulated_here = control is None and advance is None
    if control is None:
        control = build_control_diagram(scenario, meshcat=meshcat)
    if advance is None:
        def advance(simulator, t):
            simulator.AdvanceTo(t)
    station = control.station
    simulator = start_simulator(control)
    context = simulator.get_mutable_context()
    if meshcat is not None:
        station.visualizer.StartRecording()
    program = station.slide_trajectory
    if end_time is None:
        end_time = scenario.duration if scenario.duration > 0.0 else program.end_time
    period = scenario.controller.period
    steps = int(math.floor(end_time / period + 1e-9))

    if control.logger is None:
        raise ValueError("run_closed_loop needs a control diagram built with logging")
    # The loop only advances (and paces, and asks whether to stop): the signals are logged
    # inside the diagram by a compiled sink, so the run pays no Python per logged sample.
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=steps, desc=f"closed loop {scenario.name}", unit="cycle", mininterval=0.5)
    wall_start = time.perf_counter()
    stopped_at = None
    for k in range(1, steps + 1):
        advance(simulator, k * period)
        if bar is not None and k % 100 == 0:
            bar.update(100)
        if should_stop is not None and should_stop():
            stopped_at = k * period
            break
    wall_time = time.perf_counter() - wall_start
    if bar is not None:
        bar.close()
    if stopped_at is not None:
        # Stopped inside a control period (a HALT mid-way): the sink has not sampled the
        # state the run ended in; log it now, as the old per-period reads did.
        log_context = control.logger.GetMyContextFromRoot(context)
        times = control.logger.FindLog(context).sample_times()
        if len(times) == 0 or times[-1] < context.get_time() - 1e-12:
            control.logger.ForcedPublish(log_context)
    signals = _logged_signals(control, context, period)
    signals["segment"] = np.array([program.segment_label(t) for t in signals["time"]])
    signals["motion_phase"] = motion_phases(program, signals["time"])
    systems = control.systems

    def read(name, port):
        system = systems[name]
        return np.array(system.GetOutputPort(port).Eval(system.GetMyContextFromRoot(context)), copy=True)

    # The correction's cycle counts, or (feed-forward controller) the estimator's.
    counts = read("object_motion_estimator" if "object_motion_estimator" in systems else "correction",
                  "cycle_counts")
    camera_counts = read("stereo_camera", "cycle_counts")
    summary = _summarise(scenario, signals, counts, camera_counts, control, wall_time)
    summary["stopped_early_at_s"] = stopped_at
    noisy = _camera_is_noisy(control)
    summary["camera_noisy"] = noisy
    # What excites the loop at rest: the camera's own per-cycle pose noise at the set pose.
    camera_config = control.systems["stereo_camera"].config
    # (Colour camera: per A/D sample, the pose it gives every millisecond.)
    noise_key = ("camera_pose_noise_per_sample" if camera_config.multiplexing.colour
                 else "camera_pose_noise_per_cycle")
    summary[noise_key] = dict(zip(
        ("x_mm", "y_mm", "z_mm", "alpha_deg", "beta_deg", "gamma_deg"),
        camera_pose_noise(camera_config, control.station.cell.X_OE_desired).round(4).tolist()))
    if isinstance(twin, dict):
        twin_verdict = twin
    elif twin == "auto" and noisy and simulated_here:
        # Its own bar (found in review: the twin, half the wall time, ran without a word).
        twin_scenario = dataclasses.replace(noise_free_twin(scenario), name=f"{scenario.name} (noise-free twin)")
        twin_summary = run_closed_loop(twin_scenario, None, progress=progress, end_time=end_time, twin=False)
        twin_verdict = twin_summary["stability"]
        summary["noise_free_twin_wall_time_s"] = twin_summary["wall_time_s"]
    else:
        twin_verdict = None
    if noisy and twin_verdict is not None:
        summary["stability"] = combine_with_twin(summary["stability"], twin_verdict)
        summary["stable"] = bool(summary["stability"]["stable"])
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(out_dir / "signals.npz", **signals)
        _plot(out_dir / "tracking.png", scenario, signals, control)
        summary["files"] = ["summary.json", "signals.npz", "tracking.png"]
        if meshcat is not None:
            from optiguide.station import save_replay

            save_replay(station, out_dir / "replay.html")
            summary["files"].append("replay.html")
        else:
            # An earlier run's replay beside this run's summary would show another run
            # (found in review).
            (out_dir / "replay.html").unlink(missing_ok=True)
        (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary, signals


def _logged_signals(control, context, period: float) -> dict:
    """The sink's log after the start (the row at t = 0 is the initial state, not a
    sample of the run; kept only if it is all there is), and what follows from it: the
    tracking error (the true EE relative to the true object against the set pose, from
    the logged joints and slide) and the object estimate along the slide. Per control
    period: time, slide, joints, IK output (position_commanded) and
    iterations/residual/converged, correction, estimate, error."""
    log = control.logger.FindLog(context)
    times = log.sample_times()
    keep = times > 0.5 * period
    if not keep.any():
        keep[-1] = True
    logged, start = {}, 0
    for signal, size in LOGGED_SIGNALS:
        logged[signal] = log.data()[start:start + size, keep].T.copy()
        start += size
    cell = control.station.cell
    joints, slide = logged["joints"], logged["slide"][:, 0]
    X_OE = object_to_end_effector(cell, joints, slide)
    P_desired = pose_vector(cell.X_OE_desired)
    error = np.array([pose_difference(pose_vector(X), P_desired) for X in X_OE]).reshape(-1, 6)
    estimate = logged["object_pose_estimate"]
    direction = cell.X_BO_at_origin[:3, 0]
    origin = cell.X_BO_at_origin[:3, 3]
    status = logged["ik_status"]
    # Per camera cycle: the rows where the correction's cycle count moved.
    cycles = logged["correction_cycle_counts"].sum(axis=1)
    new_cycle = np.flatnonzero(np.diff(np.r_[0.0, cycles]) > 0)
    return {
        "time": times[keep],
        "slide": slide,
        "object_estimate_along": (estimate[:, :3] - origin) @ direction,
        "error": np.concatenate([error[:, :3] * 1e3, np.degrees(error[:, 3:])], axis=1),
        "joints": joints,
        "position_commanded": logged["position_commanded"],
        "ik_iterations": status[:, 0],
        "ik_residual": status[:, 1],
        "ik_converged": status[:, 2],
        "ik_step_limited": status[:, 3],
        # The correction target (seed: C(n); feed-forward: FeedforwardTarget's predicted
        # target) and what TG2 makes of it, P_kor, both as pose offsets from P_soll.
        "correction": logged["correction"],
        "correction_tg2": logged["trajectory_generator_2"],
        # The control period in which each camera cycle reached the correction, the
        # Delta P_o it used (NaN: not used) and the camera's valid flag.
        "cycle_time": times[keep][new_cycle],
        "delta_pose": logged["last_cycle"][new_cycle, :6],
        "camera_valid": logged["last_cycle"][new_cycle, 6],
    }


def _stats(errors: np.ndarray) -> ErrorStats:
    position = np.linalg.norm(errors[:, :3], axis=1)
    angle = np.abs(errors[:, 3:]).max(axis=1)
    return {
        "max_position_mm": float(position.max()),
        "rms_position_mm": float(np.sqrt(np.mean(position**2))),
        "max_angle_deg": float(angle.max()),
        "rms_angle_deg": float(np.sqrt(np.mean(angle**2))),
        "max_abs_component": dict(zip(["x_mm", "y_mm", "z_mm", "alpha_deg", "beta_deg", "gamma_deg"],
                                      np.abs(errors).max(axis=0).round(4).tolist())),
    }


def _summarise(scenario, signals, counts, camera_counts, control, wall_time) -> RunSummary:
    times, errors = signals["time"], signals["error"]
    on = times >= control.enable_time
    final = times >= times[-1] - 1.0
    overall = _stats(errors[on]) if on.any() else None
    final_stats = _stats(errors[final])
    stability = _stability(signals, control)
    stable = bool(stability["stable"])
    per_segment = {
        label: _stats(errors[signals["segment"] == label])
        for label in dict.fromkeys(move.label for move in control.station.slide_trajectory.moves)
        if np.any(signals["segment"] == label)
    }
    # The slide at its cruise speed, apart from its accelerations (issue 14): a type-2
    # loop has no lag at constant speed, and the accelerations show what remains.
    phases = signals["motion_phase"]
    by_phase = {phase: _stats(errors[on & (phases == phase)]) if np.any(on & (phases == phase)) else None
                for phase in ("constant_speed", "accelerating", "rest")}
    return {
        "scenario": scenario.name,
        "description": scenario.description,
        "closed_loop": True,
        "stable": stable,
        "stability": stability,
        "stability_rule": STABILITY_RULE,
        "visual_timing": scenario.visual.timing,
        "visual_controller": scenario.visual.controller,
        "camera_multiplexing": scenario.camera.multiplexing,
        "tracking_error": {"loop_on": overall, "final_second": final_stats, "per_segment": per_segment,
                           "constant_speed": by_phase["constant_speed"], "accelerating": by_phase["accelerating"],
                           # (found in review: an overshoot after a stop was in no printed row)
                           "at_rest": by_phase["rest"]},
        "camera_cycles": int(camera_counts[0]),
        "invalid_camera_cycles": int(camera_counts[1]),
        "corrections_applied": int(counts[0]),
        "corrections_skipped_invalid": int(counts[1]),
        "ik_max_iterations": int(signals["ik_iterations"].max()),
        "ik_max_residual": float(signals["ik_residual"].max()),
        "ik_not_converged_cycles": int((signals["ik_converged"] < 0.5).sum()),
        # Of those, the periods whose step was cut to the modules' Vel% (the IK then
        # reports not converged: the modules could not follow faster).
        "ik_step_limited_cycles": int(((signals["ik_converged"] < 0.5) & (signals["ik_step_limited"] > 0.5)).sum()),
        "tg1_duration_s": control.tg1_duration,
        "visual_loop_on_at_s": control.enable_time,
        "simulated_time_s": float(times[-1]),
        "wall_time_s": wall_time,
        "real_time_factor": float(times[-1] / wall_time),
    }


def motion_phases(program, times) -> np.ndarray:
    """Per time: "constant_speed" (a move at its cruise speed), "accelerating" (a move's
    ramps, or a short move that never reaches its cruise speed) or "rest"."""
    phases = np.full(len(times), "rest", dtype=object)
    times = np.asarray(times, dtype=float)
    for move in program.moves:
        during = (times >= move.t_begin) & (times < move.t_end)
        cruise = during & (times >= move.t_begin + move.ramp_time) & (times <= move.t_end - move.ramp_time)
        if move.peak_speed < move.speed - 1e-12:
            cruise[:] = False
        phases[during] = "accelerating"
        phases[cruise] = "constant_speed"
    return phases.astype(str)


def noise_free_twin(scenario: Scenario) -> Scenario:
    """``scenario`` with the camera noise off: the Gaussian A/D noise, and nothing else.
    The light model's deterministic parts (background, reflection, afterglow, the A/D's
    quantisation) are part of the loop as the camera sees it, and stay; so does
    everything else, the seed and the feed-forward filter's noise model included.
    (Until 2026-12-18 the twin switched the whole light model off, "none": a review
    found it moved the camera's pose by 0.34 mm / 0.10 deg at rest, a different loop.)"""
    if scenario.camera.disturbances != "default":
        return scenario  # "noise_free", "none", "ideal": already without noise
    return dataclasses.replace(scenario, camera=dataclasses.replace(scenario.camera, disturbances="noise_free"))


def camera_noise_on(scenario: Scenario) -> bool:
    """Whether the scenario's camera adds noise, i.e. whether its runs are judged with a
    noise-free twin: the default disturbances with a noise scale above 0 (the camera
    control_diagram.make_camera_config builds then has noise_xy, noise_sum > 0, what
    :func:`_camera_is_noisy` reads from a built diagram)."""
    return scenario.camera.disturbances == "default" and scenario.camera.noise_scale > 0.0


def _camera_is_noisy(control) -> bool:
    disturbances = control.systems["stereo_camera"].config.disturbances
    return disturbances.noise_xy > 0.0 or disturbances.noise_sum > 0.0


def combine_with_twin(own: Stability, twin: Stability) -> Stability:
    """The verdict of a noisy run and of its noise-free twin: unstable when either is
    (divergence or an undamped pole in the run itself, or an oscillation of the twin
    that outlasts the object's motion); the run's own numbers are kept, both reasons
    shown."""
    stable = bool(own["stable"]) and bool(twin["stable"])

    def verdict_of(side: Stability) -> str:
        return side.get("verdict", "stable" if side["stable"] else "unstable")

    # Unstable when either side is judged unstable, even when the other is not judged
    # (found in review: a diverged run with an unjudged twin read "not judged").
    verdicts = (verdict_of(own), verdict_of(twin))
    if "unstable" in verdicts:
        verdict = "unstable"
    elif "not judged" in verdicts:
        verdict = "not judged"
    else:
        verdict = "stable"
    # The reason leads with the side that decided (found in review: an unjudged run with
    # an unstable twin began "not judged", and the sweep's records re-read it so).
    if verdicts[1] == "unstable" and verdicts[0] != "unstable":
        reason = f"unstable (noise-free twin): {twin['reason']}; the run itself: {own['reason']}"
    else:
        reason = f"{own['reason']}; noise-free twin: {twin['reason']}"
    return {**own, "stable": stable, "verdict": verdict, "reason": reason, "own": own, "noise_free_twin": twin}


def _stability(signals, control) -> Stability:
    """The verdict of the run's dynamics with the numbers that decided it ("not judged",
    and not stable, when the run is too short to tell)."""
    times = signals["time"]
    # Signed: the lag changes sign with the motion (judge_stability says why).
    velocity = np.gradient(signals["slide"], times) if len(times) > 1 else np.zeros_like(times)
    camera = control.systems["stereo_camera"].config
    return judge_record(times, signals["error"], control.enable_time, velocity,
                        camera.multiplexing.cycle_duration, noise_free=not _camera_is_noisy(control))


def judge_record(times, errors, enable_time: float, velocity, cycle_period: float, noise_free: bool) -> Stability:
    """A run's record (time, tracking error in mm and deg, the object's signed velocity
    along the slide) judged as a closed-loop run is: not judged when it ends before the
    loop came on or is too short, unstable when the error is not finite, else
    :func:`~optiguide.analysis.verdict.judge_stability`. Also for a record's first part
    (``scripts/loop_long_runs.py``)."""
    if times[-1] <= enable_time:
        return {"stable": False, "verdict": "not judged",
                "reason": f"not judged: the run ended at {times[-1]:.2f} s, before the loop came on "
                          f"at {enable_time:.2f} s"}
    if not np.all(np.isfinite(errors)):
        # A run whose error blew up to NaN or inf diverged (found in review: the
        # verdict's refusal of non-finite data had made it "not judged").
        return {"stable": False, "verdict": "unstable",
                "reason": "unstable: diverged, the tracking error is not finite (NaN or inf)"}
    try:
        verdict = judge_stability(times, errors, enable_time, velocity, cycle_period=cycle_period,
                                  noise_free=noise_free)
    except ValueError as error:  # too short a run to judge
        return {"stable": False, "verdict": "not judged", "reason": f"not judged: {error}"}
    return verdict.to_dict()


def _plot(path, scenario, signals, control):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = signals["time"]
    figure, axes = plt.subplots(5, 1, figsize=(10, 15), sharex=True)
    axes[0].plot(t, signals["slide"] * 1e3, label="object, programmed (true slide)")
    axes[0].plot(t, signals["object_estimate_along"] * 1e3, "--", label="object, visually determined")
    axes[0].axvline(control.enable_time, color="k", linestyle=":", linewidth=1, label="visual loop on")
    axes[0].set_ylabel("object along slide [mm]")
    axes[0].legend(loc="best")
    axes[0].set_title(f"{scenario.name}: closed loop (cf. seed Fig. 7.6)")
    errors = signals["error"]
    for i, label in enumerate(["x", "y", "z"]):
        axes[1].plot(t, errors[:, i], label=f"E rel. O, {label}")
    axes[1].set_ylabel("tracking error [mm]")
    axes[1].legend(loc="best")
    for i, label in enumerate(["α", "β", "γ"]):
        axes[2].plot(t, errors[:, 3 + i], label=label)
    axes[2].set_ylabel("tracking error [deg]")
    axes[2].legend(loc="best")
    axes[3].plot(t, np.degrees(signals["joints"]))
    axes[3].set_ylabel("joint angles [deg]")
    axes[3].legend([f"q{i + 1}" for i in range(7)], loc="best", ncol=7, fontsize=8)
    axes[4].plot(t, signals["ik_iterations"], label="IK iterations")
    axes[4].set_ylabel("IK iterations")
    twin = axes[4].twinx()
    twin.semilogy(t, np.maximum(signals["ik_residual"], 1e-9), color="tab:red", label="residual")
    twin.set_ylabel("IK residual [mm or deg]")
    axes[4].set_xlabel("time [s]")
    for axis in axes:
        axis.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
