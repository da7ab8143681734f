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
