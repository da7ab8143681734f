"""A compiled record of a signal's last samples, for blocks that need a millisecond
history but need not run every millisecond in Python (the camera's A/D, SPEC §5.2)."""

from __future__ import annotations

from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Demultiplexer, Multiplexer, ZeroOrderHold


def sample_record(period: float, size: int, window: int, offset: float = 0.0) -> Diagram:
    """The last ``window`` samples of a ``size``-vector signal, one every ``period``
    (latched at ``offset`` + k ``period``).

    A delay line of Drake's own (C++) blocks: a ZeroOrderHold of the whole record, fed
    its own output shifted by one sample with the new sample appended. In the cell it
    costs about 15-20 us per latch (benchmark_sim.py measures it), against ~80 us for
    the camera's Python update every millisecond it replaces. A two-level record (blocks
    of 10 latched into a long one every 10 ms) measured no cheaper (20 against 17 us, one
    run each): the cost is Drake's per-event work in the cell, not the copy.

    Input  signal (size)
    Output record (window * size): the last ``window`` samples latched, oldest first.
           Read between two latches this is unambiguous; at a latch's own instant, what
           another block's update sees depends on which event Drake runs first, and
           events of different periods that should coincide may be an ulp apart (k *
           0.1 s is not always m * 0.001 s): read it in between. Before ``window``
           samples have been taken the oldest entries are zero.
    """
    if window < 1 or size < 1 or period <= 0.0 or not 0.0 <= offset < period:
        raise ValueError(f"sample_record needs window >= 1, size >= 1, period > 0, 0 <= offset < period; "
                         f"got {window}, {size}, {period}, {offset}")
    builder = DiagramBuilder()
    hold = builder.AddNamedSystem("hold", ZeroOrderHold(period, window * size, offset))
    if window == 1:
        builder.ExportInput(hold.get_input_port(), "signal")
    else:
        drop_oldest = builder.AddNamedSystem("drop_oldest", Demultiplexer([size, (window - 1) * size]))
        append = builder.AddNamedSystem("append", Multiplexer([(window - 1) * size, size]))
        builder.Connect(hold.get_output_port(), drop_oldest.get_input_port())
        builder.Connect(drop_oldest.get_output_port(1), append.get_input_port(0))
        builder.ExportInput(append.get_input_port(1), "signal")
        builder.Connect(append.get_output_port(), hold.get_input_port())
    builder.ExportOutput(hold.get_output_port(), "record")
    diagram = builder.Build()
    diagram.set_name("sample_record")
    return diagram
