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
