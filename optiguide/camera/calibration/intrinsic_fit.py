"""The IKP's estimators (seed §6.3.1, eq. 6.35-6.44), on arrays of rig positions and
chip points: the linear steps a-c (f and t_z from displacement pairs, eq. 6.35-6.36; t_x,
t_y, c_x, c_y from points on the optical axis, eq. 6.40-6.41; k1, k2 from the trajectory,
eq. 6.42-6.44) and the joint Levenberg-Marquardt refinement of all eight parameters on
eq. 6.44's residual. Where the points come from: :mod:`.intrinsic`. Pure numpy.
"""

from __future__ import annotations

import numpy as np

from optiguide.camera.calibration.least_squares import (
    LevenbergMarquardtResult,
    levenberg_marquardt,
    whitening,
)

# Order of the IKP's parameter vector.
IKP_PARAMETERS = ("focal_length", "c_x", "c_y", "k1", "k2", "t_x", "t_y", "t_z")
# k2 is kept only if it is this many standard errors away from 0 (refine_intrinsics).
K2_SIGNIFICANCE = 5.0
# Depths closer than this [m] count as equal when checking a design.
DEPTH_RESOLUTION = 1e-4


def require_distinct_depths(depths, minimum: int, name: str, reason: str) -> None:
    """Refuses a degenerate design: ``depths`` [m] (of the points ``name`` names) must
    hold >= ``minimum`` distinct values (DEPTH_RESOLUTION apart); ``reason`` says why."""
    distinct = len(np.unique(np.round(np.asarray(depths, dtype=float) / DEPTH_RESOLUTION)))
    if distinct < minimum:
        raise ValueError(
            f"degenerate IKP design: {name} has {distinct} distinct depth(s), needs >= "
            f"{minimum}: {reason}"
        )


def focal_length_and_depth_offset(z_w, delta_w, delta_s) -> tuple[float, float]:
    """Eq. 6.35-6.36: f and t_z from pairs of points at rig depth z_w [m], a known
    lateral distance delta_w [m] apart, seen delta_s [m] apart on the chip:
    delta_s t_z - f delta_w = -delta_s z_w, one row per pair (least squares)."""
    z_w, delta_w, delta_s = (np.asarray(v, dtype=float) for v in (z_w, delta_w, delta_s))
    require_distinct_depths(z_w, 2, "the displacement pairs (eq. 6.36)",
                            "a displacement at one depth fixes only the ratio f / (z + t_z)")
    A = np.column_stack([delta_s, -delta_w])
    (t_z, f), *_ = np.linalg.lstsq(A, -delta_s * z_w, rcond=None)
    return float(f), float(t_z)


def principal_point_and_offset(p_W, chip, focal_length: float, t_z: float
                               ) -> tuple[float, float, float, float]:
    """Eq. 6.40-6.41: (t_x, t_y, c_x, c_y) from points p_W (n, 3) seen at chip (n, 2),
    with f and t_z known: x_s (z_w + t_z) - f x_w = f t_x + c_x (z_w + t_z)."""
    p_W, chip = np.asarray(p_W, dtype=float), np.asarray(chip, dtype=float)
    require_distinct_depths(p_W[:, 2], 2, "the principal-point points (eq. 6.40-6.41)",
                            "at one depth c_x and f t_x / (z + t_z) shift the image by the "
                            "same constant")
    Z = p_W[:, 2] + t_z
    A = np.column_stack([np.full(len(Z), focal_length), Z])
    (t_x, c_x), *_ = np.linalg.lstsq(A, chip[:, 0] * Z - focal_length * p_W[:, 0], rcond=None)
    (t_y, c_y), *_ = np.linalg.lstsq(A, chip[:, 1] * Z - focal_length * p_W[:, 1], rcond=None)
    return float(t_x), float(t_y), float(c_x), float(c_y)


def distortion_linear(p_W, chip, focal_length, c_x, c_y, offset) -> tuple[float, float]:
    """Eq. 6.42-6.44 with f, c and t fixed: E is quadratic in (k1, k2), so its minimum is
    the least-squares solution of x_d r^2 k1 + x_d r^4 k2 = f x_k / z_k - x_d (and y)."""
    p_K = np.asarray(p_W, dtype=float) + np.asarray(offset, dtype=float)
    d = np.asarray(chip, dtype=float) - [c_x, c_y]
    r2 = np.sum(d * d, axis=1)
    ideal = focal_length * p_K[:, :2] / p_K[:, 2:3]
    A = np.column_stack([(d * r2[:, None]).ravel(), (d * (r2 * r2)[:, None]).ravel()])
    (k1, k2), *_ = np.linalg.lstsq(A, (ideal - d).ravel(), rcond=None)
    return float(k1), float(k2)


