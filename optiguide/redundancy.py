"""The arm's redundancy spent on speed (issue 14): of all joint steps that make the same
EE motion, the one whose busiest joint is least busy relative to its own limit.

The amtec r7 has seven joints for a six-dimensional pose, so a pose step dx is made by
dq = J^+ dx + lambda n for any lambda, n the unit vector spanning the null space of the
6x7 Jacobian J. The seed's IK (Levenberg-Marquardt, damped least squares) takes lambda = 0
up to its joint-limit cost: the step of least sum of squares. The modules, however, limit
each joint on its own (|dq_i/dt| <= Vel% v_max,i, |d2q_i/dt2| <= Acc% a_max,i), so how
fast the EE can move along a path is set by the joint that binds, min_i v_max,i / |dq_i/ds|.
The step that maximises that is the weighted minimum infinity norm

    lambda* = argmin_lambda  max_i w_i |dq_i + lambda n_i|,   w_i = 1 / v_max,i,

a convex piecewise-linear function of one variable: its minimum lies where two of the 14
lines +-w_i (dq_i + lambda n_i) cross, or where one of them is zero, so it is found
exactly by evaluating those candidates (no iteration, no tolerance).

For the modules of ``optiguide.powercube.limits`` a_max,i / v_max,i is 2 for every joint,
so the same lambda also minimises the busiest joint's share of its acceleration limit:
along the slide of ``diagrams/fast_short.yaml`` (the set pose moving along base y) the
arm's acceleration limit at B rises from 0.89 to 1.16 m/s^2 (1.38 without the taper
below) and its minimum over B...A from 0.89 to 1.13 m/s^2 (at A, where the two
resolutions agree), its speed limit's minimum from 443 to 567 mm/s
(``optiguide.tracking_limits``). At C (fast_long's start) it does not rise at all:
joint 4, the elbow, binds there (with joint 1 close behind), and the elbow's angle is
set by the distance from the shoulder to the wrist, the same in every posture of the
self-motion (n_4 = 0); the function then has a flat bottom, and a tie is broken towards
lambda = 0, the least-squares step, which keeps the resolution continuous along the
path.

Spent without regard to the joint limits, the null-space motion integrates along a path:
on fast_long's -270...230 mm it drives q3 from -127 deg past its 160 deg stop, and in a
closed-loop run the return to C put q6 on its stop and the EE 63 mm off its target. So
the null-space share is tapered: it may not move a joint towards its limit once
|q_i| > 0.8 q_max,i, and only a falling fraction of it from 0.8 to 0.9 q_max,i
(**decision**: where the seed's joint-limit cost 0.1 (q_i / q_max,i)^20 of Table 5.3
starts to rise steeply, 1.2e-3 at 0.8, 1.2e-2 at 0.9). The taper bounds only the
null-space share: the task's own least-squares motion, and the joint-limit cost's walk
in the IK, go on as before. Integrated alone over fast_long's path and back, the
resolution took no joint beyond 0.90 of its limit but q6, which starts there at 0.96
(the converged posture at C, with either resolution), and returned within 0.35 deg;
the loop's IK from that posture comes back within 3.5 deg (least squares: 2.4 deg), and
over repeated trips the posture settles away from the limits (tests/test_redundancy.py).

The step's own null-space component (the joint-limit cost's share in the IK, at most
1e-4 rad per call at the default rate limit) is kept, not re-optimised, so the result is
the least peak rate for the step's range-space part plus that share; with an unbounded
rate (``null_space_rate_limit: .inf``) the sum can peak above the step it was given.
At a singular Jacobian (rank 5) the null direction is one of two and may switch between
nearby postures; the fast_* paths do not come near one.

Pure numpy (the reference); the IK applies it to each call's step through the compiled
kernel of :mod:`optiguide.redundancy_kernels` (``LevenbergMarquardtIK(redundancy=
"minimum_peak_rate")``), and ``optiguide.tracking_limits`` reads the limits it gives.
"""

from __future__ import annotations

import math

import numpy as np

from optiguide.kinematics import NUM_JOINTS
from optiguide.redundancy_kernels import minimum_peak_rate_step_into

REDUNDANCY_RESOLUTIONS = ("least_squares", "minimum_peak_rate")

# The taper of the null-space share towards a joint limit, as fractions of q_max (above).
TAPER_START = 0.8
TAPER_END = 0.9
# Null-space shares below this fraction of the largest move no joint (rounding).
TAPER_IGNORED = 1e-9

# Pose-only LM steps the IK takes after the minimum-peak-rate motion, null to first order:
# its second-order pose error (tens of um at 4 mm per 10 ms, 400 mm/s) needs one or two.
PEAK_RATE_CORRECTION_ITERATIONS = 2

_PAIRS = np.triu_indices(NUM_JOINTS, 1)


