"""The simulated cell on its own: the robot holds its start pose while the slide runs
its program, or replays a closed-loop run's recorded IK output (the same motion without
the controller). Used by ``scripts/station_replay.py`` and ``scripts/benchmark_sim.py``."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from optiguide.camera.multiplexing import scenario_multiplexing
from optiguide.kinematics import forward_kinematics
from optiguide.scenario import Scenario
from optiguide.station import Station, build_station


@dataclass
class StationRun:
    station: Station
    simulated_time: float
    wall_time: float

    @property
    def real_time_factor(self) -> float:
        return self.simulated_time / self.wall_time


def rest_simulator(scenario: Scenario, slide_start_time: float = 0.5, meshcat: Meshcat | None = None):
    """The station with the robot commanded to hold ``scenario.q_start``, the slide on its
    program from ``slide_start_time``: (simulator, initialised; station)."""
    station = build_station(scenario, slide_start_time=slide_start_time, meshcat=meshcat,
                            multiplexing=scenario_multiplexing(scenario))
    simulator = Simulator(station.diagram)
    context = simulator.get_mutable_context()
    station.initialize(context, scenario.q_start)
    station.diagram.GetInputPort("robot.position_commanded").FixValue(context, scenario.q_start)
    if meshcat is not None:
        # The commanded pose, drawn as the target frame.
        X_BE_target = RigidTransform(forward_kinematics(scenario.q_start))
        station.diagram.GetInputPort("visualization.end_effector_target").FixValue(
            context, X_BE_target
        )
    simulator.Initialize()
    return simulator, station


def run_station(scenario: Scenario, duration: float, slide_start_time: float = 0.5,
                meshcat: Meshcat | None = None, record: bool = False,
                progress: bool = False) -> StationRun:
    """Simulates the station for ``duration`` seconds with the robot commanded to hold
    ``scenario.q_start``; returns the station (for its replay) and the timing."""
    simulator, station = rest_simulator(scenario, slide_start_time, meshcat)
    context = simulator.get_mutable_context()
    if record:
        if station.visualizer is None:
            raise ValueError("recording needs a Meshcat")
        station.visualizer.StartRecording()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=round(duration, 3), unit="sim s", desc=f"station {scenario.name}")
    wall_start = time.perf_counter()
    step = 0.5
    while context.get_time() < duration - 1e-9:
        t_next = min(duration, context.get_time() + step)
        simulator.AdvanceTo(t_next)
        if bar is not None:
            bar.update(round(t_next - bar.n, 3))
    wall_time = time.perf_counter() - wall_start
    if bar is not None:
        bar.close()
    return StationRun(station, context.get_time(), wall_time)


def replay_simulator(scenario: Scenario, logged_times, position_commanded, slide_start_time: float,
                     control_period: float, log_period: float = 0.01, camera_record: bool = True,
                     stand_in_timings: dict | None = None):
    """The station alone, its robot commanded by a closed-loop run's recorded IK output:
    with that run's ``slide_start_time`` the cell makes the same motions, without a
    controller block (the cost of the cell itself).

    ``position_commanded[k]`` (n, 7) [rad] is the IK output as the run's log sink saw it
    at ``logged_times[k]``: the IK set it at the control tick before, and the robot block
    (1 ms) took it up one robot tick after that tick (at the tick itself it still read
    the old value). A compiled TrajectorySource holds each command from half a robot
    tick after the IK's tick, so that it changes between two robot ticks, never on one;
    ``scenario.q_start`` before the first. The joints are logged every ``log_period``;
    ``camera_record`` as in :func:`~optiguide.station.build_station`. With
    ``stand_in_timings`` (:func:`~optiguide.experiments.controller_floor.block_timings`)
    the seed controller's do-nothing stand-ins run beside the cell (the closed loop's
    floor; they command nothing).

    Returns (simulator, initialised at rest at q_start; station; the joints' sink)."""
    times = np.asarray(logged_times, dtype=float)
    commands = np.asarray(position_commanded, dtype=float)
    if commands.shape != (len(times), 7) or len(times) == 0 or np.any(np.diff(times) <= 0.0):
        raise ValueError("replay_simulator needs increasing times (n) and commands (n, 7)")
    builder = DiagramBuilder()
    station = build_station(scenario, slide_start_time=slide_start_time, camera_record=camera_record,
                            multiplexing=scenario_multiplexing(scenario))
    cell = builder.AddNamedSystem("station", station.diagram)
    robot_tick = station.powercube.GetUniquePeriodicDiscreteUpdateAttribute().period_sec()
    breaks = np.concatenate([[0.0], times - control_period + 0.5 * robot_tick])
    samples = np.vstack([scenario.q_start, commands])
    source = builder.AddNamedSystem(
        "recorded_commands", TrajectorySource(PiecewisePolynomial.ZeroOrderHold(breaks, samples.T)))
    builder.Connect(source.get_output_port(), cell.GetInputPort("robot.position_commanded"))
    if stand_in_timings is not None:
        from optiguide.experiments.controller_floor import add_stand_in_controller

        add_stand_in_controller(builder, cell, stand_in_timings)
    joints = LogVectorOutput(cell.GetOutputPort("robot.position_measured"), builder, log_period)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    station.initialize(simulator.get_mutable_context(), scenario.q_start)
    simulator.Initialize()
    return simulator, station, joints
