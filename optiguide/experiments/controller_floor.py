"""Do-nothing stand-ins for the seed controller's Python LeafSystems: the floor under
the closed loop's cost in ``scripts/benchmark_sim.py``.

Each stand-in has the ports that carry its block's signal, the period and offset of its
block's update (read from the built control diagram, so they cannot drift apart) and the
size of its block's main state, and its update does the least any block must: it reads
its input and writes that into its state. The output calculations (pose difference,
deadband, P gain) pass their input on. The cell replaying a closed-loop run's IK output
(:func:`optiguide.experiments.station_run.replay_simulator`) makes the motion, so the
arm moves as in the closed loop while the stand-ins compute nothing of it.

What is left out (compiled, or not in the seed's controller): TG1's sources and sample
holds, the pose sum, the log sink. So the floor is a lower bound of what the seed's
block structure costs with Python LeafSystems, whatever the blocks compute.
"""

from __future__ import annotations

from pydrake.systems.framework import DiagramBuilder, LeafSystem

from optiguide.kinematics import NUM_JOINTS

# The blocks of the seed's controller that are Python LeafSystems: name -> (the station
# output it reads, or the block it reads; the size of its main state; None for an output
# calculation). The camera's state is its X_OE (9 + 3) and validity.
STAND_INS = {
    "stereo_camera": ("record.object_to_end_effector_samples", 13),
    "forward_kinematics": ("robot.position_measured", 6),
    "visual_pose_difference": ("stereo_camera", None),
    "deadband": ("visual_pose_difference", None),
    "p_controller": ("deadband", None),
    "correction": ("p_controller", 12),
    "trajectory_generator_2": ("correction", 6),
    "inverse_kinematics": ("trajectory_generator_2", NUM_JOINTS),
}


class StandInUpdate(LeafSystem):
    """A block's periodic update that copies its input into its state.

    Input  u (n_in); Output y (n_state): the input's first n_state entries at the last
    update (the rest zero when the input is shorter)."""

    def __init__(self, input_size: int, state_size: int, period: float, offset: float):
        super().__init__()
        self._input = self.DeclareVectorInputPort("u", input_size)
        self._copied = min(input_size, state_size)
        state = self.DeclareDiscreteState(state_size)
        self.DeclarePeriodicDiscreteUpdateEvent(period, offset, self._update)
        self.DeclareStateOutputPort("y", state)

    def _update(self, context, discrete_state):
        copied = self._copied
        discrete_state.get_mutable_value()[:copied] = self._input.Eval(context)[:copied]


class StandInCalc(LeafSystem):
    """An output calculation that passes its input on.

    Input u (n_in); Output y (6): the input's first six entries (a pose difference)."""

    def __init__(self, input_size: int):
        super().__init__()
        self._input = self.DeclareVectorInputPort("u", input_size)
        self.DeclareVectorOutputPort("y", 6, self._calc, prerequisites_of_calc={self._input.ticket()})

    def _calc(self, context, output):
        output.SetFromVector(self._input.Eval(context)[:6])


def block_timings(control_systems: dict) -> dict:
    """name -> (period, offset) of each stand-in's block's periodic update in a built
    seed-controller diagram's ``systems`` (``ControlDiagram.systems`` plus its camera
    under ``stereo_camera``); None for an output calculation."""
    timings = {}
    for name, (_, state_size) in STAND_INS.items():
        if state_size is None:
            timings[name] = None
            continue
        attribute = control_systems[name].GetUniquePeriodicDiscreteUpdateAttribute()
        timings[name] = (attribute.period_sec(), attribute.offset_sec())
    return timings


def add_stand_in_controller(builder: DiagramBuilder, station_system, timings: dict) -> dict:
    """Adds the stand-ins of :data:`STAND_INS` with ``timings`` (:func:`block_timings`),
    wired to ``station_system``'s outputs and to each other as their blocks are; returns
    name -> stand-in. Nothing is connected back to the station."""
    stand_ins = {}
    for name, (source, state_size) in STAND_INS.items():
        port = stand_ins[source].get_output_port() if source in stand_ins else station_system.GetOutputPort(source)
        size = port.size()
        if state_size is None:
            system = StandInCalc(size)
        else:
            system = StandInUpdate(size, state_size, *timings[name])
        stand_ins[name] = builder.AddNamedSystem(name, system)
        builder.Connect(port, system.get_input_port())
    return stand_ins
