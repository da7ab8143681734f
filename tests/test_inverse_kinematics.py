"""Levenberg-Marquardt inverse kinematics (seed ch. 5.2.3-5.2.4)."""

import math

import numpy as np
import pytest

from optiguide.inverse_kinematics import SUGGESTED_NULL_SPACE_STEP_LIMIT, LevenbergMarquardtIK
from optiguide.inverse_kinematics_kernels import LMSettings
from optiguide.kinematics import AMTEC_R7, forward_kinematics, geometric_jacobian, pose_vector
from optiguide.powercube.limits import MAX_VELOCITY
from optiguide.reference import Q_REF, triangle_trajectory

LIMITS = AMTEC_R7.joint_limits_array
# What the controller passes as max_joint_step: Vel% = 25 % of v_max over one 10 ms cycle.
STEP_25_PERCENT = 0.25 * np.array(MAX_VELOCITY) * 0.01


def _assert_within_limits(q, what):
    assert np.all(np.abs(q) <= LIMITS), f"{what}: q = {np.degrees(q)} deg is outside the limits"


def _reached(result, target) -> bool:
    """Whether the IK reports convergence; if it does, FK of its joints must be at the
    target's position within 10 um."""
    if not result.converged:
        return False
    reached = pose_vector(forward_kinematics(result.q))
    assert np.linalg.norm(reached[:3] - target[:3]) <= 1e-5
    return True


def test_round_trip_from_nearby_start():
    """IK -> FK: a target made by FK from q_true is reached from a start 3 deg away."""
    rng = np.random.default_rng(10)
    ik = LevenbergMarquardtIK()
    converged = 0
    trials = 200
    for _ in range(trials):
        q_true = rng.uniform(-0.8 * LIMITS, 0.8 * LIMITS)
        q_start = q_true + np.radians(rng.uniform(-3.0, 3.0, 7))
        target = pose_vector(forward_kinematics(q_true))
        result = ik.solve(target, q_start)
        _assert_within_limits(result.q, "round trip")
        converged += _reached(result, target)
    # Random configurations include singular and near-limit ones; nearly all converge.
    assert converged >= 0.95 * trials, f"only {converged}/{trials} round trips converged"


def test_settings_reach_the_kernel_by_name():
    """The constructor's arguments become LMSettings fields, and the kernel's record has
    the same fields and values (a field read in the wrong slot would show here)."""
    ik = LevenbergMarquardtIK(max_iterations=7, orientation_error="rotation_vector",
                              joint_limit_exponent=10, position_tolerance=2e-5)
    settings = ik.settings
    assert (settings.max_iterations, settings.use_euler, settings.use_limit_cost,
            settings.limit_exponent, settings.position_tolerance) == (7, False, True, 10, 2e-5)
    record = settings.as_record()
    assert record.dtype.names == LMSettings._fields
    assert [record[0][name] for name in LMSettings._fields] == list(settings)
    # An unreachable target spends the whole budget of linear solves.
    far = pose_vector(forward_kinematics(Q_REF))
    far[0] += 5.0
    assert ik.solve(far, Q_REF).iterations == 7, "max_iterations does not reach the kernel"


def test_triangle_trajectory_fig_5_13():
    """The planar triangle of Fig. 5.13 (quintic legs, 10 ms steps): every step reaches
    its target within the seed's 10 iterations."""
    targets = triangle_trajectory(step=0.01)
    ik = LevenbergMarquardtIK(max_iterations=10)
    q = Q_REF.copy()
    worst_position = worst_orientation = 0.0
    for k, target in enumerate(targets):
        result = ik.solve(target, q)
        assert result.converged, (
            f"step {k}: not reached in {result.iterations} iterations "
            f"({result.position_error * 1e3:.4f} mm, {math.degrees(result.orientation_error):.5f} deg)"
        )
        assert result.iterations <= 10
        _assert_within_limits(result.q, f"triangle step {k}")
        # FK of the returned joints, independently of what the solver reports.
        reached = pose_vector(forward_kinematics(result.q))
        worst_position = max(worst_position, float(np.linalg.norm(reached[:3] - target[:3])))
        worst_orientation = max(worst_orientation, result.orientation_error)
        q = result.q
    assert worst_position <= 1e-5 and worst_orientation <= 1e-4
    assert len(targets) > 500, "the triangle is a real trajectory, not a handful of points"


