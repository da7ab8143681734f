"""The arm's redundancy spent on speed (optiguide/redundancy.py, issue 14): the exact
minimum-peak-rate null-space coefficient, the joint-limit taper, the IK that uses them
call by call, and the slide-speed limits read from them (optiguide/tracking_limits.py)."""

import numpy as np
import pytest

from optiguide.inverse_kinematics import LevenbergMarquardtIK
from optiguide.kinematics import AMTEC_R7, forward_kinematics, geometric_jacobian, pose_vector
from optiguide.powercube.limits import MAX_VELOCITY
from optiguide.redundancy import (
    TAPER_END,
    TAPER_IGNORED,
    TAPER_START,
    joint_limit_taper,
    joint_rates,
    minimum_peak_rate_coefficient,
    minimum_peak_rate_step,
    null_space_direction,
    peak_rate,
)

WEIGHTS = 1.0 / np.asarray(MAX_VELOCITY)
Q_MAX = AMTEC_R7.joint_limits_array


def _grid_minimum(step, direction, weights, around: float) -> float:
    grid = np.linspace(around - 5.0, around + 5.0, 40001)
    return float(np.max(np.abs(weights * (step[None, :] + grid[:, None] * direction[None, :])), axis=1).min())


def test_the_coefficient_is_the_exact_minimum_of_the_peak_rate():
    rng = np.random.default_rng(3)
    for trial in range(300):
        step = rng.normal(size=7)
        direction = rng.normal(size=7)
        direction /= np.linalg.norm(direction)
        if trial % 3 == 0:
            direction[rng.integers(7)] = 0.0  # a joint the self-motion does not move (the elbow)
        weights = rng.uniform(0.3, 3.0, size=7)
        coefficient = minimum_peak_rate_coefficient(step, direction, weights)
        reached = peak_rate(step + coefficient * direction, weights)
        # The grid (step 2.5e-4 around the answer) can only find the same or worse.
        assert reached <= _grid_minimum(step, direction, weights, coefficient) + 1e-12, trial
        assert reached <= peak_rate(step, weights) + 1e-12, "never worse than the least-squares step"


def test_a_flat_minimum_is_resolved_towards_the_least_squares_step():
    # Joint 1 is not moved by the self-motion and binds at 10: every lambda in [-30, -10]
    # is optimal (|20 + lambda| <= 10); the one nearest 0 is -10.
    step = np.array([10.0, 20.0, 0, 0, 0, 0, 0])
    direction = np.array([0.0, 1.0, 0, 0, 0, 0, 0])
    assert minimum_peak_rate_coefficient(step, direction, np.ones(7)) == pytest.approx(-10.0)
    # With 0 inside the optimal interval, the least-squares step itself.
    assert minimum_peak_rate_coefficient(np.array([10.0, 5.0, 0, 0, 0, 0, 0]), direction, np.ones(7)) == 0.0


def test_the_taper_keeps_the_null_motion_off_the_joint_limits():
    null_step = np.zeros(7)
    null_step[2] = -0.01  # joint 3 towards its negative limit
    q = np.zeros(7)
    for ratio, factor in ((0.5, 1.0), (TAPER_START, 1.0), (0.85, 0.5), (TAPER_END, 0.0), (0.97, 0.0)):
        q[2] = -ratio * Q_MAX[2]
        assert joint_limit_taper(q, Q_MAX, null_step) == pytest.approx(factor), ratio
    # Away from the limit it does not count, however close the joint is.
    q[2] = 0.97 * Q_MAX[2]
    assert joint_limit_taper(q, Q_MAX, null_step) == 1.0


