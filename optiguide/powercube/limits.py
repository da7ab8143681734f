"""PowerCube module limits of the amtec r7's seven modules, shoulder to wrist.

**Assumptions** (the seed gives no numbers): the order of magnitude of the PR-110, PR-090
and PR-070 data sheets. The simulated modules, the URDF's velocity limits and the CAN
emulator all read them from here.
"""

# Maximum velocity [rad/s] and acceleration [rad/s^2] of each module (Vel% = Acc% = 100).
MAX_VELOCITY = (1.0, 1.0, 1.5, 1.5, 2.0, 2.0, 2.0)
MAX_ACCELERATION = (2.0, 2.0, 3.0, 3.0, 4.0, 4.0, 4.0)
