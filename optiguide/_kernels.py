"""Compiled kernels behind :mod:`optiguide.kinematics` and
:mod:`optiguide.inverse_kinematics`.

The kinematics and the IK iteration live here once; the public modules validate their
input and call in here (only one-line formulas such as the angle wrap and the
joint-limit cost also have a numpy form there, for arrays). They are written as plain loops
over scalars so that numba compiles them to machine code; the IK must fit many calls
into one 10 ms cycle, and the HIL loop shares the CPU with a 1 ms CAN tick.

Set ``NUMBA_DISABLE_JIT=1`` to run them as ordinary Python (slow, but steppable in a
debugger). Compiled code is cached on disk next to this file (``cache=True``): the
compile (about 4 s on the 2-core CI machine) is paid once per machine, and a new process
then loads it in about 0.3 s on its first call (``scripts/benchmark_ik.py`` measures both).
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


@_jit
def cholesky_solve_into(A, b, x):
    """Solves A x = b for symmetric positive definite A in place of A (n small).

    Returns False if A is not numerically positive definite.
    """
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        if not s > 0.0:
            return False
        A[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / A[j, j]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= A[i, k] * x[k]
        x[i] = s / A[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= A[k, i] * x[k]
        x[i] = s / A[i, i]
    return True


@_jit
def _ik_evaluate(
    q, P_target, R_target, target_euler, sign, offset, d, a, alpha, q_max, use_euler,
    use_limit_cost, limit_scale, limit_half_exponent, w_pos, w_ori, frames, J0, S_inv, euler,
    rotvec, y, J,
):
    """Residual y (13) and its Jacobian J (13x7) of eq. 5.71 at q; returns
    (cost, position error [m], orientation error [rad], rows of y in use)."""
    joint_frames_into(q, sign, offset, d, a, alpha, frames)
    geometric_jacobian_into(frames, sign, J0)
    ex = frames[NUM_JOINTS, 0, 3] - P_target[0]
    ey = frames[NUM_JOINTS, 1, 3] - P_target[1]
    ez = frames[NUM_JOINTS, 2, 3] - P_target[2]
    y[0], y[1], y[2] = w_pos * ex, w_pos * ey, w_pos * ez
    for c in range(NUM_JOINTS):
        J[0, c] = w_pos * J0[0, c]
        J[1, c] = w_pos * J0[1, c]
        J[2, c] = w_pos * J0[2, c]
    R = frames[NUM_JOINTS, :3, :3]
    if use_euler:
        # Seed eq. 5.54: wrapped Euler-angle error, Jacobian by eq. 5.68.
        euler_into(R, euler)
        for k in range(3):
            y[3 + k] = w_ori * wrap(euler[k] - target_euler[k])
        euler_rate_inverse_into(euler[1], euler[2], 1e-6, S_inv)
        for c in range(NUM_JOINTS):
            for k in range(3):
                J[3 + k, c] = w_ori * (
                    S_inv[k, 0] * J0[3, c] + S_inv[k, 1] * J0[4, c] + S_inv[k, 2] * J0[5, c]
                )
    else:
        # log(R R_target^T) in the base frame; its Jacobian is J_omega to first order
        # in the error, and LM's acceptance test takes care of the rest.
        M = np.empty((3, 3))
        for r in range(3):
            for c in range(3):
                M[r, c] = (
                    R[r, 0] * R_target[c, 0] + R[r, 1] * R_target[c, 1] + R[r, 2] * R_target[c, 2]
                )
        rotation_vector_into(M, rotvec)
        for k in range(3):
            y[3 + k] = w_ori * rotvec[k]
            for c in range(NUM_JOINTS):
                J[3 + k, c] = w_ori * J0[3 + k, c]
    cost = 0.0
    for k in range(6):
        cost += y[k] * y[k]
    n_rows = 6
    if use_limit_cost:
        # Table 5.3 as residuals: r_u = sqrt(w) (q/q_max)^(n/2), r_u^2 = E_u.
        for i in range(NUM_JOINTS):
            ratio = q[i] / q_max[i]
            r_u = limit_scale * ratio**limit_half_exponent
            y[6 + i] = r_u
            for c in range(NUM_JOINTS):
                J[6 + i, c] = 0.0
            J[6 + i, i] = limit_scale * limit_half_exponent * ratio ** (limit_half_exponent - 1) / q_max[i]
            cost += r_u * r_u
        n_rows = 13
    position_error = math.sqrt(ex * ex + ey * ey + ez * ez)
    orientation_error = relative_rotation_angle(R, R_target)
    return cost, position_error, orientation_error, n_rows


# Layout of the ``settings`` array of :func:`lm_solve`.
(
    SETTING_MAX_ITERATIONS,
    SETTING_USE_EULER,
    SETTING_USE_LIMIT_COST,
    SETTING_LIMIT_WEIGHT,
    SETTING_LIMIT_EXPONENT,
    SETTING_LAMBDA_INITIAL,
    SETTING_LAMBDA_FACTOR,
    SETTING_POSITION_WEIGHT,
    SETTING_ORIENTATION_WEIGHT,
    SETTING_STOP_POSITION_TOLERANCE,
    SETTING_STOP_ORIENTATION_TOLERANCE,
    SETTING_POSITION_TOLERANCE,
    SETTING_ORIENTATION_TOLERANCE,
) = range(13)
NUM_SETTINGS = 13
# Layout of the per-call ``step_limits`` array of :func:`lm_solve` (inf = no limit):
# entries 0..6 the largest |q_i - q_start_i| [rad], entry 7 the null-space budget [rad].
STEP_LIMIT_NULL_SPACE = NUM_JOINTS
NUM_STEP_LIMITS = NUM_JOINTS + 1
# Layout of the ``info`` array written by :func:`lm_solve`.
(
    INFO_POSITION_ERROR,
    INFO_ORIENTATION_ERROR,
    INFO_RESIDUAL,
    INFO_LIMIT_COST,
    INFO_STEP_SCALE,
    INFO_NULL_SPACE_MOTION,
    INFO_NULL_SPACE_LIMITED,
) = range(7)
NUM_INFO = 7


@_jit
def _all_finite(x):
    for v in x:
        if not math.isfinite(v):
            return False
    return True


@_jit
def _null_space_limited_step(J, y, lam, budget, A, g, h, A_pose, g_pose, h_pose):
    """The LM step h of eq. 5.51 with the joint-limit cost's share capped: solves the
    full system and the pose-only one (rows 0..5), h_u = h - h_p, and if
    max_i |h_u,i| > budget replaces h by h_p + (budget / max_i |h_u,i|) h_u.

    Returns (solved, max-abs norm of the h_u kept, capped)."""
    for r in range(NUM_JOINTS):
        s = 0.0
        for k in range(6):
            s += J[k, r] * y[k]
        g_pose[r] = -2.0 * s
        for c in range(r, NUM_JOINTS):
            s = 0.0
            for k in range(6):
                s += J[k, r] * J[k, c]
            A_pose[r, c] = 2.0 * s
            A_pose[c, r] = 2.0 * s
            A[r, c] = 2.0 * s
            A[c, r] = 2.0 * s
        # The E_u rows of J are diagonal: the full system adds to the diagonal only.
        j_u = J[6 + r, r]
        g[r] = g_pose[r] - 2.0 * j_u * y[6 + r]
        A[r, r] += 2.0 * j_u * j_u + lam
        A_pose[r, r] += lam
    if not (cholesky_solve_into(A, g, h) and cholesky_solve_into(A_pose, g_pose, h_pose)):
        return False, 0.0, False
    norm_u = 0.0
    for i in range(NUM_JOINTS):
        norm_u = max(norm_u, abs(h[i] - h_pose[i]))
    if norm_u <= budget:
        return True, norm_u, False
    scale = budget / norm_u
    for i in range(NUM_JOINTS):
        h[i] = h_pose[i] + scale * (h[i] - h_pose[i])
    return True, budget, True


@_jit
def lm_solve(q_start, P_target, sign, offset, d, a, alpha, q_max, settings, step_limits, q_out, info):
    """Levenberg-Marquardt on eq. 5.71 (eq. 5.51-5.53), warm-started at q_start.

    Iterates until the pose error is within the stop tolerances, or it is within the
    (looser) convergence tolerances and has stopped halving per step, or the budget of
    linear solves is spent.

    ``step_limits`` (layout ``STEP_LIMIT_*``, inf = off) bounds the call's motion:

    * Null-space budget (entry 7, with the joint-limit cost on): each LM step is split
      into the pose-only LM step h_p (eq. 5.51 on the 6 pose rows) and the part that the
      joint-limit cost adds, h_u = h - h_p (the E_u rows of J are diagonal, so both
      systems come from the same sums). The accepted h_u are capped so that the sum of
      their max-abs norms over the call stays within the budget; a capped step
      h_p + c h_u is accepted if it lowers the full cost or the pose cost.
    * Joint step (entries 0..6): the final q - q_start (start clamped to the box) is
      scaled by one common factor, keeping its direction, so that
      |q_i - q_start_i| <= step_limits[i]; the result is re-evaluated there.

    Writes the solution into q_out and (position error [m], orientation error [rad],
    |weighted pose residual| without E_u, sum of E_u, the joint step's scale factor
    (1 = not limited), the sum of max-abs null-space parts applied [rad], 1 if the
    null-space budget capped a step else 0) into info; returns the number of linear
    solves, or -1 (and does nothing) if q_start or P_target is not finite or a step
    limit is not positive (the null-space budget may be 0) or NaN.
    Every trial point is projected onto the joint box |q_i| <= q_max_i.
    """
    if not (_all_finite(q_start) and _all_finite(P_target)):
        return -1
    for i in range(NUM_JOINTS):
        if not step_limits[i] > 0.0:
            return -1
    if not step_limits[STEP_LIMIT_NULL_SPACE] >= 0.0:
        return -1
    max_iterations = int(settings[SETTING_MAX_ITERATIONS])
    use_euler = settings[SETTING_USE_EULER] != 0.0
    use_limit_cost = settings[SETTING_USE_LIMIT_COST] != 0.0
    limit_weight = settings[SETTING_LIMIT_WEIGHT]
    limit_scale = math.sqrt(limit_weight)
    limit_exponent = int(settings[SETTING_LIMIT_EXPONENT])
    limit_half_exponent = limit_exponent // 2
    lambda_initial = settings[SETTING_LAMBDA_INITIAL]
    lambda_factor = settings[SETTING_LAMBDA_FACTOR]
    w_pos = settings[SETTING_POSITION_WEIGHT]
    w_ori = settings[SETTING_ORIENTATION_WEIGHT]
    stop_pos = settings[SETTING_STOP_POSITION_TOLERANCE]
    stop_ori = settings[SETTING_STOP_ORIENTATION_TOLERANCE]
    tol_pos = settings[SETTING_POSITION_TOLERANCE]
    tol_ori = settings[SETTING_ORIENTATION_TOLERANCE]
    null_budget = step_limits[STEP_LIMIT_NULL_SPACE]
    limit_null_space = use_limit_cost and null_budget < math.inf
    limit_step = False
    for i in range(NUM_JOINTS):
        if step_limits[i] < math.inf:
            limit_step = True

    R_target = np.empty((3, 3))
    rotation_from_euler_into(P_target[3], P_target[4], P_target[5], R_target)
    # The target's angles as eq. 5.21-5.25 would extract them (beta in [-90, 90] deg):
    # the same rotation written with beta beyond +-90 deg must not leave a residual.
    target_euler = np.empty(3)
    euler_into(R_target, target_euler)
    frames = np.empty((NUM_JOINTS + 1, 4, 4))
    J0 = np.empty((6, NUM_JOINTS))
    S_inv = np.empty((3, 3))
    euler = np.empty(3)
    rotvec = np.empty(3)
    y = np.zeros(13)
    J = np.zeros((13, NUM_JOINTS))
    y_trial = np.zeros(13)
    J_trial = np.zeros((13, NUM_JOINTS))
    A = np.empty((NUM_JOINTS, NUM_JOINTS))
    g = np.empty(NUM_JOINTS)
    h = np.empty(NUM_JOINTS)
    q = np.empty(NUM_JOINTS)
    q_trial = np.empty(NUM_JOINTS)
    if limit_null_space:
        A_pose = np.empty((NUM_JOINTS, NUM_JOINTS))
        g_pose = np.empty(NUM_JOINTS)
        h_pose = np.empty(NUM_JOINTS)
    else:
        # Unused: typed placeholders (allocating costs time in every call).
        A_pose = A
        g_pose = g
        h_pose = h
    for i in range(NUM_JOINTS):
        q[i] = min(max(q_start[i], -q_max[i]), q_max[i])

    cost, e_pos, e_ori, n_rows = _ik_evaluate(
        q, P_target, R_target, target_euler, sign, offset, d, a, alpha, q_max, use_euler,
        use_limit_cost, limit_scale, limit_half_exponent, w_pos, w_ori, frames, J0, S_inv, euler,
        rotvec, y, J,
    )
    lam = lambda_initial
    iterations = 0
    null_used = 0.0
    null_capped = False
    while iterations < max_iterations and not (e_pos <= stop_pos and e_ori <= stop_ori):
        iterations += 1
        capped = False
        null_applied = 0.0
        if limit_null_space:
            ok, null_applied, capped = _null_space_limited_step(
                J, y, lam, max(null_budget - null_used, 0.0), A, g, h, A_pose, g_pose, h_pose
            )
            if not ok:
                lam *= lambda_factor
                continue
        else:
            # eq. 5.51: (2 J^T J + lambda I) h = -2 J^T y
            for r in range(NUM_JOINTS):
                s = 0.0
                for k in range(n_rows):
                    s += J[k, r] * y[k]
                g[r] = -2.0 * s
                for c in range(r, NUM_JOINTS):
                    s = 0.0
                    for k in range(n_rows):
                        s += J[k, r] * J[k, c]
                    A[r, c] = 2.0 * s
                    A[c, r] = 2.0 * s
                A[r, r] += lam
            if not cholesky_solve_into(A, g, h):
                lam *= lambda_factor
                continue
        for i in range(NUM_JOINTS):
            q_trial[i] = min(max(q[i] + h[i], -q_max[i]), q_max[i])
        cost_trial, e_pos_trial, e_ori_trial, _ = _ik_evaluate(
            q_trial, P_target, R_target, target_euler, sign, offset, d, a, alpha, q_max, use_euler,
            use_limit_cost, limit_scale, limit_half_exponent, w_pos, w_ori, frames, J0,
            S_inv, euler, rotvec, y_trial, J_trial,
        )
        accept = cost_trial < cost
        if capped and not accept:
            # A capped step holds the pose while E_u's share is rationed: judge it by the
            # pose cost too (with the budget spent it is the pose-only step h_p).
            pose_cost = 0.0
            pose_cost_trial = 0.0
            for k in range(6):
                pose_cost += y[k] * y[k]
                pose_cost_trial += y_trial[k] * y_trial[k]
            accept = pose_cost_trial < pose_cost
        if accept:
            # eq. 5.52: accept the step and return to lambda_0.
            for i in range(NUM_JOINTS):
                q[i] = q_trial[i]
            y, y_trial = y_trial, y
            J, J_trial = J_trial, J
            previous_error = max(e_pos / tol_pos, e_ori / tol_ori)
            cost, e_pos, e_ori = cost_trial, e_pos_trial, e_ori_trial
            lam = lambda_initial
            null_used += null_applied
            null_capped = null_capped or capped
            # Reached, and the pose error no longer halves per step: the minimum of
            # eq. 5.71 is not at zero pose error near a joint limit (the E_u gradient
            # holds it off), so further steps only trade pose error against E_u.
            error = max(e_pos / tol_pos, e_ori / tol_ori)
            if error <= 1.0 and error > 0.5 * previous_error:
                break
        else:
            lam *= lambda_factor
    step_scale = 1.0
    if limit_step:
        # One common factor for the whole step q - q0, so the joints stay in proportion
        # (the EE stays on the path to first order); per-joint clipping would not.
        # q0: the start, clamped to the box as above.
        q0 = np.empty(NUM_JOINTS)
        for i in range(NUM_JOINTS):
            q0[i] = min(max(q_start[i], -q_max[i]), q_max[i])
        ratio = 0.0
        for i in range(NUM_JOINTS):
            dq = abs(q[i] - q0[i])
            if dq > step_limits[i]:
                ratio = max(ratio, dq / step_limits[i])
        if ratio > 1.0:
            step_scale = 1.0 / ratio
            for i in range(NUM_JOINTS):
                moved = q0[i] + step_scale * (q[i] - q0[i])
                # Rounding must not put the binding joint an ulp past its limit.
                while abs(moved - q0[i]) > step_limits[i]:
                    moved = np.nextafter(moved, q0[i])
                q[i] = moved
            cost, e_pos, e_ori, _ = _ik_evaluate(
                q, P_target, R_target, target_euler, sign, offset, d, a, alpha, q_max,
                use_euler, use_limit_cost, limit_scale, limit_half_exponent, w_pos, w_ori,
                frames, J0, S_inv, euler, rotvec, y, J,
            )
    pose_residual = 0.0
    for k in range(6):
        pose_residual += y[k] * y[k]
    limit_cost = 0.0
    for i in range(NUM_JOINTS):
        q_out[i] = q[i]
        limit_cost += limit_weight * (q[i] / q_max[i]) ** limit_exponent
    info[INFO_POSITION_ERROR] = e_pos
    info[INFO_ORIENTATION_ERROR] = e_ori
    info[INFO_RESIDUAL] = math.sqrt(pose_residual)
    info[INFO_LIMIT_COST] = limit_cost
    info[INFO_STEP_SCALE] = step_scale
    info[INFO_NULL_SPACE_MOTION] = null_used
    info[INFO_NULL_SPACE_LIMITED] = 1.0 if null_capped else 0.0
    return iterations
