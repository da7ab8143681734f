"""The host side of the PowerCube CAN link (SPEC §7.2): start-up checks, the 1 ms
exchange with the modules, and the safety rules. No Drake here; the LeafSystem
:class:`optiguide.systems.powercube_can.PowerCubeCanInterface` calls :meth:`tick`.

Per tick: read every frame that has arrived (replies are matched to the request they
answer; frames with unexpected identifiers, malformed payloads or unasked-for replies are
ignored and counted), check reply timeouts and the age of the modules' command, then
send FRAMP_EXT targets to the modules the :class:`BusSchedule` serves in this tick, and
every ``watchdog_period`` a WATCHDOG broadcast.

Safety (SPEC §7.2): :meth:`start` refuses unless every module answers, is homed and free
of errors, and sets the ramp limits (Vel%, Acc%) before anything moves; a target outside
the joint limits is never sent; all modules are HALTed on a module error (NOT_OK in a
reply), a reply timeout, a stale command, a failing bus, and on :meth:`shutdown`.

Deadlines by hazard (issue 15). A module in FRAMP keeps moving to its last target on its
own ramp: a host tick a millisecond late is no hazard, and is only measured (the report's
lateness histogram). What HALTs:
- a *stale command*: the newest target a module has acknowledged was computed by the
  control diagram more than ``stale_command_limit`` ago (the diagram falling behind and
  the host being held up both age it);
- a *missed reply*: a request unanswered for ``reply_timeout`` of the host's own time
  awake, from when it left the host; the time the host itself was held up (a gap between
  two looks at the bus beyond one tick) is not the module's silence and is added;
- with ``strict_deadlines`` (a PREEMPT_RT control PC) also any tick later than
  ``deadline_margin``, as before issue 15.

Once halted the driver sends no more motion; the reason names the module
and the fault. If the bus itself fails, the HALT cannot be sent: the modules' watchdog
(they stop when the WATCHDOG broadcasts stop) halts them.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import can
import numpy as np

from optiguide.errors import HardwareError
from optiguide.kinematics import AMTEC_R7
from optiguide.powercube.limits import CONTROL_PERIOD, MAX_ACCELERATION, MAX_VELOCITY, STALE_COMMAND_LIMIT
from optiguide.powercube.protocol import (
    BROADCAST_ID,
    GET_BASE,
    REPLY_BASE,
    SET_BASE,
    Command,
    CommandReply,
    Frame,
    GetParameter,
    Halt,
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
    frame_bits,
    frame_time,
    state_flags,
)
from optiguide.powercube.scheduler import BusSchedule
from optiguide.powercube.state import (
    ModuleState,
    status_fault_index,
    status_halted_index,
    status_size,
)


_COMMAND_OF = {Reset: Command.RESET, Halt: Command.HALT}
# The report's histogram of tick lateness: ticks later than each of these [ms].
LATENESS_BINS_MS = (0.1, 0.5, 1.0, 5.0)


class StartupRefused(HardwareError):
    """The modules are not fit to move; the message says which and why."""


@dataclass(frozen=True)
class DriverConfig:
    module_ids: tuple[int, ...] = (1, 2, 3, 4, 5, 6, 7)
    bit_rate: int = 1_000_000
    # Ceiling of the computed bus load (SPEC §7.2 decision).
    load_ceiling: float = 0.70
    tick: float = 0.001
    # A request unanswered this long HALTs everything [s] (host time awake: the time the
    # host itself was held up is added).
    reply_timeout: float = 0.005
    # The modules' command older than this HALTs everything [s]: see
    # optiguide.powercube.limits.STALE_COMMAND_LIMIT for the derivation of the default.
    stale_command_limit: float = STALE_COMMAND_LIMIT
    # True: a tick later than deadline_margin HALTs (and the diagram lagging more than
    # diagram_deadline_margin): for a PREEMPT_RT control PC. False: both are measured only.
    strict_deadlines: bool = False
    # Start-up: how long to wait for the answers to one round of requests [s].
    startup_timeout: float = 0.05
    # Shutdown: how long to wait for the HALT acknowledgements (longer than the modules'
    # watchdog, so that a failed bus still ends with halted modules) [s].
    shutdown_timeout: float = 0.1
    # Real time, strict_deadlines: a tick later than this HALTs everything [s] ...
    deadline_margin: float = 0.0005
    # ... once the loop has run this long [s]: the first camera cycle's ticks are the
    # loop's warm-up (first evaluations of every block); their lateness is measured and
    # reported, as ``late_during_warm_up``, but does not halt.
    deadline_warm_up: float = 0.1
    # Real time, strict_deadlines: the control diagram's 1 ms step may lag the wall clock
    # by this much before everything is HALTed [s]: one 10 ms control period (the 100 ms ticks, where
    # the camera cycle and the 10 ms blocks meet, take 1-2 ms of Python, and a sleeping
    # process on this kind of machine can wake several ms late).
    diagram_deadline_margin: float = 0.010
    watchdog_period: float = CONTROL_PERIOD
    velocity_percent: float = 25.0
    acceleration_percent: float = 25.0
    joint_limit: tuple[float, ...] = AMTEC_R7.joint_limit
    max_velocity: tuple[float, ...] = MAX_VELOCITY
    max_acceleration: tuple[float, ...] = MAX_ACCELERATION

    def __post_init__(self):
        n = len(self.module_ids)
        if len(set(self.module_ids)) != n or not all(1 <= i <= 31 for i in self.module_ids):
            raise ValueError(f"module ids must be distinct, 1..31, got {self.module_ids}")
        for name in ("joint_limit", "max_velocity", "max_acceleration"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} needs {n} entries (one per module)")
        for name in ("tick", "reply_timeout", "startup_timeout", "shutdown_timeout", "deadline_margin",
                     "diagram_deadline_margin", "watchdog_period", "stale_command_limit"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be > 0, got {value}")
        if not (math.isfinite(self.deadline_warm_up) and self.deadline_warm_up >= 0.0):
            raise ValueError(f"deadline_warm_up must be >= 0, got {self.deadline_warm_up}")
        if self.reply_timeout < self.tick:
            raise ValueError("reply_timeout must be at least one tick")
        # In normal running a module's acknowledged command is up to one round of the
        # schedule plus one reply old: a limit below that would HALT every run.
        schedule = BusSchedule(n, self.bit_rate, self.tick, self.load_ceiling)
        floor = schedule.ticks_per_round * self.tick + self.reply_timeout
        if self.stale_command_limit <= floor:
            raise ValueError(f"stale_command_limit ({self.stale_command_limit * 1e3:g} ms) must exceed one round "
                             f"of the bus schedule plus the reply timeout ({floor * 1e3:g} ms)")
        for name in ("velocity_percent", "acceleration_percent"):
            if not 0.0 < getattr(self, name) <= 100.0:
                raise ValueError(f"{name} must lie in (0, 100]")


class SteppedClock:
    """Simulated time. ``wait`` lets the hardware (an emulator's ``advance_to``) run."""

    realtime = False

    def __init__(self, start: float = 0.0, hardware=None):
        self.time = float(start)
        self.hardware = hardware

    def now(self) -> float:
        return self.time

    def wait_until(self, t: float) -> None:
        self.time = max(self.time, t)
        if self.hardware is not None:
            self.hardware(self.time)

    def wait(self, duration: float) -> None:
        self.wait_until(self.time + duration)


class WallClock:
    """``time.perf_counter()`` with its zero at ``-start`` seconds from now, so that a
    start-up can run at negative times and the run begin at 0."""

    realtime = True

    def __init__(self, start: float = 0.0):
        self.t0 = time.perf_counter() - float(start)

    def now(self) -> float:
        return time.perf_counter() - self.t0

    def wait_until(self, t: float) -> None:
        # Sleeps only (the diagram's pacing; the driver process spins, see SpinClock): a
        # sleep may wake late, by the timer slack and, on a VM, by milliseconds.
        while True:
            remaining = t - self.now()
            if remaining <= 0.0:
                return
            time.sleep(remaining)

    def wait(self, duration: float) -> None:
        self.wait_until(self.now() + duration)


class SpinClock(WallClock):
    """A WallClock that waits by spinning: on this kind of machine (a VM) a sleeping thread
    wakes up to several ms late (measured idle: >0.5 ms in 0.5-1 % of 1 ms sleeps, max 7 ms;
    spinning: max 0.09 ms). It costs the waiting thread's core. With ``sleep_margin`` it
    sleeps until that long before ``t`` and spins only the rest (on a machine shared with
    other work; see driver_process.SLEEP_MARGIN). While it spins it calls ``hardware(now)``
    (an emulator polled beside the driver)."""

    def __init__(self, start: float = 0.0, hardware=None, sleep_margin: float | None = None):
        super().__init__(start)
        self.hardware = hardware
        self.sleep_margin = sleep_margin

    def wait_until(self, t: float) -> None:
        hardware = self.hardware
        if self.sleep_margin is not None:
            if hardware is not None:
                hardware(self.now())
            remaining = t - self.now() - self.sleep_margin
            if remaining > 0.0:
                time.sleep(remaining)
        while True:
            now = self.now()
            if hardware is not None:
                hardware(now)
            if now >= t:
                return


@dataclass
class TickResult:
    position: np.ndarray
    velocity: np.ndarray
    status: np.ndarray


@dataclass
class _Pending:
    sent_at: float  # on the run's clock (wall time in real time), when the request left
    target: float
    # The diagram's time of the command this request carries [s].
    command_time: float = math.nan
    # The host's held-up time accumulated when the request left [s] (see tick).
    held_up_at_send: float = 0.0
    # A SET_PARAM of the ramp limits during the run (the operator's Vel%/Acc%) instead of
    # a FRAMP_EXT: the parameter and the value asked for.
    parameter: Parameter | None = None

    @property
    def request(self) -> str:
        return "FRAMP_EXT" if self.parameter is None else f"SET_PARAM {self.parameter.name}"


@dataclass
class Counters:
    ticks: int = 0
    frames_sent: int = 0
    frames_received: int = 0
    bits_sent: int = 0
    bits_received: int = 0
    replies_missed: int = 0
    ignored_frames: int = 0
    malformed_frames: int = 0
    unexpected_replies: int = 0
    replies_after_halt: int = 0
    # Host -> module frames seen on the bus (another host's, or our own where the bus
    # echoes them, as python-can's udp_multicast or a bus opened with
    # receive_own_messages does): expected on a shared bus, not errors.
    host_frames_seen: int = 0
    # Real time: ticks that used the previous targets because the diagram was mid-write.
    stale_targets: int = 0
    # HALTs for a stale command (or, strict_deadlines, a late tick): the deadlines missed.
    missed_deadlines: int = 0
    late_during_warm_up: int = 0
    stale_during_warm_up: int = 0
    refused_targets: int = 0
    send_errors: int = 0


class PowerCubeBusDriver:
    """Talks to the modules of ``config`` over ``bus`` (any ``can.BusABC``). Does not own
    the bus: whoever opened it shuts it down, after :meth:`shutdown`.

    ``frame_log``: a ``can.Listener`` (e.g. ``can.Logger("run.asc")``) that receives
    every frame sent and received. ``bus_echoes_own_frames``: the bus hands our own
    frames back (python-can's udp_multicast, or a bus with receive_own_messages); they
    are then logged once, as they come back, and not counted twice in the bus load.
    """

    def __init__(self, bus: can.BusABC, config: DriverConfig = DriverConfig(),
                 clock: SteppedClock | WallClock | None = None, frame_log: can.Listener | None = None,
                 bus_echoes_own_frames: bool = False):
        self.bus = bus
        self._echo = bus_echoes_own_frames
        self.config = config
        self.clock = clock if clock is not None else SteppedClock()
        self.frame_log = frame_log
        n = len(config.module_ids)
        self.n = n
        self.schedule = BusSchedule(n, config.bit_rate, config.tick, config.load_ceiling)
        self._reply_id = {REPLY_BASE + module_id: k for k, module_id in enumerate(config.module_ids)}
        self.limit = np.array(config.joint_limit, dtype=float)
        self.position = np.zeros(n)
        self.velocity = np.zeros(n)
        self._sample_time = np.full(n, np.nan)
        self.state_words = np.zeros(n, dtype=np.int64)
        self._pending: dict[int, _Pending] = {}
        self._abandoned: set[int] = set()  # requests in flight when the HALT went out
        self.counters = Counters()
        self.started = False
        self.halted = False
        self.halt_reason = ""
        self.halt_time: float | None = None
        self.halt_acknowledged: set[int] = set()
        self.module_diagnosis: dict[int, str] = {}
        self._diagnosis_pending: set[int] = set()
        self._operator_halt = False
        self._resetting: set[int] = set()
        self._bus_failed = False
        self.earlier_halts: list[dict] = []
        self._released_at = -math.inf
        self.fault = False
        self._tick_index = 0
        self._last_watchdog = -math.inf
        self.tick_wall_times: list[float] = []
        self.tick_lateness: list[float] = []
        self.tick_staleness: list[float] = []  # real time: the oldest acknowledged command, per tick
        # The diagram's time of the newest command each module has acknowledged [s].
        self._acknowledged_command_time = np.full(n, math.nan)
        # Time the host was held up, summed over the run: the gaps between two looks at
        # the bus beyond one tick [s].
        self.held_up = 0.0
        self.held_up_max = 0.0
        self._last_look: float | None = None
        self._command_final = False
        # The ramp limits (Vel%, Acc%): the percentages asked for, those every module has
        # echoed, and the SET_PARAMs still to send, per module (the operator's sliders).
        self.ramp_percent_requested = (config.velocity_percent, config.acceleration_percent)
        self.ramp_percent_acknowledged = self.ramp_percent_requested
        self.ramp_changes = 0
        self._ramp_to_send: dict[int, list[tuple[Parameter, float]]] = {}
        self._ramp_next: tuple[float, float] | None = None  # asked for while a change is under way
        self._ramp_sent_last: set[int] = set()  # modules whose last slot carried a SET_PARAM
        self._first_tick: float | None = None
        self._bits_before_ticks = 0
        self._bits_in_ticks = 0
        self._last_tick: float | None = None
        self._startup_replies: dict[int, object] = {}
        self._expected: tuple | None = None

    # -- start-up -------------------------------------------------------------------------

    def start(self) -> np.ndarray:
        """Scans the modules, checks them, sets the ramp limits and returns the measured
        positions [rad]. Raises StartupRefused (after halting what answered) if any
        module is missing, not homed, in error, or reports a position beyond its limits."""
        config = self.config
        states = self._ask_all(lambda k: GetParameter(Parameter.ACT_STATE), "state (ACT_STATE)")
        halted = []
        for k, word in states.items():
            flags = state_flags(int(word))
            self.state_words[k] = int(word)
            module_id = config.module_ids[k]
            if flags & ModuleState.ERROR:
                self._refuse(f"module {module_id} reports ERROR (state {_flag_names(flags)}): "
                             f"clear the fault, then RESET it")
            if not flags & ModuleState.HOME_OK:
                self._refuse(f"module {module_id} is not homed (state {_flag_names(flags)}): "
                             f"run Init (HOME) first")
            if flags & ModuleState.HALTED:
                halted.append(k)
        if halted:
            # A halted module without error (e.g. halted at the end of the last run) is
            # released with RESET, then checked again.
            self._ask_all(lambda k: Reset(), "RESET", only=halted)
            for k, word in self._ask_all(lambda k: GetParameter(Parameter.ACT_STATE),
                                         "state after RESET", only=halted).items():
                self.state_words[k] = int(word)
                if state_flags(int(word)) & (ModuleState.HALTED | ModuleState.ERROR):
                    self._refuse(f"module {config.module_ids[k]} stays halted after RESET "
                                 f"(state {_flag_names(state_flags(int(word)))})")
        velocity, acceleration = self._ramp_values(config.velocity_percent, config.acceleration_percent)
        for parameter, values in ((Parameter.FRAMP_VEL, velocity), (Parameter.FRAMP_ACC, acceleration)):
            echoes = self._ask_all(lambda k: SetParameter(parameter, float(values[k])), parameter.name)
            unechoed = [k for k, echo in echoes.items() if echo is None]
            if unechoed:  # an echo without the value: read the limit back
                echoes.update(self._ask_all(lambda k: GetParameter(parameter), f"{parameter.name} read-back",
                                            only=unechoed))
            for k, echo in echoes.items():
                if not math.isclose(float(echo), float(values[k]), rel_tol=1e-6):
                    self._refuse(f"module {config.module_ids[k]} set {parameter.name} to {echo:g}, "
                                 f"not the requested {values[k]:g}")
        positions = self._ask_all(lambda k: GetParameter(Parameter.FPOS), "position (FPOS)")
        for k, q in positions.items():
            self.position[k] = float(q)
            if abs(q) > self.limit[k] + 1e-6:
                self._refuse(f"module {config.module_ids[k]} is at {math.degrees(q):.2f} deg, beyond its "
                             f"limit +-{math.degrees(self.limit[k]):.1f} deg")
        self.started = True
        return self.position.copy()

    def _refuse(self, message: str):
        self.halt_all(f"start-up refused: {message}")
        self._wait_for_halt_acks()
        raise StartupRefused(message)

    def _ask_all(self, make, what: str, only=None) -> dict[int, object]:
        """Sends ``make(k)`` to each module (or those in ``only``) and collects the replies'
        values within ``startup_timeout``; refuses the start if any module stays silent."""
        modules = list(range(self.n)) if only is None else list(only)
        self._startup_replies = {}
        request = make(0)
        # Only the answer to this request counts (not a HALT echo or another host's reply).
        self._expected = ((Command.GET_PARAM, request.parameter) if isinstance(request, GetParameter)
                          else (Command.SET_PARAM, request.parameter) if isinstance(request, SetParameter)
                          else (_COMMAND_OF[type(request)], None))
        for k in modules:
            self._send(encode(make(k), self.config.module_ids[k]))
        deadline = self.clock.now() + self.config.startup_timeout
        while True:
            self._drain()
            if all(k in self._startup_replies for k in modules) or self.clock.now() >= deadline:
                break
            self.clock.wait(min(0.0005, max(deadline - self.clock.now(), 0.0)))
        missing = [self.config.module_ids[k] for k in modules if k not in self._startup_replies]
        if missing:
            names = ", ".join(str(m) for m in missing)
            message = (f"module{'s' if len(missing) > 1 else ''} {names} did not answer the {what} "
                       f"request within {self.config.startup_timeout * 1e3:g} ms: check power, "
                       f"module ids and the bit rate ({self.config.bit_rate} bit/s)")
            self.halt_all(f"start-up refused: {message}")
            raise StartupRefused(message)
        return {k: self._startup_replies[k] for k in modules}

    # -- the 1 ms exchange ----------------------------------------------------------------

    def exchange(self, t: float, position_commanded, operator_halt: bool | None = None,
                 ramp_percent=None) -> TickResult:
        """What the robot block calls every 1 ms of simulated time: here (stepped runs)
        the tick itself. In real time the ticks run in a process of their own and the
        robot block calls :meth:`DriverProcess.exchange` instead (the same method).

        ``operator_halt`` (the console's Halt, when connected): rising, all modules are
        HALTed; falling (the operator's Reset), they are RESET and move again once every
        module has acknowledged. A HALT for a fault is released the same way: the
        console latches it as a Halt, the operator resets. ``ramp_percent`` (the console's
        Vel%, Acc%, when connected): see :meth:`request_ramp_percent`."""
        self.operator(operator_halt)
        if ramp_percent is not None:
            self.request_ramp_percent(*ramp_percent)
        return self.tick(t, position_commanded)

    def request_ramp_percent(self, velocity_percent: float, acceleration_percent: float) -> None:
        """New ramp limits (Vel%, Acc% of each module's maximum) during the run: one
        SET_PARAM FRAMP_VEL and one FRAMP_ACC per module, each in that module's slot of the
        bus schedule in place of its FRAMP_EXT (the bus load stays as computed). Every echo
        is checked against the value asked for; a module that sets another HALTs all.

        Safety: a module gets its new limits only while it is at rest (no MOTION in its
        last reply): a lower acceleration limit given in the middle of a ramp re-plans
        the braking and the joint overshoots its target (21 deg past it with Acc% set to
        2 % 50 ms before a stop from 0.2 rad/s). One change is carried out at a time,
        with a FRAMP_EXT between a module's two SET_PARAMs, so dragging a slider cannot
        starve the targets (it had HALTed a 500 kbit/s bus for a stale command); the
        latest value asked for meanwhile follows when the change in progress is
        acknowledged. Values outside (0, 100] raise ValueError and change nothing."""
        requested = (float(velocity_percent), float(acceleration_percent))
        for value in requested:
            if not (math.isfinite(value) and 0.0 < value <= 100.0):
                raise ValueError(f"Vel%/Acc% must lie in (0, 100], got {requested}")
        if requested == self.ramp_percent_requested:
            self._ramp_next = None
            return
        if self._ramp_change_in_progress():
            self._ramp_next = requested
            return
        self._start_ramp_change(requested)

    def _ramp_change_in_progress(self) -> bool:
        return bool(self._ramp_to_send) or any(p.parameter is not None for p in self._pending.values())

    def _start_ramp_change(self, requested: tuple[float, float]) -> None:
        self._ramp_next = None
        self.ramp_percent_requested = requested
        self.ramp_changes += 1
        velocity, acceleration = self._ramp_values(*requested)
        self._ramp_to_send = {k: [(Parameter.FRAMP_VEL, float(velocity[k])),
                                  (Parameter.FRAMP_ACC, float(acceleration[k]))] for k in range(self.n)}

    def _ramp_values(self, velocity_percent: float, acceleration_percent: float):
        config = self.config
        return (np.array(config.max_velocity) * velocity_percent / 100.0,
                np.array(config.max_acceleration) * acceleration_percent / 100.0)

    def operator(self, operator_halt: bool | None) -> None:
        """The edges of the operator's Halt signal (see :meth:`exchange`)."""
        if operator_halt is None:
            return
        if operator_halt and not self._operator_halt:
            self.halt_all("operator: Halt")
        elif not operator_halt and self._operator_halt and self.halted:
            self.reset()
        self._operator_halt = bool(operator_halt)

    def finish(self) -> None:
        """The control diagram has run to its end: its last targets are final. The modules
        reach them on their own ramps; the command no longer ages (until :meth:`shutdown`
        HALTs them)."""
        self._command_final = True

    def reset(self) -> None:
        """RESET every module after a HALT; targets flow again when all have answered."""
        self._resetting = set(self.config.module_ids)
        for module_id in self.config.module_ids:
            if not self._send(encode(Reset(), module_id)):
                return

    def tick(self, t: float, position_commanded, command_time: float | None = None) -> TickResult:
        """One tick at time ``t`` [s] with the latest targets [rad], which the control
        diagram computed at its time ``command_time`` (default ``t``: stepped, the
        diagram's step is this tick)."""
        if not self.started:
            raise RuntimeError("PowerCubeBusDriver.tick before start()")
        config = self.config
        command_time = t if command_time is None else float(command_time)
        if not self.clock.realtime:
            self.clock.time = t
        else:
            now = self.clock.now()
            self.tick_wall_times.append(now)
            lateness = now - t
            self.tick_lateness.append(lateness)
            if self.halted or lateness <= config.deadline_margin or not config.strict_deadlines:
                pass  # on time, halted already, or (not strict) measured only: no hazard
            elif t < config.deadline_warm_up:
                self.counters.late_during_warm_up += 1
            else:
                self.counters.missed_deadlines += 1
                self.halt_all(f"the control loop missed its deadline (strict): tick at t = {t:.3f} s ran "
                              f"{lateness * 1e3:.2f} ms late (margin {config.deadline_margin * 1e3:g} ms, "
                              f"robot.can.deadline_margin)")
        self.counters.ticks += 1
        if self._first_tick is None:
            self._first_tick = t
            self._bits_before_ticks = self.counters.bits_sent + self.counters.bits_received
            # The run starts with the modules at rest on the targets of the start-up.
            self._acknowledged_command_time[:] = command_time
        self._last_tick = t
        self._drain()
        now = self.clock.now()
        # Held up: the host did not look at the bus for longer than a tick (descheduled,
        # or stalled between polling an emulator and reading its replies). That time is
        # the host's, not the modules': it extends the replies' time (and ages the command).
        if self._last_look is not None:
            gap = now - self._last_look - config.tick
            if gap > 0.0:
                self.held_up += gap
                self.held_up_max = max(self.held_up_max, gap)
        self._last_look = now
        # Timed on the clock, not by tick numbers: after the host itself was held up, the
        # ticks it catches up on run microseconds apart, and a request sent late must get
        # its full time to be answered.
        overdue = [(k, pending) for k, pending in self._pending.items()
                   if now - pending.sent_at - (self.held_up - pending.held_up_at_send)
                   >= config.reply_timeout - 1e-9]
        for k, _ in overdue:
            self.counters.replies_missed += 1
            del self._pending[k]
        if overdue:
            self.fault = True
            k, pending = overdue[0]
            held = self.held_up - pending.held_up_at_send
            self.halt_all(f"module {config.module_ids[k]}: no reply to {pending.request} sent at "
                          f"t = {pending.sent_at:.3f} s within {config.reply_timeout * 1e3:g} ms "
                          f"(robot.can.reply_timeout)"
                          + (f" plus the {held * 1e3:.2f} ms the host itself was held up" if held > 0.0 else ""))
        if not self.halted and not self._command_final:
            staleness = now - float(np.min(self._acknowledged_command_time))
            if self.clock.realtime:
                self.tick_staleness.append(staleness)
            if staleness > config.stale_command_limit:
                k = int(np.argmin(self._acknowledged_command_time))
                if t < config.deadline_warm_up:
                    self.counters.stale_during_warm_up += 1
                else:
                    self.counters.missed_deadlines += 1
                    self.halt_all(
                        f"the modules' command went stale: module {config.module_ids[k]} follows a target the "
                        f"control diagram computed at t = {self._acknowledged_command_time[k]:.3f} s, "
                        f"{staleness * 1e3:.1f} ms before t = {now:.3f} s (limit "
                        f"{config.stale_command_limit * 1e3:g} ms, robot.can.stale_command_limit)")
        if not self.halted:
            self._send_targets(t, np.asarray(position_commanded, dtype=float), command_time)
        elif self.started and not self._bus_failed:
            # Halted: keep the measured positions true (FPOS), for the display and for
            # jogs that start from here after a Reset.
            self.velocity[:] = 0.0
            for k in self.schedule.modules_in_tick(self._tick_index):
                self._send(encode(GetParameter(Parameter.FPOS), config.module_ids[k]))
        # The WATCHDOG says the host is alive, halted or not: without it the modules halt
        # themselves (and would halt again right after an operator's Reset).
        if t - self._last_watchdog >= config.watchdog_period - 1e-9 and not self._bus_failed:
            if self._send(encode(Watchdog())):
                self._last_watchdog = t
        self._tick_index += 1
        # Bits on the bus up to the end of this tick (start-up and shutdown left out).
        self._bits_in_ticks = self.counters.bits_sent + self.counters.bits_received - self._bits_before_ticks
        return TickResult(self.position.copy(), self.velocity.copy(), self.status())

    def _send_targets(self, t: float, targets: np.ndarray, command_time: float) -> None:
        for k in self.schedule.modules_in_tick(self._tick_index):
            if k in self._pending:
                continue  # still waiting for this module's last reply
            at_rest = not int(self.state_words[k]) & int(ModuleState.MOTION)
            if self._ramp_to_send.get(k) and at_rest and k not in self._ramp_sent_last:
                self._ramp_sent_last.add(k)  # this module's next slot carries its target
                parameter, value = self._ramp_to_send[k].pop(0)
                if not self._ramp_to_send[k]:
                    del self._ramp_to_send[k]
                sent_at = self.clock.now()
                if self._send(encode(SetParameter(parameter, value), self.config.module_ids[k]), sent_at):
                    self._pending[k] = _Pending(sent_at, value, math.nan, self.held_up, parameter)
                if self.halted:
                    return
                continue
            self._ramp_sent_last.discard(k)
            target = float(targets[k])
            if not (math.isfinite(target) and abs(target) <= self.limit[k] + 1e-9):
                self.counters.refused_targets += 1
                self.fault = True
                self.halt_all(f"module {self.config.module_ids[k]}: target {math.degrees(target):.3f} deg "
                              f"refused, outside the joint limit +-{math.degrees(self.limit[k]):.1f} deg")
                return
            sent_at = self.clock.now()
            if self._send(encode(SetMotion(Motion.FRAMP_EXT, target), self.config.module_ids[k]), sent_at):
                self._pending[k] = _Pending(sent_at, target, command_time, self.held_up)
            if self.halted:
                return

    def _send(self, frame: Frame, stamp: float | None = None) -> bool:
        # Stamped with the run's clock (0 = the run's start), in real time too: the log reads
        # in run time, and an emulator on the same clock knows when the frame was sent.
        message = can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=False,
                              timestamp=self.clock.now() if stamp is None else stamp)
        try:
            self.bus.send(message)
        except can.CanError as error:
            self.counters.send_errors += 1
            self.fault = True
            self._bus_failed = True
            if not self.halted:
                self.halt_all(f"the CAN bus failed on send ({type(error).__name__}: {error})")
            return False
        self._bus_failed = False
        self.counters.frames_sent += 1
        self.counters.bits_sent += frame_bits(len(frame.data))
        if self.frame_log is not None and not self._echo:
            self.frame_log.on_message_received(message)
        return True

    def _drain(self) -> None:
        while True:
            try:
                message = self.bus.recv(timeout=0.0)
            except can.CanError as error:
                self.fault = True
                self.halt_all(f"the CAN bus failed on receive ({type(error).__name__}: {error})")
                return
            if message is None:
                return
            if self.frame_log is not None:
                now = self.clock.now()
                if not now - 1.0 <= message.timestamp <= now + 1e-3:
                    # A real interface stamps in its own time (epoch): re-stamped with the
                    # run's clock, as the sent frames are, so that the log reads in one time.
                    message.timestamp = now
                self.frame_log.on_message_received(message)
            if self._handle(message):
                self.counters.frames_received += 1
                self.counters.bits_received += frame_bits(min(len(message.data), 8))

    def _handle(self, message: can.Message) -> bool:
        """Acts on one received frame; False for an echo of our own (not counted)."""
        if not message.is_extended_id and (message.arbitration_id == BROADCAST_ID
                                           or message.arbitration_id & ~0x1F in (SET_BASE, GET_BASE)):
            self.counters.host_frames_seen += 1
            return not self._echo
        self._act(message)
        return True

    def _act(self, message: can.Message) -> None:
        k = self._reply_id.get(message.arbitration_id)
        if k is None or message.is_extended_id or message.is_remote_frame or message.is_error_frame:
            self.counters.ignored_frames += 1
            return
        try:
            _, reply = decode(Frame(message.arbitration_id, bytes(message.data)))
        except (MalformedFrame, ValueError):
            self.counters.malformed_frames += 1
            return
        if isinstance(reply, MotionReply):
            pending = self._pending.get(k)
            if pending is not None and pending.parameter is not None:
                self.counters.unexpected_replies += 1  # a SET_PARAM is in flight, not a motion
                return
            self._pending.pop(k, None)
            if pending is None and k in self._abandoned:
                self._abandoned.discard(k)
                self.counters.replies_after_halt += 1
                return
            if pending is None or not self.started:
                self.counters.unexpected_replies += 1
                return
            if math.isfinite(pending.command_time):
                self._acknowledged_command_time[k] = max(self._acknowledged_command_time[k], pending.command_time)
            previous, previous_time = self.position[k], self._sample_time[k]
            self.position[k] = reply.position
            if math.isfinite(previous_time) and pending.sent_at > previous_time:
                self.velocity[k] = (reply.position - previous) / (pending.sent_at - previous_time)
            self._sample_time[k] = pending.sent_at
            word = int(self.state_words[k]) & ~int(ModuleState.MOTION | ModuleState.RAMP_END)
            if reply.short_state & ShortState.MOTION:
                word |= int(ModuleState.MOTION)
            if reply.short_state & ShortState.RAMP_END:
                word |= int(ModuleState.RAMP_END)
            self.state_words[k] = word
            if reply.short_state & ShortState.NOT_OK and not self.halted:
                self.fault = True
                self.halt_all(f"module {self.config.module_ids[k]} reports NOT_OK (an error, a halt or "
                              f"lost homing) in its reply at t = {self._last_tick:.3f} s")
                if self._send(encode(GetParameter(Parameter.ACT_STATE), self.config.module_ids[k])):
                    self._diagnosis_pending.add(self.config.module_ids[k])
        elif isinstance(reply, ParameterReply):
            pending = self._pending.get(k)
            if (self.started and not self.halted and pending is not None and reply.command == Command.SET_PARAM
                    and pending.parameter == reply.parameter):
                # An echo without the value is taken as libm5api takes it (command and
                # parameter only); the value was checked at start-up by a read-back.
                self._ramp_echo(k, pending, pending.target if reply.value is None else float(reply.value))
                return
            if not self.started and self._expected == (reply.command, reply.parameter):
                self._startup_replies[k] = reply.value
            if self.halted and reply.parameter == Parameter.ACT_STATE:
                self.state_words[k] = int(reply.value)
                self.module_diagnosis[self.config.module_ids[k]] = _flag_names(state_flags(int(reply.value)))
                self._diagnosis_pending.discard(self.config.module_ids[k])
            elif self.halted and self.started and reply.parameter == Parameter.FPOS:
                self.position[k] = reply.value
            elif self.started and not self.halted and reply.parameter == Parameter.FPOS \
                    and self.clock.now() - self._released_at < self.config.reply_timeout:
                self.counters.replies_after_halt += 1  # asked while halted, answered after
            elif self.started and not self.halted:
                self.counters.unexpected_replies += 1
        elif isinstance(reply, CommandReply):
            if reply.command == Command.HALT:
                self.halt_acknowledged.add(self.config.module_ids[k])
            elif reply.command == Command.RESET and self._resetting:
                self._resetting.discard(self.config.module_ids[k])
                if not self._resetting and self.started and not self._operator_halt:
                    self._released()
            if not self.started and self._expected == (reply.command, None):
                self._startup_replies[k] = reply.command
        else:
            self.counters.ignored_frames += 1

    def _ramp_echo(self, k: int, pending: _Pending, echo: float) -> None:
        """A module's echo of a ramp limit set during the run: checked, then (when every
        module has echoed both) the new Vel%/Acc% are in force."""
        if not math.isclose(echo, pending.target, rel_tol=1e-6):
            self.fault = True
            # halt_all puts the value still pending back in the queue: after a Reset it
            # goes out again, and the change counts as acknowledged only when it is.
            self.halt_all(f"module {self.config.module_ids[k]} set {pending.parameter.name} to {echo:g}, not the "
                          f"requested {pending.target:g} (Vel%/Acc% {self.ramp_percent_requested})")
            return
        del self._pending[k]
        if not self._ramp_change_in_progress():
            self.ramp_percent_acknowledged = self.ramp_percent_requested
            if self._ramp_next is not None and self._ramp_next != self.ramp_percent_requested:
                self._start_ramp_change(self._ramp_next)

    # -- halt and shutdown ----------------------------------------------------------------

    def halt_all(self, reason: str) -> None:
        """Sends HALT to every module (once per halt); the first reason is kept. During a
        RESET that not every module has acknowledged yet, the modules may already be
        moving again: the reset is abandoned and the HALT goes out again."""
        if self.halted and not self._resetting:
            return
        if self._resetting:
            self._resetting.clear()
            self.halt_acknowledged.clear()
        self.halted = True
        self.halt_reason = reason
        self.halt_time = self.clock.now()
        for k, pending in self._pending.items():  # a ramp limit in flight goes out again after a Reset
            if pending.parameter is not None:
                self._ramp_to_send.setdefault(k, []).insert(0, (pending.parameter, pending.target))
        self._abandoned.update(self._pending)
        self._pending.clear()
        failed = [module_id for module_id in self.config.module_ids
                  if not self._send(encode(Halt(), module_id))]
        if failed:
            self.halt_reason += (f"; HALT could not be sent to module(s) {failed} (the bus fails): "
                                 f"it is sent again while the driver waits, and the modules' "
                                 f"watchdog halts them once the WATCHDOG broadcasts stop")

    def _released(self) -> None:
        """Every module acknowledged the operator's RESET: move again."""
        self.earlier_halts.append({"reason": self.halt_reason, "time_s": self.halt_time,
                                   "released_s": self.clock.now()})
        self.halted = self.fault = False
        self.halt_reason = ""
        self.halt_time = None
        self.halt_acknowledged.clear()
        self._abandoned.clear()
        self._pending.clear()
        self._sample_time[:] = np.nan  # no velocity across the halt
        self._diagnosis_pending.clear()
        self._released_at = self.clock.now()
        # The command's age counts from the release: the modules were halted, not stale.
        self._acknowledged_command_time[:] = self._released_at
        for k in range(self.n):
            self.state_words[k] &= ~int(ModuleState.HALTED | ModuleState.ERROR)

    def _wait_for_halt_acks(self, timeout: float | None = None) -> None:
        deadline = self.clock.now() + (self.config.startup_timeout if timeout is None else timeout)
        last_sent = self.clock.now()
        while ((len(self.halt_acknowledged) < self.n or self._diagnosis_pending)
               and self.clock.now() < deadline):
            self.clock.wait(0.0005)
            self._drain()
            if self.clock.now() - last_sent >= 0.005:  # HALT again to who has not answered
                last_sent = self.clock.now()
                for module_id in self.config.module_ids:
                    if module_id not in self.halt_acknowledged:
                        self._send(encode(Halt(), module_id))

    def shutdown(self, reason: str = "shutdown") -> None:
        """HALTs every module (if not yet) and waits briefly for their acknowledgements."""
        self.halt_all(reason)
        self._wait_for_halt_acks(self.config.shutdown_timeout)

    def status(self) -> np.ndarray:
        """The robot block's status vector (SPEC §7): n state words, fault, halted."""
        status = np.zeros(status_size(self.n))
        words = self.state_words.copy()
        if self.halted:
            words |= int(ModuleState.HALTED)
        status[: self.n] = words
        status[status_fault_index(self.n)] = float(self.fault)
        status[status_halted_index(self.n)] = float(self.halted)
        return status

    # -- reports --------------------------------------------------------------------------

    def bus_load_computed(self) -> float:
        """The schedule's load plus the watchdog broadcast, per tick."""
        watchdog = (frame_time(len(encode(Watchdog()).data), self.config.bit_rate) * self.config.tick
                    / self.config.watchdog_period)
        return self.schedule.bus_load + watchdog / self.config.tick

    def report(self) -> dict:
        counters = self.counters
        elapsed = None
        if self._first_tick is not None and self._last_tick is not None:
            elapsed = self._last_tick - self._first_tick + self.config.tick
        report = {
            "bit_rate": self.config.bit_rate,
            "modules": list(self.config.module_ids),
            "modules_per_tick": self.schedule.modules_per_tick,
            "ticks_per_round": self.schedule.ticks_per_round,
            "bus_load_computed": self.bus_load_computed(),
            "bus_load_measured": (None if not elapsed else
                                  self._bits_in_ticks / self.config.bit_rate / elapsed),
            "counters": dict(counters.__dict__),
            "halted": self.halted,
            "halt_reason": self.halt_reason,
            "halt_time_s": self.halt_time,
            "halt_acknowledged_by": sorted(self.halt_acknowledged),
            "module_state_after_halt": {str(k): v for k, v in self.module_diagnosis.items()},
            "earlier_halts_released": self.earlier_halts,
            "ramp_percent": {"requested": list(self.ramp_percent_requested),
                             "acknowledged_by_every_module": list(self.ramp_percent_acknowledged),
                             "changes_during_run": self.ramp_changes},
        }
        if self.clock.realtime and len(self.tick_wall_times) > 1:
            periods = np.diff(np.array(self.tick_wall_times))
            lateness = np.array(self.tick_lateness)
            jitter = np.abs(periods - self.config.tick)
            report["timing"] = {
                "tick_period_ms": _percentiles(periods * 1e3),
                "tick_jitter_ms": _percentiles(jitter * 1e3),
                "tick_lateness_ms": _percentiles(lateness * 1e3),
                "ticks_later_than": {f"{limit:g} ms": int((lateness * 1e3 > limit).sum())
                                     for limit in LATENESS_BINS_MS},
                "deadline_margin_ms": self.config.deadline_margin * 1e3,
                "strict_deadlines": self.config.strict_deadlines,
                "missed_deadlines": counters.missed_deadlines,
                "late_during_warm_up": counters.late_during_warm_up,
                "stale_during_warm_up": counters.stale_during_warm_up,
                "deadline_warm_up_s": self.config.deadline_warm_up,
                "stale_command_limit_ms": self.config.stale_command_limit * 1e3,
                "host_held_up_ms": {"total": self.held_up * 1e3, "max": self.held_up_max * 1e3},
            }
            if self.tick_staleness:
                report["timing"]["stale_command_ms"] = _percentiles(np.array(self.tick_staleness) * 1e3)
        return report


def _fine_timer_slack() -> None:
    """1 us timer slack for the calling thread (Linux; the default 50 us makes every sleep
    wake up to 50 us late). Elsewhere a no-op."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(29, 1000, 0, 0, 0)  # PR_SET_TIMERSLACK, ns
    except (OSError, AttributeError):
        pass


def _percentiles(values: np.ndarray) -> dict:
    return {"p50": float(np.percentile(values, 50)), "p99": float(np.percentile(values, 99)),
            "max": float(values.max()), "mean": float(values.mean()), "count": int(values.size)}


def _flag_names(flags: ModuleState) -> str:
    names = [flag.name for flag in ModuleState if flag & flags]
    return "|".join(names) if names else "0"


__all__ = ["DriverConfig", "SpinClock", "PowerCubeBusDriver", "StartupRefused", "SteppedClock", "TickResult", "WallClock"]
