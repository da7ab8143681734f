"""The simulated cell on its own: the robot holds its start pose while the slide runs
its program. Used by ``scripts/station_replay.py`` and ``scripts/benchmark_sim.py``."""

from __future__ import annotations

import time
from dataclasses import dataclass

from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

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


def run_station(scenario: Scenario, duration: float, slide_start_time: float = 0.5,
                meshcat: Meshcat | None = None, record: bool = False,
                progress: bool = False) -> StationRun:
    """Simulates the station for ``duration`` seconds with the robot commanded to hold
    ``scenario.q_start``; returns the station (for its replay) and the timing."""
    station = build_station(scenario, slide_start_time=slide_start_time, meshcat=meshcat)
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
