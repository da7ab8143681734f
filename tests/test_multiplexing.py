"""The diode schedule (optiguide/camera/multiplexing.py): the seed's timing, its
validation, and the one place a different slot length is set."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from optiguide.camera.multiplexing import Multiplexing, MultiplexingError, scenario_multiplexing
from optiguide.errors import ConfigurationError
from optiguide.kinematics import AMTEC_R7, NUM_JOINTS
from optiguide.scenario import load_scenario

DIAGRAMS = Path(__file__).resolve().parents[1] / "diagrams"
EXPERIMENT_1 = DIAGRAMS / "experiment1.yaml"
# The object rests at the slide origin, where the cameras see the diodes at q_start.
STATIONARY = DIAGRAMS / "stationary.yaml"


class _FakeMeshcat:
    """What the diode glow asks of Meshcat, recorded: (time, diode, visible)."""

    def __init__(self):
        self.visible = []

    def SetObject(self, *args):
        pass

    def SetTransform(self, *args):
        pass

    def SetProperty(self, path, name, value, t):
        self.visible.append((round(t, 9), int(path.rsplit("_", 1)[1]) - 1, value))


def _glow_schedule(multiplexing, until):
    """{publish time: the diodes drawn lit} of the station's diode glow up to ``until``."""
    from optiguide.cell import tetrahedron_diodes
    from optiguide.station import _DiodeGlow

    meshcat = _FakeMeshcat()
    glow = _DiodeGlow(meshcat, tetrahedron_diodes(), multiplexing)
    context = glow.CreateDefaultContext()
    glow.GetInputPort("end_effector_pose").FixValue(context, RigidTransform())
    Simulator(glow, context).AdvanceTo(until)
    lit = {}
    for t, diode, visible in meshcat.visible:
        lit.setdefault(t, [])
        if visible:
            lit[t].append(diode)
    return lit


def test_the_seeds_schedule_four_20_ms_slots_a_pause_and_1_ms_samples():
    m = Multiplexing()
    assert (m.samples_per_slot, m.samples_per_cycle, m.first_settled_sample, m.record_samples) == (20, 100, 4, 101)
    assert (m.cycle_duration, m.frame_period, m.pause_duration, m.num_diodes) == (0.1, 0.1, 0.02, 4)
    assert m.settled_samples_per_slot == 16 and list(m.settled_slot_samples(1)) == list(range(24, 40))
    assert [m.slot_of_sample(k) for k in (0, 19, 20, 99, 100, 184)] == [(0, 0), (0, 19), (1, 0), (4, 19),
                                                                        (0, 0), (4, 4)]
    assert [m.is_settled(w) for w in (3, 4)] == [False, True]
    assert m.frame_end_sample(2) == 300, "cycle 2 is read after the next cycle's first sample"
    lit = [m.diode_lit_index(k * 0.001 + 0.0005) for k in range(200)]
    assert lit == list(np.tile(np.repeat([0, 1, 2, 3, -1], 20), 2))
    assert m.diodes_lit(0.0305) == (False, True, False, False) and not any(m.diodes_lit(0.085))
    assert m.switching_events == ((0.02, 0.0),)
    assert _glow_schedule(m, 0.1) == {round(0.02 * k, 9): ([] if k % 5 == 4 else [k % 5]) for k in range(6)}


def test_the_colour_schedule_lights_every_diode_but_in_its_dark_interval():
    m = Multiplexing(mode="colour")
    assert (m.colour, m.frame_period, m.dark_samples, m.record_samples) == (True, 0.001, 6, 101)
    assert m.frame_end_sample(250) == 250, "a frame is one sample"
    assert [k for k in range(100, 110) if m.is_dark(k)] == list(range(100, 106))
    assert [k for k in range(100, 110) if m.measures_background(k)] == [104, 105]
    assert m.diodes_lit(0.1055) == (False,) * 4 and m.diodes_lit(0.1065) == (True,) * 4
    assert m.switching_events == ((0.1, 0.0), (0.1, 0.006))
    assert _glow_schedule(m, 0.2) == {0.0: [], 0.006: [0, 1, 2, 3], 0.1: [], 0.106: [0, 1, 2, 3], 0.2: []}, \
        "Meshcat draws every diode lit but in the dark interval"
    with pytest.raises(ValueError, match="diodes_lit"):
        m.diode_lit_index(0.05)


@pytest.mark.parametrize("fields, names", [
    (dict(mode="rainbow"), "camera.multiplexing"),
    (dict(slot_duration=0.0205), r"slot_duration .*whole number.*e\.g\. 0\.02"),
    (dict(slot_duration=0.0), "slot_duration"),
    (dict(sample_period=-0.001), "sample_period"),
    (dict(settling_time=0.020), "settling_time"),
    (dict(settling_time=-0.001), "settling_time"),
    (dict(mode="colour", dark_duration=0.004), "dark_duration"),
    (dict(mode="colour", dark_duration=0.0065), "dark_duration"),
])
def test_a_schedule_that_cannot_be_sampled_is_refused_by_name(fields, names):
    with pytest.raises(MultiplexingError, match=names) as refused:
        Multiplexing(**fields)
    assert isinstance(refused.value, ConfigurationError), "the command line prints it as one line"


def test_a_scenario_runs_its_modes_schedule():
    scenario = load_scenario(EXPERIMENT_1)
    assert scenario_multiplexing(scenario) == Multiplexing()
    colour = dataclasses.replace(scenario, camera=dataclasses.replace(scenario.camera, multiplexing="colour"))
    assert scenario_multiplexing(colour) == Multiplexing(mode="colour")


