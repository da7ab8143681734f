"""What a driver of the PowerCube modules offers the rest of OptiGuide: the
:class:`RobotDriver` protocol, as python-can's ``BusABC`` states what every backend
provides. Two drivers implement it:

- :class:`~optiguide.powercube.driver.PowerCubeBusDriver`, in this process: each
  :meth:`~RobotDriver.exchange` is its 1 ms bus tick (stepped runs, tests);
- :class:`~optiguide.powercube.driver_process.DriverProcess`, a
  ``PowerCubeBusDriver`` in a process of its own that ticks by the wall clock;
  :meth:`~RobotDriver.exchange` swaps targets and measurements with it (real time).

Its users: the CAN robot block
(:class:`~optiguide.systems.powercube_can.PowerCubeCanInterface`: ``n``,
``exchange``, ``status``), the CAN station (``started``, ``position``, ``config``) and
the runs, ``optiguide hil`` and the console over CAN (``start``, ``clock``,
``halted``, ``halt_reason``, ``finish``, ``shutdown``, ``report``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from optiguide.errors import HardwareError
from optiguide.powercube.clocks import Clock
from optiguide.powercube.config import CanConfig


class StartupRefused(HardwareError):
    """The modules are not fit to move; the message says which and why."""


@dataclass
class TickResult:
    """One exchange's measurement: what the robot block's outputs take."""

    position: np.ndarray  # [rad], the modules' last replies
    velocity: np.ndarray  # [rad/s], from successive replies of each module
    status: np.ndarray  # (n + 2): state words, fault, halted (optiguide.powercube.state)
    # [s, the run's clock] when each position was sampled: the send time of the request
    # its reply answers (NaN: no motion reply since the start or the last release).
    sample_time: np.ndarray

    def position_at(self, t: float, max_horizon: float) -> np.ndarray:
        """The modules' positions at time ``t`` [rad]: each module's last reply moved on
        by its velocity between replies over ``t - sample_time``, clipped to
        [0, ``max_horizon``] (a module without a sample time is held).

        **Decision (measured 2026-12-16, ``tests/test_hil.py``):** the round robin
        serves a module every few ticks (at 1 Mbit/s two of seven per 1 ms tick), so a
        module's last reply is 2-5 ms old when the diagram reads it (3.3 ms on average
        on the emulator's ramp): the camera's 1 ms record and the FK would see the arm
        that late, where the simulated plant's record holds q(t_k). Extrapolated, the
        error is the ramp's acceleration over the horizon, at most 0.5 a h^2, and the
        velocity's own lag (a backward difference over one round) times a; the residual
        is the request's ~0.1-0.3 ms on the bus before the module reads its position
        (not modelled)."""
        horizon = np.clip(t - self.sample_time, 0.0, max_horizon)
        return self.position + self.velocity * np.where(np.isfinite(horizon), horizon, 0.0)


# The reason a run's own end HALTs the modules with (``shutdown``'s default): what tells
# a run's own HALT from one for a fault (experiments.hil_run.final_outcome).
SHUTDOWN_REASON = "shutdown"


@runtime_checkable
class RobotDriver(Protocol):
    """A driver of the modules of ``config`` (see the module docstring). Every member
    is read-only for its users; the driver changes them itself."""

    @property
    def n(self) -> int:
        """The number of modules."""

    @property
    def config(self) -> CanConfig:
        """The scenario's ``robot.can``, validated."""

    @property
    def clock(self) -> Clock:
        """The run's clock: time 0 is the run's start, the start-up runs before it. In
        real time the diagram paces its 1 ms steps by it (``clock.wait_until``)."""

    @property
    def started(self) -> bool:
        """:meth:`start` has passed: the modules are checked and the ticks may run."""

    @property
    def position(self) -> np.ndarray:
        """The modules' positions [rad] (after :meth:`start`: as the start-up read them)."""

    @property
    def halted(self) -> bool:
        """Every module has been HALTed (a fault, the operator, a shutdown)."""

    @property
    def halt_reason(self) -> str:
        """Why, naming the module and the fault ("" while not halted)."""

    def start(self) -> np.ndarray:
        """Scans and checks the modules and sets their ramp limits; returns the measured
        positions [rad]. Raises :class:`StartupRefused` (after halting what answered)."""

    def exchange(self, t: float, position_commanded, operator_halt: bool | None = None,
                 ramp_percent=None) -> TickResult:
        """The robot block's update at time ``t`` of the diagram: the latest targets
        [rad] in, the latest measurement out. ``operator_halt``: the console's Halt (rising:
        HALT; falling, its Reset: RESET); ``ramp_percent``: the console's Vel%, Acc%; None
        where the console is not connected."""

    def status(self) -> np.ndarray:
        """The robot block's status vector (SPEC §7): n state words, fault, halted."""

    def finish(self) -> None:
        """The diagram has run to its end: its last targets are final (no longer age)."""

    def shutdown(self, reason: str = SHUTDOWN_REASON) -> None:
        """HALTs every module (if not yet) and waits briefly for the acknowledgements."""

    def report(self) -> dict:
        """The run's account: counters, bus load, halts, timing (JSON-ready)."""


__all__ = ["RobotDriver", "StartupRefused", "TickResult"]