def test_the_resolved_step_makes_the_same_ee_motion_with_a_lower_peak():
    rng = np.random.default_rng(5)
    for trial in range(50):
        q = rng.uniform(-0.7, 0.7, size=7) * Q_MAX
        J = geometric_jacobian(q)
        direction = null_space_direction(J)
        np.testing.assert_allclose(J @ direction, 0.0, atol=1e-12)
        assert np.linalg.norm(direction) == pytest.approx(1.0)
        step = np.linalg.pinv(J) @ rng.normal(size=6) * 1e-3
        resolved, coefficient = minimum_peak_rate_step(step, J, WEIGHTS, q, Q_MAX)
        np.testing.assert_allclose(J @ resolved, J @ step, atol=1e-15, err_msg="only null-space motion is added")
        np.testing.assert_allclose(resolved - step, coefficient * direction, atol=1e-15)
        assert peak_rate(resolved, WEIGHTS) <= peak_rate(step, WEIGHTS) + 1e-15, trial
    with pytest.raises(ValueError, match="Jacobian"):
        null_space_direction(np.zeros((6, 6)))


def test_joint_rates_hold_for_both_directions_of_motion():
    q = np.array([-0.5, 0.9, -2.1, 1.2, -0.8, -1.4, 0.5])  # q3 at 0.75 q_max, q6 at 0.84
    J = geometric_jacobian(q)
    twist = np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(joint_rates(J, twist, "least_squares"), np.linalg.pinv(J) @ twist)
    both = joint_rates(J, twist, "minimum_peak_rate", WEIGHTS, q, Q_MAX)
    forward = minimum_peak_rate_step(np.linalg.pinv(J) @ twist, J, WEIGHTS, q, Q_MAX)[0]
    backward = minimum_peak_rate_step(-np.linalg.pinv(J) @ twist, J, WEIGHTS, q, Q_MAX)[0]
    assert np.all(np.abs(both) >= np.abs(forward) - 1e-15)
    assert np.all(np.abs(both) >= np.abs(backward) - 1e-15)
    with pytest.raises(ValueError, match="redundancy"):
        joint_rates(J, twist, "bogus")


def _set_poses(name: str, start: float, end: float, step: float = 0.0005):
    from optiguide.cell import scenario_cell
    from optiguide.scenario import load_scenario

    scenario = load_scenario(f"diagrams/{name}.yaml")
    cell = scenario_cell(scenario)
    path = np.linspace(start, end, int(round(abs(end - start) / step)) + 1)
    return scenario, [pose_vector(cell.X_BO(s) @ cell.X_OE_desired) for s in path]


def _converged_start(scenario, pose):
    ik = LevenbergMarquardtIK(max_iterations=500)
    return ik.solve(pose, scenario.q_start).q


def test_the_ik_follows_the_slide_with_a_lower_peak_rate():
    """fast_short's set pose B -> A -> B, 0.5 mm per 10 ms call, the loop's IK settings:
    every call reaches its target, and the busiest joint works less than with the seed's
    resolution (by at least 20 % where the slide starts, at B: 0.89 -> 1.16 m/s^2 in the
    limits), nowhere more."""
    scenario, poses = _set_poses("fast_short", 0.0, 0.23)
    options = dict(max_iterations=10, null_space_step_limit=1e-4)
    least_squares = LevenbergMarquardtIK(**options)
    peak = LevenbergMarquardtIK(**options, redundancy="minimum_peak_rate", peak_rate_weights=WEIGHTS)
    q_start = _converged_start(scenario, poses[0])
    peaks = {}
    for name, ik in (("least_squares", least_squares), ("minimum_peak_rate", peak)):
        q = q_start.copy()
        ratios = []
        for pose in poses[1:] + poses[::-1][1:]:
            result = ik.solve(pose, q)
            assert result.converged, (name, result.position_error, result.orientation_error)
            ratios.append(peak_rate(result.q - q, WEIGHTS))
            np.testing.assert_allclose(forward_kinematics(result.q)[:3, 3], pose[:3], atol=1e-5)
            q = result.q
        peaks[name] = np.array(ratios)
    first = slice(0, 40)  # the first 20 mm from B
    assert np.max(peaks["minimum_peak_rate"][first]) < 0.8 * np.max(peaks["least_squares"][first]), peaks
    assert np.max(peaks["minimum_peak_rate"]) <= np.max(peaks["least_squares"]) * 1.001


