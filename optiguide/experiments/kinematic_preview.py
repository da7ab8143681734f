"""Kinematic preview of a scenario: the open chain TG -> IK -> FK of Fig. 5.12.

This is what ``optiguide simulate`` runs until the closed-loop diagram exists: the EE
targets the reference experiment would ask for (TG1's approach to the object at C,
then the object's slide program C -> B -> A -> B with the EE at a fixed pose relative
to it), fed through the controller's Levenberg-Marquardt IK every control period, and
the returned joints through the forward kinematics of the *true* arm. There is no
camera, no plant dynamics and no visual feedback here; the summary says so.

It answers the first questions of the reference experiment: can the arm follow the
object's path at all (reach, joint limits), how hard the IK works per cycle, and what
a wrong kinematic model (e.g. d5 = 303 mm) does open loop.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from optiguide.kinematics import (
    AMTEC_R7,
    forward_kinematics,
    orientation_distance,
    pose_vector,
    rotation_from_euler,
)
from optiguide.scenario import Scenario
from optiguide.slide import experiment_program
from optiguide.trajectory import PoseSegment, pose_move_duration


def run_kinematic_preview(scenario: Scenario, out_dir: Path, progress: bool = True,
                          plant: bool = True, host: str | None = None, replay: bool = True) -> dict:
    """Runs the preview, writes ``summary.json``, ``signals.npz`` and ``preview.png`` into
    ``out_dir`` and returns the summary. With ``plant``, the IK's joint commands also
    drive the simulated cell (MultibodyPlant and PowerCube ramps, the slide running its
    program), open loop, recorded as ``replay.html`` (Meshcat) and ``plant_signals.npz``;
    that Meshcat (:func:`optiguide.servers.make_meshcat`) listens on ``host``, default loopback.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    controller_params = scenario.controller_parameters()
    from optiguide.control_diagram import make_inverse_kinematics

    # The scenario's IK without the per-cycle step limits (the preview checks reach).
    ik = make_inverse_kinematics(scenario, per_cycle_limits=False)
    period = scenario.controller.period
    direction = np.asarray(scenario.slide.direction, dtype=float)

    # The EE pose the controller sees at the start defines the pose relative to the
    # object at the slide origin B; the EE follows the object rigidly from there.
    q_start = scenario.q_start
    P_home = pose_vector(forward_kinematics(q_start, controller_params))

    def pose_at_slide(position: float) -> np.ndarray:
        P = P_home.copy()
        P[:3] += direction * (position - scenario.slide.position_b)
        return P

    # TG1: from the start pose to the pose relative to the object resting at C.
    P_at_c = pose_at_slide(scenario.slide.position_c)
    controller = scenario.controller
    tg1_duration = pose_move_duration(
        P_home, P_at_c, controller.approach_max_velocity, controller.approach_max_acceleration,
        controller.approach_max_angular_velocity, controller.approach_max_angular_acceleration,
        minimum=period,
    )
    tg1 = PoseSegment(P_home, P_at_c, tg1_duration)
    slide = experiment_program(scenario.slide, start_time=tg1_duration + scenario.settle_time)
    end_time = scenario.duration if scenario.duration > 0.0 else slide.end_time
    steps = int(math.floor(end_time / period + 1e-9)) + 1

    times = np.arange(steps) * period
    targets = np.empty((steps, 6))
    joints = np.empty((steps, 7))
    reached = np.empty((steps, 6))
    iterations = np.empty(steps, dtype=int)
    residual = np.empty(steps)
    converged = np.empty(steps, dtype=bool)
    ik_position_error = np.empty(steps)
    ik_orientation_error = np.empty(steps)
    true_position_error = np.empty(steps)
    true_orientation_error = np.empty(steps)
    slide_position = np.empty(steps)
    segment = []
    solve_time = np.empty(steps)

    ik.solve(P_home, q_start)  # untimed: loads (or compiles) the kernel before the clock runs
    bar = _progress_bar(steps, progress, f"preview {scenario.name}")
    q = q_start.copy()
    wall_start = time.perf_counter()
    for k, t in enumerate(times):
        slide_position[k] = slide.position(t)
        target = tg1.position(t) if t < tg1_duration else pose_at_slide(slide_position[k])
        segment.append("TG1" if t < tg1_duration else slide.segment_label(t))
        tick = time.perf_counter_ns()
        result = ik.solve(target, q)
        solve_time[k] = (time.perf_counter_ns() - tick) * 1e-9
        q = result.q
        # What the real arm (true DH parameters) does with these joint angles.
        X_true = forward_kinematics(q, AMTEC_R7)
        targets[k], joints[k], reached[k] = target, q, pose_vector(X_true)
        iterations[k], residual[k], converged[k] = result.iterations, result.residual, result.converged
        ik_position_error[k] = result.position_error
        ik_orientation_error[k] = result.orientation_error
        true_position_error[k] = float(np.linalg.norm(X_true[:3, 3] - target[:3]))
        true_orientation_error[k] = orientation_distance(
            X_true[:3, :3], rotation_from_euler(*target[3:])
        )
        if bar is not None and k % 100 == 0:
            bar.update(min(100, steps - k))
    wall_time = time.perf_counter() - wall_start
    if bar is not None:
        bar.close()
    segment = np.array(segment)

    joint_speed = np.abs(np.diff(joints, axis=0)).max(axis=0) / period if steps > 1 else np.zeros(7)
    summary = {
        "scenario": scenario.name,
        "description": scenario.description,
        "mode": "kinematic preview: TG -> IK -> FK (Fig. 5.12), open loop",
        "closed_loop": False,
        "note": (
            "No camera, plant dynamics or visual feedback yet: this checks that the arm can "
            "follow the experiment's EE path and how hard the IK works. Errors are of the "
            "true arm (Table 5.1) against the target, so a wrong controller d_i shows up."
        ),
        "controller_d_mm": [round(v * 1000.0, 6) for v in scenario.controller.d],
        "slide_direction_in_base": list(direction),
        "simulated_time_s": float(times[-1]),
        "control_period_s": period,
        "steps": steps,
        "tg1_duration_s": tg1_duration,
        "ik_converged_fraction": float(converged.mean()),
        "ik_not_converged_steps": int((~converged).sum()),
        "ik_max_iterations": int(iterations.max()),
        "ik_mean_iterations": float(iterations.mean()),
        "ik_max_residual": float(residual.max()),
        "ik_solve_time_us": {
            "median": float(np.median(solve_time) * 1e6),
            "p99": float(np.percentile(solve_time, 99) * 1e6),
            "max": float(solve_time.max() * 1e6),
        },
        "max_joint_speed_deg_s": [round(float(v), 3) for v in np.degrees(joint_speed)],
        "errors": {
            label: _error_stats(
                segment == label if label != "all" else np.ones(steps, dtype=bool),
                true_position_error,
                true_orientation_error,
            )
            for label in ["all", "TG1", "C->B", "B->A", "A->B", "rest"]
            if label == "all" or np.any(segment == label)
        },
        "wall_time_s": wall_time,
        "real_time_factor": float(times[-1] / wall_time) if wall_time > 0 else None,
    }
    np.savez_compressed(
        out_dir / "signals.npz",
        time=times,
        target_pose=targets,
        reached_pose=reached,
        joint_angles=joints,
        ik_iterations=iterations,
        ik_residual=residual,
        ik_converged=converged,
        ik_position_error=ik_position_error,
        ik_orientation_error=ik_orientation_error,
        position_error=true_position_error,
        orientation_error=true_orientation_error,
        slide_position=slide_position,
        segment=segment,
    )
    summary["files"] = ["summary.json", "signals.npz", "preview.png"]
    plant_ee = None
    if plant:
        plant_ee, summary["plant"] = _run_plant(scenario, times, joints, targets, segment,
                                                tg1_duration + scenario.settle_time, out_dir,
                                                progress, host=host, replay=replay)
        summary["files"] += ["replay.html", "plant_signals.npz"] if replay else ["plant_signals.npz"]
    _plot(out_dir / "preview.png", scenario, times, targets, reached, joints, iterations,
          residual, converged, direction, plant_ee)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _run_plant(scenario, times, joints, targets, segment, slide_start_time, out_dir, progress, host=None,
               replay=True):
    """The IK's joint commands (held for each control period) into the simulated cell;
    returns the true EE positions (N x 3) and a summary of its tracking errors. ``replay``:
    drawn in a Meshcat of its own and saved as replay.html (else no server at all)."""
    from pydrake.math import RigidTransform
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    from optiguide.camera.multiplexing import scenario_multiplexing
    from optiguide.kinematics import pose_from_vector
    from optiguide.servers import make_meshcat
    from optiguide.station import build_station, save_replay

    meshcat = make_meshcat(host) if replay else None
    if progress and meshcat is not None:
        print(f"Meshcat (live while the simulated cell runs): {meshcat.web_url()}")
    station = build_station(scenario, slide_start_time=slide_start_time, meshcat=meshcat,
                            multiplexing=scenario_multiplexing(scenario))
    builder = DiagramBuilder()
    cell = builder.AddNamedSystem("station", station.diagram)
    period = scenario.controller.period
    commands = builder.AddNamedSystem(
        "joint_commands",
        TrajectorySource(PiecewisePolynomial.ZeroOrderHold(np.append(times, times[-1] + period),
                                                          np.vstack([joints, joints[-1]]).T)),
    )
    builder.Connect(commands.get_output_port(), cell.GetInputPort("robot.position_commanded"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    station_context = cell.GetMyMutableContextFromRoot(context)
    station.initialize(context, scenario.q_start)
    target_port = cell.GetInputPort("visualization.end_effector_target") if replay else None
    if replay:
        station.visualizer.StartRecording()
    ee_port = cell.GetOutputPort("robot.end_effector_pose")
    position_error = np.empty(len(times))
    orientation_error = np.empty(len(times))
    ee = np.empty((len(times), 3))
    bar = _progress_bar(len(times), progress, f"plant {scenario.name}")
    wall_start = time.perf_counter()
    for k, t in enumerate(times):
        if target_port is not None:
            target_port.FixValue(station_context, RigidTransform(pose_from_vector(targets[k])))
        simulator.AdvanceTo(t + 0.5 * period)
        X_BE = ee_port.Eval(station_context).GetAsMatrix4()
        ee[k] = X_BE[:3, 3]
        position_error[k] = float(np.linalg.norm(X_BE[:3, 3] - targets[k, :3]))
        orientation_error[k] = orientation_distance(X_BE[:3, :3], rotation_from_euler(*targets[k, 3:]))
        if bar is not None and k % 100 == 0:
            bar.update(min(100, len(times) - k))
    wall_time = time.perf_counter() - wall_start
    if bar is not None:
        bar.close()
    if replay:
        save_replay(station, out_dir / "replay.html")
    np.savez_compressed(out_dir / "plant_signals.npz", time=times + 0.5 * period,
                        end_effector_position=ee, position_error=position_error,
                        orientation_error=orientation_error)
    return ee, {
        "what": "the IK's joint commands into the simulated cell (PowerCube ramps at "
                f"Vel% {scenario.robot.velocity_percent:g}, Acc% {scenario.robot.acceleration_percent:g}), "
                "open loop; errors of the true EE against the targets, sampled mid-period",
        "errors": {
            label: _error_stats(
                segment == label if label != "all" else np.ones(len(times), dtype=bool),
                position_error, orientation_error,
            )
            for label in ["all", "TG1", "C->B", "B->A", "A->B", "rest"]
            if label == "all" or np.any(segment == label)
        },
        "wall_time_s": wall_time,
        "real_time_factor": float(times[-1] / wall_time),
    }


def _error_stats(mask, position_error, orientation_error) -> dict:
    return {
        "max_position_mm": float(position_error[mask].max() * 1e3),
        "rms_position_mm": float(np.sqrt(np.mean(position_error[mask] ** 2)) * 1e3),
        "max_orientation_deg": float(np.degrees(orientation_error[mask].max())),
        "rms_orientation_deg": float(np.degrees(np.sqrt(np.mean(orientation_error[mask] ** 2)))),
    }


def _progress_bar(total: int, enabled: bool, description: str):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=description, unit="step", mininterval=0.5)


def _plot(path, scenario, times, targets, reached, joints, iterations, residual, converged,
          direction, plant_ee=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # Two axes perpendicular to the slide for the cross-track errors.
    helper = np.array([0.0, 0.0, 1.0]) if abs(direction[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    across = np.cross(helper, direction)
    across /= np.linalg.norm(across)
    up = np.cross(direction, across)
    error = reached[:, :3] - targets[:, :3]

    figure, axes = plt.subplots(4, 1, figsize=(10, 12), sharex=True)
    axes[0].plot(times, targets[:, :3] @ direction * 1e3, label="target")
    axes[0].plot(times, reached[:, :3] @ direction * 1e3, "--", label="IK -> FK (true arm)")
    if plant_ee is not None:
        axes[0].plot(times, plant_ee @ direction * 1e3, ":", label="simulated plant")
    axes[0].set_ylabel("along slide [mm]")
    axes[0].legend(loc="best")
    axes[0].set_title(f"{scenario.name}: kinematic preview (TG -> IK -> FK, open loop)")
    axes[1].plot(times, error @ direction * 1e3, label="along slide")
    axes[1].plot(times, error @ across * 1e3, label="across slide")
    axes[1].plot(times, error @ up * 1e3, label="normal")
    if plant_ee is not None:
        plant_error = plant_ee - targets[:, :3]
        axes[1].plot(times, plant_error @ direction * 1e3, ":", label="plant, along slide")
        axes[1].plot(times, np.linalg.norm(plant_error, axis=1) * 1e3, ":", label="plant, |error|")
    axes[1].set_ylabel("EE position error [mm]")
    axes[1].legend(loc="best")
    axes[2].plot(times, np.degrees(joints))
    axes[2].set_ylabel("joint angles [deg]")
    axes[2].legend([f"q{i + 1}" for i in range(7)], loc="best", ncol=7, fontsize=8)
    axes[3].plot(times, iterations, label="iterations")
    axes[3].set_ylabel("IK iterations")
    twin = axes[3].twinx()
    twin.semilogy(times, np.maximum(residual, 1e-12), color="tab:red", label="residual")
    twin.set_ylabel("IK residual [mm or deg]")
    failed = ~converged
    if np.any(failed):
        axes[3].plot(times[failed], iterations[failed], "kx", label="not converged")
    axes[3].legend(loc="upper left")
    axes[3].set_xlabel("time [s]")
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
