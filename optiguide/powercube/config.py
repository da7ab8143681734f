"""The CAN robot block's configuration (``robot.can`` in a scenario): the bus, the
modules on it and the driver's deadlines. One dataclass, read by the scenario and taken
as it is by the driver (:class:`~optiguide.powercube.driver.PowerCubeBusDriver`, and
:class:`~optiguide.powercube.driver_process.DriverProcess` for it): as Drake's
``IiwaDriver`` config lives with its driver and the scenario only holds it.

:meth:`CanConfig.validate` names the offending scenario key; the scenario calls it while
loading, the driver again when it is built.
"""

# No ``from __future__ import annotations``: pydrake's yaml_load_typed reads the fields'
# types, which must be types, not strings.
import math
from dataclasses import dataclass, field

from optiguide.errors import ConfigurationError
from optiguide.kinematics import NUM_JOINTS
from optiguide.powercube.limits import BUS_TICK, CONTROL_PERIOD, STALE_COMMAND_LIMIT
from optiguide.powercube.scheduler import BusSchedule

BIT_RATES = (125000, 250000, 500000, 1000000)
POSITION_ALIGNMENTS = ("extrapolate", "last_reply")


class CanConfigError(ConfigurationError):
    """A ``robot.can`` value out of range; the message names the key."""


