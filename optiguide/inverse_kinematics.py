"""Inverse kinematics by Levenberg-Marquardt (seed ch. 5.2.2-5.2.3).

No Drake: numpy, with the iteration itself in a numba-compiled kernel
(:mod:`optiguide.inverse_kinematics_kernels`).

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

Limits per call (options of :meth:`LevenbergMarquardtIK.solve`, off by default; with
them off every result is bit-identical to the solver without them):

* ``max_joint_step`` [rad, 7-vector]: the whole step q - q_start is scaled by one common
  factor so that no joint moves more than its limit (the controller passes
  Vel% v_max T). A common factor keeps the direction, so the EE stays on the path from
  the start pose toward the solution to first order; per-joint clipping would bend it.
  The errors and ``converged`` of the result describe the returned, scaled q.
* ``null_space_step_limit`` [rad per call]: with the joint-limit cost the arm's
  redundancy is used to lower E_u, and a warm-started solver walks along the self-motion
  manifold a little in every call that iterates; at rest in front of the camera (the
  target constant apart from mm-level corrections) this walk is the whole motion:
  from Q_REF q3 and q5 move 10-13 deg in 2 s, at up to 0.94 of the 25 % velocity limit,
  and the ramps of modules with different limits let the EE leave its target by
  2-7 mm. The limit splits each LM step: h_p solves eq. 5.51 on the six pose rows
  only (pose error alone; with the damping it lies in the row space of J, so it moves
  nothing along the null space); h_u = h - h_p is what E_u adds, mainly the null-space
  motion (plus the small range-space share by which E_u holds the pose off near a
  limit). The step taken is h_p + c h_u with c <= 1 such that the sum over the call's
  accepted steps of max_i |c h_u,i| stays within the limit; a capped step is accepted if
  it lowers the full cost or the pose cost. So E_u moves no joint by more than the limit
  per call beyond what the pose needs, and the pose itself is solved as before.
  SUGGESTED_NULL_SPACE_STEP_LIMIT = 1e-4 rad per 10 ms (0.57 deg/s on any joint, 2.3 %
  of the slowest module's 25 % velocity) was measured with the FRAMP ramps at 25 %
  Vel/Acc following the IK at Q_REF (1 mm step, 0.01 mm noise on the target): the EE
  error of the modules stays at the floor the noise alone gives (0.018 mm rms) up to
  1e-4, rises by 0.004 mm rms at 1.5e-4, 0.02 mm at 2e-4, 0.07 mm at 3e-4 and 0.25 mm
  at 5e-4 rad per call (roughly with the square of the rate), and reaches 2 mm rms
  unlimited: 1e-4 leaves a factor 3 to the ~0.1 mm the loop has to hold. The price is
  that E_u then also turns a joint away from a limit only at that rate: on the Fig. 5.17
  path (theta_1 driven toward 190 deg at up to 19 deg/s) theta_1 peaks at 157.7 deg
  instead of 130.8 deg (not at the 160 deg stop; every target still reached): use the
  limit while the arm rests or moves slowly, not for large motions near a limit.
  With the limit a constant target no longer walks to the E_u optimum (once the pose
  is within the stop tolerances no call iterates); :meth:`settle_null_space` goes
  there before the loop starts (from Q_REF: q3 -14.9 deg, q5 -13.1 deg, E_u from
  0.0075 to 0.0026, about 1400 calls, 0.03 s of CPU).

``redundancy="minimum_peak_rate"`` (issue 14): LM without ``max_joint_step``, plus the null motion of
least peak rate (:mod:`optiguide.redundancy`), pose-only steps left of the budget (LM's result kept
if it converged and they did not), then the whole step scaled to ``max_joint_step``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from optiguide.inverse_kinematics_kernels import (
    INFO_LIMIT_COST,
    INFO_NULL_SPACE_LIMITED,
    INFO_NULL_SPACE_MOTION,
    INFO_ORIENTATION_ERROR,
    INFO_POSITION_ERROR,
    INFO_RESIDUAL,
    INFO_STEP_SCALE,
    LMSettings,
    NUM_INFO,
    NUM_STEP_LIMITS,
    STEP_LIMIT_NULL_SPACE,
    lm_solve,
)
from optiguide.kinematics import (
    AMTEC_R7,
    NUM_JOINTS,
    DHParameters,
    geometric_jacobian,
    validate_joint_vector,
    validate_pose_vector,
)
from optiguide.redundancy import (PEAK_RATE_CORRECTION_ITERATIONS, compiled_minimum_peak_rate_step,
                                  scale_to_step_limits, validate_redundancy)

ORIENTATION_ERRORS = ("euler", "rotation_vector")

# null_space_step_limit [rad per call] measured for the 10 ms cycle at 25 % Vel/Acc
# (module docstring): 1e-4 rad per 10 ms = 0.57 deg/s on any joint.
SUGGESTED_NULL_SPACE_STEP_LIMIT = 1e-4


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
    # max_joint_step scaled the whole step q - q_start down (by ``step_scale``); the
    # errors and ``converged`` above describe the returned (scaled) q.
    step_limited: bool = False
    # The common factor applied to q - q_start (1.0 when not limited).
    step_scale: float = 1.0
    # null_space_step_limit capped the joint-limit cost's share of a step in this call.
    null_space_limited: bool = False
    # Sum over the accepted steps of max_i |h_u,i| [rad], the joint-limit cost's share of
    # the step (see the module docstring); 0.0 unless null_space_step_limit is set.
    null_space_motion: float = 0.0
    # redundancy="minimum_peak_rate": the null motion added (after scaling), along J's unit null vector [rad].
    redundancy_step: float = 0.0


@dataclass(slots=True)
class NullSpaceSettling:
    """Outcome of :meth:`LevenbergMarquardtIK.settle_null_space`."""

    # The last call's result; ``result.q`` is the settled configuration.
    result: IKResult
    # Calls made, at most max_calls.
    calls: int
    # The last call moved no joint by more than the tolerance.
    settled: bool
    # q_start (clamped to the box) and the q of every call, shape (calls + 1, 7) [rad].
    path: np.ndarray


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
        max_joint_step [rad], null_space_step_limit [rad]: the defaults of the
            :meth:`solve` arguments of the same names (None = unlimited, as before).
        redundancy: "least_squares" (the seed's) or "minimum_peak_rate" (module docstring),
            which needs ``peak_rate_weights`` (7 positive: 1 / v_max of each joint).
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
        max_joint_step=None,
        null_space_step_limit: float | None = None,
        redundancy: str = "least_squares",
        peak_rate_weights=None,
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
        self._peak_rate_weights = validate_redundancy(redundancy, peak_rate_weights)
        self.redundancy = redundancy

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
        # Per-call limits handed to the kernel (inf = off); a shared read-only-by-use
        # default so that a call without limits allocates nothing extra.
        self._step_limits = self._make_step_limits(max_joint_step, null_space_step_limit)
        self.max_joint_step = (
            None if max_joint_step is None else self._step_limits[:NUM_JOINTS].copy()
        )
        self.null_space_step_limit = (
            None if null_space_step_limit is None else float(null_space_step_limit)
        )
        self._settings = LMSettings(
            max_iterations=self.max_iterations,
            use_euler=orientation_error == "euler",
            use_limit_cost=bool(joint_limit_cost),
            limit_weight=float(joint_limit_weight),
            limit_exponent=int(joint_limit_exponent),
            lambda_initial=float(lambda_initial),
            lambda_factor=float(lambda_factor),
            position_weight=float(position_weight),
            orientation_weight=float(orientation_weight),
            stop_position_tolerance=float(stop_position_tolerance),
            stop_orientation_tolerance=float(stop_orientation_tolerance),
            position_tolerance=float(position_tolerance),
            orientation_tolerance=float(orientation_tolerance),
        )
        self._settings_record = self._settings.as_record()
        if redundancy == "minimum_peak_rate":
            self._correction_records = [self._settings._replace(max_iterations=budget).as_record()
                                        for budget in range(PEAK_RATE_CORRECTION_ITERATIONS + 1)]

    @property
    def peak_rate_weights(self) -> np.ndarray | None:
        """The weights of ``redundancy="minimum_peak_rate"`` (a copy), None otherwise."""
        return None if self._peak_rate_weights is None else self._peak_rate_weights.copy()

    @property
    def settings(self) -> LMSettings:
        """The fixed settings the kernel iterates with, by name."""
        return self._settings

    @staticmethod
    def _make_step_limits(max_joint_step, null_space_step_limit) -> np.ndarray:
        limits = np.full(NUM_STEP_LIMITS, math.inf)
        if max_joint_step is not None:
            step = np.array(max_joint_step, dtype=float)
            if step.shape == ():
                step = np.full(NUM_JOINTS, float(step))
            if step.shape != (NUM_JOINTS,):
                raise ValueError(
                    f"max_joint_step must be a scalar or have shape ({NUM_JOINTS},), "
                    f"got shape {step.shape}"
                )
            if np.any(np.isnan(step)) or np.any(step <= 0.0):
                raise ValueError(f"max_joint_step must be positive (inf = unlimited), got {step}")
            limits[:NUM_JOINTS] = step
        if null_space_step_limit is not None:
            value = float(null_space_step_limit)
            if math.isnan(value) or value < 0.0:
                raise ValueError(
                    f"null_space_step_limit must be >= 0 (inf = unlimited), got {value}"
                )
            limits[STEP_LIMIT_NULL_SPACE] = value
        return limits

    def solve(
        self, target_pose_vector, q_start, *, max_joint_step=None, null_space_step_limit=None
    ) -> IKResult:
        """Joint angles that put the EE at ``target_pose_vector`` (x, y, z [m], alpha,
        beta, gamma [rad]), starting from ``q_start`` (the previous cycle's solution).

        Args:
            max_joint_step: largest |q_i - q_start_i| [rad] of the result, a 7-vector
                (or a scalar for all joints), each > 0 (inf = that joint unlimited). The
                whole step q - q_start is scaled by one common factor (its direction is
                kept, so the EE stays on its path to first order); ``step_limited`` and
                ``step_scale`` report it, and the errors and ``converged`` describe the
                returned q. The controller passes Vel% * v_max * T. None: the
                solver's setting (unlimited unless set at construction).
            null_space_step_limit: budget [rad per call] of the joint-limit cost's share
                of the motion (module docstring): the sum over the call's steps of
                max_i |h_u,i| stays within it. 0 = E_u moves nothing beyond what the
                pose needs; inf = unlimited. ``SUGGESTED_NULL_SPACE_STEP_LIMIT`` is
                the measured choice for the 10 ms cycle. None: the solver's setting.
                Only acts with the joint-limit cost on.

        If q_start is outside the joint box it is first clamped to it, and the step is
        measured from the clamped start.

        Raises ValueError for malformed input (wrong shape, NaN or inf, non-positive
        limits); an unreachable target is not an error: it returns the best
        configuration found with ``converged=False``.
        """
        # Fresh writable copies: the kernel must never see read-only or strided arrays.
        P_target = np.array(target_pose_vector, dtype=float)
        q_start = np.array(q_start, dtype=float)
        if P_target.shape != (6,):
            validate_pose_vector(P_target, "target_pose_vector")
        if q_start.shape != (NUM_JOINTS,):
            validate_joint_vector(q_start, "q_start")
        if max_joint_step is None and null_space_step_limit is None:
            step_limits = self._step_limits
        else:
            # Lean on purpose (this runs every cycle): the kernel checks the values and
            # _make_step_limits explains a rejection.
            step_limits = self._step_limits.copy()
            try:
                if max_joint_step is not None:
                    step_limits[:NUM_JOINTS] = max_joint_step
                if null_space_step_limit is not None:
                    step_limits[STEP_LIMIT_NULL_SPACE] = null_space_step_limit
            except (TypeError, ValueError):
                self._make_step_limits(max_joint_step, null_space_step_limit)
                raise
        if self.redundancy == "minimum_peak_rate":
            return self._run_minimum_peak_rate(P_target, q_start, step_limits)
        return self._run(P_target, q_start, self._settings_record, step_limits)

    def _run_minimum_peak_rate(self, P_target, q_start, step_limits) -> IKResult:
        """:meth:`solve` with ``redundancy="minimum_peak_rate"`` (module docstring)."""
        q_first = np.clip(q_start, -self._q_max, self._q_max)
        unscaled = step_limits.copy()
        unscaled[:NUM_JOINTS] = math.inf
        first = self._run(P_target, q_start, self._settings_record, unscaled)
        step, coefficient = compiled_minimum_peak_rate_step(
            first.q - q_first, geometric_jacobian(first.q, self.params), self._peak_rate_weights, first.q, self._q_max)
        pose_only = np.where(np.arange(NUM_STEP_LIMITS) == STEP_LIMIT_NULL_SPACE, 0.0, unscaled)  # E_u: nothing
        budget = min(PEAK_RATE_CORRECTION_ITERATIONS, self.max_iterations - first.iterations)  # 0: evaluated
        result = self._run(P_target, np.clip(q_first + step, -self._q_max, self._q_max),
                           self._correction_records[budget], pose_only)
        iterations = first.iterations + result.iterations
        if first.converged and not result.converged:  # a large step's second-order error: keep LM's
            result, coefficient = first, 0.0
        q, step_scale = scale_to_step_limits(q_first, result.q, step_limits[:NUM_JOINTS])
        if step_scale < 1.0:
            result = self._run(P_target, q, self._correction_records[0], unscaled)
        result.iterations, result.step_limited, result.step_scale = iterations, step_scale < 1.0, step_scale
        result.null_space_limited, result.null_space_motion = first.null_space_limited, first.null_space_motion
        result.redundancy_step = coefficient * step_scale
        return result

    def _run(self, P_target, q_start, settings, step_limits) -> IKResult:
        """The kernel on validated, fresh arrays, and its result."""
        q = np.empty(NUM_JOINTS)
        info = np.empty(NUM_INFO)
        iterations = lm_solve(
            q_start, P_target, *self.params.kernel_arrays, self._q_max, settings,
            step_limits, q, info,
        )
        if iterations < 0:
            # The kernel refused non-finite input or step limits; let the validators say
            # which.
            validate_pose_vector(P_target, "target_pose_vector")
            validate_joint_vector(q_start, "q_start")
            self._make_step_limits(
                step_limits[:NUM_JOINTS], step_limits[STEP_LIMIT_NULL_SPACE]
            )
            raise AssertionError("lm_solve refused input that the validators accept")
        # One conversion to Python floats (indexing a numpy array per field is slower).
        values = info.tolist()
        position_error = values[INFO_POSITION_ERROR]
        orientation_error = values[INFO_ORIENTATION_ERROR]
        step_scale = values[INFO_STEP_SCALE]
        return IKResult(
            q,
            iterations,
            values[INFO_RESIDUAL],
            position_error,
            orientation_error,
            position_error <= self.position_tolerance
            and orientation_error <= self.orientation_tolerance,
            values[INFO_LIMIT_COST],
            step_scale < 1.0,
            step_scale,
            values[INFO_NULL_SPACE_LIMITED] != 0.0,
            values[INFO_NULL_SPACE_MOTION],
        )

    def settle_null_space(
        self,
        target_pose_vector,
        q_start,
        max_calls: int = 2000,
        *,
        tolerance: float = 1e-6,
        max_joint_step=None,
        null_space_step_limit=math.inf,
    ) -> NullSpaceSettling:
        """Walks from ``q_start`` to the minimum of eq. 5.71 on the target's self-motion
        manifold (where E_u is optimal for the pose), by repeated calls at the constant
        target: for use *before* a loop that runs with ``null_space_step_limit``, so that
        the loop starts where the joint-limit cost has nothing left to drive.

        Each call is :meth:`solve` with ``max_joint_step`` and ``null_space_step_limit``
        as given here (default: no joint step limit, null-space motion unlimited) but
        without the stop tolerances, so that a call iterates even when the pose is
        already reached (the E_u gradient is what is left). With ``max_joint_step`` =
        Vel% v_max T, ``path`` is a 10 ms command stream the modules can follow.

        Stops when a call moves no joint by more than ``tolerance`` [rad] (settled) or
        after ``max_calls`` calls.
        """
        P_target = np.array(target_pose_vector, dtype=float)
        q = np.array(q_start, dtype=float)
        validate_pose_vector(P_target, "target_pose_vector")
        validate_joint_vector(q, "q_start")
        if int(max_calls) != max_calls or max_calls < 1:
            raise ValueError(f"max_calls must be a positive integer, got {max_calls}")
        if not (math.isfinite(tolerance) and tolerance > 0.0):
            raise ValueError(f"tolerance must be positive and finite, got {tolerance}")
        step_limits = self._step_limits.copy()
        given = self._make_step_limits(max_joint_step, null_space_step_limit)
        if max_joint_step is not None:
            step_limits[:NUM_JOINTS] = given[:NUM_JOINTS]
        step_limits[STEP_LIMIT_NULL_SPACE] = given[STEP_LIMIT_NULL_SPACE]
        settings = self._settings._replace(
            stop_position_tolerance=0.0, stop_orientation_tolerance=0.0).as_record()
        q = np.clip(q, -self._q_max, self._q_max)
        path = [q.copy()]
        settled = False
        result = None
        for _ in range(int(max_calls)):
            result = self._run(P_target, q.copy(), settings, step_limits)
            moved = float(np.max(np.abs(result.q - q)))
            q = result.q
            path.append(q.copy())
            if moved <= tolerance:
                settled = True
                break
        return NullSpaceSettling(
            result=result, calls=len(path) - 1, settled=settled, path=np.array(path)
        )


__all__ = [
    "IKResult",
    "LevenbergMarquardtIK",
    "NullSpaceSettling",
    "ORIENTATION_ERRORS",
    "SUGGESTED_NULL_SPACE_STEP_LIMIT",
]
