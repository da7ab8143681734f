"""Kinematics of the amtec r7 (seed ch. 5.1): DH model, forward kinematics, Euler
angles, Jacobians.

Pure numpy, no Drake. SI units throughout (m, rad).

Conventions
-----------
* Standard DH, eq. 5.1-5.2: ``T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``.
* The DH joint variable of Table 5.1 is ``theta_i = sign_i * q_i + offset_i``: axes 1, 2,
  3, 6 and 7 turn the other way round, axes 5 and 7 are offset by +90 deg and -90 deg.
* A pose 6-vector is ``P = (x, y, z, alpha, beta, gamma)`` with
  ``R = Rz(gamma) Ry(beta) Rx(alpha)`` (eq. 5.7-5.9), which is Drake's
  ``RollPitchYaw(alpha, beta, gamma)``. Extraction follows eq. 5.21-5.25, so
  beta lies in [-pi/2, pi/2] (the seed's "1. Art").
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from optiguide import kinematics_kernels
from optiguide.kinematics_kernels import NUM_JOINTS


@dataclass(frozen=True)
class DHParameters:
    """Denavit-Hartenberg parameters of a 7-axis arm (Table 5.1), in SI units.

    The joint variable enters as ``theta_i = joint_sign[i] * q[i] + theta_offset[i]``.
    All quantities are configuration, so a controller can carry a wrong d5 while the
    plant keeps the true value (seed §7.1): ``dataclasses.replace(params, d=...)`` or
    :meth:`with_d`.
    """

    # Offsets along z_{i-1} [m].
    d: tuple[float, ...] = (0.335, 0.0, 0.300, 0.0, 0.305, 0.0, 0.200)
    # Offsets along x_i [m].
    a: tuple[float, ...] = (0.0,) * NUM_JOINTS
    # Twist about x_i [rad].
    alpha: tuple[float, ...] = (
        math.pi / 2, -math.pi / 2, math.pi / 2, -math.pi / 2,
        math.pi / 2, -math.pi / 2, 0.0,
    )
    # Direction of each axis relative to its DH z axis (+1 or -1).
    joint_sign: tuple[float, ...] = (-1.0, -1.0, -1.0, 1.0, 1.0, -1.0, -1.0)
    # Constant added to the DH angle theta_i [rad].
    theta_offset: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, math.pi / 2, 0.0, -math.pi / 2)
    # Symmetric joint limits |q_i| <= joint_limit[i] [rad] (Table 5.3).
    joint_limit: tuple[float, ...] = tuple(
        math.radians(v) for v in (160.0, 95.0, 160.0, 109.0, 160.0, 95.0, 360.0)
    )

    def __post_init__(self) -> None:
        for name in ("d", "a", "alpha", "joint_sign", "theta_offset", "joint_limit"):
            values = getattr(self, name)
            if len(values) != NUM_JOINTS:
                raise ValueError(
                    f"DHParameters.{name} must have {NUM_JOINTS} entries, got {len(values)}"
                )
            if not all(math.isfinite(v) for v in values):
                raise ValueError(f"DHParameters.{name} must be finite, got {values}")
            # Store plain floats so that equal parameters compare and hash equal.
            object.__setattr__(self, name, tuple(float(v) for v in values))
        if any(s not in (-1.0, 1.0) for s in self.joint_sign):
            raise ValueError(f"DHParameters.joint_sign must be +1 or -1, got {self.joint_sign}")
        if any(limit <= 0.0 for limit in self.joint_limit):
            raise ValueError(
                f"DHParameters.joint_limit must be positive, got {self.joint_limit}"
            )
        # Contiguous arrays for the compiled kernels, built once per parameter set.
        arrays = tuple(
            np.array(getattr(self, name), dtype=float)
            for name in ("joint_sign", "theta_offset", "d", "a", "alpha")
        )
        object.__setattr__(self, "_kernel_arrays", arrays)

    def with_d(self, index: int, value: float) -> "DHParameters":
        """A copy with d_{index+1} replaced (0-based index): the seed's d5 is index 4."""
        d = list(self.d)
        d[index] = value
        return dataclasses.replace(self, d=tuple(d))

    @property
    def joint_limits_array(self) -> np.ndarray:
        return np.array(self.joint_limit)

    @property
    def kernel_arrays(self) -> tuple[np.ndarray, ...]:
        """(joint_sign, theta_offset, d, a, alpha) as float arrays for the kernels.

        Do not modify them; they are writable only because numba compiles a separate
        kernel variant for read-only arrays."""
        return self._kernel_arrays