def null_space_direction(J) -> np.ndarray:
    """The unit vector spanning the null space of a 6 x 7 Jacobian of rank 6 (the right
    singular vector of its smallest singular value; its sign is arbitrary). At a
    singularity (rank 5) it is one of the two null directions."""
    J = np.asarray(J, dtype=float)
    if J.ndim != 2 or J.shape[0] + 1 != J.shape[1]:
        raise ValueError(f"null_space_direction needs an m x (m + 1) Jacobian, got shape {J.shape}")
    return np.linalg.svd(J)[2][-1]


def peak_rate(step, weights) -> float:
    """max_i w_i |step_i|: the busiest joint's share of its limit (w_i = 1 / limit_i)."""
    return float(np.max(np.abs(np.asarray(weights, dtype=float) * np.asarray(step, dtype=float))))


def minimum_peak_rate_coefficient(step, direction, weights) -> float:
    """lambda minimising max_i w_i |step_i + lambda direction_i| (module docstring),
    exactly; where the minimum is a flat interval, the point of it nearest 0."""
    a = np.asarray(weights, dtype=float) * np.asarray(step, dtype=float)
    b = np.asarray(weights, dtype=float) * np.asarray(direction, dtype=float)
    i, j = _PAIRS
    with np.errstate(divide="ignore", invalid="ignore"):
        candidates = np.concatenate((
            [0.0],
            -a / b,                              # one line through zero
            (a[j] - a[i]) / (b[i] - b[j]),       # w_i(..) = w_j(..)
            -(a[i] + a[j]) / (b[i] + b[j]),      # w_i(..) = -w_j(..)
        ))
    candidates = candidates[np.isfinite(candidates)]
    values = np.max(np.abs(a[None, :] + candidates[:, None] * b[None, :]), axis=1)
    best = values.min()
    optimal = candidates[values <= best * (1.0 + 1e-12) + 1e-300]
    return float(np.clip(0.0, optimal.min(), optimal.max()))


def joint_limit_taper(q, q_max, null_step) -> float:
    """The factor (0..1) by which ``null_step`` is shortened so that it moves no joint
    towards its limit beyond |q_i| = TAPER_START q_max,i (falling linearly to 0 at
    TAPER_END); joints it moves away from their limits do not count, nor joints it does
    not move (|share| below 1e-9 of its largest: the elbow's n_4 is 0 but for rounding,
    whose sign must not decide)."""
    q, q_max, null_step = (np.asarray(x, dtype=float) for x in (q, q_max, null_step))
    towards = np.sign(q) * null_step > TAPER_IGNORED * np.max(np.abs(null_step))
    if not np.any(towards):
        return 1.0
    ratio = np.abs(q[towards]) / q_max[towards]
    shortened = np.clip((ratio - TAPER_START) / (TAPER_END - TAPER_START), 0.0, 1.0)
    return float(1.0 - shortened.max())


def minimum_peak_rate_step(step, J, weights, q, q_max) -> tuple[np.ndarray, float]:
    """``step`` with its redundancy resolved for the least peak rate: (the new step, the
    coefficient applied along the unit null direction [rad]).

    The step's own null-space component (what the IK's joint-limit cost added) is kept;
    its range-space part gets the null-space share of least peak rate
    (:func:`minimum_peak_rate_coefficient`), tapered near the joint limits at q
    (:func:`joint_limit_taper`). The EE motion is unchanged to first order: only a
    multiple of the null direction of J is added."""
    step = np.asarray(step, dtype=float)
    direction = null_space_direction(J)
    range_part = step - (direction @ step) * direction
    coefficient = minimum_peak_rate_coefficient(range_part, direction, weights)
    coefficient *= joint_limit_taper(q, q_max, coefficient * direction)
    return step + coefficient * direction, coefficient


def compiled_minimum_peak_rate_step(step, J, weights, q, q_max) -> tuple[np.ndarray, float]:
    """:func:`minimum_peak_rate_step` by the compiled kernel the IK runs every call
    (:mod:`optiguide.redundancy_kernels`; the same result, to rounding, at a fraction of
    the cost). Its arguments must be fresh, writable float64 arrays."""
    out = np.empty(len(step))
    coefficient = minimum_peak_rate_step_into(step, J, weights, q, q_max, TAPER_START, TAPER_END, TAPER_IGNORED, out)
    return out, coefficient


def validate_redundancy(redundancy: str, peak_rate_weights) -> np.ndarray | None:
    """The IK's redundancy settings checked: the weights as an array (None for
    ``"least_squares"``, which takes none). Raises ValueError naming what is wrong."""
    if redundancy not in REDUNDANCY_RESOLUTIONS:
        raise ValueError(f"redundancy must be one of {REDUNDANCY_RESOLUTIONS}, got {redundancy!r}")
    if redundancy == "least_squares":
        if peak_rate_weights is not None:
            raise ValueError("peak_rate_weights only apply with redundancy='minimum_peak_rate'")
        return None
    if peak_rate_weights is None:
        raise ValueError("redundancy='minimum_peak_rate' needs peak_rate_weights (1 / v_max per joint)")
    weights = np.array(peak_rate_weights, dtype=float)
    if weights.shape != (NUM_JOINTS,) or not np.all(np.isfinite(weights)) or np.any(weights <= 0.0):
        raise ValueError(f"peak_rate_weights must be {NUM_JOINTS} positive finite numbers, got {peak_rate_weights}")
    return weights


