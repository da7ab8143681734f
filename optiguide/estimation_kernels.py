"""The object-motion filter's compiled kernel (numba): one predict and stacked update
in place on the packed state, the hot path of :func:`optiguide.estimation.update_simultaneous_packed`
(the colour camera's 1 ms samples, the IMM's models). The equations are those of
:mod:`optiguide.estimation` (its docstring); this module holds only their loops.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# The packed filter state: time (1), p_BO (3), R_BO row-major (9), v (3), omega (3),
# a (3, zero in the constant-velocity model), then the covariance of the error state
# (n x n, n = 12 for constant velocity, 15 for constant acceleration).
PACKED_HEAD = 1 + 3 + 9 + 3 + 3 + 3


@njit(cache=True, nogil=True)
def _so3_exp(w0, w1, w2):
    angle = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    K = np.array([[0.0, -w2, w1], [w2, 0.0, -w0], [-w1, w0, 0.0]])
    if angle < 1e-9:
        a, b = 1.0, 0.5
    else:
        a, b = math.sin(angle) / angle, (1.0 - math.cos(angle)) / angle**2
    return np.eye(3) + a * K + b * (K @ K)


@njit(cache=True, nogil=True)
def simultaneous_update(dt, q, q_w, q_j, gate, p_OL, p_BL, covariances_O, x, counts):
    """In place on the packed state x (its p, R, v, w, a, P; not its time): predict by
    dt (as :func:`optiguide.estimation.predict`; the model is the covariance's size, 12 or 15), gate each
    usable diode (no NaN in p_OL, p_BL), one stacked update with the accepted ones;
    counts <- (accepted, gated, not usable)."""
    p, R, v, w, acc = x[1:4], x[4:13].reshape((3, 3)), x[13:16], x[16:19], x[19:22]
    ns = int(round(math.sqrt(x.shape[0] - PACKED_HEAD)))
    P = x[PACKED_HEAD:].reshape((ns, ns))
    n = p_OL.shape[0]
    usable = np.empty(n, dtype=np.bool_)
    for j in range(n):
        usable[j] = True
        for r in range(3):
            if not (math.isfinite(p_OL[j, r]) and math.isfinite(p_BL[j, r])):
                usable[j] = False
    # Predict.
    F = np.eye(ns)
    for r in range(3):
        F[r, 6 + r] = dt
        F[3 + r, 9 + r] = dt
    Q = np.zeros((ns, ns))
    for base, rate, density in ((0, 6, q), (3, 9, q_w)):
        for r in range(3):
            Q[base + r, base + r] = density * dt**3 / 3.0
            Q[base + r, rate + r] = density * dt**2 / 2.0
            Q[rate + r, base + r] = density * dt**2 / 2.0
            Q[rate + r, rate + r] = density * dt
    if ns == 15:
        for r in range(3):
            F[r, 12 + r] = dt**2 / 2.0
            F[6 + r, 12 + r] = dt
            for (row, column, factor) in ((0, 0, dt**5 / 20.0), (0, 6, dt**4 / 8.0), (0, 12, dt**3 / 6.0),
                                          (6, 6, dt**3 / 3.0), (6, 12, dt**2 / 2.0), (12, 12, dt)):
                Q[row + r, column + r] = q_j * factor
                Q[column + r, row + r] = q_j * factor
    P_prior = F @ P @ F.T + Q
    P_prior = 0.5 * (P_prior + P_prior.T)
    for r in range(3):
        p[r] += v[r] * dt
    if ns == 15:
        for r in range(3):
            p[r] += 0.5 * acc[r] * dt * dt
            v[r] += acc[r] * dt
    R_prior = _so3_exp(w[0] * dt, w[1] * dt, w[2] * dt) @ R
    # Gate each diode against the prediction.
    counts[:] = 0
    for j in range(n):
        if not usable[j]:
            counts[2] += 1
    H_all = np.zeros((n, 3, ns))
    residual_all = np.zeros((n, 3))
    noise_all = np.zeros((n, 3, 3))
    accepted = np.zeros(n, dtype=np.bool_)
    for j in range(n):
        if not usable[j]:
            continue
        lever = R_prior @ p_OL[j]
        for r in range(3):
            residual_all[j, r] = p_BL[j, r] - lever[r] - p[r]
            H_all[j, r, r] = 1.0
        # -[lever]x
        H_all[j, 0, 4], H_all[j, 0, 5] = lever[2], -lever[1]
        H_all[j, 1, 3], H_all[j, 1, 5] = -lever[2], lever[0]
        H_all[j, 2, 3], H_all[j, 2, 4] = lever[1], -lever[0]
        noise_all[j] = R_prior @ covariances_O[j] @ R_prior.T
        S = H_all[j] @ P_prior @ H_all[j].T + noise_all[j]
        y = np.linalg.solve(S, residual_all[j])
        distance2 = residual_all[j, 0] * y[0] + residual_all[j, 1] * y[1] + residual_all[j, 2] * y[2]
        if distance2 <= gate:
            accepted[j] = True
            counts[0] += 1
        else:
            counts[1] += 1
    m = counts[0]
    if m == 0:
        P[:, :] = P_prior
        R[:, :] = R_prior
        return
    H = np.zeros((3 * m, ns))
    N = np.zeros((3 * m, 3 * m))
    residual = np.zeros(3 * m)
    row = 0
    for j in range(n):
        if accepted[j]:
            H[row:row + 3] = H_all[j]
            N[row:row + 3, row:row + 3] = noise_all[j]
            residual[row:row + 3] = residual_all[j]
            row += 3
    PHt = P_prior @ H.T
    S = H @ PHt + N
    K = np.linalg.solve(S, PHt.T).T  # S is symmetric
    dx = K @ residual
    A = np.eye(ns) - K @ H
    P_post = A @ P_prior @ A.T + K @ N @ K.T
    P[:, :] = 0.5 * (P_post + P_post.T)
    for r in range(3):
        p[r] += dx[r]
        v[r] += dx[6 + r]
        w[r] += dx[9 + r]
        if ns == 15:
            acc[r] += dx[12 + r]
    R[:, :] = _so3_exp(dx[3], dx[4], dx[5]) @ R_prior
