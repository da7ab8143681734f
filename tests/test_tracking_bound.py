"""The lag bound of a follower that starts late (optiguide/analysis/tracking_bound.py) and
the arm's acceleration interval with the path's curvature term
(optiguide/tracking_limits.acceleration_interval), against independent truth: the
elbow's closed form (the shoulder-to-wrist distance fixes q4, whatever the IK does with
the redundancy), FK, a closed form of the bound, and random motions within the limits."""

import numpy as np
import pytest

from optiguide.analysis import tracking_bound as tb
from optiguide.kinematics import AMTEC_R7, forward_kinematics
from optiguide.resources import resolve_scenario
from optiguide.scenario import load_scenario
from optiguide.tracking_limits import acceleration_interval, kinematic_speed_limit


@pytest.fixture(scope="module")
def fast_long():
    scenario = load_scenario(resolve_scenario("fast_long"))
    return scenario, kinematic_speed_limit(scenario, -0.270, 0.230, samples=21, motion=True)


def test_the_elbow_angle_is_the_one_fk_puts_there():
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.uniform(-1.4, 1.4, 7)
        q[3] = rng.choice([-1.0, 1.0]) * rng.uniform(0.2, 1.8)
        got = tb.elbow_angle(forward_kinematics(q, AMTEC_R7), sign=np.sign(q[3]))
        np.testing.assert_allclose(got, q[3], atol=1e-9, err_msg="q4 from the shoulder-to-wrist distance")


