"""Camera optics (seed §6.3, eq. 6.19-6.23, 6.48): pinhole, radial lens distortion and
principal-point shift, in SI units.

**Decision, units (SPEC §5.1):** the seed's sensor coordinates are centimetres on the
PSD chip (f = 0.98 cm); here they are metres, so Table 6.1's f = 0.98 cm is 0.0098 m,
c_x = -0.13 cm is -0.0013 m, k1 = 2.4e-3 cm^-2 is 24 m^-2 and k2 = 1.0e-5 cm^-4 is
1000 m^-4.

The chain, for a point p_K = (x_k, y_k, z_k) in the camera frame K (z = optical axis):

* eq. 6.21, ideal image point:        x_f = f x_k / z_k,  y_f = f y_k / z_k
* eq. 6.22, lens distortion:          x_f = x_d (1 + k1 r^2 + k2 r^4), r = |(x_d, y_d)|
* eq. 6.23, principal-point shift:    x_s = x_d + c_x,  y_s = y_d + c_y

Eq. 6.22 (like eq. 6.48) maps the distorted chip point to the ideal one: that is the
direction the measurement needs (sensor -> ray) and is evaluated in closed form. The
simulation needs the other direction (ideal -> chip), solved here by Newton's method on
r, to machine precision.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit


@dataclass(frozen=True)
class Intrinsics:
    """The inner camera parameters of Table 6.1 [m, m^-2, m^-4]."""

    focal_length: float
    c_x: float
    c_y: float
    k1: float
    k2: float
    # Half the edge of the PSD's square active area (SiTek 2L20: 20 x 20 mm) [m].
    half_size: float = 0.010

    def __post_init__(self):
        for name in ("focal_length", "c_x", "c_y", "k1", "k2", "half_size"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"Intrinsics.{name} must be finite, got {value}")
        if self.focal_length <= 0.0 or self.half_size <= 0.0:
            raise ValueError(
                f"focal_length and half_size must be positive, got {self.focal_length}, "
                f"{self.half_size}"
            )

    def as_tuple(self) -> tuple[float, ...]:
        """(f, c_x, c_y, k1, k2, half_size), the order the compiled kernels take."""
        return (self.focal_length, self.c_x, self.c_y, self.k1, self.k2, self.half_size)


# Table 6.1, cameras 1 and 2, converted from cm to m (see the module docstring).
TABLE_6_1 = (
    Intrinsics(focal_length=0.0098, c_x=-0.0013, c_y=0.0001, k1=24.0, k2=1000.0),
    Intrinsics(focal_length=0.0094, c_x=-0.0020, c_y=0.0008, k1=28.0, k2=1200.0),
)


@njit(cache=True, nogil=True)
def undistort_point(x_d, y_d, k1, k2):
    """Eq. 6.22 for one point: the ideal image point (x_f, y_f) of the distorted chip
    point (x_d, y_d), x_f = x_d (1 + k1 r^2 + k2 r^4) with r = |(x_d, y_d)|. The one
    implementation: :func:`undistort` (arrays) and the triangulation's kernel
    (:mod:`optiguide.camera.pose_estimation`) both call it."""
    r2 = x_d * x_d + y_d * y_d
    factor = 1.0 + k1 * r2 + k2 * r2 * r2
    return x_d * factor, y_d * factor


@njit(cache=True, nogil=True)
def _undistort_many(x_d, y_d, k1, k2, x_f, y_f):
    for i in range(x_d.shape[0]):
        x_f[i], y_f[i] = undistort_point(x_d[i], y_d[i], k1, k2)


def undistort(x_d, y_d, intrinsics: Intrinsics):
    """Eq. 6.22: ideal image point (x_f, y_f) of the distorted chip point (x_d, y_d);
    x_d and y_d broadcast against each other (:func:`undistort_point` per point)."""
    x_d, y_d = np.broadcast_arrays(np.asarray(x_d, dtype=float), np.asarray(y_d, dtype=float))
    shape = x_d.shape
    x_f, y_f = np.empty(x_d.size), np.empty(x_d.size)
    # flatten(): fresh, writable, contiguous copies (numba compiles another variant for
    # read-only or strided arrays).
    _undistort_many(x_d.flatten(), y_d.flatten(), float(intrinsics.k1), float(intrinsics.k2), x_f, y_f)
    # [()]: a numpy scalar for scalar input, as numpy's own arithmetic returns.
    return x_f.reshape(shape)[()], y_f.reshape(shape)[()]


@njit(cache=True, nogil=True)
def distorted_radius(rho, k1, k2):
    """Inverse of eq. 6.22 along a radius: r with r (1 + k1 r^2 + k2 r^4) = rho, by Newton
    from r = rho (quadratic convergence; 8 steps reach machine precision on the whole
    chip for Table 6.1's k)."""
    r = rho
    for _ in range(8):
        r2 = r * r
        residual = r * (1.0 + k1 * r2 + k2 * r2 * r2) - rho
        r -= residual / (1.0 + 3.0 * k1 * r2 + 5.0 * k2 * r2 * r2)
    return r


@njit(cache=True, nogil=True)
def project_point(x_k, y_k, z_k, f, c_x, c_y, k1, k2, half_size):
    """Sensor point (x_s, y_s) [m] of p_K = (x_k, y_k, z_k), and whether it lands on the
    active area in front of the lens (eq. 6.21, inverse 6.22, 6.23). NaN behind the lens."""
    if not z_k > 1e-9:
        return math.nan, math.nan, False
    x_f = f * x_k / z_k  # eq. 6.21
    y_f = f * y_k / z_k
    rho = math.sqrt(x_f * x_f + y_f * y_f)
    scale = distorted_radius(rho, k1, k2) / rho if rho > 0.0 else 1.0
    x_s = x_f * scale + c_x  # eq. 6.23
    y_s = y_f * scale + c_y
    return x_s, y_s, abs(x_s) <= half_size and abs(y_s) <= half_size


@njit(cache=True, nogil=True)
def _project_many(p_K, f, c_x, c_y, k1, k2, half_size, x_s, y_s, on_chip):
    for i in range(p_K.shape[0]):
        x_s[i], y_s[i], on_chip[i] = project_point(
            p_K[i, 0], p_K[i, 1], p_K[i, 2], f, c_x, c_y, k1, k2, half_size
        )


def distort(x_f, y_f, intrinsics: Intrinsics):
    """Inverse of eq. 6.22: the chip point (x_d, y_d) whose ideal point is (x_f, y_f)."""
    x_f, y_f = np.asarray(x_f, dtype=float), np.asarray(y_f, dtype=float)
    rho = np.hypot(x_f, y_f)
    r = np.vectorize(distorted_radius, otypes=[float])(rho, intrinsics.k1, intrinsics.k2)
    scale = np.divide(r, rho, out=np.ones_like(rho), where=rho > 0.0)
    return x_f * scale, y_f * scale


def project(p_K, intrinsics: Intrinsics):
    """Sensor coordinates (x_s, y_s) [m] of points p_K (..., 3) in the camera frame, and
    whether each lands on the active area in front of the lens.

    Points at or behind the lens plane (z_k <= 0) are not seen; their coordinates are NaN.
    """
    p_K = np.asarray(p_K, dtype=float)
    flat = np.ascontiguousarray(p_K.reshape(-1, 3))
    x_s, y_s = np.empty(len(flat)), np.empty(len(flat))
    on_chip = np.empty(len(flat), dtype=np.bool_)
    _project_many(flat, *intrinsics.as_tuple(), x_s, y_s, on_chip)
    shape = p_K.shape[:-1]
    return x_s.reshape(shape), y_s.reshape(shape), on_chip.reshape(shape)


def ray_direction(x_s, y_s, intrinsics: Intrinsics) -> np.ndarray:
    """Direction (x_f / f, y_f / f, 1) in K of the ray through sensor point (x_s, y_s):
    eq. 6.23 and 6.22 backwards, then eq. 6.21 with z_k = 1 (shape (..., 3))."""
    x_f, y_f = undistort(np.asarray(x_s) - intrinsics.c_x, np.asarray(y_s) - intrinsics.c_y,
                         intrinsics)
    f = intrinsics.focal_length
    return np.stack([x_f / f, y_f / f, np.ones_like(x_f)], axis=-1)


def field_of_view_half_angle(intrinsics: Intrinsics) -> float:
    """Half-angle of the field of view along a chip axis through the principal point [rad]
    (SPEC §5.1: about 45 deg for f = 9.8 mm and a 20 mm chip)."""
    x_f, _ = undistort(intrinsics.half_size - abs(intrinsics.c_x), 0.0, intrinsics)
    return math.atan(float(x_f) / intrinsics.focal_length)