def test_sinusoids_through_the_singular_zero_configuration_fig_5_15():
    """Fig. 5.15: sinusoidal joint paths through q = 0 (the stretched-up arm, where axes
    1, 3, 5, 7 line up) turned into EE poses and back through the IK: no jumps, and the
    EE stays on its path.

    Measured (and not asserted): the IK's joints 1, 3, 5 and 7 depart from the sinusoids
    as the arm straightens (up to 86 deg on q5), because at q = 0 only a combination of
    those axes is observable; the seed reports the same effect ("the singular point was
    bypassed"), though its figure suggests a smaller one. Only 3 cycles right after the
    singular point miss the 1e-5 m tolerance, by at most 0.5e-5 m.
    """
    amplitude = np.radians([40.0, 30.0, 40.0, 35.0, 40.0, 30.0, 40.0])
    period = 4.0
    times = np.arange(0.0, period / 2 + 1e-9, 0.01) - period / 4  # crosses 0 at t = 0
    q_desired = amplitude * np.sin(2 * math.pi * times[:, None] / period)
    assert np.abs(q_desired).min(axis=1).min() == pytest.approx(0.0, abs=1e-12)
    ik = LevenbergMarquardtIK()
    q = q_desired[0].copy()
    q_ik, position_errors, missed = [], [], []
    for t, q_target in zip(times, q_desired):
        result = ik.solve(pose_vector(forward_kinematics(q_target)), q)
        q = result.q
        q_ik.append(q)
        position_errors.append(result.position_error)
        if not result.converged:
            missed.append(t)
    q_ik = np.array(q_ik)
    largest_step = np.abs(np.diff(q_ik, axis=0)).max()
    largest_desired_step = np.abs(np.diff(q_desired, axis=0)).max()
    assert largest_step <= 2.5 * largest_desired_step, (
        f"IK joint path jumps by {math.degrees(largest_step):.3f} deg in one 10 ms step; "
        f"the desired path moves at most {math.degrees(largest_desired_step):.3f} deg"
    )
    assert len(missed) <= 3 and all(abs(t) <= 0.1 for t in missed), (
        f"cycles that missed the tolerance: t = {missed} s (singular point at t = 0)"
    )
    assert max(position_errors) <= 2e-5, "the EE follows its path through the singularity"


def test_joint_limit_cost_turns_theta1_back_fig_5_17():
    """Fig. 5.17: a Cartesian path whose natural solution drives theta_1 from 110 deg to
    190 deg (a rotation of the whole arm about the base axis). Without the cost the
    solver runs into the 160 deg stop; with it, theta_1 turns back inside the limit
    while the EE stays on the path, using the arm's redundancy."""
    q_start = np.radians([110.0, 45.0, 0.0, 60.0, 0.0, 30.0, 0.0])
    s = np.linspace(0.0, 1.0, 801)
    s = 10 * s**3 - 15 * s**4 + 6 * s**5
    natural = np.repeat(q_start[None], len(s), axis=0)
    natural[:, 0] += np.radians(80.0) * s
    assert math.degrees(natural[:, 0].max()) == pytest.approx(190.0)
    targets = [pose_vector(forward_kinematics(q)) for q in natural]

    def track(ik):
        q = q_start.copy()
        theta1, converged = [], 0
        for target in targets:
            result = ik.solve(target, q)
            q = result.q
            _assert_within_limits(q, "theta_1 path")
            theta1.append(q[0])
            converged += result.converged
        return np.degrees(theta1), converged

    theta1_without, _ = track(LevenbergMarquardtIK(joint_limit_cost=False))
    theta1_with, converged_with = track(LevenbergMarquardtIK(joint_limit_cost=True))
    assert theta1_without.max() == pytest.approx(160.0), "without E_u theta_1 hits the stop"
    assert theta1_with.max() < 150.0, f"with E_u theta_1 peaks at {theta1_with.max():.2f} deg"
    assert theta1_with[-1] < theta1_with.max() - 2.0, "theta_1 turns back, it does not park"
    assert converged_with == len(targets), "the EE reaches every target of the path"