def test_the_elbow_refuses_an_arm_that_is_not_spherical():
    import dataclasses

    bent = dataclasses.replace(AMTEC_R7, a=(0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="spherical"):
        tb.elbow_angle(forward_kinematics(np.zeros(7)), bent)


@pytest.mark.parametrize("name", ["fast_long", "fast_short"])
def test_joint_4_s_rate_and_curvature_from_the_ik_are_the_elbow_s_closed_form(name):
    """q4 depends on the EE's position alone, so the IK's rate field (least squares on
    fast_long, the minimum peak rate on fast_short) and its derivative along the path
    must give the closed form's f' and f'' for joint 4: an independent check of the
    curvature term that the acceleration interval adds."""
    scenario = load_scenario(resolve_scenario(name))
    limits = kinematic_speed_limit(scenario, -0.200 if name == "fast_long" else 0.0, 0.230, samples=11, motion=True)
    elbow = tb.elbow_along_slide(scenario)
    f, df, ddf = elbow.derivatives(limits.positions)
    np.testing.assert_allclose(limits.joints[:, 3], f, atol=2e-4, err_msg="q4 of the IK's postures")
    for side in (0, 1):  # towards +s and towards -s
        np.testing.assert_allclose(limits.motion_rates[:, side, 3], df, rtol=5e-4, err_msg=f"dq4/ds, side {side}")
        np.testing.assert_allclose(limits.motion_curvatures[:, side, 3], ddf, rtol=1e-3,
                                   err_msg=f"d2q4/ds2, side {side}")


@pytest.mark.parametrize("name", ["fast_long", "fast_short"])
def test_each_direction_s_rates_are_a_motion_of_the_arm_along_the_slide(name):
    """J q'(s) must be the slide's twist for both directions' rates, whatever the
    resolution. (The table's per-joint mixture of the two minimum-peak-rate steps, which
    the limits at rest are read from, misses it by up to 0.27 on fast_short.)"""
    from optiguide.cell import scenario_cell
    from optiguide.control_diagram import make_inverse_kinematics
    from optiguide.kinematics import geometric_jacobian

    scenario = load_scenario(resolve_scenario(name))
    params = make_inverse_kinematics(scenario).params
    limits = kinematic_speed_limit(scenario, 0.0, 0.230, samples=11, motion=True)
    cell = scenario_cell(scenario)
    twist = np.concatenate((cell.X_BO(0.0)[:3, 0], np.zeros(3)))
    for k, q in enumerate(limits.joints):
        J = geometric_jacobian(q, params)
        for side in (0, 1):
            np.testing.assert_allclose(J @ limits.motion_rates[k, side], twist, atol=1e-9,
                                       err_msg=f"posture {k}, side {side}")


def test_the_interval_at_rest_is_the_table_s_and_moving_it_shifts_towards_a_at_c(fast_long):
    _, limits = fast_long
    for k, s in enumerate(limits.positions):
        low, high = acceleration_interval(limits, s, 0.0)
        np.testing.assert_allclose((low, high), (-limits.acceleration_limits[k], limits.acceleration_limits[k]),
                                   rtol=1e-12)
    # At C, moving: more acceleration towards A, less braking (docs/tracking.md).
    low, high = acceleration_interval(limits, -0.270, 0.2)
    assert high > 1.4 * limits.acceleration_limits[0] and low > -0.1, (low, high)


def test_the_interval_refuses_a_table_without_the_curvature():
    from optiguide.tracking_limits import SpeedLimit

    table = SpeedLimit(np.array([0.0, 1.0]), np.array([0.2, 0.3]), np.array([1, 1]), np.array([0.5, 0.6]))
    with pytest.raises(ValueError, match="motion_rates"):
        acceleration_interval(table, 0.5, 0.1)


def test_the_bound_has_the_closed_form_when_the_arm_s_limit_is_constant():
    A, a, v = 0.45, 0.5, 0.219
    start = tb.fastest_start(lambda s, u: A, lambda s: 1.0, 0.0, 1.0, 1.2)
    for delay in (0.0, 0.02, 0.05):
        bound = tb.lag_bound(start, a, v, delay)
        np.testing.assert_allclose(bound.constant_speed_peak, tb.lag_peak_constant_limits(a, v, A, delay),
                                   atol=2e-6, err_msg=f"delay {delay}")
        assert bound.constant_speed_peak_time == pytest.approx(delay + v / A, abs=2e-4)
    at_once = tb.lag_peak_constant_limits(a, v, A, 0.0)
    assert np.isnan(tb.latest_start(start, a, v, 0.5 * at_once)), "no start keeps within less than at once"
    assert tb.latest_start(start, a, v, at_once + v * 0.03) == pytest.approx(0.03, abs=2e-4)


def test_no_motion_within_the_elbow_s_limits_gets_ahead_of_the_fastest_start(fast_long):
    """The phase-plane argument and the curvature term's sign, tried: motions made here
    from joint 4's own limits (a random q4'' in [-A4, A4], turned into the slide's
    acceleration by the chain rule q4'' = f' s'' + f'' s'^2, the speed within V4 / |f'|)
    never carry the EE further than the fastest start. With the curvature term's sign
    reversed in ``acceleration_limit`` the greedy ones (q4'' = A4) get ahead of it."""
    scenario, _ = fast_long
    elbow = tb.elbow_along_slide(scenario)
    V4, A4 = tb.joint_limits(100.0, 100.0)
    dt, steps = 1e-3, 500
    start = tb.fastest_start(*tb.elbow_capability(elbow, 100.0, 100.0, 1.0), -0.270, 1.0, steps * dt, dt=1e-4)
    rng = np.random.default_rng(7)
    beaten = 0.0
    for _ in range(60):
        s, u = -0.270, 0.0
        greedy = rng.uniform(0.5, 1.0)  # how often this motion takes q4'' = A4
        for k in range(1, steps + 1):
            _, df, ddf = (float(x) for x in elbow.derivatives(s))
            q4_acceleration = A4 if rng.random() < greedy else rng.uniform(-A4, A4)
            accel = (q4_acceleration - ddf * u * u) / df
            u_next = min(max(u + accel * dt, 0.0), V4 / abs(df))
            s += (u + u_next) * dt / 2.0
            u = u_next
            beaten = max(beaten, (s + 0.270) - float(start.distance_at(k * dt)))
    assert beaten < 1e-5, f"a motion within joint 4's limits got {beaten * 1e3:.4f} mm ahead of the fastest start"


def test_fast_long_s_start_needs_the_follower_within_tens_of_milliseconds(fast_long):
    """The numbers of docs/tracking.md: C -> A's 10 mm needs a start within about 64 ms
    (the seed's resolution), the elbow alone allows about 81 ms; the bound is monotone in
    the delay and latest_start inverts it."""
    scenario, _ = fast_long
    (c_to_a, a_to_c) = tb.move_bounds(scenario, np.arange(0.0, 0.151, 0.01))
    assert c_to_a.label == "C->A" and a_to_c.label == "A->C"
    assert np.all(np.diff(c_to_a.arm) >= -1e-9) and np.all(c_to_a.elbow <= c_to_a.arm + 1e-9)
    latest = c_to_a.latest_start(0.010)
    assert 0.055 < latest < 0.072, latest
    assert 0.072 < c_to_a.latest_start(0.010, "elbow") < 0.090
    again = tb.lag_bound(c_to_a.arm_start, c_to_a.acceleration, c_to_a.speed, latest, c_to_a.cruise_duration)
    assert again.constant_speed_peak == pytest.approx(0.010, abs=5e-5)
    assert a_to_c.latest_start(0.010) > 0.15, "from A the arm has room to spare"


def test_bad_input_is_refused():
    start = tb.fastest_start(lambda s, u: 1.0, lambda s: 1.0, 0.0, 1.0, 0.5)
    with pytest.raises(ValueError, match="direction"):
        tb.fastest_start(lambda s, u: 1.0, lambda s: 1.0, 0.0, 0.5, 0.5)
    with pytest.raises(ValueError, match="delay"):
        tb.lag_bound(start, 0.5, 0.2, -0.01)
    with pytest.raises(ValueError, match="stretch"):
        tb.lag_bound(start, 0.5, 0.2, 0.0, cruise_duration=5.0)
    with pytest.raises(ValueError, match="A <= a"):
        tb.lag_peak_constant_limits(0.5, 0.2, 0.6, 0.0)


def _largest_by_scan(rates, curvatures, a_max, speed, direction):
    """The largest acceleration along ``direction`` at slide speed ``speed`` (signed)
    that keeps every |q_i'' = q_i' s'' + q_i'' s'^2| <= a_max,i, found by scanning s''."""
    s_dd = np.linspace(-10.0, 10.0, 400001)
    q_dd = np.outer(s_dd, rates) + curvatures[None, :] * speed**2
    feasible = np.all(np.abs(q_dd) <= a_max[None, :], axis=1)
    return float(np.max(direction * s_dd[feasible]))


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_the_limits_towards_either_direction_are_the_ones_a_scan_finds(direction):
    """The elbow's and the whole arm's largest acceleration along the direction of
    motion, against a brute-force scan over s'' of the joints' limits (fast_short, whose
    minimum peak rate resolves the two directions differently)."""
    from optiguide.tracking_limits import _motion_at

    scenario = load_scenario(resolve_scenario("fast_short"))
    limits = kinematic_speed_limit(scenario, 0.0, 0.230, samples=11, motion=True)
    elbow = tb.elbow_along_slide(scenario)
    _, A4 = tb.joint_limits(100.0, 100.0)
    arm, _ = tb.arm_capability(limits, direction)
    for s in (0.08, 0.15, 0.22):
        _, df, ddf = (float(x) for x in elbow.derivatives(s))
        rates, curvatures = _motion_at(limits, s, direction)
        for speed in (0.0, 0.2, 0.4):
            signed = direction * speed
            np.testing.assert_allclose(
                float(elbow.acceleration_limit(s, speed, A4, direction)),
                _largest_by_scan(np.array([df]), np.array([ddf]), np.array([A4]), signed, direction),
                atol=1e-3, err_msg=f"elbow at s {s}, speed {signed}")
            np.testing.assert_allclose(
                arm(s, speed), _largest_by_scan(rates, curvatures, limits.max_joint_acceleration, signed, direction),
                atol=1e-3, err_msg=f"arm at s {s}, speed {signed}")


def test_no_motion_towards_minus_s_within_the_elbow_s_limits_gets_ahead_of_the_fastest_start():
    """As the test towards +s, for fast_short's A -> B: from rest at A towards -s."""
    scenario = load_scenario(resolve_scenario("fast_short"))
    elbow = tb.elbow_along_slide(scenario)
    V4, A4 = tb.joint_limits(100.0, 100.0)
    dt, steps = 1e-3, 400
    start = tb.fastest_start(*tb.elbow_capability(elbow, 100.0, 100.0, -1.0), 0.230, -1.0, steps * dt, dt=1e-4,
                             end=0.0)
    rng = np.random.default_rng(11)
    beaten = 0.0
    for _ in range(40):
        s, u = 0.230, 0.0  # u: the signed slide speed, <= 0
        greedy = rng.uniform(0.5, 1.0)
        for k in range(1, steps + 1):
            _, df, ddf = (float(x) for x in elbow.derivatives(s))
            # The q4'' that drives s'' most negative is -A4 sign(f'); else a random one.
            q4_acceleration = -A4 * np.sign(df) if rng.random() < greedy else rng.uniform(-A4, A4)
            accel = (q4_acceleration - ddf * u * u) / df
            u_next = max(min(u + accel * dt, 0.0), -V4 / abs(df))
            s += (u + u_next) * dt / 2.0
            u = u_next
            if s <= 0.0:
                break
            beaten = max(beaten, (0.230 - s) - float(start.distance_at(k * dt)))
    assert beaten < 1e-5, f"a motion within joint 4's limits got {beaten * 1e3:.4f} mm ahead of the fastest start"