def test_back_and_forth_the_posture_settles_away_from_the_joint_limits():
    """The taper lets the null-space motion move a joint away from its limit but not
    back towards it, so a round trip need not come back to its posture: over repeated
    trips B -> A -> B (2 mm per call) the drift shrinks trip by trip, and the joint-limit
    cost of the posture only falls (the arm moves away from its limits)."""
    scenario, poses = _set_poses("fast_short", 0.0, 0.23, step=0.002)
    ik = LevenbergMarquardtIK(null_space_step_limit=1e-4, redundancy="minimum_peak_rate", peak_rate_weights=WEIGHTS)
    q = _converged_start(scenario, poses[0])
    drifts, costs, highest = [], [ik.solve(poses[0], q).joint_limit_cost], 0.0
    for _ in range(4):
        q_before = q.copy()
        for pose in poses[1:] + poses[::-1][1:]:
            result = ik.solve(pose, q)
            q = result.q
            highest = max(highest, float(np.max(np.abs(q) / Q_MAX)))
        drifts.append(float(np.max(np.abs(np.degrees(q - q_before)))))
        costs.append(result.joint_limit_cost)
    assert all(later < 0.6 * earlier for earlier, later in zip(drifts, drifts[1:])), drifts
    assert drifts[-1] < 1.0, drifts
    assert all(later <= earlier + 1e-9 for earlier, later in zip(costs, costs[1:])), costs
    assert highest < TAPER_END, highest


def test_the_ik_bounds_the_resolved_step_and_describes_the_returned_pose():
    scenario, poses = _set_poses("fast_short", 0.0, 0.01, step=0.01)
    q_start = _converged_start(scenario, poses[0])
    limit = np.asarray(MAX_VELOCITY) * 0.01 * 0.1  # 10 % Vel: 10 mm is far too much for 10 ms
    ik = LevenbergMarquardtIK(max_joint_step=limit, redundancy="minimum_peak_rate", peak_rate_weights=WEIGHTS)
    result = ik.solve(poses[1], q_start)
    assert result.step_limited and 0.0 < result.step_scale < 1.0
    assert np.all(np.abs(result.q - q_start) <= limit), np.abs(result.q - q_start) / limit
    assert np.max(np.abs(result.q - q_start) / limit) == pytest.approx(1.0)
    assert result.position_error == pytest.approx(
        np.linalg.norm(forward_kinematics(result.q)[:3, 3] - poses[1][:3]), rel=1e-9)
    assert not result.converged
    assert result.redundancy_step != 0.0
    # Within the limit nothing is scaled, and the seed's resolution reports no null step.
    free = LevenbergMarquardtIK(redundancy="minimum_peak_rate", peak_rate_weights=WEIGHTS).solve(poses[1], q_start)
    assert free.converged and not free.step_limited and free.step_scale == 1.0
    assert LevenbergMarquardtIK().solve(poses[1], q_start).redundancy_step == 0.0


@pytest.mark.parametrize("kwargs, message", [
    (dict(redundancy="bogus"), "redundancy must be one of"),
    (dict(redundancy="minimum_peak_rate"), "needs peak_rate_weights"),
    (dict(redundancy="minimum_peak_rate", peak_rate_weights=[1.0] * 6), "7 positive"),
    (dict(redundancy="minimum_peak_rate", peak_rate_weights=[1.0] * 6 + [0.0]), "7 positive"),
    (dict(peak_rate_weights=WEIGHTS), "only apply"),
])
def test_bad_redundancy_settings_raise_value_error(kwargs, message):
    with pytest.raises(ValueError, match=message):
        LevenbergMarquardtIK(**kwargs)


def test_a_bad_redundancy_in_a_scenario_is_refused_by_name():
    from optiguide.errors import ConfigurationError
    from optiguide.scenario import load_scenario

    with pytest.raises(ConfigurationError, match="controller.inverse_kinematics.redundancy"):
        load_scenario("diagrams/fast_short.yaml", ["controller.inverse_kinematics.redundancy=fastest"])


