"""PowerCube module limits of the amtec r7's seven modules, shoulder to wrist.

**Assumptions** (the seed gives no numbers): the order of magnitude of the PR-110, PR-090
and PR-070 data sheets. The simulated modules, the URDF's velocity limits and the CAN
emulator all read them from here.
"""

# Maximum velocity [rad/s] and acceleration [rad/s^2] of each module (Vel% = Acc% = 100).
MAX_VELOCITY = (1.0, 1.0, 1.5, 1.5, 2.0, 2.0, 2.0)
MAX_ACCELERATION = (2.0, 2.0, 3.0, 3.0, 4.0, 4.0, 4.0)

# The modules halt themselves (COMM_ERROR) when the host's WATCHDOG broadcasts stop for
# this long [s]. An assumption: the order of libm5api's watchdog period; the emulator
# uses it and the default stale-command limit is derived from it.
WATCHDOG_TIMEOUT = 0.05

# The host's bus tick [s]: the driver exchanges with the modules every 1 ms (SPEC §7.2),
# the CAN robot block updates and the hardware-in-the-loop diagram steps at it.
BUS_TICK = 0.001

# The host's control period (TG1, TG2, IK: the seed's 10 ms cycle; SPEC §1) [s]. The
# driver sends its WATCHDOG broadcast once per control period.
CONTROL_PERIOD = 0.01

# The default horizon of a stale command [s] (robot.can.stale_command_limit): the
# modules' watchdog less one control period. A host that finds its modules' command older
# than this HALTs them itself, with its reason, while their watchdog (fed every control
# period) still holds; the module then follows a set-point at most 4 IK periods old, a
# lag of at most 4 IK steps, each limited to Vel% x v_max x 10 ms by the IK (0.57 deg at
# joint 1 with Vel% 25). Beyond it the modules' own watchdog would halt them anyway.
STALE_COMMAND_LIMIT = WATCHDOG_TIMEOUT - CONTROL_PERIOD
