"""Compiled kernel behind the IK's ``redundancy="minimum_peak_rate"``: the same
resolution as :func:`optiguide.redundancy.minimum_peak_rate_step` (the numpy reference,
which the tests hold it to), in one call per IK call, without numpy's per-operation
overhead (the reference costs about 50 us a call, its SVD alone 12 us).

The null direction is computed from cofactors (n_i = (-1)^i det J without column i, the
generalised cross product of J's six rows, normalised) rather than an SVD: numba's SVD
needs SciPy's LAPACK, which the base install does not have; for a 6 x 7 Jacobian of rank
6 both give the same line. Plain loops over scalars, as in the other kernels; no calls
into other files' kernels (their caches would go stale: tests/test_kernel_caches.py).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_jit = njit(cache=True, nogil=True)


@_jit
def _determinant(M):
    """det M (square), by Gaussian elimination with partial pivoting, in place."""
    n = M.shape[0]
    det = 1.0
    for c in range(n):
        pivot = c
        for r in range(c + 1, n):
            if abs(M[r, c]) > abs(M[pivot, c]):
                pivot = r
        if M[pivot, c] == 0.0:
            return 0.0
        if pivot != c:
            for k in range(n):
                M[c, k], M[pivot, k] = M[pivot, k], M[c, k]
            det = -det
        det *= M[c, c]
        for r in range(c + 1, n):
            factor = M[r, c] / M[c, c]
            for k in range(c + 1, n):
                M[r, k] -= factor * M[c, k]
    return det


@_jit
def null_direction_into(J, n):
    """The unit null vector of a 6 x 7 Jacobian of rank 6 into n (7); False if J is
    singular (every cofactor zero)."""
    rows, columns = J.shape
    minor = np.empty((rows, rows))
    norm = 0.0
    for i in range(columns):
        for r in range(rows):
            k = 0
            for c in range(columns):
                if c != i:
                    minor[r, k] = J[r, c]
                    k += 1
        n[i] = (-1.0 if i % 2 else 1.0) * _determinant(minor)
        norm += n[i] * n[i]
    if not norm > 0.0:
        return False
    norm = math.sqrt(norm)
    for i in range(columns):
        n[i] /= norm
    return True


@_jit
def _peak(a, b, lam):
    value = 0.0
    for k in range(a.shape[0]):
        value = max(value, abs(a[k] + lam * b[k]))
    return value


@_jit
def minimum_peak_rate_coefficient(a, b):
    """lambda minimising max_k |a_k + lambda b_k| (a = w step, b = w n), exactly; on a flat
    minimum the point nearest 0 (as :func:`optiguide.redundancy.minimum_peak_rate_coefficient`)."""
    m = a.shape[0]
    candidates = np.empty(1 + m + m * (m - 1))
    count = 1
    candidates[0] = 0.0
    for i in range(m):
        if b[i] != 0.0:
            candidates[count] = -a[i] / b[i]
            count += 1
        for j in range(i + 1, m):
            if b[i] != b[j]:
                candidates[count] = (a[j] - a[i]) / (b[i] - b[j])
                count += 1
            if b[i] != -b[j]:
                candidates[count] = -(a[i] + a[j]) / (b[i] + b[j])
                count += 1
    best = math.inf
    for c in range(count):
        if math.isfinite(candidates[c]):
            best = min(best, _peak(a, b, candidates[c]))
    low, high = math.inf, -math.inf
    for c in range(count):
        lam = candidates[c]
        if math.isfinite(lam) and _peak(a, b, lam) <= best * (1.0 + 1e-12) + 1e-300:
            low, high = min(low, lam), max(high, lam)
    return min(max(0.0, low), high)


@_jit
def minimum_peak_rate_step_into(step, J, weights, q, q_max, taper_start, taper_end, ignored, out):
    """:func:`optiguide.redundancy.minimum_peak_rate_step` into ``out`` (the taper's
    constants passed in: TAPER_START, TAPER_END, TAPER_IGNORED); returns the coefficient
    along the unit null direction (0.0 with ``out`` = step where J is singular)."""
    m = step.shape[0]
    n = np.empty(m)
    for i in range(m):
        out[i] = step[i]
    if not null_direction_into(J, n):
        return 0.0
    along = 0.0
    for i in range(m):
        along += n[i] * step[i]
    a = np.empty(m)
    b = np.empty(m)
    for i in range(m):
        a[i] = weights[i] * (step[i] - along * n[i])
        b[i] = weights[i] * n[i]
    coefficient = minimum_peak_rate_coefficient(a, b)
    # The taper (optiguide.redundancy.joint_limit_taper): the joints the null motion moves
    # towards their limits, the closest to its limit deciding.
    shortened = 0.0
    largest = 0.0
    for i in range(m):
        largest = max(largest, abs(coefficient * n[i]))
    for i in range(m):
        share = coefficient * n[i]
        if (q[i] > 0.0 and share > ignored * largest) or (q[i] < 0.0 and -share > ignored * largest):
            ratio = abs(q[i]) / q_max[i]
            shortened = max(shortened, min(max((ratio - taper_start) / (taper_end - taper_start), 0.0), 1.0))
    coefficient *= 1.0 - shortened
    for i in range(m):
        out[i] = step[i] + coefficient * n[i]
    return coefficient
