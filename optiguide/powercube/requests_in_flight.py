"""The driver's requests in flight, at most one per module: when each left the host, what
it carries (a FRAMP_EXT target with the control diagram's time of that command, or a
SET_PARAM of the ramp limits) and how long the host had been held up by then. A reply is
matched to the request it answers; a request unanswered for ``reply_timeout`` of the
host's own time awake is overdue (the time the host itself was held up is not the
module's silence); at a HALT the requests in flight are abandoned, and a late reply to
one is counted, not acted on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from optiguide.powercube.protocol import Parameter


@dataclass
class Request:
    sent_at: float  # on the run's clock (wall time in real time), when the request left
    target: float
    # The diagram's time of the command this request carries [s].
    command_time: float = math.nan
    # The host's held-up time accumulated when the request left [s] (see TickTiming.look).
    held_up_at_send: float = 0.0
    # A SET_PARAM of the ramp limits during the run (the operator's Vel%/Acc%) instead of
    # a FRAMP_EXT: the parameter and the value asked for.
    parameter: Parameter | None = None

    @property
    def name(self) -> str:
        return "FRAMP_EXT" if self.parameter is None else f"SET_PARAM {self.parameter.name}"


class RequestsInFlight:
    """The request in flight of each module (by index), and those abandoned at a HALT."""

    def __init__(self):
        self._in_flight: dict[int, Request] = {}
        self._abandoned: set[int] = set()

    def __contains__(self, k: int) -> bool:
        return k in self._in_flight

    def get(self, k: int) -> Request | None:
        return self._in_flight.get(k)

    def items(self):
        return self._in_flight.items()

    def sent(self, k: int, request: Request) -> None:
        self._in_flight[k] = request

    def answered(self, k: int) -> None:
        self._in_flight.pop(k, None)

    def answer_after_halt(self, k: int) -> bool:
        """A reply of module ``k`` with nothing in flight: True (once) if it answers a
        request abandoned at the HALT."""
        if k in self._abandoned:
            self._abandoned.discard(k)
            return True
        return False

    def ramp_limits_in_flight(self) -> bool:
        return any(request.parameter is not None for request in self._in_flight.values())

    def overdue(self, now: float, held_up: float, reply_timeout: float) -> list[tuple[int, Request]]:
        """The requests unanswered for ``reply_timeout`` of the host's time awake at
        ``now`` (``held_up``: the host's held-up time so far), no longer in flight."""
        # Timed on the clock, not by tick numbers: after the host itself was held up, the
        # ticks it missed are skipped (realtime.next_tick) or, stepped, run close
        # together, and a request sent late must get its full time to be answered.
        overdue = [(k, request) for k, request in self._in_flight.items()
                   if now - request.sent_at - (held_up - request.held_up_at_send) >= reply_timeout - 1e-9]
        for k, _ in overdue:
            del self._in_flight[k]
        return overdue

    def abandon(self) -> list[tuple[int, Request]]:
        """A HALT: every request in flight is abandoned; returns them."""
        abandoned = list(self._in_flight.items())
        self._abandoned.update(self._in_flight)
        self._in_flight.clear()
        return abandoned

    def clear(self) -> None:
        """A release after a HALT: nothing in flight, nothing abandoned."""
        self._in_flight.clear()
        self._abandoned.clear()


__all__ = ["Request", "RequestsInFlight"]
