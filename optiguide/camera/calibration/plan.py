"""The planned IKP (issue 18): what an IKP design knows about each parameter before it is
run, from the noise the light model predicts for its points (:mod:`.noise`). Pure numpy.

Expected precision. With the chip points' covariances C_i, the IKP's residuals r_i (eq. 6.44, ideal
image coordinates) have covariance G_i C_i G_i^T, G_i = d r_i / d chip_i, and the
least-squares estimate of the parameters the covariance (sum J_i^T (G_i C_i G_i^T)^-1
J_i)^-1 (Fisher information of the design). The same linearisation gives the bias
that fixing k2 at 0 puts into the others when the true k2 is not 0 (k1 takes up
k2 r^2 at the radii that carry it).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from optiguide.camera.calibration.intrinsic import IntrinsicDesign, run_intrinsic_calibration
from optiguide.camera.calibration.intrinsic_fit import IKP_PARAMETERS, ikp_jacobian
from optiguide.camera.calibration.measurement import CameraCycles, cycles_per_orientation
from optiguide.camera.calibration.noise import adc_floor, noise_free
from optiguide.camera.parameters import StereoCameraParameters

# The principal point's columns of the IKP's parameter vector.
_C_COLUMNS = (IKP_PARAMETERS.index("c_x"), IKP_PARAMETERS.index("c_y"))


def residual_covariance(theta, chip, chip_covariance, jacobian) -> np.ndarray:
    """Covariance (n, 2, 2) of the IKP residuals (eq. 6.44) of chip points (n, 2) with
    covariance (n, 2, 2): G C G^T with G = d r / d chip = -(d r / d c), read off the
    IKP Jacobian ``jacobian`` (2n, 8) at theta."""
    n = len(chip)
    G = -jacobian.reshape(n, 2, -1)[:, :, list(_C_COLUMNS)]
    return np.einsum("nij,njk,nlk->nil", G, np.asarray(chip_covariance), G)


def fisher_information(jacobian, covariance, free) -> np.ndarray:
    """sum J_i^T Sigma_i^-1 J_i over points, for the parameter columns ``free``."""
    n = len(covariance)
    J = jacobian.reshape(n, 2, -1)[:, :, free]
    inverse = np.linalg.inv(covariance)
    return np.einsum("nia,nij,njb->ab", J, inverse, J)


@dataclass
class ExpectedPrecision:
    """What a design is expected to give, before it is run."""

    # 1-sigma standard error per parameter (8, IKP_PARAMETERS order; 0 where fixed).
    standard_errors: np.ndarray
    # Linearised bias per parameter from fixing k2 at 0 when the true k2 is k2_assumed
    # (8; zero when k2 is fitted).
    k2_fixed_bias: np.ndarray
    k2_assumed: float
    k2_fitted: bool


def expected_precision(theta, p_W, chip, chip_covariance, jacobian_function, fit_k2: bool,
                       k2_assumed: float) -> ExpectedPrecision:
    """Standard errors and the k2-fixed bias of the IKP's joint fit over points p_W (n, 3)
    seen at chip (n, 2) with covariance (n, 2, 2), the parameters near ``theta``;
    ``jacobian_function(theta, p_W, chip)`` is the IKP Jacobian (2n, 8)."""
    theta = np.asarray(theta, dtype=float)
    free = list(range(8)) if fit_k2 else [0, 1, 2, 3, 5, 6, 7]
    J = jacobian_function(theta, p_W, chip)
    covariance = residual_covariance(theta, chip, chip_covariance, J)
    information = fisher_information(J, covariance, free)
    scale = np.sqrt(np.diag(information))
    parameter_covariance = np.linalg.inv(information / np.outer(scale, scale)) / np.outer(scale, scale)
    errors = np.zeros(8)
    errors[free] = np.sqrt(np.diag(parameter_covariance))
    bias = np.zeros(8)
    if not fit_k2:
        # The fit with k2 = 0 sees, at the true parameters, the residual + x_d r^4 k2.
        d = np.asarray(chip) - theta[list(_C_COLUMNS)]
        r2 = np.sum(d * d, axis=1)
        residual = (d * (r2 * r2)[:, None] * k2_assumed)
        inverse = np.linalg.inv(covariance)
        Jn = J.reshape(len(chip), 2, -1)[:, :, free]
        gradient = np.einsum("nia,nij,nj->a", Jn, inverse, residual)
        bias[free] = -parameter_covariance @ gradient
    return ExpectedPrecision(errors, bias, float(k2_assumed), bool(fit_k2))


@dataclass
class IntrinsicPlan:
    """What an IKP design is expected to give before it is run."""

    camera: int
    design: IntrinsicDesign
    # At the design's cycles per point.
    expected: ExpectedPrecision
    # Expected 1-sigma standard error of k1 [m^-2] with the trajectory's cycles per
    # point set to each of the keys (the other steps as designed).
    k1_standard_error_by_trajectory_cycles: dict
    # The planned points' distances from the lens [m] and predicted signals [V] (n,).
    distances: np.ndarray
    signal: np.ndarray
    point_steps: tuple


def plan_intrinsic_calibration(config: StereoCameraParameters, camera: int, true_offset,
                               design: IntrinsicDesign,
                               trajectory_cycles=(25, 50, 100, 200, 400, 800)) -> IntrinsicPlan:
    """The design's expected precision: the IKP run once on the camera's noise-free twin
    (what a pilot measurement would show: where the points land, their signals), the
    noise of each point predicted by the light model for the cycles the design spends on
    it, and the joint fit's Fisher information from that."""
    twin = noise_free(config)
    quick = dataclasses.replace(design, cycles_per_point=1, trajectory_cycles_per_point=1,
                                pilot_cycles=1, coarse_cycles_per_point=min(1, design.coarse_cycles_per_point),
                                fit_k2="always")
    result = run_intrinsic_calibration(CameraCycles(twin, np.random.default_rng(0), config),
                                       camera, true_offset, quick)
    floor = adc_floor(config) ** 2 * np.eye(2)
    per_cycle = (result.predicted_chip_covariance - adc_floor(twin) ** 2 * np.eye(2)) \
        * result.point_cycles[:, None, None]
    orientations = 2 if design.flip else 1
    steps = np.array(result.point_steps)
    fit_k2 = design.fit_k2 == "always"
    theta = result.parameter_vector()
    if not fit_k2:
        theta[4] = 0.0

    def precision(trajectory_cycles_per_point):
        n = np.where(steps == "c",
                     orientations * cycles_per_orientation(trajectory_cycles_per_point, design.flip),
                     orientations * cycles_per_orientation(design.cycles_per_point, design.flip))
        covariance = per_cycle / n[:, None, None] + floor
        return expected_precision(theta, result.p_W, result.chip, covariance, ikp_jacobian,
                                  fit_k2, design.k2_assumed)

    sweep = {int(n): float(precision(n).standard_errors[3]) for n in trajectory_cycles}
    return IntrinsicPlan(
        camera=camera, design=design, expected=precision(design.trajectory_cycles_per_point),
        k1_standard_error_by_trajectory_cycles=sweep,
        distances=np.linalg.norm(result.p_W + result.offset, axis=1), signal=result.signal,
        point_steps=result.point_steps)
