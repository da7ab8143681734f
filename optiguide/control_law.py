"""The visual feedback law of the seed (ch. 2.3, 6.4; SPEC §8): pure numpy.

Per camera cycle n: ``Delta P_o(n) = P_e(n) (-) P_e*(n)`` with
``P_e*(n) = X_BO,est(n-1) X_OE(n)``, then ``u(n) = k deadband(Delta P_o(n))`` and the
accumulating correction ``C(n) = C(n-1) + u(n)``, ``X_BO,est(n) = X_BO,est(n-1) (+) u(n)``
(**decision**, SPEC §8: Delta P_o is the object's motion within one cycle).

"(+) u" on the object estimate is taken as a motion of the *seen EE pose* by u: the new
estimate is the object pose under which P_e* would have been P_e* + u, i.e.
``X_BO,est(n) = X(P_e*(n) + u(n)) X_OE(n)^-1``. Adding u to the object's own 6-vector
instead would turn the estimate about O's origin, ~16 cm from the EE, and turn every
angle correction into a false position correction one cycle later.
"""

from __future__ import annotations

import numpy as np

from optiguide.kinematics import pose_difference, pose_from_vector, pose_vector, wrap_angle


def deadband(delta_pose, position_threshold: float, angle_threshold: float) -> np.ndarray:
    """The seed's "Schranke": zero each position component with |.| < position_threshold
    [m] and each angle component with |.| < angle_threshold [rad]."""
    delta_pose = np.asarray(delta_pose, dtype=float)
    if delta_pose.shape != (6,):
        raise ValueError(f"delta_pose must be a pose 6-vector, got shape {delta_pose.shape}")
    if not (position_threshold >= 0.0 and angle_threshold >= 0.0):
        raise ValueError(
            f"deadband thresholds must be >= 0, got {position_threshold}, {angle_threshold}"
        )
    thresholds = np.array([position_threshold] * 3 + [angle_threshold] * 3)
    return np.where(np.abs(delta_pose) < thresholds, 0.0, delta_pose)


def visual_pose_error(P_e, X_BO_estimate: np.ndarray, X_OE_measured: np.ndarray) -> np.ndarray:
    """Delta P_o = P_e (-) P_e* with P_e* = X_BO,est X_OE (eq. 6.74), angles wrapped."""
    return pose_difference(P_e, pose_vector(X_BO_estimate @ X_OE_measured))


def add_to_pose(P, u) -> np.ndarray:
    """P (+) u on pose 6-vectors: component-wise, angles wrapped to (-pi, pi]."""
    result = np.asarray(P, dtype=float) + np.asarray(u, dtype=float)
    result[3:] = wrap_angle(result[3:])
    return result


def update_object_estimate(X_BO_estimate: np.ndarray, X_OE_measured: np.ndarray, u) -> np.ndarray:
    """X_BO,est(n) = X(P_e*(n) (+) u(n)) X_OE(n)^-1 (see the module docstring)."""
    P_e_star = pose_vector(X_BO_estimate @ X_OE_measured)
    return pose_from_vector(add_to_pose(P_e_star, u)) @ np.linalg.inv(X_OE_measured)
