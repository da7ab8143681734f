"""The visual feedback law of the seed (ch. 2.3, 6.4; SPEC §8): pure numpy.

Per camera cycle n: ``Delta P_o(n) = P_e(n) (-) P_e*(n)`` with
``P_e*(n) = X_BO,est(n-1) X_OE(n)``, then ``u(n) = k deadband(Delta P_o(n))`` and the
accumulating correction ``C(n) = C(n-1) + u(n)``, ``X_BO,est(n) = X_BO,est(n-1) (+) u(n)``
(**decision**, SPEC §8: Delta P_o is the object's motion within one cycle).

How "(+)" acts on the estimate (SPEC §8 step 6, made consistent on SE(3)): u is a
change of the *EE's set pose* (the robot's target moves by it: P*_soll = P_soll + C),
so the estimate moves so that its set pose moves by the same u,
``X_BO,est(n) = X(pose(X_BO,est(n-1) X_OE,desired) + u(n)) X_OE,desired^-1``
(:func:`update_object_estimate`, ``visual.estimate_update: set_pose``, the default).
Then the robot is always sent to X_BO,est X_OE,desired and the pose error decouples:
linearised, e(n) = e(n-1) + u(n) for each of the six components. The earlier rule
(``object_vector``) added u to the estimate's own 6-vector: an angle correction then
turns the estimate about O's origin, ~16 cm from the EE, and moves the seen EE
position one cycle later by ~2.8 mm per degree (docs/loop_stability.md shows what that
coupling does to the loop's poles).

Per-diode timing (SPEC §8 step 2, ``visual.timing: per_diode``): each diode's
triangulated position in O is matched with where the controller's FK puts that diode
in B at the instants it was sampled (:func:`diode_positions_in_base`), the object pose
is fitted to those four time-consistent correspondences
(:func:`object_pose_from_diodes`), and the camera's X_OE is referred to the instant of
P_e: X_OE = X_BO,meas^-1 X(P_e) (:func:`time_consistent_object_to_end_effector`). The
robot's own motion within the cycle then drops out of Delta P_o.
"""

from __future__ import annotations

import numpy as np

from optiguide import kinematics_kernels
from optiguide.camera.multiplexing import Multiplexing
from optiguide.camera.pose_estimation import pose_svd
from optiguide.cell import inverse
from optiguide.kinematics import DHParameters, pose_difference, pose_from_vector, pose_vector, wrap_pose_angles

ESTIMATE_UPDATES = ("set_pose", "object_vector")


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




def update_object_estimate(P_BO_estimate, u, X_OE_desired: np.ndarray, rule: str = "set_pose") -> np.ndarray:
    """X_BO,est(n) from X_BO,est(n-1) (6-vector) and the correction step u(n) (6).

    ``set_pose`` (default): the estimate's set pose X_BO,est X_OE,desired moves by u
    (6-vector sum, the same sum that moves the robot's target), so C(n) and the estimate
    stay consistent on SE(3). ``object_vector``: u added to the estimate's own 6-vector
    (the project's rule before 2026-12-16, kept to measure the difference)."""
    if rule == "object_vector":
        return add_to_pose(P_BO_estimate, u)
    if rule != "set_pose":
        raise ValueError(f"estimate update must be one of {ESTIMATE_UPDATES}, got {rule!r}")
    set_pose = pose_vector(pose_from_vector(P_BO_estimate) @ X_OE_desired)
    moved = pose_from_vector(set_pose + np.asarray(u, dtype=float))
    return pose_vector(moved @ inverse(X_OE_desired))


def end_effector_poses(Q: np.ndarray, params: DHParameters) -> np.ndarray:
    """X_BE (n, 4, 4) of joint vectors Q (n, 7) by the model ``params``, one compiled call."""
    Q = np.asarray(Q, dtype=float)
    n = len(Q)
    samples = np.zeros((n, Q.shape[1] + 1))
    samples[:, :-1] = Q
    flat = np.empty(n * 12)
    # The kernel's EE relative to an object at the base origin with slide position 0: X_BE.
    kinematics_kernels.end_effector_on_slide_samples_into(samples.ravel(), *params.kernel_arrays, np.eye(3),
                                                          np.zeros(3), flat)
    rows = flat.reshape(n, 12)
    X = np.zeros((n, 4, 4))
    X[:, :3, :3] = rows[:, :9].reshape(n, 3, 3)
    X[:, :3, 3] = rows[:, 9:]
    X[:, 3, 3] = 1.0
    return X


def diode_positions_in_base(Q_cycle: np.ndarray, p_EL: np.ndarray, params: DHParameters,
                            multiplexing: Multiplexing) -> np.ndarray:
    """Where the controller's kinematics puts each diode in B while it was sampled: the
    mean over the settled samples of diode i's slot of X_BE(q(t_m)) p_EL,i (the PSD
    averages its slot's samples the same way). ``Q_cycle`` (W, 7): the measured joints
    at the cycle's W A/D instants, oldest first; slot i holds samples i * W_s ..
    (i + 1) * W_s - 1 of which the first are skipped (the settled-sample rule of
    ``multiplexing``, :meth:`~optiguide.camera.multiplexing.Multiplexing.settled_slot_samples`).
    Returns p_BL (4, 3) [m]."""
    p_EL = np.asarray(p_EL, dtype=float)
    num_diodes = len(p_EL)
    if len(Q_cycle) < num_diodes * multiplexing.samples_per_slot:
        raise ValueError(f"the cycle record holds {len(Q_cycle)} samples, the diode slots need "
                         f"{num_diodes * multiplexing.samples_per_slot}")
    p_BL = np.empty((num_diodes, 3))
    for i in range(num_diodes):
        samples = multiplexing.settled_slot_samples(i)
        p_BL[i] = diode_position_in_base(Q_cycle[samples.start:samples.stop], p_EL[i], params)
    return p_BL


def diode_position_in_base(Q_settled: np.ndarray, p_EL_i: np.ndarray, params: DHParameters) -> np.ndarray:
    """One diode's p_BL (3,) [m]: the mean of X_BE(q) p_EL,i over the measured joints
    ``Q_settled`` (n, 7) of its slot's settled samples (the slot's share of
    :func:`diode_positions_in_base`; the per-slot updates of issue 14 use it alone)."""
    X_BE = end_effector_poses(Q_settled, params)
    return np.mean(X_BE[:, :3, :3] @ np.asarray(p_EL_i, dtype=float) + X_BE[:, :3, 3], axis=0)


def object_pose_from_diodes(p_OL: np.ndarray, p_BL: np.ndarray) -> np.ndarray | None:
    """X_BO fitted (least squares, rigid: Kabsch) to the diodes seen in O (``p_OL``, NaN
    rows: not seen) and placed in B at the same instants (``p_BL``); None with fewer than
    three diodes seen."""
    p_OL, p_BL = np.asarray(p_OL, dtype=float), np.asarray(p_BL, dtype=float)
    seen = np.all(np.isfinite(p_OL), axis=1) & np.all(np.isfinite(p_BL), axis=1)
    if seen.sum() < 3:
        return None
    return pose_svd(p_OL[seen], p_BL[seen])


def time_consistent_object_to_end_effector(X_BO_measured: np.ndarray, P_e) -> np.ndarray:
    """X_OE at the instant of P_e (the FK pose the correction compares with):
    X_BO,meas^-1 X(P_e). With it, P_e* = X_BO,est X_OE differs from P_e only by the
    estimate's error, whatever the robot did within the cycle."""
    return inverse(X_BO_measured) @ pose_from_vector(P_e)