def test_unreachable_target_is_flagged_best_effort():
    ik = LevenbergMarquardtIK()
    target = np.array([2.0, 0.0, 0.3, 0.0, 0.0, 0.0])  # 2 m away: out of reach
    result = ik.solve(target, Q_REF)
    assert not result.converged
    assert result.iterations == ik.max_iterations
    _assert_within_limits(result.q, "unreachable target")
    start_error = np.linalg.norm(forward_kinematics(Q_REF)[:3, 3] - target[:3])
    assert result.position_error < start_error, "best effort moves toward the target"


def test_never_outside_joint_limits():
    rng = np.random.default_rng(11)
    ik = LevenbergMarquardtIK()
    for _ in range(200):
        target = np.concatenate([rng.uniform(-1.2, 1.2, 3), rng.uniform(-math.pi, math.pi, 3)])
        q_start = rng.uniform(-1.3 * LIMITS, 1.3 * LIMITS)  # starts outside are clamped
        result = ik.solve(target, q_start)
        _assert_within_limits(result.q, f"target {target}")


def test_rotation_vector_error_works_at_beta_90():
    """Where the Euler form is singular (beta = 90 deg, eq. 5.66 divides by cos(beta)),
    the rotation-vector error still converges within the 10-iteration budget."""
    q_near = np.radians([62.4, 31.5, 3.9, -42.6, 17.5, -44.3, 21.3])  # beta ~ 88.7 deg
    target = pose_vector(forward_kinematics(q_near))
    target[4] = math.pi / 2
    polish = LevenbergMarquardtIK(orientation_error="rotation_vector", max_iterations=100)
    solution = polish.solve(target, q_near)
    assert solution.converged, "a beta = 90 deg pose next to q_near is reachable"
    q_start = solution.q + np.radians([2.0, -2.0, 2.0, -2.0, 2.0, -2.0, 2.0])
    by_rotation_vector = LevenbergMarquardtIK(orientation_error="rotation_vector").solve(
        target, q_start
    )
    by_euler = LevenbergMarquardtIK(orientation_error="euler").solve(target, q_start)
    assert by_rotation_vector.converged and by_rotation_vector.iterations <= 10
    assert by_rotation_vector.orientation_error <= by_euler.orientation_error


def test_euler_target_written_with_beta_beyond_90_degrees():
    """(alpha + pi, pi - beta, gamma + pi) is the same rotation as (alpha, beta, gamma);
    the Euler residual must not depend on how the target was written."""
    q_true = np.radians([10.0, 40.0, 10.0, 60.0, 10.0, 30.0, 10.0])
    target = pose_vector(forward_kinematics(q_true))
    alpha, beta, gamma = target[3:]
    rewritten = np.concatenate([target[:3], [alpha + math.pi, math.pi - beta, gamma + math.pi]])
    q_start = q_true + np.radians(2.0)
    for P in (target, rewritten):
        result = LevenbergMarquardtIK().solve(P, q_start)
        assert result.converged, f"target written as {np.degrees(P[3:])} deg not reached"


def test_reported_joint_limit_cost_is_table_5_3():
    result = LevenbergMarquardtIK().solve(pose_vector(forward_kinematics(Q_REF)), Q_REF)
    expected = np.sum(0.1 * (Q_REF / LIMITS) ** 20)
    assert result.joint_limit_cost == pytest.approx(expected, rel=1e-12)


def test_stops_early_where_the_joint_limit_cost_holds_the_pose_error_off():
    """Near a limit the minimum of eq. 5.71 is not at zero pose error; once the target is
    reached (converged) and the error stops halving, the solver stops instead of spending
    its whole budget; far from the limits it iterates down to the stop tolerance."""
    near_limit = np.radians([-29.6, 58.8, -111.6, 69.1, -36.3, -92.0, 30.5])  # q6 near -95
    target = pose_vector(forward_kinematics(near_limit))
    target[1] += 0.002
    result = LevenbergMarquardtIK(max_iterations=50).solve(target, near_limit)
    assert result.converged and result.iterations < 10, result
    assert result.orientation_error > 1e-6, "the bias exists (else this test shows nothing)"
    free = LevenbergMarquardtIK(max_iterations=50, joint_limit_cost=False).solve(target, near_limit)
    assert free.position_error <= 1e-7 and free.orientation_error <= 1e-6


def test_iteration_budget_is_respected():
    target = pose_vector(forward_kinematics(np.radians([10, 40, 10, 60, 10, 30, 10])))
    for budget in (1, 3):
        result = LevenbergMarquardtIK(max_iterations=budget).solve(target, Q_REF)
        assert result.iterations <= budget