def scale_to_step_limits(q_start, q, limits) -> tuple[np.ndarray, float]:
    """(q_start + c (q - q_start), c) with the one common factor c <= 1 that keeps every
    |q_i - q_start_i| within ``limits`` (the IK's ``max_joint_step``, as its kernel scales
    a step: the direction kept, and no joint an ulp past its limit)."""
    q_start, q, limits = (np.asarray(x, dtype=float) for x in (q_start, q, limits))
    ratio = float(np.max(np.abs(q - q_start) / limits))
    if not ratio > 1.0:
        return q.copy(), 1.0
    scale = 1.0 / ratio
    scaled = q_start + scale * (q - q_start)
    over = np.abs(scaled - q_start) > limits
    while np.any(over):
        scaled[over] = np.nextafter(scaled[over], q_start[over])
        over = np.abs(scaled - q_start) > limits
    return scaled, scale


def joint_rates(J, twist, redundancy: str, weights=None, q=None, q_max=None, both_directions: bool = True
                ) -> np.ndarray:
    """dq/ds: the joint motion per unit of an EE motion ``twist`` (6-vector, J's rows) as
    the IK resolves a small step of it: ``"least_squares"`` the minimum-norm step J^+ twist
    (what the LM step tends to for a small step, whatever its row weights), or
    ``"minimum_peak_rate"`` that step resolved by :func:`minimum_peak_rate_step` at q
    (``weights``, ``q``, ``q_max`` needed). Near a joint limit the taper makes the latter
    depend on the motion's sign; the larger |dq_i/ds| of +twist and -twist is returned
    per joint (with its sign for +twist), so that a limit read from it holds both ways;
    ``both_directions=False``: the step for +twist alone (a motion of the arm, which that
    per-joint mixture of two steps is not)."""
    J = np.asarray(J, dtype=float)
    rates = np.linalg.pinv(J) @ np.asarray(twist, dtype=float)
    if redundancy == "least_squares":
        return rates
    if redundancy != "minimum_peak_rate":
        raise ValueError(f"redundancy must be one of {REDUNDANCY_RESOLUTIONS}, got {redundancy!r}")
    # The step the IK takes (its compiled kernel), for either direction of motion.
    J, weights, q, q_max = (np.array(x, dtype=float) for x in (J, weights, q, q_max))
    forward = compiled_minimum_peak_rate_step(rates, J, weights, q, q_max)[0]
    if not both_directions:
        return forward
    backward = -compiled_minimum_peak_rate_step(-rates, J, weights, q, q_max)[0]
    return np.where(np.abs(backward) > np.abs(forward), np.copysign(np.abs(backward), forward), forward)


def null_space_budget_with_target_step(step_limit: float, target_step, full_budget_step: float) -> float:
    """The null-space budget of one call, scaled with how far the target moved since the
    previous call (docs/loop_stability.md §6.1): ``step_limit`` [rad per call] times
    min(1, d / ``full_budget_step``), d the largest component of ``target_step`` (x, y,
    z [m], alpha, beta, gamma [rad], angles wrapped) in mm and deg, the seed's units of
    the IK's residual (1 mm counts as 1 deg). ``full_budget_step`` [mm or deg per call]
    > 0. A target that did not move gets 0 (also with ``step_limit`` inf).

    Why: spent in full by every call that iterates, a fixed budget is a burst of the
    same size with every correction, however small; in the visual loop that is a relay,
    and the loop at rest limit-cycles with an amplitude that follows the budget. Scaled
    with the target's motion, the bursts shrink as the loop settles (and vanish at rest),
    while a moving target gets the whole budget."""
    step = np.asarray(target_step, dtype=float)
    if step.shape != (6,) or not np.all(np.isfinite(step)):
        raise ValueError(f"target_step must be 6 finite values, got {target_step!r}")
    if not (math.isfinite(full_budget_step) and full_budget_step > 0.0):
        raise ValueError(f"full_budget_step must be positive and finite, got {full_budget_step}")
    if not (step_limit >= 0.0):
        raise ValueError(f"step_limit must be >= 0 (inf = unlimited), got {step_limit}")
    moved = max(float(np.max(np.abs(step[:3]))) * 1e3, math.degrees(float(np.max(np.abs(step[3:])))))
    fraction = min(1.0, moved / full_budget_step)
    return 0.0 if fraction == 0.0 else step_limit * fraction


__all__ = [
    "PEAK_RATE_CORRECTION_ITERATIONS",
    "REDUNDANCY_RESOLUTIONS",
    "TAPER_END",
    "TAPER_IGNORED",
    "TAPER_START",
    "compiled_minimum_peak_rate_step",
    "joint_limit_taper",
    "joint_rates",
    "minimum_peak_rate_coefficient",
    "minimum_peak_rate_step",
    "null_space_budget_with_target_step",
    "null_space_direction",
    "peak_rate",
    "scale_to_step_limits",
    "validate_redundancy",
]
