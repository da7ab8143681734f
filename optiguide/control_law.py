"""The visual feedback law of the seed (ch. 2.3, 6.4; SPEC §8): pure numpy.

Per camera cycle n: ``Delta P_o(n) = P_e(n) (-) P_e*(n)`` with
``P_e*(n) = X_BO,est(n-1) X_OE(n)``, then ``u(n) = k deadband(Delta P_o(n))`` and the
accumulating correction ``C(n) = C(n-1) + u(n)``, ``X_BO,est(n) = X_BO,est(n-1) (+) u(n)``
(**decision**, SPEC §8: Delta P_o is the object's motion within one cycle).

"(+)" is the 6-vector addition of SPEC §2 (angles wrapped), applied to the object
estimate's own 6-vector, as SPEC §8 writes it. Known consequence (review, left to the
SPEC): an angle correction turns the estimate about O's origin, ~16 cm from the EE, so
it also moves the seen EE position one cycle later; moving the *seen EE pose* by u
instead (X_BO,est(n) = X(P_e*(n) + u(n)) X_OE(n)^-1) was tried and made the
reference experiment settle worse (last-second RMS 0.8 -> 7.5 mm), see the closing note.
"""

from __future__ import annotations

import numpy as np

from optiguide.kinematics import pose_difference, pose_vector, wrap_pose_angles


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
    if result.shape != (6,):
        raise ValueError(f"add_to_pose needs pose 6-vectors, got shape {result.shape}")
    return wrap_pose_angles(result)