def test_warm_start_at_the_solution_needs_no_iteration():
    target = pose_vector(forward_kinematics(Q_REF))
    result = LevenbergMarquardtIK().solve(target, Q_REF)
    assert result.iterations == 0 and result.converged
    np.testing.assert_array_equal(result.q, Q_REF)


@pytest.mark.parametrize(
    "target, q_start, message",
    [
        (np.zeros(5), Q_REF, r"target_pose_vector must have shape \(6,\)"),
        (np.array([0.4, 0, 0.3, 0, np.nan, 0]), Q_REF, "target_pose_vector must be finite"),
        (np.array([0.4, 0, np.inf, 0, 0, 0]), Q_REF, "target_pose_vector must be finite"),
        (np.array([0.4, 0, 0.3, 0, 0, 0]), np.zeros(6), r"q_start must have shape \(7,\)"),
        (np.array([0.4, 0, 0.3, 0, 0, 0]), np.full(7, np.nan), "q_start must be finite"),
    ],
)
def test_bad_input_raises_value_error(target, q_start, message):
    with pytest.raises(ValueError, match=message):
        LevenbergMarquardtIK().solve(target, q_start)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(max_iterations=0), "max_iterations"),
        (dict(max_iterations=2.5), "max_iterations"),
        (dict(orientation_error="quaternion"), "orientation_error"),
        (dict(joint_limit_exponent=5), "joint_limit_exponent"),
        (dict(lambda_initial=-1.0), "lambda_initial"),
        (dict(lambda_factor=1.0), "lambda_factor"),
        (dict(position_tolerance=math.nan), "position_tolerance"),
        (dict(params="amtec"), "params"),
    ],
)
def test_bad_settings_raise_value_error(kwargs, message):
    with pytest.raises(ValueError, match=message):
        LevenbergMarquardtIK(**kwargs)


def _null_direction(q):
    """Unit vector of the 1-D null space of the 6x7 Jacobian at q."""
    return np.linalg.svd(geometric_jacobian(q))[2][-1]


def _resting_targets(count, seed=0):
    """The IK target of an object at rest in front of the camera: FK(Q_REF) moved 1 mm,
    plus 0.05 mm of noise per cycle (the visual loop's corrections)."""
    rng = np.random.default_rng(seed)
    P = pose_vector(forward_kinematics(Q_REF))
    P[1] += 1e-3
    targets = np.repeat(P[None], count, axis=0)
    targets[:, :3] += rng.normal(0.0, 0.05e-3, (count, 3))
    return targets


def test_max_joint_step_bounds_every_call_with_one_common_factor():
    """A far target, tracked call by call with max_joint_step: no call moves a joint by
    more than its limit, and every step is the unlimited step from the same start scaled
    by one common factor (per-joint clipping would turn the direction)."""
    ik = LevenbergMarquardtIK()
    q_goal = Q_REF + np.radians([20.0, -15.0, 25.0, -20.0, 30.0, 10.0, -25.0])
    target = pose_vector(forward_kinematics(q_goal))
    q = Q_REF.copy()
    limited = 0
    for call in range(400):
        result = ik.solve(target, q, max_joint_step=STEP_25_PERCENT)
        free = ik.solve(target, q)
        step, free_step = result.q - q, free.q - q
        assert np.all(np.abs(step) <= STEP_25_PERCENT), f"call {call}: {np.degrees(step)} deg"
        _assert_within_limits(result.q, f"call {call}")
        if result.step_limited:
            limited += 1
            assert result.step_scale < 1.0
            np.testing.assert_allclose(step, result.step_scale * free_step, rtol=0, atol=1e-13)
            # The binding joint uses its whole allowance.
            assert np.max(np.abs(step) / STEP_25_PERCENT) == pytest.approx(1.0, abs=1e-12)
        else:
            assert result.step_scale == 1.0
            np.testing.assert_array_equal(result.q, free.q)
        # The reported errors and `converged` are those of the returned q.
        reached = forward_kinematics(result.q)
        assert result.position_error == pytest.approx(
            float(np.linalg.norm(reached[:3, 3] - target[:3])), rel=1e-9, abs=1e-15
        )
        q = result.q
        if result.converged and not result.step_limited:
            break
    assert limited >= 20, f"only {limited} calls were limited: the test shows nothing"
    assert result.converged, "the far target is reached in the end"
    reached = pose_vector(forward_kinematics(result.q))
    assert np.linalg.norm(reached[:3] - target[:3]) <= 1e-5


