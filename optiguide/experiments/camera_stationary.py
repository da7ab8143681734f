"""The camera alone, object and robot still, loop open (seed Fig. 7.1-7.2): the visual EE
pose error P_e - P_e* over time. Used by scripts/camera_stationary.py and the tests."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from optiguide.camera.parameters import Disturbances, StereoCameraParameters, stereo_camera_parameters
from optiguide.cell import reference_cell
from optiguide.control_law import visual_pose_error
from optiguide.kinematics import forward_kinematics, pose_vector
from optiguide.reference import Q_REF
from optiguide.systems.stereo_camera import StereoCameraSystem, still_pose_samples


@dataclass
class StationaryRun:
    # Cycle end times [s], and the error P_e - P_e* per cycle: x, y, z [mm], angles [deg].
    times: np.ndarray
    errors: np.ndarray
    valid: np.ndarray
    wall_time: float


def reference_camera(disturbances: Disturbances | None = None, **fields
                     ) -> tuple[StereoCameraParameters, np.ndarray, np.ndarray]:
    """The camera of the reference cell (Tables 6.1, 6.2) with the EE at its home pose:
    (the camera's parameters, X_BE_home, X_BO at the slide origin). ``disturbances``:
    the light's (default: SPEC §5.3's); ``fields``: any other of
    :class:`~optiguide.camera.parameters.StereoCameraParameters`."""
    X_BE = forward_kinematics(Q_REF)
    cell = reference_cell(X_BE, [0.0, 1.0, 0.0])
    if disturbances is not None:
        fields["disturbances"] = disturbances
    return stereo_camera_parameters(cell, **fields), X_BE, cell.X_BO(0.0)


def run_stationary(duration: float, config: StereoCameraParameters, X_BE: np.ndarray,
                   X_BO: np.ndarray, seed: int = 0) -> StationaryRun:
    builder = DiagramBuilder()
    camera = builder.AddNamedSystem("stereo_camera", StereoCameraSystem(config, seed))
    builder.ExportInput(camera.GetInputPort("object_to_end_effector_samples"),
                        "object_to_end_effector_samples")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.GetInputPort("object_to_end_effector_samples").FixValue(
        context, still_pose_samples(np.linalg.inv(X_BO) @ X_BE, config))
    camera_context = camera.GetMyContextFromRoot(context)
    P_e = pose_vector(X_BE)
    times, errors, valid = [], [], []
    cycle = config.multiplexing.cycle_duration
    wall_start = time.perf_counter()
    for n in range(1, int(round(duration / cycle)) + 1):
        simulator.AdvanceTo(n * cycle + camera.evaluation_delay + 0.1 * config.multiplexing.sample_period)
        X_OE = camera.GetOutputPort("object_to_end_effector").Eval(camera_context).GetAsMatrix4()
        # Loop open, object still: X_BO,est is the true X_BO, so P_e* = X_BO X_OE (eq. 6.74).
        difference = visual_pose_error(P_e, X_BO, X_OE)
        times.append(n * cycle)
        errors.append(np.concatenate([difference[:3] * 1e3, np.degrees(difference[3:])]))
        valid.append(camera.GetOutputPort("pose_valid").Eval(camera_context)[0] == 1.0)
    return StationaryRun(np.array(times), np.array(errors), np.array(valid),
                         time.perf_counter() - wall_start)


@dataclass
class EstimatorAtRest:
    """The camera and the feed-forward controller's object-motion estimator wired alone,
    object and EE still (:func:`estimator_at_rest`)."""

    simulator: Simulator
    camera: StereoCameraSystem
    estimator: object  # an optiguide.systems.object_motion.ObjectMotionEstimator

    def object_motion(self) -> np.ndarray:
        """The estimator's ``object_motion`` vector now."""
        context = self.estimator.GetMyContextFromRoot(self.simulator.get_context())
        return self.estimator.GetOutputPort("object_motion").Eval(context)


def estimator_at_rest(config: StereoCameraParameters, X_BE: np.ndarray, X_BO: np.ndarray, seed: int = 0,
                      X_BO_initial: np.ndarray | None = None, updates: str = "cycle", start_time: float = 0.0,
                      joints: np.ndarray = Q_REF) -> EstimatorAtRest:
    """The camera (``seed``) and an ObjectMotionEstimator (default filter, the camera's
    diode covariances at the set pose, offset 0.75 ms) with the EE at X_BE (the FK of
    ``joints``, the record's every sample) and the object at X_BO; the estimate starts at
    ``X_BO_initial`` (default X_BO). ``updates``: "cycle" or "slot" (the camera's slot
    outputs wired instead of its cycle's; the colour camera's per-sample updates either
    way). Used by the tests and scripts/estimate_extrapolation.py."""
    from optiguide.estimation import ObjectMotionFilterConfig, diode_point_covariances
    from optiguide.kinematics import AMTEC_R7
    from optiguide.systems.object_motion import UPDATE_TIMINGS, ObjectMotionEstimator

    if updates not in UPDATE_TIMINGS:
        raise ValueError(f"updates must be one of {UPDATE_TIMINGS}, got {updates!r}")
    record = config.multiplexing.record_samples
    per_slot = updates == "slot" and not config.multiplexing.colour
    X_OE = np.linalg.inv(X_BO) @ X_BE
    builder = DiagramBuilder()
    camera = builder.AddNamedSystem("camera", StereoCameraSystem(config, seed, record_length=record,
                                                                 slot_results=per_slot))
    estimator = builder.AddNamedSystem("estimator", ObjectMotionEstimator(
        AMTEC_R7, config, ObjectMotionFilterConfig(), X_BO if X_BO_initial is None else X_BO_initial,
        diode_point_covariances(config, X_OE), offset=0.00075, start_time=start_time,
        updates="slot" if per_slot else "cycle"))
    ports = ("slot_point", "slot_time", "slot_index") if per_slot else ("diode_points", "cycle_index", "slot_times")
    for port in ports:
        builder.Connect(camera.GetOutputPort(port), estimator.GetInputPort(port))
    builder.ExportInput(camera.GetInputPort("object_to_end_effector_samples"), "samples")
    builder.ExportInput(estimator.GetInputPort("position_measured_record"), "joints")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.GetInputPort("samples").FixValue(context, still_pose_samples(X_OE, config, record))
    diagram.GetInputPort("joints").FixValue(context, np.tile(np.asarray(joints, dtype=float), record))
    return EstimatorAtRest(simulator, camera, estimator)
