"""Compiled kernels behind :mod:`optiguide.kinematics`: the DH chain (eq. 5.2-5.4), Euler
angles (eq. 5.9, 5.21-5.25), the geometric Jacobian (eq. 5.69) and S^{-1} (eq. 5.66),
the rotation vector, and the forward kinematics of a record of samples relative to the
object on the slide (the station's X_OE record, the controller's X_BE of the joints
it recorded).

:mod:`optiguide.kinematics` validates its input and calls in here (only one-line
formulas such as the angle wrap also have a numpy form there, for arrays);
:mod:`optiguide.inverse_kinematics_kernels` builds the IK's residual from these. They are
written as plain loops over scalars so that numba compiles them to machine code; the IK
must fit many calls into one 10 ms cycle, and the HIL loop shares the CPU with a 1 ms
CAN tick.

Set ``NUMBA_DISABLE_JIT=1`` to run them as ordinary Python (slow, but steppable in a
debugger). Compiled code is cached on disk next to this file (``cache=True``): the
compile is paid once per machine, and a new process then loads it from the cache on its
first call (``scripts/benchmark_ik.py`` measures both for the IK). numba keys each
kernel's cache on its own file: the kernels of other files that call these (the IK's)
keep what they were compiled with after an edit here; tests/test_kernel_caches.py finds
them.
Callers pass fresh, writable, contiguous float64 arrays: numba compiles a separate variant
for read-only or strided arrays, which would stall a control loop for seconds.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_jit = njit(cache=True, nogil=True)

# The arm's joints: the one definition (the kernels are compiled for it), public as
# optiguide.kinematics.NUM_JOINTS; import it from there.
NUM_JOINTS = 7
# |(n_x, n_y)| below which gamma is undefined (beta = +-90 deg) and set to zero.
GIMBAL_TOLERANCE = 1e-12


@_jit
def joint_frames_into(q, sign, offset, d, a, alpha, frames):
    """frames[i] = X_B,i for DH frames 0..7 (eq. 5.4); frames has shape (8, 4, 4).

    Each step right-multiplies by T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)
    (eq. 5.2) with theta_i = sign_i q_i + offset_i (Table 5.1).
    """
    for r in range(4):
        for c in range(4):
            frames[0, r, c] = 1.0 if r == c else 0.0
    for i in range(NUM_JOINTS):
        theta = sign[i] * q[i] + offset[i]
        ct, st = math.cos(theta), math.sin(theta)
        ca, sa = math.cos(alpha[i]), math.sin(alpha[i])
        for r in range(3):
            p0 = frames[i, r, 0]
            p1 = frames[i, r, 1]
            p2 = frames[i, r, 2]
            p3 = frames[i, r, 3]
            frames[i + 1, r, 0] = p0 * ct + p1 * st
            frames[i + 1, r, 1] = (-p0 * st + p1 * ct) * ca + p2 * sa
            frames[i + 1, r, 2] = (p0 * st - p1 * ct) * sa + p2 * ca
            frames[i + 1, r, 3] = (p0 * ct + p1 * st) * a[i] + p2 * d[i] + p3
        frames[i + 1, 3, 0] = 0.0
        frames[i + 1, 3, 1] = 0.0
        frames[i + 1, 3, 2] = 0.0
        frames[i + 1, 3, 3] = 1.0


@_jit
def end_effector_on_slide_samples_into(samples, sign, offset, d, a, alpha, R_BO, p_BO_origin, out):
    """The EE relative to an object on a straight slide, for a record of samples.

    samples: flat (n * 8): per sample the 7 joint angles and the slide position s;
    the object's frame is X_BO(s) = (R_BO, p_BO_origin + s * R_BO[:, 0]), the rule of
    ``cell.CellGeometry.X_BO`` (tests/test_station.py checks the two against each other). Writes flat
    (n * 12) out: per sample R_OE row-major (9), then p_OE (3)."""
    frames = np.empty((NUM_JOINTS + 1, 4, 4))
    q = np.empty(NUM_JOINTS)
    n = samples.shape[0] // (NUM_JOINTS + 1)
    for m in range(n):
        base = m * (NUM_JOINTS + 1)
        for i in range(NUM_JOINTS):
            q[i] = samples[base + i]
        s = samples[base + NUM_JOINTS]
        joint_frames_into(q, sign, offset, d, a, alpha, frames)
        E = frames[NUM_JOINTS]
        o = m * 12
        for r in range(3):
            for c in range(3):
                out[o + 3 * r + c] = R_BO[0, r] * E[0, c] + R_BO[1, r] * E[1, c] + R_BO[2, r] * E[2, c]
        dx = E[0, 3] - (p_BO_origin[0] + s * R_BO[0, 0])
        dy = E[1, 3] - (p_BO_origin[1] + s * R_BO[1, 0])
        dz = E[2, 3] - (p_BO_origin[2] + s * R_BO[2, 0])
        for r in range(3):
            out[o + 9 + r] = R_BO[0, r] * dx + R_BO[1, r] * dy + R_BO[2, r] * dz


@_jit
def geometric_jacobian_into(frames, sign, J):
    """J_0 of eq. 5.69 (6x7): column i = sign_i (z_{i-1} x (p_E - p_{i-1}), z_{i-1})."""
    for i in range(NUM_JOINTS):
        zx, zy, zz = frames[i, 0, 2], frames[i, 1, 2], frames[i, 2, 2]
        dx = frames[NUM_JOINTS, 0, 3] - frames[i, 0, 3]
        dy = frames[NUM_JOINTS, 1, 3] - frames[i, 1, 3]
        dz = frames[NUM_JOINTS, 2, 3] - frames[i, 2, 3]
        s = sign[i]
        J[0, i] = s * (zy * dz - zz * dy)
        J[1, i] = s * (zz * dx - zx * dz)
        J[2, i] = s * (zx * dy - zy * dx)
        J[3, i] = s * zx
        J[4, i] = s * zy
        J[5, i] = s * zz


@_jit
def wrap(angle):
    """angle wrapped to (-pi, pi]."""
    wrapped = math.pi - (math.pi - angle) % (2.0 * math.pi)
    # Rounding can land exactly on -pi (e.g. pi + 4e-16); the interval is open there.
    return wrapped + 2.0 * math.pi if wrapped <= -math.pi else wrapped


@_jit
def euler_into(R, out):
    """(alpha, beta, gamma) of R per eq. 5.21, 5.24, 5.25, each in (-pi, pi]."""
    n_x, n_y, n_z = R[0, 0], R[1, 0], R[2, 0]
    s_x, s_y = R[0, 1], R[1, 1]
    a_x, a_y = R[0, 2], R[1, 2]
    if math.hypot(n_x, n_y) < GIMBAL_TOLERANCE:
        gamma = 0.0
    else:
        gamma = math.atan2(n_y, n_x)  # eq. 5.21
    cg, sg = math.cos(gamma), math.sin(gamma)
    beta = math.atan2(-n_z, n_x * cg + n_y * sg)  # eq. 5.24
    alpha = math.atan2(a_x * sg - a_y * cg, -s_x * sg + s_y * cg)  # eq. 5.25
    # atan2 gives -pi for a signed zero; (-pi, pi] is the convention everywhere.
    out[0] = wrap(alpha)
    out[1] = wrap(beta)
    out[2] = wrap(gamma)


@_jit
def end_effector_pose_vector_into(q, sign, offset, d, a, alpha, frames, out):
    """out = P(X_BE(q)) = (x, y, z, alpha, beta, gamma); frames (8, 4, 4) is scratch."""
    joint_frames_into(q, sign, offset, d, a, alpha, frames)
    for r in range(3):
        out[r] = frames[NUM_JOINTS, r, 3]
    euler = np.empty(3)
    euler_into(frames[NUM_JOINTS, :3, :3], euler)
    out[3] = euler[0]
    out[4] = euler[1]
    out[5] = euler[2]


@_jit
def rotation_from_euler_into(alpha, beta, gamma, R):
    """R = Rz(gamma) Ry(beta) Rx(alpha), eq. 5.9."""
    ca, sa = math.cos(alpha), math.sin(alpha)
    cb, sb = math.cos(beta), math.sin(beta)
    cg, sg = math.cos(gamma), math.sin(gamma)
    R[0, 0] = cg * cb
    R[0, 1] = cg * sb * sa - sg * ca
    R[0, 2] = ca * sb * cg + sa * sg
    R[1, 0] = sg * cb
    R[1, 1] = sg * sb * sa + cg * ca
    R[1, 2] = ca * sb * sg - sa * cg
    R[2, 0] = -sb
    R[2, 1] = cb * sa
    R[2, 2] = cb * ca


@_jit
def euler_rate_inverse_into(beta, gamma, min_cos_beta, S_inv):
    """S^{-1}(Phi) of eq. 5.66 with |cos(beta)| bounded below by min_cos_beta."""
    cb, sb = math.cos(beta), math.sin(beta)
    if abs(cb) < min_cos_beta:
        cb = min_cos_beta if cb >= 0.0 else -min_cos_beta
    cg, sg = math.cos(gamma), math.sin(gamma)
    S_inv[0, 0] = cg / cb
    S_inv[0, 1] = sg / cb
    S_inv[0, 2] = 0.0
    S_inv[1, 0] = -sg
    S_inv[1, 1] = cg
    S_inv[1, 2] = 0.0
    S_inv[2, 0] = cg * sb / cb
    S_inv[2, 1] = sg * sb / cb
    S_inv[2, 2] = 1.0


@_jit
def rotation_vector_into(R, out):
    """Rotation vector (axis * angle, angle in [0, pi]) of R, via the unit quaternion
    (Shepperd's method), which stays well conditioned at 0 and at pi."""
    trace = R[0, 0] + R[1, 1] + R[2, 2]
    i = 0
    if R[1, 1] > R[i, i]:
        i = 1
    if R[2, 2] > R[i, i]:
        i = 2
    if trace >= R[i, i]:
        w = 0.5 * math.sqrt(max(1.0 + trace, 0.0))
        f = 0.25 / w
        vx = (R[2, 1] - R[1, 2]) * f
        vy = (R[0, 2] - R[2, 0]) * f
        vz = (R[1, 0] - R[0, 1]) * f
    else:
        j = (i + 1) % 3
        k = (i + 2) % 3
        v = np.empty(3)
        v[i] = 0.5 * math.sqrt(max(1.0 + R[i, i] - R[j, j] - R[k, k], 0.0))
        f = 0.25 / v[i]
        v[j] = (R[j, i] + R[i, j]) * f
        v[k] = (R[k, i] + R[i, k]) * f
        w = (R[k, j] - R[j, k]) * f
        if w < 0.0:
            w = -w
            v[0], v[1], v[2] = -v[0], -v[1], -v[2]
        vx, vy, vz = v[0], v[1], v[2]
    sin_half = math.sqrt(vx * vx + vy * vy + vz * vz)
    if sin_half < 1e-15:
        scale = 2.0  # angle ~ 2 sin(angle / 2) to first order
    else:
        scale = 2.0 * math.atan2(sin_half, w) / sin_half
    out[0] = scale * vx
    out[1] = scale * vy
    out[2] = scale * vz


@_jit
def relative_rotation_angle(R_a, R_b):
    """Angle of R_a R_b^T [rad], in [0, pi]."""
    # Through the rotation vector rather than acos(trace), which loses all accuracy
    # near zero angle (acos(1 - e) ~ sqrt(2 e)).
    M = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            M[r, c] = R_a[r, 0] * R_b[c, 0] + R_a[r, 1] * R_b[c, 1] + R_a[r, 2] * R_b[c, 2]
    v = np.empty(3)
    rotation_vector_into(M, v)
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