def test_max_joint_step_changes_nothing_within_the_limits():
    """Targets whose solution lies within the step limits: the result is bit-identical
    to the unlimited solver's (the resting scenario, and random nearby round trips with
    a generous limit)."""
    ik = LevenbergMarquardtIK()
    q = Q_REF.copy()
    for target in _resting_targets(100):
        free = ik.solve(target, q)
        assert np.all(np.abs(free.q - q) < STEP_25_PERCENT), "premise: the step is within"
        limited = ik.solve(target, q, max_joint_step=STEP_25_PERCENT)
        assert not limited.step_limited and limited.step_scale == 1.0
        np.testing.assert_array_equal(limited.q, free.q)
        for field in ("iterations", "residual", "position_error", "orientation_error",
                      "converged", "joint_limit_cost"):
            assert getattr(limited, field) == getattr(free, field), field
        q = free.q
    rng = np.random.default_rng(12)
    for _ in range(50):
        q_true = rng.uniform(-0.8 * LIMITS, 0.8 * LIMITS)
        q_start = q_true + np.radians(rng.uniform(-3.0, 3.0, 7))
        target = pose_vector(forward_kinematics(q_true))
        free = ik.solve(target, q_start)
        limited = ik.solve(target, q_start, max_joint_step=np.full(7, 0.5))
        np.testing.assert_array_equal(limited.q, free.q)
        assert not limited.step_limited


def test_null_space_step_limit_bounds_the_drift_and_the_pose_converges():
    """The measured problem: at rest (Q_REF, target constant but for mm-level noise) the
    joint-limit cost walks the arm along its self-motion manifold, q3 and q5 by degrees
    per second. With null_space_step_limit the motion along the null space per call stays
    within the limit, while every call still reaches the pose."""
    limit = SUGGESTED_NULL_SPACE_STEP_LIMIT
    targets = _resting_targets(200)

    def track(**options):
        ik = LevenbergMarquardtIK()
        q = Q_REF.copy()
        null_steps, results = [], []
        for target in targets:
            result = ik.solve(target, q, **options)
            null_steps.append(abs(_null_direction(q) @ (result.q - q)))
            results.append(result)
            q = result.q
        return np.array(null_steps), results, q

    free_steps, _, q_free = track()
    steps, results, q_end = track(null_space_step_limit=limit)
    # Without the limit the drift is large (else this test shows nothing).
    assert free_steps.max() > 20 * limit
    assert np.degrees(np.abs(q_free - Q_REF)).max() > 10.0
    for k, result in enumerate(results):
        assert result.null_space_motion <= limit * (1 + 1e-12), k
        assert result.converged, f"call {k}: pose not reached ({result.position_error} m)"
    # sum of max-abs parts <= limit bounds the 2-norm of E_u's motion by sqrt(7) limit;
    # the pose-only step moves along the null space only to second order.
    assert steps.max() <= math.sqrt(7) * limit + 1e-6, np.degrees(steps.max())
    assert np.abs(q_end - Q_REF).max() <= 200 * limit + 0.005
    assert any(r.null_space_limited for r in results)
    # A constant target: the pose converges, and the drift stops.
    ik = LevenbergMarquardtIK()
    target = targets[0].copy()
    target[:3] = pose_vector(forward_kinematics(Q_REF))[:3] + [0.0, 1e-3, 0.0]
    q = q_end
    for call in range(50):
        result = ik.solve(target, q, null_space_step_limit=limit)
        q_previous, q = q, result.q
    assert result.converged and result.iterations == 0
    np.testing.assert_array_equal(q, q_previous)
    reached = pose_vector(forward_kinematics(q))
    assert np.linalg.norm(reached[:3] - target[:3]) <= 1e-7


