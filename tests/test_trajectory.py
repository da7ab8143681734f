"""Tests of optiguide.trajectory: quintic segments of the seed's eq. 4.4-4.9."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal, assert_equal

from optiguide.kinematics import pose_difference, wrap_angle
from optiguide.trajectory import (
    PoseSegment,
    QuinticSegment,
    duration_for_limits,
    quintic_coefficients,
    rest_to_rest_quintic,
)

RTOL = 1e-12
N_RANDOM_SETS = 8


# --------------------------------------------------------------------------- helpers


def _random_boundary_set(rng: np.random.Generator, shape=()):
    """(p0, pe, te, v0, ve, a0, ae) with moderate magnitudes; shape () gives scalars."""

    def draw(low, high):
        value = rng.uniform(low, high, size=shape)
        return float(value) if shape == () else value

    return dict(
        p0=draw(-2.0, 2.0),
        pe=draw(-2.0, 2.0),
        te=float(rng.uniform(0.2, 5.0)),
        v0=draw(-1.0, 1.0),
        ve=draw(-1.0, 1.0),
        a0=draw(-1.0, 1.0),
        ae=draw(-1.0, 1.0),
    )


def _poly_derivative_terms(coefficients: np.ndarray, t: float, order: int) -> np.ndarray:
    """Terms of the order-th derivative of sum_k a_k t^k at t, shape (6, ...).

    Written out independently of QuinticSegment.evaluate.
    """
    terms = []
    for k in range(6):
        if k < order:
            terms.append(np.zeros_like(coefficients[k]))
        else:
            factor = math.factorial(k) / math.factorial(k - order)
            terms.append(factor * coefficients[k] * t ** (k - order))
    return np.array(terms)


def _boundary_system(te: float) -> np.ndarray:
    """The 6x6 matrix M with M @ (a_0..a_5) = (p0, pe, v0, ve, a0, ae)."""
    powers = np.array([te**k for k in range(6)])
    return np.array(
        [
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            powers,
            [0.0, 1.0, 0.0, 0.0, 0.0, 0.0],
            [0.0] + [k * powers[k - 1] for k in range(1, 6)],
            [0.0, 0.0, 2.0, 0.0, 0.0, 0.0],
            [0.0, 0.0] + [k * (k - 1) * powers[k - 2] for k in range(2, 6)],
        ]
    )


def _dense_peaks(segment: QuinticSegment, n: int = 400_001):
    """Max |velocity| and max |acceleration| per coordinate on a dense grid (incl. te/2)."""
    times = np.linspace(0.0, segment.duration, n)
    states = [segment.evaluate(t) for t in times]
    velocity = np.array([s.velocity for s in states])
    acceleration = np.array([s.acceleration for s in states])
    return times, velocity, acceleration


def _vectorised_rest_to_rest(d: float, te: float, n: int = 400_001):
    """Exact rest-to-rest velocity/acceleration on a grid, from the coefficients.

    Used where a Python loop over evaluate() would be slow; the coefficients are
    those of the segment under test.
    """
    segment = QuinticSegment(0.0, d, te)
    a = segment.coefficients[:, 0]
    t = np.linspace(0.0, te, n)
    velocity = a[1] + 2 * a[2] * t + 3 * a[3] * t**2 + 4 * a[4] * t**3 + 5 * a[5] * t**4
    acceleration = 2 * a[2] + 6 * a[3] * t + 12 * a[4] * t**2 + 20 * a[5] * t**3
    return segment, t, velocity, acceleration


# --------------------------------------------------------------------------- 1. coefficients


@pytest.mark.parametrize("shape", [(), (6,)], ids=["scalar", "vector6"])
def test_quintic_coefficients_meet_all_six_boundary_conditions(shape):
    rng = np.random.default_rng(20240601)
    for _ in range(N_RANDOM_SETS):
        bc = _random_boundary_set(rng, shape)
        coefficients = quintic_coefficients(**bc)
        assert_equal(
            coefficients.shape,
            (6,) + shape,
            err_msg="coefficients must have shape (6,) for scalars and (6, n) for n-vectors",
        )
        te = bc["te"]
        for order, (t, target, name) in [
            (0, (0.0, bc["p0"], "p(0) = p0")),
            (0, (te, bc["pe"], "p(te) = pe")),
            (1, (0.0, bc["v0"], "p'(0) = v0")),
            (1, (te, bc["ve"], "p'(te) = ve")),
            (2, (0.0, bc["a0"], "p''(0) = a0")),
            (2, (te, bc["ae"], "p''(te) = ae")),
        ]:
            terms = _poly_derivative_terms(coefficients, t, order)
            # Relative to the size of the terms that are summed (the rounding scale).
            scale = np.max(np.abs(terms), axis=0)
            assert_allclose(
                terms.sum(axis=0),
                target,
                rtol=RTOL,
                atol=RTOL * float(np.max(scale)),
                err_msg=f"boundary condition {name} violated for {bc}",
            )


@pytest.mark.parametrize("shape", [(), (6,)], ids=["scalar", "vector6"])
def test_quintic_coefficients_match_linear_solve_of_boundary_system(shape):
    rng = np.random.default_rng(7)
    for _ in range(N_RANDOM_SETS):
        bc = _random_boundary_set(rng, shape)
        te = bc["te"]
        rhs = np.array([bc[k] for k in ("p0", "pe", "v0", "ve", "a0", "ae")])
        expected = np.linalg.solve(_boundary_system(te), rhs)
        got = quintic_coefficients(**bc)
        # Compare the scaled coefficients a_k te^k, which all have the units of p.
        powers = np.array([te**k for k in range(6)]).reshape((6,) + (1,) * len(shape))
        scaled_expected = expected * powers
        assert_allclose(
            got * powers,
            scaled_expected,
            rtol=1e-10,
            atol=1e-10 * float(np.max(np.abs(scaled_expected))),
            err_msg=f"eq. 4.7 coefficients differ from the solved 6x6 boundary system for {bc}",
        )


def test_quintic_coefficients_vector_columns_equal_scalar_solutions():
    rng = np.random.default_rng(11)
    bc = _random_boundary_set(rng, (6,))
    vector = quintic_coefficients(**bc)
    for j in range(6):
        scalar_bc = {k: (v if k == "te" else float(v[j])) for k, v in bc.items()}
        assert_allclose(
            vector[:, j],
            quintic_coefficients(**scalar_bc),
            rtol=1e-14,
            atol=0.0,
            err_msg=f"column {j} of the vector solution must equal the scalar solution",
        )


def test_quintic_coefficients_vector_positions_with_scalar_defaults_broadcast():
    p0 = np.array([0.0, 1.0, -2.0])
    pe = np.array([1.0, 1.0, 3.0])
    coefficients = quintic_coefficients(p0, pe, 2.0)
    assert_equal(
        coefficients.shape,
        (6, 3),
        err_msg="vector p0/pe with scalar default v0, ve, a0, ae must give shape (6, n)",
    )
    assert_array_equal(coefficients[0], p0, err_msg="a_0 must equal p0")
    assert_array_equal(coefficients[1], 0.0, err_msg="a_1 must equal v0 = 0")
    assert_array_equal(coefficients[2], 0.0, err_msg="a_2 must equal a0/2 = 0")


# --------------------------------------------------------------------------- 2. evaluate


def test_evaluate_derivatives_match_central_finite_differences():
    rng = np.random.default_rng(3)
    for _ in range(4):
        bc = _random_boundary_set(rng, (6,))
        te = bc.pop("te")
        segment = QuinticSegment(bc["p0"], bc["pe"], te, bc["v0"], bc["ve"], bc["a0"], bc["ae"])
        h = 1e-5 * te
        for t in np.linspace(0.05 * te, 0.95 * te, 9):
            state = segment.evaluate(t)
            plus, minus = segment.evaluate(t + h), segment.evaluate(t - h)
            for name, derivative, upper, lower in [
                ("velocity", state.velocity, plus.position, minus.position),
                ("acceleration", state.acceleration, plus.velocity, minus.velocity),
                ("jerk", state.jerk, plus.acceleration, minus.acceleration),
            ]:
                finite_difference = (upper - lower) / (2 * h)
                assert_allclose(
                    derivative,
                    finite_difference,
                    rtol=1e-6,
                    atol=1e-6 * (1.0 + float(np.max(np.abs(finite_difference)))),
                    err_msg=f"{name} at t={t} is not the derivative of the lower order",
                )


def test_evaluate_meets_boundary_state_at_both_ends():
    rng = np.random.default_rng(5)
    bc = _random_boundary_set(rng, (6,))
    te = bc.pop("te")
    segment = QuinticSegment(bc["p0"], bc["pe"], te, bc["v0"], bc["ve"], bc["a0"], bc["ae"])
    start, end = segment.evaluate(0.0), segment.evaluate(te)
    for name, got, expected in [
        ("p(0)", start.position, bc["p0"]),
        ("v(0)", start.velocity, bc["v0"]),
        ("a(0)", start.acceleration, bc["a0"]),
        ("p(te)", end.position, bc["pe"]),
        ("v(te)", end.velocity, bc["ve"]),
        ("a(te)", end.acceleration, bc["ae"]),
    ]:
        assert_allclose(got, expected, rtol=1e-11, atol=1e-11, err_msg=f"{name} wrong")


@pytest.mark.parametrize(
    "outside, inside",
    [(-0.5, 0.0), (-1e9, 0.0), (-math.inf, 0.0), (3.5, 2.0), (1e9, 2.0), (math.inf, 2.0)],
)
def test_evaluate_clamps_time_to_segment(outside, inside):
    segment = QuinticSegment([0.0, 1.0], [2.0, -1.0], 2.0, v0=[0.3, -0.2], ve=[0.1, 0.4],
                             a0=[0.5, 0.0], ae=[-0.5, 0.2])
    got, expected = segment.evaluate(outside), segment.evaluate(inside)
    assert_array_equal(got.jerk, 0.0, err_msg="outside the segment the jerk is zero")
    for name in ("position", "velocity", "acceleration"):
        assert_array_equal(
            getattr(got, name),
            getattr(expected, name),
            err_msg=f"{name} at t={outside} must equal the boundary {name} at t={inside}",
        )
    assert_array_equal(
        segment.position(outside), expected.position, err_msg="position() must clamp too"
    )


# --------------------------------------------------------------------------- 3. rest-to-rest


@pytest.mark.parametrize("d, te", [(1.0, 1.0), (0.35, 2.7), (-2.0, 0.6)])
def test_rest_to_rest_boundaries_and_peaks(d, te):
    p0 = 0.25
    segment = QuinticSegment(p0, p0 + d, te)
    for t in (0.0, te):
        state = segment.evaluate(t)
        # Zero up to rounding of terms of size ~100 d/te (resp. d/te^2).
        assert_allclose(state.velocity, 0.0, atol=1e-12 * abs(d) / te,
                        err_msg=f"rest-to-rest velocity must vanish at t={t}")
        assert_allclose(state.acceleration, 0.0, atol=1e-12 * abs(d) / te**2,
                        err_msg=f"rest-to-rest acceleration must vanish at t={t}")

    times, velocity, acceleration = _dense_peaks(segment, n=20_001)
    velocity, acceleration = velocity[:, 0], acceleration[:, 0]
    v_peak = 15.0 / 8.0 * abs(d) / te
    a_peak = 10.0 / math.sqrt(3.0) * abs(d) / te**2
    assert_allclose(np.max(np.abs(velocity)), v_peak, rtol=1e-9,
                    err_msg="peak |velocity| must be 15/8 d/te")
    assert_allclose(times[np.argmax(np.abs(velocity))], te / 2, atol=te * 1e-4,
                    err_msg="peak velocity must occur at te/2")
    assert_allclose(segment.evaluate(te / 2).velocity, math.copysign(v_peak, d), rtol=1e-12,
                    err_msg="velocity at te/2 must be 15/8 d/te with the sign of d")
    # Grid spacing te/2e4 bounds the relative error of the grid max by ~5e-8.
    assert_allclose(np.max(np.abs(acceleration)), a_peak, rtol=1e-7,
                    err_msg="peak |acceleration| must be 10/sqrt(3) d/te^2")
    for s in (0.5 - math.sqrt(3.0) / 6.0, 0.5 + math.sqrt(3.0) / 6.0):
        assert_allclose(abs(segment.evaluate(s * te).acceleration[0]), a_peak, rtol=1e-12,
                        err_msg=f"|acceleration| at t = {s:.4f} te must be the peak")


def test_rest_to_rest_peak_acceleration_on_fine_grid():
    d, te = 1.3, 1.7
    _, t, velocity, acceleration = _vectorised_rest_to_rest(d, te, n=2_000_001)
    assert_allclose(np.max(np.abs(velocity)), 15.0 / 8.0 * d / te, rtol=1e-12,
                    err_msg="peak velocity on fine grid must be 15/8 d/te")
    assert_allclose(np.max(np.abs(acceleration)), 10.0 / math.sqrt(3.0) * d / te**2,
                    rtol=1e-10, err_msg="peak |acceleration| on fine grid must be 10/sqrt(3) d/te^2")


def test_rest_to_rest_quintic_is_the_normalised_segment():
    """rest_to_rest_quintic(s) is QuinticSegment(0, 1, 1) (eq. 4.7, zero boundary rates),
    with the ends exact."""
    assert_array_equal(quintic_coefficients(0.0, 1.0, 1.0), [0.0, 0.0, 0.0, 10.0, -15.0, 6.0])
    s = np.linspace(0.0, 1.0, 1001)
    segment = QuinticSegment(0.0, 1.0, 1.0)
    # Up to the rounding of terms of size ~10 (the segment sums the powers of t).
    assert_allclose(rest_to_rest_quintic(s), [segment.position(t)[0] for t in s], rtol=0, atol=1e-14,
                    err_msg="the closed form is not the rest-to-rest quintic of quintic_coefficients")
    assert rest_to_rest_quintic(0.0) == 0.0 and rest_to_rest_quintic(1.0) == 1.0, "ends exact"


def test_trajectory_generator_2_moves_by_rest_to_rest_quintic_bit_for_bit():
    """TG2's correction is start + (target - start) rest_to_rest_quintic(s), bit for bit
    (the closed loop's signals depend on its last bit)."""
    from pydrake.systems.analysis import Simulator

    from optiguide.systems.control import TrajectoryGenerator2

    move_duration, period = 0.1, 0.01
    tg2 = TrajectoryGenerator2(move_duration=move_duration, period=period)
    simulator = Simulator(tg2)
    context = simulator.get_mutable_context()
    start = np.zeros(6)
    target = np.array([0.01, -0.003, 0.7e-3, 0.02, -0.011, 3.1])
    tg2.GetInputPort("correction_target").FixValue(context, start)
    simulator.AdvanceTo(0.101)
    tg2.GetInputPort("correction_target").FixValue(context, target)
    for k in range(11, 23):
        simulator.AdvanceTo(k * period + 0.005)
        # The segment starts one tick before the tick that sees the new target (k = 11).
        s = min(max((k * period - (11 * period - period)) / move_duration, 0.0), 1.0)
        assert_array_equal(tg2.get_output_port().Eval(context),
                           start + (target - start) * rest_to_rest_quintic(s),
                           err_msg=f"tick {k}: TG2 is not the rest-to-rest quintic")


# --------------------------------------------------------------------------- 4. limits


@pytest.mark.parametrize(
    "distance, v_max, a_max, binding",
    [
        (1.0, 1.0, 100.0, "velocity"),
        (-0.8, 0.5, 20.0, "velocity"),
        (1.0, 100.0, 1.0, "acceleration"),
        (-2.5, 10.0, 0.7, "acceleration"),
    ],
)
def test_duration_for_limits_respects_limits_and_is_tight(distance, v_max, a_max, binding):
    te = duration_for_limits(distance, v_max, a_max)
    assert te > 0.0 and math.isfinite(te), f"duration must be positive and finite, got {te}"
    _, _, velocity, acceleration = _vectorised_rest_to_rest(distance, te)
    v_peak, a_peak = np.max(np.abs(velocity)), np.max(np.abs(acceleration))
    assert_array_equal(v_peak <= v_max * (1 + 1e-12), True,
                       err_msg=f"peak velocity {v_peak} exceeds the limit {v_max}")
    assert_array_equal(a_peak <= a_max * (1 + 1e-12), True,
                       err_msg=f"peak acceleration {a_peak} exceeds the limit {a_max}")
    peak, limit = (v_peak, v_max) if binding == "velocity" else (a_peak, a_max)
    assert_allclose(peak, limit, rtol=1e-9,
                    err_msg=f"in the {binding}-bound regime the {binding} limit must be met "
                            f"with equality (the duration is the shortest)")
    # A slightly shorter segment must break the binding limit.
    _, _, velocity, acceleration = _vectorised_rest_to_rest(distance, te * (1 - 1e-6))
    shorter_peak = np.max(np.abs(velocity if binding == "velocity" else acceleration))
    assert_array_equal(shorter_peak > limit, True,
                       err_msg=f"a shorter duration must exceed the {binding} limit")


# --------------------------------------------------------------------------- 5. pose segment


P_START = np.array([0.1, 0.2, 0.3, math.radians(179.0), 0.2, -0.3])
P_END = np.array([0.5, -0.1, 0.4, math.radians(-179.0), -0.1, 0.25])
POSE_TE = 2.0


def test_pose_segment_turns_the_short_way_through_180_degrees():
    segment = PoseSegment(P_START, P_END, POSE_TE)
    times = np.linspace(0.0, POSE_TE, 20_001)
    alpha = np.array([segment.evaluate(t).position[3] for t in times])
    steps = wrap_angle(np.diff(alpha))
    assert_allclose(np.sum(steps), math.radians(2.0), rtol=1e-9,
                    err_msg="alpha must turn by +2 deg from 179 deg to -179 deg, not -358 deg")
    assert_array_equal(np.all(steps >= -1e-15), True,
                       err_msg="alpha must move monotonically the short way (through 180 deg)")
    assert_allclose(np.max(np.abs(alpha)), math.pi, atol=1e-12,
                    err_msg="alpha must pass through 180 deg")
    assert_allclose(segment.evaluate(0.0).position[3], math.radians(179.0), atol=1e-12,
                    err_msg="alpha must start at 179 deg")
    assert_allclose(segment.evaluate(POSE_TE).position[3], math.radians(-179.0), atol=1e-12,
                    err_msg="alpha must end at -179 deg (wrapped)")
    assert_allclose(pose_difference(segment.evaluate(POSE_TE).position, P_END), 0.0,
                    atol=1e-12, err_msg="the segment must end at the goal pose")
    # The angle channels follow a quintic over the wrapped difference.
    reference = QuinticSegment(0.0, pose_difference(P_END, P_START)[3:], POSE_TE)
    for t in np.linspace(0.0, POSE_TE, 11):
        got, expected = segment.evaluate(t), reference.evaluate(t)
        assert_allclose(got.velocity[3:], expected.velocity, rtol=1e-12, atol=1e-15,
                        err_msg=f"angular velocity at t={t} must follow the short-way quintic")
        assert_allclose(got.acceleration[3:], expected.acceleration, rtol=1e-12, atol=1e-14,
                        err_msg=f"angular acceleration at t={t} must follow the short-way quintic")


def test_pose_segment_reverse_direction_turns_minus_two_degrees():
    segment = PoseSegment(P_END, P_START, POSE_TE)
    times = np.linspace(0.0, POSE_TE, 2_001)
    alpha = np.array([segment.evaluate(t).position[3] for t in times])
    assert_allclose(np.sum(wrap_angle(np.diff(alpha))), math.radians(-2.0), rtol=1e-9,
                    err_msg="alpha must turn by -2 deg from -179 deg to 179 deg")


def test_pose_segment_angles_lie_in_half_open_interval_on_dense_grid():
    segment = PoseSegment(P_START, P_END, POSE_TE)
    # Odd count: includes te/2, where alpha crosses 180 deg.
    for t in np.linspace(-0.5, POSE_TE + 0.5, 8_001):
        angles = segment.evaluate(t).position[3:]
        assert_array_equal(
            (angles > -math.pi) & (angles <= math.pi),
            True,
            err_msg=f"angles at t={t!r} must lie in (-pi, pi], got {angles!r}",
        )


def test_pose_segment_angles_lie_in_half_open_interval_at_the_crossing():
    """Evaluates at the floats next to the time where unwrapped alpha crosses pi."""
    segment = PoseSegment(P_START, P_END, POSE_TE)

    def unwrapped_alpha(t):
        return QuinticSegment.evaluate(segment, t).position[3]

    low, high = 0.0, POSE_TE
    for _ in range(200):  # bisection down to adjacent floats
        mid = 0.5 * (low + high)
        if unwrapped_alpha(mid) <= math.pi:
            low = mid
        else:
            high = mid
    t = low
    for _ in range(64):  # the crossing and the next floats beyond it
        angles = segment.evaluate(t).position[3:]
        assert_array_equal(
            (angles > -math.pi) & (angles <= math.pi),
            True,
            err_msg=f"angles at t={t!r} (unwrapped alpha - pi = "
                    f"{unwrapped_alpha(t) - math.pi!r}) must lie in (-pi, pi], got {angles!r}",
        )
        t = float(np.nextafter(t, math.inf))


def test_pose_segment_positions_behave_like_quintic_segment():
    V0 = np.array([0.1, -0.2, 0.05, 0.0, 0.01, -0.02])
    Ae = np.array([0.3, 0.0, -0.1, 0.02, 0.0, 0.0])
    segment = PoseSegment(P_START, P_END, POSE_TE, V0=V0, Ae=Ae)
    reference = QuinticSegment(P_START[:3], P_END[:3], POSE_TE, v0=V0[:3], ae=Ae[:3])
    for t in np.linspace(-0.3, POSE_TE + 0.3, 31):
        got, expected = segment.evaluate(t), reference.evaluate(t)
        for name in ("position", "velocity", "acceleration", "jerk"):
            assert_allclose(
                getattr(got, name)[:3],
                getattr(expected, name),
                rtol=1e-14,
                atol=1e-15,
                err_msg=f"position component {name} at t={t} must equal the QuinticSegment's",
            )
    assert_allclose(segment.evaluate(0.0).velocity, V0, atol=1e-15,
                    err_msg="PoseSegment must start with V0")
    assert_allclose(segment.evaluate(POSE_TE).acceleration, Ae, atol=1e-12,
                    err_msg="PoseSegment must end with Ae")


# --------------------------------------------------------------------------- 6. bad input


BAD_DURATIONS = [-1.0, 0.0, -0.0, math.nan, math.inf, -math.inf]


@pytest.mark.parametrize("te", BAD_DURATIONS)
def test_bad_duration_raises(te):
    with pytest.raises(ValueError, match="duration te must be positive and finite"):
        quintic_coefficients(0.0, 1.0, te)
    with pytest.raises(ValueError, match="duration te must be positive and finite"):
        QuinticSegment(0.0, 1.0, te)
    with pytest.raises(ValueError, match="duration te must be positive and finite"):
        PoseSegment(P_START, P_END, te)


@pytest.mark.parametrize("name", ["p0", "pe", "v0", "ve", "a0", "ae"])
@pytest.mark.parametrize("bad", [math.nan, math.inf], ids=["nan", "inf"])
def test_non_finite_boundary_value_raises(name, bad):
    kwargs = dict(p0=[0.0, 1.0], pe=[1.0, 2.0], v0=0.0, ve=0.0, a0=0.0, ae=0.0)
    kwargs[name] = [0.5, bad]
    with pytest.raises(ValueError, match=f"{name} must be finite"):
        quintic_coefficients(te=1.0, **kwargs)
    with pytest.raises(ValueError, match=f"{name} must be finite"):
        QuinticSegment(duration=1.0, **kwargs)


@pytest.mark.parametrize("segment_type", [QuinticSegment, PoseSegment])
def test_nan_time_raises(segment_type):
    segment = (QuinticSegment(0.0, 1.0, 1.0) if segment_type is QuinticSegment
               else PoseSegment(P_START, P_END, 1.0))
    with pytest.raises(ValueError, match="t must not be NaN"):
        segment.evaluate(math.nan)
    with pytest.raises(ValueError, match="t must not be NaN"):
        segment.position(math.nan)


@pytest.mark.parametrize("which", ["P0", "Pe"])
@pytest.mark.parametrize("bad_shape", [(5,), (7,), (2, 3), ()])
def test_pose_segment_wrong_shape_raises(which, bad_shape):
    bad = np.zeros(bad_shape)
    args = {"P0": P_START, "Pe": P_END}
    args[which] = bad
    with pytest.raises(ValueError, match=rf"{which} must have shape \(6,\)"):
        PoseSegment(args["P0"], args["Pe"], 1.0)


@pytest.mark.parametrize("which", ["P0", "Pe"])
@pytest.mark.parametrize("index", [0, 3])
def test_pose_segment_nan_raises(which, index):
    args = {"P0": P_START.copy(), "Pe": P_END.copy()}
    args[which][index] = math.nan
    with pytest.raises(ValueError, match=f"{which} must be finite"):
        PoseSegment(args["P0"], args["Pe"], 1.0)


@pytest.mark.parametrize(
    "v_max, a_max",
    [(0.0, 1.0), (-1.0, 1.0), (1.0, 0.0), (1.0, -2.0), (0.0, 0.0), (math.nan, 1.0),
     (1.0, math.nan)],
)
def test_duration_for_limits_non_positive_limits_raise(v_max, a_max):
    with pytest.raises(ValueError, match="limits must be positive"):
        duration_for_limits(1.0, v_max, a_max)


@pytest.mark.parametrize("distance", [math.nan, math.inf, -math.inf])
def test_duration_for_limits_non_finite_distance_raises(distance):
    with pytest.raises(ValueError, match="distance must be finite"):
        duration_for_limits(distance, 1.0, 1.0)


def test_pose_move_duration_respects_both_limits():
    from optiguide.trajectory import pose_move_duration

    P0 = np.zeros(6)
    P1 = np.array([0.3, 0.0, 0.0, 0.0, 0.0, math.radians(90.0)])
    te = pose_move_duration(P0, P1, 0.05, 0.1, 0.2, 0.4)
    segment = PoseSegment(P0, P1, te)
    times = np.linspace(0.0, te, 2001)
    speed = max(np.linalg.norm(segment.evaluate(t).velocity[:3]) for t in times)
    angular = max(np.linalg.norm(segment.evaluate(t).velocity[3:]) for t in times)
    assert speed <= 0.05 * (1 + 1e-9) and angular <= 0.2 * (1 + 1e-9)
    assert max(speed / 0.05, angular / 0.2) > 0.99 or te == pytest.approx(
        math.sqrt(10 / math.sqrt(3) * 0.3 / 0.1)), "one limit binds"
    assert pose_move_duration(P0, P0, 0.05, 0.1, 0.2, 0.4, minimum=0.01) == 0.01
