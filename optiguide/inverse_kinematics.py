"""Inverse kinematics by Levenberg-Marquardt (seed ch. 5.2.2-5.2.3).

No Drake: numpy, with the iteration itself in a numba-compiled kernel
(:mod:`optiguide._kernels`).

The solver minimises eq. 5.71, the squared pose error plus the joint-limit cost of
Table 5.3, ``E_u(q_i) = 0.1 (q_i / q_i,max)^20``, by the LM iteration of eq. 5.51-5.53:
solve ``(2 J^T J + lambda I) h = -2 J^T y``; accept the step if the cost falls and reset
lambda to lambda_0, otherwise multiply lambda by ``lambda_factor`` and try again.

Decisions the seed leaves open (SPEC §4):

* Units of the error. The seed's cost adds squared pose errors and E_u; the weight of
  E_u only makes sense against errors in the seed's units, millimetres and degrees
  (in SI a 1 mm error would be 1e-6 and E_u would distort every pose near a limit).
  So the pose residual is scaled by ``position_weight`` = 1000 /m and
  ``orientation_weight`` = 180/pi /rad: one unit of residual is 1 mm or 1 deg.
* The joint-limit cost is written as a residual ``sqrt(0.1) (q_i/q_i,max)^10`` so that
  LM sees it with its Jacobian; its square is exactly E_u.
* Every trial step is projected onto the joint box, so no result is ever outside the
  limits; the cost keeps the solver away from the box faces in the first place.
* ``iterations`` counts linear solves (accepted or rejected trial steps): it bounds the
  work of one call, which is what a 10 ms cycle budget needs.
* The default orientation error is the wrapped Euler 6-vector of the seed; the
  rotation-vector (SO(3) log) error is the option ``orientation_error="rotation_vector"``.
  The Euler form is singular at beta = +-90 deg, where its Jacobian has 1/cos(beta).
* lambda_0 = 10 (in the mm/deg units): about 1e-4 of the position and 1e-2 of the
  orientation curvature of 2 J^T J at the reference pose, so steps are nearly
  Gauss-Newton, while it damps the null-space motion that E_u drives to a few tenths
  of a degree per cycle (with lambda_0 = 1 it reaches several degrees per cycle).
* Tolerances. Because E_u is *added* to the pose error (eq. 5.71), the minimum of the
  seed's cost is not at zero pose error wherever a joint sits near a limit: the pose
  error there balances the gradient of E_u. Measured along the reference experiment
  (Exp. 1, the object resting at C with q3 near -140 deg) this bias reaches 1.02e-4 rad
  (0.006 deg) and 1e-6 m. ``converged`` therefore means "within 1e-5 m and 2e-4 rad"
  (0.01 mm, 0.011 deg: above that bias and 4-10 times below the 0.1 mm / 0.05 deg the
  closed loop has to hold). The iteration goes on to the far tighter stop tolerances
  (1e-7 m, 1e-6 rad), so that a slowly moving target is followed smoothly, not in
  1e-5 m steps; it stops earlier once the target is reached and the pose error no
  longer halves per step (the bias above), and in any case after the budget.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from optiguide import _kernels
from optiguide.kinematics import (
    AMTEC_R7,
    NUM_JOINTS,
    DHParameters,
    validate_joint_vector,
    validate_pose_vector,
)

ORIENTATION_ERRORS = ("euler", "rotation_vector")


@dataclass(slots=True)
class IKResult:
    """One call of :meth:`LevenbergMarquardtIK.solve`."""

    # Joint angles [rad], always within the joint limits.
    q: np.ndarray
    # Linear solves (trial steps) used, at most max_iterations.
    iterations: int
    # |weighted pose error| in the seed's units (1 = 1 mm or 1 deg), without E_u.
    residual: float
    # |p(q) - p_target| [m].
    position_error: float
    # Angle between R(q) and R_target [rad].
    orientation_error: float
    # Position and orientation errors are both within the solver's tolerances.
    converged: bool
    # Joint-limit cost sum E_u(q) of Table 5.3 at q.
    joint_limit_cost: float


class LevenbergMarquardtIK:
    """Levenberg-Marquardt inverse kinematics of a 7-axis DH arm, warm-started.

    Args:
        params: kinematic model the controller believes in (default: Table 5.1).
        max_iterations: linear solves per call (the seed uses 10 per 10 ms cycle).
        orientation_error: "euler" (seed, eq. 5.54) or "rotation_vector".
        joint_limit_cost: include E_u of Table 5.3 (eq. 5.71).
        joint_limit_weight, joint_limit_exponent: E_u = weight (q/q_max)^exponent.
        lambda_initial, lambda_factor: lambda_0 and alpha of eq. 5.51-5.52.
        position_weight [1/m], orientation_weight [1/rad]: residual scaling, see module.
        position_tolerance [m], orientation_tolerance [rad]: a result within both is
            ``converged`` (the target is reached).
        stop_position_tolerance [m], stop_orientation_tolerance [rad]: iterate until the
            error is within these, or it is within the convergence tolerances and no
            longer halves per step, or the budget is spent.
    """

    def __init__(
        self,
        params: DHParameters | None = None,
        max_iterations: int = 10,
        *,
        orientation_error: str = "euler",
        joint_limit_cost: bool = True,
        joint_limit_weight: float = 0.1,
        joint_limit_exponent: int = 20,
        lambda_initial: float = 10.0,
        lambda_factor: float = 10.0,
        position_weight: float = 1000.0,
        orientation_weight: float = 180.0 / math.pi,
        position_tolerance: float = 1e-5,
        orientation_tolerance: float = 2e-4,
        stop_position_tolerance: float = 1e-7,
        stop_orientation_tolerance: float = 1e-6,
    ):
        self.params = AMTEC_R7 if params is None else params
        if not isinstance(self.params, DHParameters):
            raise ValueError(f"params must be DHParameters, got {type(self.params).__name__}")
        if int(max_iterations) != max_iterations or max_iterations < 1:
            raise ValueError(f"max_iterations must be a positive integer, got {max_iterations}")
        if orientation_error not in ORIENTATION_ERRORS:
            raise ValueError(
                f"orientation_error must be one of {ORIENTATION_ERRORS}, got {orientation_error!r}"
            )
        if joint_limit_exponent < 2 or joint_limit_exponent % 2:
            raise ValueError(
                f"joint_limit_exponent must be an even integer >= 2, got {joint_limit_exponent}"
            )
        positive = dict(
            joint_limit_weight=joint_limit_weight,
            lambda_initial=lambda_initial,
            position_weight=position_weight,
            orientation_weight=orientation_weight,
            position_tolerance=position_tolerance,
            orientation_tolerance=orientation_tolerance,
            stop_position_tolerance=stop_position_tolerance,
            stop_orientation_tolerance=stop_orientation_tolerance,
        )
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be positive and finite, got {value}")
        if stop_position_tolerance > position_tolerance or (
            stop_orientation_tolerance > orientation_tolerance
        ):
            raise ValueError("stop tolerances must not be looser than the convergence tolerances")
        if not (math.isfinite(lambda_factor) and lambda_factor > 1.0):
            raise ValueError(f"lambda_factor must be > 1, got {lambda_factor}")

        self.max_iterations = int(max_iterations)
        self.orientation_error = orientation_error
        self.joint_limit_cost = joint_limit_cost
        self.joint_limit_weight = joint_limit_weight
        self.joint_limit_exponent = joint_limit_exponent
        self.lambda_initial = lambda_initial
        self.lambda_factor = lambda_factor
        self.position_weight = position_weight
        self.orientation_weight = orientation_weight
        self.position_tolerance = position_tolerance
        self.orientation_tolerance = orientation_tolerance
        self._q_max = self.params.joint_limits_array
        self._settings = np.zeros(_kernels.NUM_SETTINGS)
        for index, value in (
            (_kernels.SETTING_MAX_ITERATIONS, self.max_iterations),
            (_kernels.SETTING_USE_EULER, orientation_error == "euler"),
            (_kernels.SETTING_USE_LIMIT_COST, joint_limit_cost),
            (_kernels.SETTING_LIMIT_WEIGHT, joint_limit_weight),
            (_kernels.SETTING_LIMIT_EXPONENT, joint_limit_exponent),
            (_kernels.SETTING_LAMBDA_INITIAL, lambda_initial),
            (_kernels.SETTING_LAMBDA_FACTOR, lambda_factor),
            (_kernels.SETTING_POSITION_WEIGHT, position_weight),
            (_kernels.SETTING_ORIENTATION_WEIGHT, orientation_weight),
            (_kernels.SETTING_STOP_POSITION_TOLERANCE, stop_position_tolerance),
            (_kernels.SETTING_STOP_ORIENTATION_TOLERANCE, stop_orientation_tolerance),
            (_kernels.SETTING_POSITION_TOLERANCE, position_tolerance),
            (_kernels.SETTING_ORIENTATION_TOLERANCE, orientation_tolerance),
        ):
            self._settings[index] = float(value)

    def solve(self, target_pose_vector, q_start) -> IKResult:
        """Joint angles that put the EE at ``target_pose_vector`` (x, y, z [m], alpha,
        beta, gamma [rad]), starting from ``q_start`` (the previous cycle's solution).

        Raises ValueError for malformed input (wrong shape, NaN or inf); an unreachable
        target is not an error: it returns the best configuration found with
        ``converged=False``.
        """
        # Fresh writable copies: the kernel must never see read-only or strided arrays.
        P_target = np.array(target_pose_vector, dtype=float)
        q_start = np.array(q_start, dtype=float)
        if P_target.shape != (6,):
            validate_pose_vector(P_target, "target_pose_vector")
        if q_start.shape != (NUM_JOINTS,):
            validate_joint_vector(q_start, "q_start")
        q = np.empty(NUM_JOINTS)
        info = np.empty(4)
        iterations = _kernels.lm_solve(
            q_start, P_target, *self.params.kernel_arrays, self._q_max, self._settings, q, info
        )
        if iterations < 0:
            # The kernel refused non-finite input; let the validators say which.
            validate_pose_vector(P_target, "target_pose_vector")
            validate_joint_vector(q_start, "q_start")
        position_error = float(info[_kernels.INFO_POSITION_ERROR])
        orientation_error = float(info[_kernels.INFO_ORIENTATION_ERROR])
        return IKResult(
            q=q,
            iterations=int(iterations),
            residual=float(info[_kernels.INFO_RESIDUAL]),
            position_error=position_error,
            orientation_error=orientation_error,
            converged=(
                position_error <= self.position_tolerance
                and orientation_error <= self.orientation_tolerance
            ),
            joint_limit_cost=float(info[_kernels.INFO_LIMIT_COST]),
        )


__all__ = ["IKResult", "LevenbergMarquardtIK", "ORIENTATION_ERRORS"]
