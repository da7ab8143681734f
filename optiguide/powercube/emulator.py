"""A PowerCube module emulator on a python-can bus (SPEC §7.2): it answers the M5 frames
of :mod:`optiguide.powercube.protocol` as a chain of real modules would.

Each module runs the FRAMP ramp of :mod:`optiguide.powercube.ramp` (the position loop
is taken as ideal: the module's position is the ramp's) at a 0.25 ms substep, keeps its
state word (HOME_OK, ERROR, HALTED, MOTION, RAMP_END, COMM_ERROR), honours HALT, RESET,
HOME, GET_PARAM / SET_PARAM and the motion modes FRAMP / FRAMP_EXT, and halts itself
when the host's WATCHDOG broadcasts stop for longer than ``watchdog_timeout`` once the
host has started sending them.

Bus timing: one shared medium at the configured bit rate. A request arrives when its
frame (worst-case bit stuffing) has crossed the bus after the bus was last free; the
reply goes on the bus as soon as the bus is free again and is delivered when it has
crossed it (the module answers at once, and its reply id 0x0A0 + n wins arbitration over
the host's next queued request 0x0E0 + m). Replies are stamped with that delivery time.

Two ways to run it:
- **stepped** (tests, deterministic): the host calls :meth:`advance_to` after each of its
  ticks; every frame received since the last call counts as sent at the start of the
  interval, and the modules are integrated through it.
- **polled** on the wall clock: the host calls :meth:`poll` while it waits between its
  ticks (the real-time driver process does, see ``driver_process.py``).

Fault injection (:class:`Fault`), each from a time on: dropped replies, late replies, a
module going to ERROR, a module HALTED by itself, and (host side) a bus whose ``send``
raises (:class:`FaultyBus`).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import can
import numpy as np

from optiguide.errors import ConfigurationError
from optiguide.powercube.protocol import (
    GET_BASE,
    SET_BASE,
    Command,
    CommandReply,
    Frame,
    GetParameter,
    Halt,
    Home,
    MalformedFrame,
    Motion,
    MotionReply,
    Parameter,
    ParameterReply,
    Reset,
    SetMotion,
    SetParameter,
    ShortState,
    Watchdog,
    decode,
    encode,
    frame_time,
)
from optiguide.powercube.limits import WATCHDOG_TIMEOUT
from optiguide.powercube.ramp import ramp_step_into
from optiguide.powercube.state import ModuleState

SUBSTEP = 0.00025  # the module's control cycle [s] (SPEC §7.2)

FAULT_KINDS = ("drop_replies", "late_replies", "error", "halt", "send_raises")


@dataclass(frozen=True)
class Fault:
    """An injected fault, acting from time ``at`` [s] (the host's clock) on.

    kind: ``drop_replies`` (module never answers), ``late_replies`` (answers ``delay``
    late), ``error`` (the module goes to ERROR and stops), ``halt`` (the module halts by
    itself), ``send_raises`` (the host's bus raises on every send; see FaultyBus).
    module: the module id (1..31); None for ``send_raises``.
    """

    kind: str
    module: int | None = None
    at: float = 0.0
    delay: float = 0.02

    def __post_init__(self):
        if self.kind not in FAULT_KINDS:
            raise ConfigurationError(f"unknown fault {self.kind!r}; known: {', '.join(FAULT_KINDS)}")
        if self.kind == "send_raises":
            if self.module is not None:
                raise ConfigurationError("send_raises is a fault of the host's bus, it names no module")
        elif self.module is None:
            raise ConfigurationError(f"fault {self.kind} needs a module id, e.g. {self.kind}:3@2.0")
        if not (math.isfinite(self.at) and self.at >= 0.0):
            raise ConfigurationError(f"fault time must be finite and >= 0, got {self.at}")
        if not (math.isfinite(self.delay) and self.delay > 0.0):
            raise ConfigurationError(f"late_replies delay must be > 0, got {self.delay}")

    @classmethod
    def parse(cls, text: str) -> "Fault":
        """``KIND[:MODULE][@TIME][+DELAY]``, e.g. ``error:4@3.0``, ``late_replies:2@1+0.02``,
        ``send_raises@2.5``; TIME and DELAY in seconds."""
        rest, _, delay = text.partition("+")
        rest, _, at = rest.partition("@")
        kind, _, module = rest.partition(":")
        try:
            return cls(kind.strip(), int(module) if module else None,
                       float(at) if at else 0.0, float(delay) if delay else 0.02)
        except ValueError as error:
            raise ConfigurationError(f"fault {text!r}: {error} (form KIND[:MODULE][@TIME][+DELAY])") from None

    def describe(self) -> str:
        where = f" on module {self.module}" if self.module is not None else ""
        extra = f" ({self.delay * 1e3:g} ms late)" if self.kind == "late_replies" else ""
        return f"{self.kind}{where} from t = {self.at:g} s{extra}"


class FaultyBus(can.BusABC):
    """Wraps the host's bus; from ``at`` (on ``clock()``) on every send raises
    ``can.CanOperationError``, as a bus does whose controller has gone bus-off."""

    def __init__(self, bus: can.BusABC, at: float, clock):
        self._bus, self._at, self._clock = bus, at, clock
        super().__init__(channel=getattr(bus, "channel_info", "faulty"))
        self.channel_info = f"faulty({bus.channel_info})"

    def send(self, msg, timeout=None):
        if self._clock() >= self._at:
            raise can.CanOperationError("injected fault: the bus controller refuses to send (bus-off)")
        self._bus.send(msg, timeout)

    def _recv_internal(self, timeout):
        return self._bus.recv(timeout), False

    def shutdown(self):
        super().shutdown()
        self._bus.shutdown()


@dataclass
class _Module:
    module_id: int
    limit: float
    max_velocity: float
    max_acceleration: float
    ramp_velocity: float
    ramp_acceleration: float
    homed: bool = True
    error: bool = False
    halted: bool = False
    comm_error: bool = False

    @property
    def ok(self) -> bool:
        return self.homed and not self.error and not self.halted


class PowerCubeEmulator:
    """Modules ``module_ids`` (1..31) answering on ``bus`` (their own python-can bus, e.g.
    a ``virtual`` bus on the host's channel). Use as a context manager or call
    :meth:`close`; the emulator shuts its bus down.

    Args:
        q_initial [rad], joint_limit [rad], max_velocity [rad/s], max_acceleration
            [rad/s^2]: per module.
        bit_rate: the bus's bit rate [bit/s] for the timing model.
        faults: Fault instances (``send_raises`` is ignored here; it is the host's bus).
        homed: the modules' HOME_OK at power-up.
    """

    def __init__(self, bus: can.BusABC, module_ids, q_initial, joint_limit, max_velocity,
                 max_acceleration, bit_rate: int = 1_000_000, faults=(), homed: bool = True,
                 watchdog_timeout: float = WATCHDOG_TIMEOUT):
        self.bus = bus
        self.ids = tuple(int(i) for i in module_ids)
        n = len(self.ids)
        arrays = [np.array(x, dtype=float).reshape(-1) for x in (q_initial, joint_limit, max_velocity, max_acceleration)]
        if any(a.shape != (n,) for a in arrays):
            raise ValueError(f"q_initial, joint_limit, max_velocity, max_acceleration need {n} entries each")
        q0, limit, v_max, a_max = arrays
        self.modules = [_Module(i, limit[k], v_max[k], a_max[k], v_max[k], a_max[k], homed=homed)
                        for k, i in enumerate(self.ids)]
        self._index = {module_id: k for k, module_id in enumerate(self.ids)}
        self.q = q0.copy()
        self.v = np.zeros(n)
        self.target = q0.copy()
        self._v_ramp = v_max.copy()
        self._a_ramp = a_max.copy()
        self.bit_rate = int(bit_rate)
        frame_time(0, self.bit_rate)  # refuses an unknown bit rate now
        self.faults = tuple(f for f in faults if f.kind != "send_raises")
        for fault in self.faults:
            if fault.module not in self._index:
                raise ConfigurationError(f"fault {fault.describe()}: no module {fault.module} on this bus")
        self.watchdog_timeout = watchdog_timeout
        self._watchdog_seen: float | None = None
        self.time = 0.0
        self._bus_free = -math.inf
        self._replies: list = []  # heap of (due, sequence, Frame)
        self._sequence = 0
        self.counters = {"frames_received": 0, "replies_sent": 0, "malformed_frames": 0,
                         "frames_for_other_ids": 0, "replies_dropped": 0}
        self.closed = False

    # -- clocks ---------------------------------------------------------------------------

    def advance_to(self, t: float) -> None:
        """Stepped clock: the frames received since the last call were sent at its time;
        integrates the modules to ``t`` and delivers the replies due by then."""
        start = self.time
        while True:
            message = self.bus.recv(timeout=0.0)
            if message is None:
                break
            self._receive(message, start)
        self._integrate_to(t)

    def poll(self, now: float) -> None:
        """Wall clock, polled (no thread): takes the frames that have arrived, integrates
        the modules to ``now`` and delivers the replies due. For a host that spins between
        its ticks and polls the emulator meanwhile, on the same clock: a frame stamped
        with that clock (the driver stamps its frames so) counts as sent at its stamp, so
        a host stalled between sending and polling does not make the modules answer late."""
        while True:
            message = self.bus.recv(timeout=0.0)
            if message is None:
                break
            stamp = message.timestamp
            self._receive(message, stamp if now - 1.0 <= stamp <= now else now)
        self._integrate_to(now)

    def close(self) -> None:
        if not self.closed:
            self.bus.shutdown()
            self.closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- the modules ----------------------------------------------------------------------

    def _integrate_to(self, t: float) -> None:
        while self.time + SUBSTEP <= t + 1e-9:
            self._deliver_due(self.time)
            self._apply_faults(self.time)
            ramp_step_into(self.q, self.v, self.target, self._v_ramp, self._a_ramp, SUBSTEP)
            # On the grid of whole substeps: no drift from adding 0.25 ms 240000 times.
            self.time = round((self.time + SUBSTEP) / SUBSTEP) * SUBSTEP
        self._deliver_due(t)

    def _apply_faults(self, t: float) -> None:
        for fault in self.faults:
            if t >= fault.at and fault.kind in ("error", "halt"):
                k = self._index[fault.module]
                module = self.modules[k]
                if fault.kind == "error" and not module.error:
                    module.error = True
                    self._stop(k)
                elif fault.kind == "halt" and not module.halted:
                    module.halted = True
                    self._stop(k)
        if (self._watchdog_seen is not None and t - self._watchdog_seen > self.watchdog_timeout):
            for k, module in enumerate(self.modules):
                if not module.halted:
                    module.halted = module.comm_error = True
                    self._stop(k)

    def _stop(self, k: int) -> None:
        # HALT and ERROR stop the motor at once (brake); the target becomes the position.
        self.v[k] = 0.0
        self.target[k] = self.q[k]

    def _fault(self, kind: str, module_id: int, t: float):
        for fault in self.faults:
            if fault.kind == kind and fault.module == module_id and t >= fault.at:
                return fault
        return None

    def state_word(self, k: int) -> int:
        module = self.modules[k]
        word = ModuleState(0)
        if module.homed:
            word |= ModuleState.HOME_OK
        if module.error:
            word |= ModuleState.ERROR
        if module.halted:
            word |= ModuleState.HALTED
        if module.comm_error:
            word |= ModuleState.COMM_ERROR
        if self.v[k] != 0.0:
            word |= ModuleState.MOTION
        elif self.q[k] == self.target[k]:
            word |= ModuleState.RAMP_END
        return int(word)

    def short_state(self, k: int) -> int:
        state = 0
        if not self.modules[k].ok:
            state |= ShortState.NOT_OK
        if self.v[k] != 0.0:
            state |= ShortState.MOTION | ShortState.IN_PROGRESS
        elif self.q[k] == self.target[k]:
            state |= ShortState.RAMP_END
        return int(state)

    # -- frames ---------------------------------------------------------------------------

    def _receive(self, message: can.Message, sent_at: float) -> None:
        self.counters["frames_received"] += 1
        frame = Frame(message.arbitration_id, bytes(message.data))
        # The request crosses the bus once the bus is free.
        arrival = max(sent_at, self._bus_free) + frame_time(len(frame.data), self.bit_rate)
        self._bus_free = arrival
        try:
            module_id, request = decode(frame)
        except MalformedFrame:
            self.counters["malformed_frames"] += 1
            return
        if module_id is None:
            if isinstance(request, Watchdog):
                self._watchdog_seen = arrival
            return  # broadcasts get no reply; StartMove: FRAMP moves start at once here
        if module_id not in self._index or frame.arbitration_id & ~0x1F not in (SET_BASE, GET_BASE):
            self.counters["frames_for_other_ids"] += 1
            return
        reply = self._handle(self._index[module_id], request)
        if reply is None:
            return
        if self._fault("drop_replies", module_id, arrival):
            self.counters["replies_dropped"] += 1
            return
        late = self._fault("late_replies", module_id, arrival)
        start = max(arrival, self._bus_free)
        due = start + frame_time(len(reply.data), self.bit_rate)
        self._bus_free = due
        if late is not None:
            due += late.delay
        heapq.heappush(self._replies, (due, self._sequence, reply))
        self._sequence += 1

    def _handle(self, k: int, request) -> Frame | None:
        module = self.modules[k]
        module_id = module.module_id
        if isinstance(request, Halt):
            module.halted = True
            self._stop(k)
            return encode(CommandReply(Command.HALT), module_id)
        if isinstance(request, Reset):
            module.error = module.halted = module.comm_error = False
            return encode(CommandReply(Command.RESET), module_id)
        if isinstance(request, Home):
            module.homed = True
            return encode(CommandReply(Command.HOME), module_id)
        if isinstance(request, GetParameter):
            return encode(ParameterReply(Command.GET_PARAM, request.parameter,
                                         self._parameter(k, request.parameter)), module_id)
        if isinstance(request, SetParameter):
            value = self._set_parameter(k, request.parameter, request.value)
            return encode(ParameterReply(Command.SET_PARAM, request.parameter, value), module_id)
        if isinstance(request, SetMotion):
            if request.motion in (Motion.FRAMP, Motion.FRAMP_EXT) and module.ok:
                # The module's soft limits (FMINPOS/FMAXPOS) clamp the target.
                self.target[k] = min(max(float(request.value), -module.limit), module.limit)
            if not request.motion.acknowledged:
                return None
            return encode(MotionReply(request.motion, float(self.q[k]), self.short_state(k)), module_id)
        return None  # StartMove / Watchdog handled as broadcasts

    def _parameter(self, k: int, parameter: Parameter):
        module = self.modules[k]
        values = {
            Parameter.ACT_STATE: self.state_word(k), Parameter.CONFIG: 0,
            Parameter.FPOS: float(self.q[k]), Parameter.FVEL: float(self.v[k]),
            Parameter.FMINPOS: -module.limit, Parameter.FMAXPOS: module.limit,
            Parameter.FMAXVEL: module.max_velocity, Parameter.FMAXACC: module.max_acceleration,
            Parameter.FRAMP_VEL: float(self._v_ramp[k]), Parameter.FRAMP_ACC: float(self._a_ramp[k]),
            Parameter.MAXDELTAPOS: 0.1,
        }
        return values[parameter]

    def _set_parameter(self, k: int, parameter: Parameter, value):
        module = self.modules[k]
        if parameter == Parameter.FRAMP_VEL:
            self._v_ramp[k] = min(max(float(value), 1e-6), module.max_velocity)
        elif parameter == Parameter.FRAMP_ACC:
            self._a_ramp[k] = min(max(float(value), 1e-6), module.max_acceleration)
        return self._parameter(k, parameter)

    def _deliver_due(self, t: float) -> None:
        while self._replies and self._replies[0][0] <= t + 1e-12:
            due, _, frame = heapq.heappop(self._replies)
            message = can.Message(arbitration_id=frame.arbitration_id, data=frame.data,
                                  is_extended_id=False, timestamp=due)
            self.bus.send(message)
            self.counters["replies_sent"] += 1

    # -- for tests and reports ------------------------------------------------------------

    def all_halted(self) -> bool:
        return all(module.halted or module.error for module in self.modules)

    def positions(self) -> np.ndarray:
        return self.q.copy()


__all__ = ["FAULT_KINDS", "Fault", "FaultyBus", "PowerCubeEmulator", "SUBSTEP", "WATCHDOG_TIMEOUT"]
