"""The driver's frames on the bus, below its safety rules: every frame sent is stamped
with the run's clock, logged and counted; every frame received is logged, counted and
sorted into a module's reply (handed to the driver with the module's index) or one to
pass over: a host's frame (another host's, or our own where the bus echoes it), a frame
no module of ours sends (ignored), or bytes that are not an M5 message (malformed).

A failing bus raises ``can.CanError`` to the driver, which HALTs the modules.
"""

from __future__ import annotations

from typing import Callable

import can

from optiguide.powercube.driver_report import Counters
from optiguide.powercube.protocol import (
    BROADCAST_ID,
    GET_BASE,
    REPLY_BASE,
    SET_BASE,
    CommandReply,
    Frame,
    MalformedFrame,
    MotionReply,
    ParameterReply,
    decode,
    frame_bits,
)

# The replies the driver acts on; any other message from a module's reply identifier is ignored.
REPLIES = (MotionReply, ParameterReply, CommandReply)


class BusLink:
    """Frames to and from the modules ``module_ids`` over ``bus`` (not owned: whoever
    opened it shuts it down), stamped with ``now()``, the run's clock. ``frame_log``: a
    ``can.Listener`` that receives every frame sent and received. ``echoes_own_frames``:
    the bus hands our own frames back (python-can's udp_multicast, or a bus with
    receive_own_messages); they are then logged once, as they come back, and not counted
    twice in the bus load."""

    def __init__(self, bus: can.BusABC, now: Callable[[], float], module_ids, counters: Counters,
                 frame_log: can.Listener | None = None, echoes_own_frames: bool = False):
        self.bus = bus
        self.now = now
        self.counters = counters
        self.frame_log = frame_log
        self.echoes_own_frames = echoes_own_frames
        self._module_index = {REPLY_BASE + module_id: k for k, module_id in enumerate(module_ids)}

    def send(self, frame: Frame, stamp: float | None = None) -> None:
        """Sends ``frame``, stamped ``stamp`` (default now). Raises ``can.CanError``."""
        # Stamped with the run's clock (0 = the run's start), in real time too: the log reads
        # in run time, and an emulator on the same clock knows when the frame was sent.
        message = can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=False,
                              timestamp=self.now() if stamp is None else stamp)
        try:
            self.bus.send(message)
        except can.CanError:
            self.counters.send_errors += 1
            raise
        self.counters.frames_sent += 1
        self.counters.bits_sent += frame_bits(len(frame.data))
        if self.frame_log is not None and not self.echoes_own_frames:
            self.frame_log.on_message_received(message)

    def next_reply(self) -> tuple[int, MotionReply | ParameterReply | CommandReply] | None:
        """The next module's reply waiting on the bus, as (module index, reply), passing
        over (and counting) every other frame before it; None once none is waiting.
        Raises ``can.CanError``."""
        while True:
            message = self.bus.recv(timeout=0.0)
            if message is None:
                return None
            if self.frame_log is not None:
                now = self.now()
                if not now - 1.0 <= message.timestamp <= now + 1e-3:
                    # A real interface stamps in its own time (epoch): re-stamped with the
                    # run's clock, as the sent frames are, so that the log reads in one time.
                    message.timestamp = now
                self.frame_log.on_message_received(message)
            if not message.is_extended_id and (message.arbitration_id == BROADCAST_ID
                                               or message.arbitration_id & ~0x1F in (SET_BASE, GET_BASE)):
                self.counters.host_frames_seen += 1
                if not self.echoes_own_frames:  # an echo of our own is counted as sent only
                    self._count_received(message)
                continue
            self._count_received(message)
            k = self._module_index.get(message.arbitration_id)
            if k is None or message.is_extended_id or message.is_remote_frame or message.is_error_frame:
                self.counters.ignored_frames += 1
                continue
            try:
                _, reply = decode(Frame(message.arbitration_id, bytes(message.data)))
            except (MalformedFrame, ValueError):
                self.counters.malformed_frames += 1
                continue
            if not isinstance(reply, REPLIES):
                self.counters.ignored_frames += 1
                continue
            return k, reply

    def _count_received(self, message: can.Message) -> None:
        self.counters.frames_received += 1
        self.counters.bits_received += frame_bits(min(len(message.data), 8))


__all__ = ["BusLink"]
