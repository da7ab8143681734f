"""Compiled kernels behind :mod:`optiguide.inverse_kinematics`: the Levenberg-Marquardt
iteration on eq. 5.71 (eq. 5.51-5.53), its residual and Jacobian, the null-space cap of
a step, and the Cholesky solve of its normal equations.

:mod:`optiguide.inverse_kinematics` validates the input and calls :func:`lm_solve` once
per solve; the kinematics it evaluates are those of :mod:`optiguide.kinematics_kernels`.
Plain loops over scalars, as there: the IK must fit many calls into one 10 ms cycle,
and the HIL loop shares the CPU with a 1 ms CAN tick.

Set ``NUMBA_DISABLE_JIT=1`` to run them as ordinary Python (slow, but steppable in a
debugger). Compiled code is cached on disk next to this file (``cache=True``): the
compile (about 4 s on the 2-core CI machine) is paid once per machine, and a new process
then loads it in about 0.3 s on its first call (``scripts/benchmark_ik.py`` measures both).
numba keys that cache on this file alone: after an edit of ``kinematics_kernels.py`` the
cached :func:`lm_solve` may still run the old kinematics (tests/test_kernel_caches.py
finds such a cache; remove ``optiguide/__pycache__/inverse_kinematics_kernels.*``).
Callers pass fresh, writable, contiguous float64 arrays: numba compiles a separate variant
for read-only or strided arrays, which would stall a control loop for seconds.
"""

from __future__ import annotations

import math
from typing import NamedTuple, get_type_hints

import numpy as np
from numba import njit

from optiguide.kinematics_kernels import (
    NUM_JOINTS,
    euler_into,
    euler_rate_inverse_into,
    geometric_jacobian_into,
    joint_frames_into,
    relative_rotation_angle,
    rotation_from_euler_into,
    rotation_vector_into,
    wrap,
)

_jit = njit(cache=True, nogil=True)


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


class LMSettings(NamedTuple):
    """The fixed settings of one solver (the arguments of
    :class:`~optiguide.inverse_kinematics.LevenbergMarquardtIK` of the same names), handed
    to :func:`lm_solve` as :meth:`as_record`.

    **Decision, a record for the kernel:** :func:`lm_solve` reads these fields by name
    from a one-element structured array, not from the NamedTuple itself. numba types a
    NamedTuple argument in Python on every call, an array by its cached fingerprint:
    passing the NamedTuple made each solve 1.55 us slower (9.2 us instead of 7.6 us, the
    median over the tracking sequence of ``scripts/benchmark_ik.py``, +20 %); the record
    costs what the positional 13-slot float array before it did (7.6 us, within 0.1 us).
    """

    # Linear solves per call.
    max_iterations: int
    # Orientation residual: the wrapped Euler angles (eq. 5.54), else the rotation vector.
    use_euler: bool
    # Add E_u of Table 5.3 to the cost (eq. 5.71).
    use_limit_cost: bool
    # E_u = limit_weight (q / q_max)^limit_exponent (limit_exponent even).
    limit_weight: float
    limit_exponent: int
    # lambda_0 and the factor alpha of eq. 5.51-5.52.
    lambda_initial: float
    lambda_factor: float
    # Residual scaling [1/m], [1/rad] (one unit of residual is 1 mm or 1 deg).
    position_weight: float
    orientation_weight: float
    # Iterate until the pose error is within these [m], [rad] ...
    stop_position_tolerance: float
    stop_orientation_tolerance: float
    # ... or within these and no longer halving per step [m], [rad].
    position_tolerance: float
    orientation_tolerance: float

    def as_record(self) -> np.ndarray:
        """These settings as :func:`lm_solve` takes them: shape (1,), dtype
        ``SETTINGS_DTYPE`` (the same field names)."""
        return np.array([tuple(self)], dtype=SETTINGS_DTYPE)


# The record of LMSettings: its fields, as int64, bool or float64 by their annotation.
SETTINGS_DTYPE = np.dtype(
    [(name, {int: np.int64, bool: np.bool_, float: np.float64}[kind])
     for name, kind in get_type_hints(LMSettings).items()],
    align=True,
)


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

    ``settings`` is :meth:`LMSettings.as_record`; ``step_limits`` (layout
    ``STEP_LIMIT_*``, inf = off) bounds the call's motion:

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
    setting = settings[0]  # LMSettings.as_record()
    max_iterations = int(setting["max_iterations"])
    use_euler = bool(setting["use_euler"])
    use_limit_cost = bool(setting["use_limit_cost"])
    limit_weight = setting["limit_weight"]
    limit_scale = math.sqrt(limit_weight)
    limit_exponent = int(setting["limit_exponent"])
    limit_half_exponent = limit_exponent // 2
    lambda_initial = setting["lambda_initial"]
    lambda_factor = setting["lambda_factor"]
    w_pos = setting["position_weight"]
    w_ori = setting["orientation_weight"]
    stop_pos = setting["stop_position_tolerance"]
    stop_ori = setting["stop_orientation_tolerance"]
    tol_pos = setting["position_tolerance"]
    tol_ori = setting["orientation_tolerance"]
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