@pytest.mark.parametrize("name, start, end, redundancy", [
    ("fast_long", -0.270, 0.230, "least_squares"),
    ("fast_short", 0.0, 0.230, "minimum_peak_rate"),
])
def test_the_slide_speed_limit_is_the_ik_s_own_rate(name, start, end, redundancy):
    """Round trip: at each posture of the limit's path, the per-cycle IK (the scenario's
    resolution, without the joint-limit cost's own walk of 1e-4 rad per call, which at
    0.5 mm per call would add 0.2 rad/m) moved 0.5 mm along the slide, either way, moves
    the joints by dq/ds as the limit read it, to 1 %; the limit is min_i v_max,i / |dq_i/ds| there.
    (Finite differences of the postures, as before 2026-12-17, one-sided at the ends,
    put fast_long's limit at C at 271 mm/s with 21 samples; the IK's rate gives 243.)"""
    from optiguide.cell import scenario_cell
    from optiguide.control_diagram import make_inverse_kinematics
    from optiguide.scenario import load_scenario
    from optiguide.tracking_limits import kinematic_speed_limit

    scenario = load_scenario(f"diagrams/{name}.yaml", [f"controller.inverse_kinematics.redundancy={redundancy}"])
    cell = scenario_cell(scenario)
    limit = kinematic_speed_limit(scenario, start, end, samples=11)
    loop_ik = make_inverse_kinematics(scenario)
    kwargs = {} if redundancy == "least_squares" else dict(redundancy=redundancy, peak_rate_weights=WEIGHTS)
    ik = LevenbergMarquardtIK(loop_ik.params, null_space_step_limit=0.0, **kwargs)
    for s, q, speed in zip(limit.positions[:-1], limit.joints[:-1], limit.speed_limits[:-1]):
        pose = pose_vector(cell.X_BO(s) @ cell.X_OE_desired)
        q = ik.solve(pose, q).q  # on the pose to the stop tolerance first
        # Both ways: near a joint limit the taper makes them differ, and the limit holds both.
        rates = np.max([np.abs(ik.solve(pose_vector(cell.X_BO(s + ds) @ cell.X_OE_desired), q).q - q) / 0.0005
                        for ds in (0.0005, -0.0005)], axis=0)
        assert speed == pytest.approx(np.min(np.asarray(MAX_VELOCITY) / rates), rel=0.01), s
    if name == "fast_long":
        assert limit.minimum == pytest.approx(0.243, abs=0.002) and limit.minimum_at == pytest.approx(start)
        # fast_long's speed is 90 % of it (the rule), to the mm/s.
        assert load_scenario("diagrams/fast_long.yaml").slide.speeds[0] == pytest.approx(
            0.9 * limit.minimum, abs=5e-4)


def test_the_peak_rate_resolution_raises_fast_short_s_limits():
    from optiguide.scenario import load_scenario
    from optiguide.tracking_limits import kinematic_speed_limit

    scenario = load_scenario("diagrams/fast_short.yaml")
    assert scenario.controller.inverse_kinematics.redundancy == "minimum_peak_rate"
    seed_resolution = load_scenario("diagrams/fast_short.yaml",
                                    ["controller.inverse_kinematics.redundancy=least_squares"])
    peak = kinematic_speed_limit(scenario, 0.0, 0.23, samples=21)
    seed = kinematic_speed_limit(seed_resolution, 0.0, 0.23, samples=21)
    assert np.min(peak.acceleration_limits) > 1.2 * np.min(seed.acceleration_limits), (
        np.min(peak.acceleration_limits), np.min(seed.acceleration_limits))
    assert peak.acceleration_limits[0] > 1.2 * seed.acceleration_limits[0]
    # Its postures depend on the path travelled: a point-by-point solve is refused.
    with pytest.raises(ValueError, match="online=True"):
        kinematic_speed_limit(scenario, 0.0, 0.23, samples=21, online=False)


