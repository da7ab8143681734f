"""The benchmark scripts' shared helpers (optiguide/benchmarking.py)."""

import numpy as np
from pydrake.systems.analysis import Simulator

import optiguide.systems.powercube_model as powercube_model
from optiguide.benchmarking import CallbackTimes


def test_callback_times_count_every_update_and_restore_the_methods():
    original = powercube_model.PowerCubeRampModel._update
    with CallbackTimes([powercube_model]) as times:
        ramp = powercube_model.PowerCubeRampModel(np.ones(2), np.ones(2), np.full(2, 3.0))
        context = ramp.CreateDefaultContext()
        ramp.GetInputPort("position_commanded").FixValue(context, [0.5, -0.5])
        Simulator(ramp, context).AdvanceTo(0.0105)  # updates at 0, 1, ..., 10 ms
        rows = times.per_step(10)
    assert powercube_model.PowerCubeRampModel._update is original, "restored on exit"
    assert rows["PowerCubeRampModel._update"]["calls"] == 11
    assert rows["PowerCubeRampModel._update"]["us_per_step"] > 0.0
    position = context.get_discrete_state(0).get_value()[:2]
    assert position[0] > 0.0 > position[1], "the wrapped update still ramps towards the targets"


def test_callback_times_per_step_arithmetic_reset_and_restoring_after_a_twice_named_module_or_an_error():
    original = powercube_model.PowerCubeRampModel._update
    with CallbackTimes([powercube_model, powercube_model]) as times:  # named twice: wrapped once
        ramp = powercube_model.PowerCubeRampModel(np.ones(2), np.ones(2), np.full(2, 3.0))
        context = ramp.CreateDefaultContext()
        ramp.GetInputPort("position_commanded").FixValue(context, [0.5, -0.5])
        simulator = Simulator(ramp, context)
        simulator.AdvanceTo(0.0045)
        times.reset()
        simulator.AdvanceTo(0.0095)  # updates at 5 ... 9 ms
        calls, total = times.calls["PowerCubeRampModel._update"]
        rows = times.per_step(10)
    assert powercube_model.PowerCubeRampModel._update is original
    assert calls == 5
    np.testing.assert_allclose(rows["PowerCubeRampModel._update"]["us_per_call"], 1e6 * total / 5)
    np.testing.assert_allclose(rows["PowerCubeRampModel._update"]["us_per_step"], 1e6 * total / 10)
    try:
        with CallbackTimes([powercube_model]):
            raise RuntimeError("inside")
    except RuntimeError:
        pass
    assert powercube_model.PowerCubeRampModel._update is original, "restored after an error in the body"


def _python_blocks_outside_the_station(diagram) -> dict:
    from pydrake.systems.framework import LeafSystem

    return {system.get_name(): system for system in diagram.GetSystems()
            if isinstance(system, LeafSystem) and type(system).__module__.startswith("optiguide.")}


def test_the_stand_in_controller_has_every_python_block_of_the_seed_controller_with_its_timing(tmp_path):
    """The closed loop's floor in scripts/benchmark_sim.py stands in for every Python
    LeafSystem of the seed's controller, each updating at its block's period and offset:
    a block added to the controller, or a changed period, must show up here."""
    from optiguide.control_diagram import build_control_diagram
    from optiguide.experiments.closed_loop import run_closed_loop
    from optiguide.experiments.controller_floor import STAND_INS, block_timings
    from optiguide.experiments.station_run import replay_simulator
    from optiguide.scenario import load_scenario
    from tests.test_station import EXPERIMENT_1

    scenario = load_scenario(EXPERIMENT_1)
    control = build_control_diagram(scenario)
    blocks = _python_blocks_outside_the_station(control.diagram)
    assert set(blocks) == set(STAND_INS), "one stand-in for each Python block of the seed's controller"
    timings = block_timings(control.systems)
    assert timings["forward_kinematics"] == (scenario.controller.period, 0.0)
    assert timings["stereo_camera"][0] == 0.1 and timings["correction"][0] == 0.1

    summary = run_closed_loop(scenario, out_dir=tmp_path, progress=False, end_time=0.5)
    signals = np.load(tmp_path / "signals.npz")
    runs = {}
    for stand_ins in (None, timings):
        simulator, _, joints = replay_simulator(scenario, signals["time"], signals["position_commanded"],
                                                summary["visual_loop_on_at_s"], scenario.controller.period,
                                                stand_in_timings=stand_ins)
        simulator.AdvanceTo(0.455)
        runs[stand_ins is None] = (simulator, joints.FindLog(simulator.get_context()).data().copy())
    np.testing.assert_array_equal(runs[False][1], runs[True][1], err_msg="the stand-ins must not move the arm")
    simulator = runs[False][0]
    floor = simulator.get_system()
    context = simulator.get_context()
    stand_in = _python_blocks_outside_the_station(floor)
    fk = stand_in["forward_kinematics"].GetOutputPort("y").Eval(stand_in["forward_kinematics"].GetMyContextFromRoot(context))
    # Its last update was at 0.45 s; the log sink published the joints at the same instant.
    np.testing.assert_array_equal(fk, runs[False][1][:6, 45], err_msg="the FK stand-in copies the joints every 10 ms")
    camera = stand_in["stereo_camera"].GetOutputPort("y").Eval(stand_in["stereo_camera"].GetMyContextFromRoot(context))
    assert camera.shape == (13,) and np.all(np.isfinite(camera)) and np.any(camera != 0.0), \
        "the camera stand-in read the station's sample record at 0.4005 s"