def test_a_25_ms_slot_set_in_one_place_reaches_the_cell_the_camera_and_the_controllers():
    """The newcomer's path "change the slot length": one Multiplexing, handed to the camera
    config and from there to the station; every block follows it. Fails wherever a copy
    of the seed's 20 ms timing (a record of 101 samples, a 100 ms period, a 20 ms glow)
    is still used."""
    from optiguide.camera.calibration.noise import settled_samples
    from optiguide.cell import scenario_cell
    from optiguide.control_diagram import make_camera_config
    from optiguide.control_law import diode_positions_in_base, end_effector_poses
    from optiguide.estimation import ObjectMotionFilterConfig
    from optiguide.station import build_station
    from optiguide.systems.control import TimeConsistentObjectPose
    from optiguide.systems.object_motion import ObjectMotionEstimator
    from optiguide.systems.stereo_camera import StereoCameraSystem

    slot = Multiplexing(slot_duration=0.025)
    assert (slot.samples_per_slot, slot.samples_per_cycle, slot.record_samples) == (25, 125, 126)
    scenario = load_scenario(STATIONARY)
    cell = scenario_cell(scenario)
    camera_config = dataclasses.replace(make_camera_config(scenario, cell), multiplexing=slot)

    # The cell records what this camera reads: 126 instants, 1 ms apart.
    station = build_station(scenario, slide_start_time=100.0, multiplexing=camera_config.multiplexing)
    assert station.diagram.GetOutputPort("record.object_to_end_effector_samples").size() == 126 * 12
    assert station.diagram.GetOutputPort("record.position_measured").size() == 126 * NUM_JOINTS
    hold = station.diagram.GetSubsystemByName("camera_sample_record").GetSubsystemByName("hold")
    assert hold.period() == slot.sample_period
    slower = build_station(scenario, slide_start_time=100.0, camera_record=True,
                           multiplexing=Multiplexing(sample_period=0.002, slot_duration=0.024))
    assert slower.diagram.GetSubsystemByName("camera_sample_record").GetSubsystemByName("hold").period() == 0.002
    assert slower.diagram.GetOutputPort("record.position_measured").size() == 61 * NUM_JOINTS

    # The controllers that read the joint record take the same length and period.
    per_diode = TimeConsistentObjectPose(AMTEC_R7, camera_config, offset=0.00075)
    estimator = ObjectMotionEstimator(AMTEC_R7, camera_config, ObjectMotionFilterConfig(), cell.X_BO_at_origin,
                                      np.tile(np.eye(3), (4, 1, 1)), offset=0.00075)
    for system in (per_diode, estimator):
        assert system.GetInputPort("position_measured_record").size() == 126 * NUM_JOINTS
        assert system.GetUniquePeriodicDiscreteUpdateAttribute().period_sec() == 0.125
    # Their per-diode means run over the 25 ms slots' settled samples (4 .. 24 of each).
    Q = scenario.q_start + np.linspace(0.0, 0.05, 125)[:, None]
    p_BL = diode_positions_in_base(Q, camera_config.p_EL, AMTEC_R7, slot)
    for i in range(4):
        X_BE = end_effector_poses(Q[25 * i + 4:25 * i + 25], AMTEC_R7)
        np.testing.assert_allclose(p_BL[i], np.mean(X_BE[:, :3, :3] @ camera_config.p_EL[i] + X_BE[:, :3, 3], 0),
                                   rtol=0, atol=1e-15)
    assert settled_samples(camera_config) == 21

    # The camera on the cell: a cycle every 125 ms, slots time-stamped on the 25 ms grid.
    builder = DiagramBuilder()
    cell_system = builder.AddNamedSystem("station", station.diagram)
    camera = builder.AddNamedSystem("stereo_camera", StereoCameraSystem(
        camera_config, seed=0, record_length=camera_config.multiplexing.record_samples))
    builder.Connect(cell_system.GetOutputPort("record.object_to_end_effector_samples"),
                    camera.GetInputPort("object_to_end_effector_samples"))
    builder.ExportInput(cell_system.GetInputPort("robot.position_commanded"), "position_commanded")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    station.initialize(context, scenario.q_start)
    diagram.GetInputPort("position_commanded").FixValue(context, scenario.q_start)
    timing = camera.GetUniquePeriodicDiscreteUpdateAttribute()
    assert (timing.period_sec(), timing.offset_sec()) == (0.125, 0.0005)
    simulator.AdvanceTo(2 * 0.125 + 0.0008)
    camera_context = camera.GetMyContextFromRoot(context)
    assert camera.GetOutputPort("cycle_index").Eval(camera_context)[0] == 1
    assert list(camera.GetOutputPort("cycle_counts").Eval(camera_context)) == [2.0, 0.0]
    # Slot i of cycle 1: samples 125 + 25 i + 4 .. 125 + 25 i + 24, mean 125 + 25 i + 14.
    np.testing.assert_allclose(camera.GetOutputPort("slot_times").Eval(camera_context),
                               (125 + 25 * np.arange(5) + 14) * 0.001, rtol=0, atol=1e-12)
    sums = camera.GetOutputPort("diode_signals").Eval(camera_context)[:30].reshape(2, 5, 3)[..., 2]
    assert np.all(sums[:, :4] > 5 * sums[:, 4:]), "the four diodes lit in their slots, the pause dark"

    # What Meshcat draws: one diode per 25 ms slot, then the pause.
    assert _glow_schedule(camera_config.multiplexing, 0.25) == {
        round(0.025 * k, 9): ([] if k % 5 == 4 else [k % 5]) for k in range(11)}