@dataclass
class CanConfig:
    # python-can interface and channel of the CAN robot block (e.g. socketcan / can0,
    # pcan / PCAN_USBBUS1, virtual / any name: the module emulator).
    interface: str = "virtual"
    channel: str = "optiguide"
    # Bit rate [bit/s]: 125000, 250000, 500000 or 1000000.
    bit_rate: int = 1000000
    # The modules' CAN ids, shoulder to wrist.
    module_ids: list[int] = field(default_factory=lambda: [1, 2, 3, 4, 5, 6, 7])
    # Ceiling of the computed bus load (SPEC §7.2 decision).
    load_ceiling: float = 0.70
    # A request unanswered this long HALTs all modules [s], counted from when it left the
    # host; the time the host itself was held up meanwhile is added.
    reply_timeout: float = 0.005
    # The modules' command older than this HALTs all modules [s]: the age of the newest
    # target each module has acknowledged, from the control diagram's step that computed
    # it (a lagging diagram and a held-up host both age it). Default 40 ms: the modules'
    # watchdog (50 ms, assumed) less one 10 ms IK period, so the host's HALT comes while
    # the watchdog still holds; the module then lags at most 4 IK steps (README,
    # "Running on a real control PC"; optiguide.powercube.limits.STALE_COMMAND_LIMIT).
    stale_command_limit: float = STALE_COMMAND_LIMIT
    # True (optiguide hil --strict, for a PREEMPT_RT control PC): a 1 ms bus tick later
    # than deadline_margin, or the diagram lagging the wall clock by more than
    # diagram_deadline_margin, HALTs all modules. False: both are measured and reported.
    strict_deadlines: bool = False
    # Strict: a 1 ms bus tick later than this HALTs all modules [s] ...
    deadline_margin: float = 0.0005
    # ... once the loop has run this long [s]: the first camera cycle's ticks are the
    # loop's warm-up (first evaluations of every block); their lateness is measured and
    # reported, as ``late_during_warm_up``, but does not halt.
    deadline_warm_up: float = 0.1
    # Strict: the control diagram's 1 ms step lagging the wall clock by more than this
    # HALTs all modules [s]: one 10 ms control period (the 100 ms ticks, where the camera
    # cycle and the 10 ms blocks meet, take 1-2 ms of Python, and a sleeping process on
    # this kind of machine can wake several ms late).
    diagram_deadline_margin: float = 0.010
    # Start-up: how long to wait for the answers to one round of requests [s].
    startup_timeout: float = 0.05
    # Shutdown: how long to wait for the HALT acknowledgements (longer than the modules'
    # watchdog, so that a failed bus still ends with halted modules) [s].
    shutdown_timeout: float = 0.1
    # The period of the WATCHDOG broadcast that tells the modules the host is alive [s].
    watchdog_period: float = CONTROL_PERIOD
    # What the robot block's position_measured holds: "extrapolate" (default), each
    # module's last reply moved on by its velocity between replies to the instant the
    # diagram reads it, as the simulated plant's positions are; "last_reply", the
    # replies as they came, 2-5 ms old at 1 Mbit/s (TickResult.position_at says why).
    position_alignment: str = "extrapolate"

    @property
    def position_horizon(self) -> float:
        """The longest extrapolation of a module's last reply [s]: the oldest a reply can
        be in normal running, one round of the bus schedule, twice the reply timeout (a
        reply that comes late, within its timeout, makes the module miss its next slot)
        and the tick to the reading instant (found in review: with one round and one
        timeout, replies 4.5 ms late aged past it on 38 % of ticks). Older replies are
        held there: a host held up longer is not extrapolated across."""
        schedule = BusSchedule(len(self.module_ids), self.bit_rate, self.tick, self.load_ceiling)
        return (schedule.ticks_per_round + 1) * self.tick + 2.0 * self.reply_timeout

    @property
    def tick(self) -> float:
        """The driver's bus tick [s]: :data:`~optiguide.powercube.limits.BUS_TICK`, not
        a key (the control diagram steps at the same 1 ms)."""
        return BUS_TICK

    def validate(self, on_the_bus: bool = True) -> "CanConfig":
        """Raises :class:`CanConfigError` naming the first out-of-range key; returns self.
        ``on_the_bus`` False (a scenario with the simulated robot block) leaves out the
        checks of the bus schedule, which only a run on the bus needs."""
        import can

        _require(self.interface in can.interfaces.VALID_INTERFACES, "interface",
                 f"must be a python-can interface ({', '.join(sorted(can.interfaces.VALID_INTERFACES))}), "
                 f"got {self.interface!r}")
        _require(self.bit_rate in BIT_RATES, "bit_rate",
                 f"must be 125000, 250000, 500000 or 1000000, got {self.bit_rate}")
        _require(len(self.module_ids) == NUM_JOINTS and len(set(self.module_ids)) == NUM_JOINTS
                 and all(1 <= i <= 31 for i in self.module_ids),
                 "module_ids", f"must be 7 distinct ids in 1..31, got {self.module_ids}")
        _require(0.0 < self.load_ceiling <= 1.0, "load_ceiling", f"must lie in (0, 1], got {self.load_ceiling}")
        for key in ("reply_timeout", "deadline_margin", "diagram_deadline_margin", "startup_timeout",
                    "shutdown_timeout", "watchdog_period"):
            value = getattr(self, key)
            _require(math.isfinite(value) and value > 0.0, key, f"must be > 0, got {value}")
        _require(math.isfinite(self.deadline_warm_up) and self.deadline_warm_up >= 0.0, "deadline_warm_up",
                 f"must be >= 0, got {self.deadline_warm_up}")
        _require(self.reply_timeout >= self.tick, "reply_timeout",
                 f"must be at least one {self.tick * 1e3:g} ms tick, got {self.reply_timeout}")
        _require(self.position_alignment in POSITION_ALIGNMENTS, "position_alignment",
                 f"must be one of {', '.join(POSITION_ALIGNMENTS)}, got {self.position_alignment!r}")
        _require(math.isfinite(self.stale_command_limit), "stale_command_limit",
                 f"must be finite, got {self.stale_command_limit}")
        if on_the_bus:
            try:
                schedule = BusSchedule(len(self.module_ids), self.bit_rate, self.tick, self.load_ceiling)
            except ValueError as error:
                raise CanConfigError(f"robot.can: {error}") from None
            # In normal running a module's acknowledged command is up to one round of the
            # schedule plus one reply old: a limit below that would HALT every run.
            floor = schedule.ticks_per_round * self.tick + self.reply_timeout
            _require(self.stale_command_limit > floor, "stale_command_limit",
                     f"must exceed one round of the bus schedule ({schedule.ticks_per_round} ms at "
                     f"{self.bit_rate} bit/s) plus robot.can.reply_timeout: {floor * 1e3:g} ms, got "
                     f"{self.stale_command_limit * 1e3:g} ms")
        return self


def _require(condition: bool, key: str, message: str) -> None:
    if not condition:
        raise CanConfigError(f"scenario key 'robot.can.{key}' {message}")


__all__ = ["BIT_RATES", "POSITION_ALIGNMENTS", "CanConfig", "CanConfigError"]