AMTEC_R7 = DHParameters()


def validate_joint_vector(q, name: str = "q") -> np.ndarray:
    """Returns q as a new float array of shape (7,), or raises ValueError saying why not.

    Always a fresh, writable, contiguous copy: the compiled kernels would otherwise
    compile a second variant (seconds) the first time they see a read-only array.
    """
    array = np.array(q, dtype=float)
    if array.shape != (NUM_JOINTS,):
        raise ValueError(f"{name} must have shape ({NUM_JOINTS},), got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite, got {array}")
    return array


def validate_pose_vector(P, name: str = "pose") -> np.ndarray:
    """Returns P as a new float array of shape (6,), or raises ValueError saying why not
    (a fresh copy, as in :func:`validate_joint_vector`)."""
    array = np.array(P, dtype=float)
    if array.shape != (6,):
        raise ValueError(
            f"{name} must have shape (6,) = (x, y, z, alpha, beta, gamma), got {array.shape}"
        )
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite, got {array}")
    return array


def _parameters(params) -> DHParameters:
    if params is None:
        return AMTEC_R7
    if not isinstance(params, DHParameters):
        raise ValueError(f"params must be DHParameters, got {type(params).__name__}")
    return params


def joint_frames(q, params: DHParameters | None = None) -> np.ndarray:
    """Poses of DH frames 0..7 in the base frame B, shape (8, 4, 4) [m].

    Frame 0 is the base (identity); frame i is attached to link i; frame 7 is the end
    effector E (eq. 5.4-5.5), built by eq. 5.2 with the joint variables of Table 5.1.
    """
    params = _parameters(params)
    q = validate_joint_vector(q)
    frames = np.empty((NUM_JOINTS + 1, 4, 4))
    kinematics_kernels.joint_frames_into(q, *params.kernel_arrays, frames)
    return frames


def forward_kinematics(q, params: DHParameters | None = None) -> np.ndarray:
    """X_BE: the 4x4 homogeneous transform of the end effector in the base [m]."""
    return joint_frames(q, params)[-1]


def end_effector_pose_vector(q, params: DHParameters | None = None) -> np.ndarray:
    """P = pose_vector(forward_kinematics(q)) in one compiled call (the FK block's work
    every control period)."""
    params = _parameters(params)
    q = validate_joint_vector(q)
    out = np.empty(6)
    kinematics_kernels.end_effector_pose_vector_into(
        q, *params.kernel_arrays, np.empty((NUM_JOINTS + 1, 4, 4)), out)
    return out

