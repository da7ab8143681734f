"""The robot block over CAN: PowerCube modules behind the robot port contract (SPEC §7)."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

from optiguide.powercube.limits import BUS_TICK
from optiguide.powercube.robot_driver import RobotDriver
from optiguide.powercube.state import status_halted_index, status_size


class PowerCubeCanInterface(LeafSystem):
    """Every ``period`` (1 ms) one exchange with the modules through ``driver``, a
    :class:`~optiguide.powercube.robot_driver.RobotDriver` (in this process or its own).

    Input  position_commanded (n) [rad]: the latest targets.
    Output position_measured (n) [rad]: the modules' positions at the instant the diagram
           reads them (the next tick), from their last replies
           (``robot.can.position_alignment``, :meth:`TickResult.position_at`).
    Output velocity_estimated (n) [rad/s]: from successive replies of each module.
    Output status (n + 2): module state words (ACT_STATE bits, as floats), fault, halted.
    Input  halt (1), optional: the operator's Halt (rising: HALT all modules; falling,
           the operator's Reset: RESET them).
    Input  ramp_percent (2), optional: the operator's Vel%, Acc% [%]; a change is set on
           every module with SET_PARAM during the run and its echo checked.

    The outputs are discrete state, updated at each tick; the driver's bus and its
    book-keeping of requests in flight are the hardware's state, outside the Context
    (a Context cannot rewind real modules). Stepped, each update is the driver's bus
    tick; in real time the ticks run in the driver's own process and the update swaps
    targets and measurements with it (``RobotDriver.exchange``, either way).
    """

    def __init__(self, driver: RobotDriver, period: float = BUS_TICK):
        super().__init__()
        self._driver = driver
        self._period = float(period)
        config = driver.config
        self._extrapolate = config.position_alignment == "extrapolate"
        self._horizon = config.position_horizon
        n = driver.n
        self._n = n
        self._command = self.DeclareVectorInputPort("position_commanded", n)
        self._halt = self.DeclareVectorInputPort("halt", 1)
        self._ramp_percent = self.DeclareVectorInputPort("ramp_percent", 2)
        self._position = self.DeclareDiscreteState(n)
        self._velocity = self.DeclareDiscreteState(n)
        self._status = self.DeclareDiscreteState(status_size(n))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareStateOutputPort("position_measured", self._position)
        self.DeclareStateOutputPort("velocity_estimated", self._velocity)
        self.DeclareStateOutputPort("status", self._status)

    @property
    def driver(self) -> RobotDriver:
        return self._driver

    def set_initial_position(self, context, q) -> None:
        """The modules' positions as the start-up read them."""
        context.SetDiscreteState(self._position, np.asarray(q, dtype=float))
        context.SetDiscreteState(self._velocity, np.zeros(self._n))
        context.SetDiscreteState(self._status, self._driver.status())

    def _update(self, context, discrete_state):
        halt = self._halt.Eval(context)[0] > 0.5 if self._halt.HasValue(context) else None
        ramp = self._ramp_percent.Eval(context) if self._ramp_percent.HasValue(context) else None
        t = context.get_time()
        result = self._driver.exchange(t, self._command.Eval(context), halt, ramp)
        # Read from the next tick on (the state this update makes): aligned to then. Not
        # while halted: the modules stand, and after a bus failure the driver's velocity
        # and sample times are no longer renewed (found in review).
        halted = result.status[status_halted_index(self._n)] > 0.5
        position = (result.position_at(t + self._period, self._horizon) if self._extrapolate and not halted
                    else result.position)
        discrete_state.set_value(self._position, position)
        discrete_state.set_value(self._velocity, result.velocity)
        discrete_state.set_value(self._status, result.status)