def test_every_call_keeps_the_contract_of_the_seed_s_solver():
    """Random calls (targets up to ~0.5 rad of joint motion away, starts up to 10 % outside
    the joint box, budgets of 1, 3 and 10): iterations within the budget, q in the box and
    within max_joint_step of the clamped start, the errors those of the returned q, and a
    target the seed's solver reaches is reached too (before the fallback to the LM result,
    27 of 400 such calls missed by up to 63 mm)."""
    rng = np.random.default_rng(11)
    limit = np.asarray(MAX_VELOCITY) * 0.01 * 3.0
    for budget in (1, 3, 10):
        seed_solver = LevenbergMarquardtIK(max_iterations=budget, null_space_step_limit=1e-4)
        peak = LevenbergMarquardtIK(max_iterations=budget, null_space_step_limit=1e-4,
                                    redundancy="minimum_peak_rate", peak_rate_weights=WEIGHTS)
        for trial in range(60):
            q_target = rng.uniform(-0.8, 0.8, size=7) * Q_MAX
            target = pose_vector(forward_kinematics(q_target))
            q_start = q_target + rng.normal(scale=0.2, size=7)
            if trial % 3 == 0:
                outside = rng.integers(7)
                q_start[outside] = rng.choice((-1.1, 1.1)) * Q_MAX[outside]
            q_clamped = np.clip(q_start, -Q_MAX, Q_MAX)
            for step_limit in (None, limit):
                result = peak.solve(target, q_start, max_joint_step=step_limit)
                assert result.iterations <= budget, (budget, result.iterations)
                assert np.all(np.abs(result.q) <= Q_MAX)
                if step_limit is not None:
                    assert np.all(np.abs(result.q - q_clamped) <= step_limit), trial
                    if result.step_limited:  # scaled from the clamped start: the binding joint at its bound
                        assert np.max(np.abs(result.q - q_clamped) / step_limit) == pytest.approx(1.0), trial
                assert result.position_error == pytest.approx(
                    np.linalg.norm(forward_kinematics(result.q)[:3, 3] - target[:3]), rel=1e-9, abs=1e-15)
                if step_limit is None and budget == 10 and seed_solver.solve(target, q_start).converged:
                    assert result.converged, (trial, result.position_error, result.orientation_error)


def test_the_compiled_resolution_is_the_numpy_one():
    """optiguide/redundancy_kernels.py (what the IK runs) against the numpy reference:
    the same step to 1e-12 on random postures, steps and joints near their limits, and
    the cofactor null direction the SVD's up to its sign."""
    from optiguide.redundancy_kernels import minimum_peak_rate_step_into, null_direction_into

    rng = np.random.default_rng(17)
    for trial in range(300):
        q = rng.uniform(-0.95, 0.95, size=7) * Q_MAX
        J = geometric_jacobian(q)
        n = np.empty(7)
        assert null_direction_into(J.copy(), n)
        reference = null_space_direction(J)
        np.testing.assert_allclose(n * np.sign(n @ reference), reference, atol=1e-10)
        step = np.linalg.pinv(J) @ rng.normal(size=6) * 1e-3 + rng.normal() * 1e-4 * reference
        if trial % 4 == 0:
            step[rng.integers(7)] = 0.0
        expected, expected_coefficient = minimum_peak_rate_step(step, J, WEIGHTS, q, Q_MAX)
        out = np.empty(7)
        coefficient = minimum_peak_rate_step_into(step, J, WEIGHTS, q, Q_MAX, TAPER_START, TAPER_END, TAPER_IGNORED, out)
        np.testing.assert_allclose(out, expected, rtol=1e-10, atol=1e-12, err_msg=str(trial))
        assert abs(coefficient) == pytest.approx(abs(expected_coefficient), rel=1e-9, abs=1e-15)
    out = np.empty(7)
    assert minimum_peak_rate_step_into(np.ones(7), np.zeros((6, 7)), WEIGHTS, np.zeros(7), Q_MAX,
                                       TAPER_START, TAPER_END, TAPER_IGNORED, out) == 0.0, "singular: unchanged"
    np.testing.assert_array_equal(out, np.ones(7))