def rotation_from_euler(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """R = Rz(gamma) Ry(beta) Rx(alpha), eq. 5.9."""
    R = np.empty((3, 3))
    kinematics_kernels.rotation_from_euler_into(float(alpha), float(beta), float(gamma), R)
    return R


def _rotation_copy(R) -> np.ndarray:
    """R as a fresh (writable, contiguous: see validate_joint_vector) 3x3 float array."""
    R = np.array(R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"R must be a 3x3 rotation matrix, got shape {R.shape}")
    return R


def euler_from_rotation(R) -> np.ndarray:
    """(alpha, beta, gamma) of R per eq. 5.21, 5.24, 5.25 [rad], each in (-pi, pi].

    gamma := 0 where n_x = n_y = 0 (beta = +-90 deg), as in the seed.
    """
    euler = np.empty(3)
    kinematics_kernels.euler_into(_rotation_copy(R), euler)
    return euler


def pose_vector(X) -> np.ndarray:
    """P = (x, y, z, alpha, beta, gamma) of a 4x4 transform [m, rad]."""
    X = np.asarray(X, dtype=float)
    if X.shape != (4, 4):
        raise ValueError(f"X must be a 4x4 homogeneous transform, got shape {X.shape}")
    return np.concatenate([X[:3, 3], euler_from_rotation(X[:3, :3])])


def pose_from_vector(P) -> np.ndarray:
    """The 4x4 transform of a pose vector (the inverse of :func:`pose_vector`)."""
    P = validate_pose_vector(P)
    X = np.eye(4)
    X[:3, :3] = rotation_from_euler(P[3], P[4], P[5])
    X[:3, 3] = P[:3]
    return X


def wrap_angle(angle):
    """Wraps angles to (-pi, pi]; works on scalars and arrays (same rule as the kernels)."""
    wrapped = math.pi - np.mod(math.pi - np.asarray(angle, dtype=float), 2.0 * math.pi)
    # Rounding can land exactly on -pi (e.g. pi + 4e-16); the interval is open there.
    return np.where(wrapped <= -math.pi, wrapped + 2.0 * math.pi, wrapped)


def wrap_pose_angles(P: np.ndarray) -> np.ndarray:
    """Wraps the three angles of the pose 6-vector P in place (the rule of
    :func:`wrap_angle`, on scalars: cheaper for one pose in a 10 ms loop); returns P."""
    for i in (3, 4, 5):
        wrapped = math.pi - (math.pi - P[i]) % (2.0 * math.pi)
        P[i] = wrapped + 2.0 * math.pi if wrapped <= -math.pi else wrapped
    return P


def pose_difference(P_a, P_b) -> np.ndarray:
    """P_a (-) P_b: component-wise difference with the three angles wrapped to (-pi, pi].

    This is the seed's 6-vector difference (Delta P_o); the wrap matters at the reference
    pose, where alpha is about 179.4 deg and a naive difference jumps by 360 deg. Works
    on stacks of poses (shape (..., 6)).
    """
    P_a, P_b = np.asarray(P_a, dtype=float), np.asarray(P_b, dtype=float)
    if P_a.shape[-1:] != (6,) or P_b.shape[-1:] != (6,):
        raise ValueError(
            f"pose_difference needs pose 6-vectors (last axis 6), got {P_a.shape} and {P_b.shape}"
        )
    difference = P_a - P_b
    difference[..., 3:] = wrap_angle(difference[..., 3:])
    return difference


def geometric_jacobian(q, params: DHParameters | None = None) -> np.ndarray:
    """J_0(q) of eq. 5.69, 6x7: rows (v, omega) of the EE in the base frame.

    Column i is (z_{i-1} x (p_E - p_{i-1}), z_{i-1}) times the joint's sign, because
    d(theta_i)/d(q_i) = joint_sign[i].
    """
    params = _parameters(params)
    frames = joint_frames(q, params)
    J = np.empty((6, NUM_JOINTS))
    kinematics_kernels.geometric_jacobian_into(frames, params.kernel_arrays[0], J)
    return J


def euler_rate_matrix_inverse(euler, min_cos_beta: float | None = None) -> np.ndarray:
    """S^{-1}(Phi) of eq. 5.66: maps the angular velocity to (alpha, beta, gamma) rates.

    Singular at beta = +-90 deg. By default it raises ValueError there rather than
    return inf; with ``min_cos_beta`` it bounds |cos(beta)| from below instead (for a
    solver that must not stop, and whose damping absorbs the poor step).
    """
    _, beta, gamma = (float(v) for v in euler)
    if min_cos_beta is None:
        if abs(math.cos(beta)) < 1e-9:
            raise ValueError(
                f"Euler-rate Jacobian is singular at beta = {math.degrees(beta):.6f} deg"
            )
        min_cos_beta = 0.0
    S_inv = np.empty((3, 3))
    kinematics_kernels.euler_rate_inverse_into(beta, gamma, min_cos_beta, S_inv)
    return S_inv


def euler_rate_matrix(euler) -> np.ndarray:
    """S(Phi) of eq. 5.65: omega = S(Phi) (alpha_dot, beta_dot, gamma_dot)."""
    _, beta, gamma = euler
    cb, sb = math.cos(beta), math.sin(beta)
    cg, sg = math.cos(gamma), math.sin(gamma)
    return np.array([[cg * cb, -sg, 0.0], [sg * cb, cg, 0.0], [-sb, 0.0, 1.0]])


def euler_jacobian(q, params: DHParameters | None = None) -> np.ndarray:
    """J(q) of eq. 5.68, 6x7: d(x, y, z, alpha, beta, gamma)/dq."""
    params = _parameters(params)
    frames = joint_frames(q, params)
    J = np.empty((6, NUM_JOINTS))
    kinematics_kernels.geometric_jacobian_into(frames, params.kernel_arrays[0], J)
    euler = euler_from_rotation(frames[-1, :3, :3])
    J[3:] = euler_rate_matrix_inverse(euler) @ J[3:]
    return J


def rotation_vector(R) -> np.ndarray:
    """The rotation vector (axis times angle, |.| in [0, pi]) of a rotation matrix."""
    out = np.empty(3)
    kinematics_kernels.rotation_vector_into(_rotation_copy(R), out)
    return out


def orientation_distance(R_a, R_b) -> float:
    """The angle of the rotation that takes R_b to R_a [rad], in [0, pi]."""
    return float(
        kinematics_kernels.relative_rotation_angle(_rotation_copy(R_a), _rotation_copy(R_b)))