def test_null_space_step_limit_zero_keeps_the_self_motion_still():
    """A budget of 0: E_u moves nothing beyond the pose step; 0 is also the limit of the
    bound above (the null-space motion of a call is second order in the pose step)."""
    ik = LevenbergMarquardtIK()
    q = Q_REF.copy()
    for target in _resting_targets(100, seed=3):
        result = ik.solve(target, q, null_space_step_limit=0.0)
        assert result.null_space_motion == 0.0 and result.converged
        assert abs(_null_direction(q) @ (result.q - q)) <= 1e-6
        q = result.q
    assert np.abs(q - Q_REF).max() < math.radians(0.5)


def test_settle_null_space_reaches_the_joint_limit_optimum():
    """settle_null_space walks to the E_u optimum for the pose; from there the unlimited
    solver has nothing left to drive (no drift), and with max_joint_step its path is a
    stream of commands within the step limits."""
    ik = LevenbergMarquardtIK()
    target = pose_vector(forward_kinematics(Q_REF))
    settling = ik.settle_null_space(target, Q_REF, max_joint_step=STEP_25_PERCENT)
    assert settling.settled and settling.calls < 2000
    settled = settling.result
    assert settled.converged
    assert settled.joint_limit_cost < 0.5 * ik.solve(target, Q_REF).joint_limit_cost
    assert np.degrees(np.abs(settled.q - Q_REF)).max() > 5.0, "it did move"
    steps = np.abs(np.diff(settling.path, axis=0))
    assert np.all(steps <= STEP_25_PERCENT)
    np.testing.assert_array_equal(settling.path[0], Q_REF)
    np.testing.assert_array_equal(settling.path[-1], settled.q)
    q = settled.q
    for perturbed in _resting_targets(100) - [0.0, 1e-3, 0.0, 0.0, 0.0, 0.0]:
        result = ik.solve(perturbed, q)
        assert result.converged
        q = result.q
    assert np.degrees(np.abs(q - settled.q)).max() < 0.1, "no drift from the optimum"


def test_round_trip_with_the_new_options():
    """IK -> FK with max_joint_step and null_space_step_limit: from a start 3 deg away the
    target is reached within a few calls, every call within the step limits."""
    rng = np.random.default_rng(13)
    ik = LevenbergMarquardtIK(
        max_joint_step=STEP_25_PERCENT * 4, null_space_step_limit=SUGGESTED_NULL_SPACE_STEP_LIMIT
    )
    converged = 0
    trials = 100
    for _ in range(trials):
        q_true = rng.uniform(-0.8 * LIMITS, 0.8 * LIMITS)
        q = q_true + np.radians(rng.uniform(-3.0, 3.0, 7))
        target = pose_vector(forward_kinematics(q_true))
        for _ in range(20):
            result = ik.solve(target, q)
            assert np.all(np.abs(result.q - q) <= STEP_25_PERCENT * 4)
            _assert_within_limits(result.q, "round trip")
            q = result.q
            if result.converged and not result.step_limited:
                break
        converged += _reached(result, target)
    assert converged >= 0.95 * trials, f"only {converged}/{trials} round trips converged"


def test_solve_arguments_override_the_constructor_settings():
    ik = LevenbergMarquardtIK(max_joint_step=1e-3, null_space_step_limit=0.0)
    target = pose_vector(forward_kinematics(Q_REF + 0.1))
    assert ik.solve(target, Q_REF).step_limited
    unlimited = ik.solve(target, Q_REF, max_joint_step=math.inf, null_space_step_limit=math.inf)
    np.testing.assert_array_equal(unlimited.q, LevenbergMarquardtIK().solve(target, Q_REF).q)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(max_joint_step=np.zeros(7)), "max_joint_step must be positive"),
        (dict(max_joint_step=-0.01), "max_joint_step must be positive"),
        (dict(max_joint_step=np.full(7, np.nan)), "max_joint_step must be positive"),
        (dict(max_joint_step=np.ones(6)), r"max_joint_step must be a scalar or have shape \(7,\)"),
        (dict(null_space_step_limit=-1e-4), "null_space_step_limit must be >= 0"),
        (dict(null_space_step_limit=math.nan), "null_space_step_limit must be >= 0"),
    ],
)
def test_bad_step_limits_raise_value_error(kwargs, message):
    target = pose_vector(forward_kinematics(Q_REF))
    with pytest.raises(ValueError, match=message):
        LevenbergMarquardtIK().solve(target, Q_REF, **kwargs)
    with pytest.raises(ValueError, match=message):
        LevenbergMarquardtIK(**kwargs)
