"""The compiled sample record behind the camera's A/D (optiguide/systems/sample_record.py)."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from optiguide.systems.sample_record import sample_record


def _recording(record):
    """The record fed the time itself (in ms) and a second channel 1000 + time."""
    builder = DiagramBuilder()
    clock = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(
        [0.0, 100.0], np.array([[0.0, 100000.0], [1000.0, 101000.0]]))))
    record = builder.AddSystem(record)
    builder.Connect(clock.get_output_port(), record.GetInputPort("signal"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    return simulator, lambda: record.GetOutputPort("record").Eval(record.GetMyContextFromRoot(
        simulator.get_context())).reshape(-1, 2)


def test_sample_record_holds_the_last_window_oldest_first_zero_before():
    simulator, read = _recording(sample_record(0.001, 2, 5))
    simulator.AdvanceTo(0.0025)  # latched at 0, 1, 2 ms
    np.testing.assert_allclose(read(), [[0, 0], [0, 0], [0, 1000], [1, 1001], [2, 1002]], atol=1e-9)
    simulator.AdvanceTo(0.0425)
    np.testing.assert_allclose(read()[:, 0], [38, 39, 40, 41, 42], atol=1e-9)
    simulator, read = _recording(sample_record(0.001, 2, 1))  # the window-1 branch
    simulator.AdvanceTo(0.0075)
    np.testing.assert_allclose(read(), [[7, 1007]], atol=1e-9)
    with pytest.raises(ValueError, match="offset"):
        sample_record(0.001, 2, 5, offset=0.001)
