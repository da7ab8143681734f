"""Reference values of the seed used across the project (pure numpy).

* ``Q_REF``: a joint configuration consistent with Table 7.1 (SPEC §9): its forward
  kinematics with d5 = 305 mm is close to the Table 7.1 home pose
  ``P_HOME_TABLE_7_1``; the arm is redundant, so this fixes the branch the reference
  experiments start from. The SPEC gives it rounded to 0.1 deg, which moves the EE by
  a few tenths of a millimetre from the table's pose.
* ``triangle_trajectory``: the planar triangle of Fig. 5.13. The figure's numbers are
  not in the text, so the vertices are a **decision** of this module: a triangle in the
  horizontal plane of the home pose, orientation held at the home orientation, corners
  at the home position and at (400, 200) mm and (330, -220) mm, each leg a rest-to-rest
  quintic (eq. 4.4-4.7) of ``leg_duration`` seconds, sampled every ``step`` seconds.
"""

from __future__ import annotations

import math

import numpy as np

from optiguide.kinematics import forward_kinematics, pose_vector
from optiguide.trajectory import PoseSegment

Q_REF = np.radians([-29.6, 58.8, -111.6, 69.1, -36.3, -83.4, 30.5])
Q_REF.setflags(write=False)

# Table 7.1, row 1: EE pose (x, y, z [m], alpha, beta, gamma [rad]).
P_HOME_TABLE_7_1 = np.array(
    [0.48405, -0.02937, 0.25693, math.radians(179.44), math.radians(-0.32), math.radians(89.18)]
)
P_HOME_TABLE_7_1.setflags(write=False)

TRIANGLE_CORNERS_XY = ((0.400, 0.200), (0.330, -0.220))


def triangle_trajectory(step: float = 0.01, leg_duration: float = 2.0) -> np.ndarray:
    """Pose 6-vectors of the Fig. 5.13 triangle (see module docstring), shape (N, 6)."""
    if not (step > 0.0 and leg_duration > step):
        raise ValueError(f"need 0 < step < leg_duration, got {step}, {leg_duration}")
    P_home = pose_vector(forward_kinematics(Q_REF))
    corners = [P_home]
    for x, y in TRIANGLE_CORNERS_XY:
        corner = P_home.copy()
        corner[:2] = (x, y)
        corners.append(corner)
    corners.append(P_home)
    times = np.arange(0.0, leg_duration, step)
    poses = []
    for start, end in zip(corners[:-1], corners[1:]):
        segment = PoseSegment(start, end, leg_duration)
        poses.extend(segment.position(t) for t in times)
    poses.append(corners[-1])
    return np.array(poses)
