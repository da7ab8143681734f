"""Diode positions and the EE pose from two PSD cameras (seed §6.4, eq. 6.59-6.74).

All poses are 4x4 homogeneous transforms in metres; X_OK is camera K's pose in the
object frame O (Table 6.2), p_EL the diodes' positions in the EE frame E.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

from optiguide.camera.optics import Intrinsics, undistort_point
from optiguide.cell import transform

# Below this smallest singular value of [p_EL 1] (4x4, in m) the diodes count as
# coplanar: eq. 6.73 would be singular (SPEC §5.2).
COPLANAR_TOLERANCE = 1e-6


def triangulate(sensor_1, sensor_2, intrinsics: tuple[Intrinsics, Intrinsics],
                X_OK: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray | float]:
    """Position p_OL [m] of a diode seen at sensor points (x_s, y_s) by cameras 1, 2;
    ``sensor_1``, ``sensor_2`` of shape (2,) or (n, 2) for n diodes at once.

    Eq. 6.22-6.23 give each camera's ray; eq. 6.63 solves the depths z_1, z_2 along the
    two rays in the least-squares sense (its 2x2 normal equations, solved in closed
    form); eq. 6.60 and 6.64 turn them into the diode's position in O as seen from either
    camera, and eq. 6.65 averages the two. Also returns the distance between the two
    estimates (how far the rays miss each other) [m]. Parallel rays give nan. One
    compiled call (every camera cycle of the loop triangulates).
    """
    sensor_1, sensor_2 = np.asarray(sensor_1, dtype=float), np.asarray(sensor_2, dtype=float)
    single = sensor_1.ndim == 1
    s_1 = np.ascontiguousarray(sensor_1.reshape(-1, 2))
    s_2 = np.ascontiguousarray(sensor_2.reshape(-1, 2))
    if s_1.shape != s_2.shape:
        raise ValueError(f"sensor points of both cameras must match, got {sensor_1.shape}, {sensor_2.shape}")
    p_OL, miss = np.empty((len(s_1), 3)), np.empty(len(s_1))
    _triangulate_into(s_1, s_2, np.array([c.as_tuple() for c in intrinsics]),
                      np.ascontiguousarray(np.stack(X_OK), dtype=float), p_OL, miss)
    if single:
        return p_OL[0], float(miss[0])
    return p_OL, miss


@njit(cache=True, nogil=True)
def _triangulate_into(sensor_1, sensor_2, intrinsics, X_OK, p_OL, miss):
    d = np.empty((2, 3))  # the two rays' directions in O
    for i in range(sensor_1.shape[0]):
        for k in range(2):
            x_s, y_s = (sensor_1[i, 0], sensor_1[i, 1]) if k == 0 else (sensor_2[i, 0], sensor_2[i, 1])
            f, c_x, c_y, k1, k2 = intrinsics[k, 0], intrinsics[k, 1], intrinsics[k, 2], intrinsics[k, 3], \
                intrinsics[k, 4]
            # Eq. 6.23 and 6.22 backwards, then eq. 6.21 at z_k = 1 (as optics.ray_direction).
            x_f, y_f = undistort_point(x_s - c_x, y_s - c_y, k1, k2)
            u, v = x_f / f, y_f / f
            for r in range(3):
                d[k, r] = X_OK[k, r, 0] * u + X_OK[k, r, 1] * v + X_OK[k, r, 2]
        b0, b1, b2 = X_OK[1, 0, 3] - X_OK[0, 0, 3], X_OK[1, 1, 3] - X_OK[0, 1, 3], X_OK[1, 2, 3] - X_OK[0, 2, 3]
        # Eq. 6.63, A = [d_1, -d_2], A z = b: (A^T A) z = A^T b.
        a11 = d[0, 0] * d[0, 0] + d[0, 1] * d[0, 1] + d[0, 2] * d[0, 2]
        a12 = -(d[0, 0] * d[1, 0] + d[0, 1] * d[1, 1] + d[0, 2] * d[1, 2])
        a22 = d[1, 0] * d[1, 0] + d[1, 1] * d[1, 1] + d[1, 2] * d[1, 2]
        r1 = d[0, 0] * b0 + d[0, 1] * b1 + d[0, 2] * b2
        r2_ = -(d[1, 0] * b0 + d[1, 1] * b1 + d[1, 2] * b2)
        determinant = a11 * a22 - a12 * a12
        if abs(determinant) <= 1e-12 * a11 * a22:
            determinant = math.nan  # parallel rays
        z_1 = (a22 * r1 - a12 * r2_) / determinant
        z_2 = (a11 * r2_ - a12 * r1) / determinant
        distance2 = 0.0
        for r in range(3):
            p_1 = X_OK[0, r, 3] + z_1 * d[0, r]  # eq. 6.64
            p_2 = X_OK[1, r, 3] + z_2 * d[1, r]
            p_OL[i, r] = 0.5 * (p_1 + p_2)  # eq. 6.65
            distance2 += (p_1 - p_2) ** 2
        miss[i] = math.sqrt(distance2)


def check_diode_layout(p_EL) -> np.ndarray:
    """p_EL as a (4, 3) array, or ValueError if eq. 6.73 cannot be solved with it."""
    p_EL = np.asarray(p_EL, dtype=float)
    if p_EL.shape != (4, 3) or not np.all(np.isfinite(p_EL)):
        raise ValueError(f"the diode positions p_EL must be 4 finite 3-vectors, got {p_EL.shape}")
    _check_not_coplanar(p_EL.tobytes())
    return p_EL


@functools.lru_cache(maxsize=64)
def _check_not_coplanar(layout: bytes) -> None:
    # Cached: every camera cycle checks the same layout (the SVD cost ~50 us a time).
    p_EL = np.frombuffer(layout).reshape(4, 3)
    smallest = np.linalg.svd(np.column_stack([p_EL, np.ones(4)]), compute_uv=False)[-1]
    if smallest < COPLANAR_TOLERANCE:
        raise ValueError(
            "the four diodes are (nearly) coplanar: eq. 6.73's 4x4 system [p_EL 1] is "
            f"singular (smallest singular value {smallest:.2e} < {COPLANAR_TOLERANCE:g}); "
            "move one diode out of the plane of the others"
        )


def project_to_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation matrix nearest to M in the Frobenius norm (SVD, det = +1)."""
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def pose_linear(p_EL, p_OL) -> np.ndarray:
    """X_OE from four diodes by the seed's linear systems (eq. 6.73), projected onto
    SO(3) (**decision**, SPEC §5.4: the linear solve does not give an orthonormal R; the
    translation is re-fitted for the projected R)."""
    p_EL = check_diode_layout(p_EL)
    p_OL = np.asarray(p_OL, dtype=float)
    A = np.column_stack([p_EL, np.ones(4)])
    solution = np.linalg.solve(A, p_OL)  # columns: (r1 r2 r3 tx), (r4 r5 r6 ty), ...
    R = project_to_rotation(solution[:3].T)
    t = np.mean(p_OL - p_EL @ R.T, axis=0)
    return transform(R, t)


def pose_svd(p_EL, p_OL) -> np.ndarray:
    """X_OE by the least-squares rigid fit (Kabsch/Umeyama without scale); works with
    three or more non-collinear diodes."""
    p_EL = np.asarray(p_EL, dtype=float)
    p_OL = np.asarray(p_OL, dtype=float)
    if len(p_EL) < 3 or p_EL.shape != p_OL.shape:
        raise ValueError(f"need >= 3 matching diode positions, got {p_EL.shape}, {p_OL.shape}")
    c_E, c_O = p_EL.mean(axis=0), p_OL.mean(axis=0)
    H = (p_EL - c_E).T @ (p_OL - c_O)
    R = project_to_rotation(H.T)
    return transform(R, c_O - R @ c_E)
