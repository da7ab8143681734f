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