def ikp_residuals(theta, p_W, chip) -> np.ndarray:
    """Eq. 6.44's residuals for all points: f x_k / z_k - x_d (1 + k1 r^2 + k2 r^4), and
    the same for y, with p_K = p_W + t and x_d = x_s - c_x (2n,)."""
    f, c_x, c_y, k1, k2, t_x, t_y, t_z = theta
    p_K = p_W + [t_x, t_y, t_z]
    d = chip - [c_x, c_y]
    r2 = np.sum(d * d, axis=1)
    factor = 1.0 + k1 * r2 + k2 * r2 * r2
    return (f * p_K[:, :2] / p_K[:, 2:3] - d * factor[:, None]).ravel()


def ikp_jacobian(theta, p_W, chip) -> np.ndarray:
    """Analytic Jacobian of :func:`ikp_residuals` (2n, 8)."""
    f, c_x, c_y, k1, k2, t_x, t_y, t_z = theta
    p_K = p_W + [t_x, t_y, t_z]
    d = chip - [c_x, c_y]
    r2 = np.sum(d * d, axis=1)
    factor = 1.0 + k1 * r2 + k2 * r2 * r2
    slope = k1 + 2.0 * k2 * r2  # d factor / d r2
    Z = p_K[:, 2]
    n = len(p_W)
    J = np.zeros((n, 2, 8))
    for axis in range(2):
        other = 1 - axis
        J[:, axis, 0] = p_K[:, axis] / Z
        # d/dc: d_axis = x_s - c, and r2 depends on both c.
        J[:, axis, 1 + axis] = factor + 2.0 * d[:, axis] ** 2 * slope
        J[:, axis, 1 + other] = 2.0 * d[:, axis] * d[:, other] * slope
        J[:, axis, 3] = -d[:, axis] * r2
        J[:, axis, 4] = -d[:, axis] * r2 * r2
        J[:, axis, 5 + axis] = f / Z
        J[:, axis, 7] = -f * p_K[:, axis] / Z**2
    return J.reshape(2 * n, 8)


def refine_intrinsics(p_W, chip, theta0, fit_k2="auto", covariance=None
                      ) -> tuple[LevenbergMarquardtResult, bool, tuple[float, float]]:
    """Levenberg-Marquardt over all IKP points (eq. 6.44 for every point) for the eight
    parameters IKP_PARAMETERS, from theta0.

    With ``fit_k2`` "auto", k2 is kept only if it comes out at least K2_SIGNIFICANCE
    standard errors away from 0; otherwise it is fixed at 0 and the other seven are
    refitted (the seed: "in den meisten Fällen wird nur k1 ermittelt").
    ``covariance`` (n, 2, 2) of the chip points weights the residuals (generalised least
    squares, see :func:`whitening`): the noise differs a lot between points (more
    cycles on the trajectory; at the chip's corners the noise is larger and radial).

    Returns the fit (over all eight; k2's column zero when fixed), whether k2 was
    fitted, and k2 with its standard error from the fit of all eight.
    """
    p_W, chip = np.asarray(p_W, dtype=float), np.asarray(chip, dtype=float)
    W = np.broadcast_to(np.eye(2), (len(p_W), 2, 2)) if covariance is None else whitening(covariance)

    def white(r):  # r (2n,) or J (2n, m) -> whitened per point
        shaped = r.reshape(len(p_W), 2, -1)
        return np.einsum("nij,njm->nim", W, shaped).reshape(r.shape)

    def fit_with(free, start):
        def expand(x):
            theta = start.copy()
            theta[free] = x
            return theta
        result = levenberg_marquardt(
            lambda x: white(ikp_residuals(expand(x), p_W, chip)), start[free],
            jacobian=lambda x: white(ikp_jacobian(expand(x), p_W, chip)[:, free]))
        theta = expand(result.x)
        J = np.zeros((len(result.residuals), len(start)))
        J[:, free] = result.jacobian
        return LevenbergMarquardtResult(theta, result.cost, result.iterations,
                                        result.converged, result.residuals, J)

    theta0 = np.asarray(theta0, dtype=float)
    if fit_k2 not in ("auto", "always", "never"):
        raise ValueError(f"fit_k2 must be 'auto', 'always' or 'never', got {fit_k2!r}")
    full = fit_with(np.arange(8), theta0)
    k2_full = (float(full.x[4]), float(full.standard_errors()[4]))
    if fit_k2 == "always" or (fit_k2 == "auto" and abs(k2_full[0]) >= K2_SIGNIFICANCE * k2_full[1]):
        return full, True, k2_full
    start = full.x.copy()
    start[4] = 0.0
    return fit_with(np.array([0, 1, 2, 3, 5, 6, 7]), start), False, k2_full
