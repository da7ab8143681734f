"""The feed-forward controller's target (optiguide.systems.feedforward.feedforward_target):
the predicted set pose and its rate, and the bound on how far a stale estimate is
extrapolated (a blind estimate must not drive the arm on with its last velocity)."""

import numpy as np

from optiguide.estimation import ObjectMotionFilterConfig, ObjectMotionState
from optiguide.kinematics import pose_vector
from optiguide.systems.feedforward import feedforward_target

X_OE = np.eye(4)
X_OE[:3, 3] = (0.0, 0.0, 0.3)
V = np.array([0.0, 0.2, 0.0])  # the object along base y at 200 mm/s


def _motion(time=1.0):
    return ObjectMotionState.initial(np.eye(4), time, ObjectMotionFilterConfig(), velocity=V)


def test_target_is_the_set_pose_predicted_lead_ahead_with_the_objects_rate():
    P_hold = pose_vector(X_OE)
    correction, rate = feedforward_target(_motion(), 1.05, 0.02, X_OE, P_hold)
    np.testing.assert_allclose(correction[:3], V * 0.07, atol=1e-12)
    np.testing.assert_allclose(rate[:3], V, atol=1e-9)
    np.testing.assert_allclose(correction[3:], 0.0, atol=1e-12)


def test_stale_estimate_holds_the_target_at_the_horizon():
    P_hold = pose_vector(X_OE)
    horizon = 0.2
    within, rate_within = feedforward_target(_motion(), 1.1, 0.02, X_OE, P_hold, max_extrapolation=horizon)
    np.testing.assert_allclose(rate_within[:3], V, atol=1e-9)
    np.testing.assert_allclose(within[:3], V * 0.12, atol=1e-12)
    for t in (1.19, 1.5, 10.0):  # t + lead past the horizon: held, at rest
        held, rate = feedforward_target(_motion(), t, 0.02, X_OE, P_hold, max_extrapolation=horizon)
        np.testing.assert_allclose(held[:3], V * horizon, atol=1e-12)
        np.testing.assert_array_equal(rate, np.zeros(6))
    # Without the bound the same stale estimate runs on (what the bound prevents).
    unbounded, _ = feedforward_target(_motion(), 10.0, 0.02, X_OE, P_hold)
    assert unbounded[1] > 1.0


def test_colour_samples_without_a_usable_diode_do_not_renew_the_estimate():
    """The colour camera's per-sample update leaves the estimate (and its time) alone for
    a sample in which no diode is usable (dark, or out of view), as the time-multiplexed
    path skips such slots: so a blind estimate ages, and the target's bound on
    extrapolation holds it. (Before, such samples renewed the time every millisecond and
    a blind estimate was driven on without end.)"""
    from optiguide.estimation import update_simultaneous

    state = _motion(time=1.0)
    blind = np.full((4, 3), np.nan)
    covariances = np.repeat((1e-4**2 * np.eye(3))[None], 4, axis=0)
    for k in range(1, 1001):  # one second of samples without a usable diode
        state, counts = update_simultaneous(state, 1.0 + 0.001 * k, blind, blind, covariances,
                                            ObjectMotionFilterConfig())
        assert (counts.accepted, counts.gated, counts.invalid) == (0, 0, 4)
    assert state.time == 1.0
    np.testing.assert_array_equal(state.p, np.zeros(3))
    held, rate = feedforward_target(state, 2.0, 0.02, X_OE, pose_vector(X_OE), max_extrapolation=0.2)
    np.testing.assert_allclose(held[:3], V * 0.2, atol=1e-12)
    np.testing.assert_array_equal(rate, np.zeros(6))


def test_the_oracle_reports_the_true_object_motion_at_the_time_it_is_read():
    """The diagnostic ``visual.feedforward.object_motion: oracle``: the pose it is given,
    and the slide's velocity along O's x axis, stamped with the context's time."""
    from pydrake.math import RigidTransform

    from optiguide.systems.object_motion import ObjectMotionOracle, object_motion_from_vector

    from optiguide.cell import reference_cell
    from optiguide.kinematics import forward_kinematics
    from optiguide.reference import Q_REF

    # The slide's own geometry, independent of the oracle: X_BO(s) of the reference cell
    # with the slide along base y, differentiated numerically.
    cell = reference_cell(forward_kinematics(Q_REF), (0.0, 1.0, 0.0))
    s, speed, ds = 0.12, 0.25, 1e-6
    X_BO = RigidTransform(cell.X_BO(s))
    velocity = (cell.X_BO(s + ds)[:3, 3] - cell.X_BO(s - ds)[:3, 3]) / (2 * ds) * speed
    oracle = ObjectMotionOracle()
    context = oracle.CreateDefaultContext()
    oracle.GetInputPort("object_pose").FixValue(context, X_BO)
    oracle.GetInputPort("slide_velocity").FixValue(context, [speed])
    context.SetTime(3.21)
    motion = object_motion_from_vector(oracle.GetOutputPort("object_motion").Eval(context))
    assert motion.time == 3.21
    np.testing.assert_allclose(motion.pose_at(3.21), X_BO.GetAsMatrix4(), atol=1e-12)
    np.testing.assert_allclose(motion.v, velocity, atol=1e-9)
    np.testing.assert_array_equal(motion.w, np.zeros(3))
    # Predicted ahead, the pose is the slide's own a little further on.
    np.testing.assert_allclose(motion.pose_at(3.25)[:3, 3], cell.X_BO(s + speed * 0.04)[:3, 3], atol=1e-12)


def test_the_oracle_is_chosen_in_the_scenario_and_checked():
    import pytest

    from optiguide.control_diagram import build_control_diagram
    from optiguide.resources import resolve_scenario
    from optiguide.scenario import ScenarioError, load_scenario

    path = resolve_scenario("diagrams/fast_short.yaml")
    with pytest.raises(ScenarioError, match="visual.feedforward.object_motion"):
        load_scenario(path, ["visual.feedforward.object_motion=truth"])
    with pytest.raises(ScenarioError, match="feed-forward controller's"):
        load_scenario(path, ["visual.feedforward.object_motion=oracle", "visual.controller=seed"])
    control = build_control_diagram(load_scenario(path, ["visual.feedforward.object_motion=oracle"]),
                                    logging=False)
    assert "object_motion_oracle" in control.systems
    assert "object_motion_oracle" not in build_control_diagram(load_scenario(path), logging=False).systems


def test_the_acceleration_fed_forward_is_the_set_poses_second_derivative():
    """feedforward_acceleration: with the constant-acceleration estimate of a translating
    object, the object's acceleration (the set pose translates with O); zero past the
    horizon; with a turning object, the second difference of the correction itself."""
    from optiguide.systems.feedforward import feedforward_acceleration

    ca = ObjectMotionFilterConfig(motion_model="constant_acceleration")
    acceleration = np.array([0.0, -0.6, 0.1])
    motion = ObjectMotionState.initial(np.eye(4), 1.0, ca, velocity=V, acceleration=acceleration)
    np.testing.assert_allclose(feedforward_acceleration(motion, 1.05, 0.02, X_OE)[:3], acceleration, atol=1e-6)
    np.testing.assert_allclose(feedforward_acceleration(motion, 1.05, 0.02, X_OE)[3:], 0.0, atol=1e-9)
    np.testing.assert_array_equal(feedforward_acceleration(motion, 1.3, 0.02, X_OE, max_extrapolation=0.2),
                                  np.zeros(6))
    # The rate includes the acceleration's share over the lead.
    _, rate = feedforward_target(motion, 1.05, 0.02, X_OE, pose_vector(X_OE))
    np.testing.assert_allclose(rate[:3], V + acceleration * 0.07, atol=1e-9)
    # Turning at constant angular velocity: the second difference of the correction.
    turning = ObjectMotionState.initial(np.eye(4), 1.0, ca)
    turning.w[:] = (0.0, 0.0, 0.3)
    P_hold = pose_vector(X_OE)
    h = 1e-3
    second = (feedforward_target(turning, 1.1 + h, 0.0, X_OE, P_hold)[0]
              - 2 * feedforward_target(turning, 1.1, 0.0, X_OE, P_hold)[0]
              + feedforward_target(turning, 1.1 - h, 0.0, X_OE, P_hold)[0]) / h**2
    np.testing.assert_allclose(feedforward_acceleration(turning, 1.1, 0.0, X_OE), second, atol=1e-4)


def test_the_oracle_reports_the_programs_acceleration_for_the_constant_acceleration_model():
    from pydrake.math import RigidTransform

    from optiguide.slide import SlideTrajectory
    from optiguide.systems.object_motion import ObjectMotionOracle, object_motion_from_vector

    program = SlideTrajectory([0.0, 0.2], [0.1], ["B->A"], acceleration=0.5, dwell=1.0, start_time=1.0)
    X_BO = np.eye(4)
    X_BO[:3, :3] = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # O's x along base y
    for oracle, expected in ((ObjectMotionOracle(program), 0.5), (ObjectMotionOracle(), 0.0)):
        context = oracle.CreateDefaultContext()
        oracle.GetInputPort("object_pose").FixValue(context, RigidTransform(X_BO))
        oracle.GetInputPort("slide_velocity").FixValue(context, [0.05])
        context.SetTime(1.1)  # in the move's first ramp
        motion = object_motion_from_vector(oracle.GetOutputPort("object_motion").Eval(context))
        np.testing.assert_allclose(motion.a, [0.0, expected, 0.0], atol=1e-12)


def test_the_motion_model_is_chosen_in_the_scenario_and_checked():
    import pytest

    from optiguide.control_diagram import build_control_diagram
    from optiguide.estimation import MOTION_MODELS
    from optiguide.resources import resolve_scenario
    from optiguide.scenario import ScenarioError, load_scenario
    from optiguide.scenario_sections import MOTION_MODELS as SCENARIO_MOTION_MODELS

    assert SCENARIO_MOTION_MODELS == MOTION_MODELS
    path = resolve_scenario("diagrams/fast_short.yaml")
    with pytest.raises(ScenarioError, match="visual.feedforward.motion_model"):
        load_scenario(path, ["visual.feedforward.motion_model=constant_jerk"])
    with pytest.raises(ScenarioError, match="visual.feedforward.jerk_noise"):
        load_scenario(path, ["visual.feedforward.jerk_noise=0"])
    control = build_control_diagram(load_scenario(path, ["visual.feedforward.motion_model=constant_acceleration"]),
                                    logging=False)
    tg2 = control.systems["trajectory_generator_2"]
    assert tg2.HasInputPort("correction_acceleration")
    # The estimator runs the constant-acceleration filter (its packed state is that
    # model's), not the default one with a = 0.
    from optiguide.estimation import state_size

    estimator = control.systems["object_motion_estimator"]
    assert estimator._filter.motion_model == "constant_acceleration"
    assert estimator.CreateDefaultContext().get_discrete_state(0).size() == state_size("constant_acceleration")
    assert not build_control_diagram(load_scenario(path), logging=False).systems[
        "trajectory_generator_2"].HasInputPort("correction_acceleration")


def test_the_systems_target_and_rate_follow_their_inputs_and_cannot_be_changed_by_a_reader():
    """FeedforwardTarget computes (C, dC/dt) once per context (a cache entry): a new
    estimate at the same time gives the new target on both ports, the loop switched off
    gives zero before it was ever on, and the cached value is read-only."""
    import pytest

    from optiguide.systems.feedforward import FeedforwardTarget
    from optiguide.systems.object_motion import object_motion_vector

    P_hold = pose_vector(X_OE)
    system = FeedforwardTarget(X_OE, P_hold, lead_time=0.02)
    context = system.CreateDefaultContext()
    context.SetTime(1.05)
    enabled = system.GetInputPort("visual_loop_enabled")
    motion = system.GetInputPort("object_motion")
    enabled.FixValue(context, [1.0])
    motion.FixValue(context, object_motion_vector(_motion()))
    expected, expected_rate = feedforward_target(_motion(), 1.05, 0.02, X_OE, P_hold)
    np.testing.assert_array_equal(system.GetOutputPort("correction_target").Eval(context), expected)
    np.testing.assert_array_equal(system.GetOutputPort("correction_rate").Eval(context), expected_rate)
    moved = _motion()
    moved.p = moved.p + [0.01, 0.0, 0.0]
    motion.FixValue(context, object_motion_vector(moved))
    np.testing.assert_array_equal(system.GetOutputPort("correction_target").Eval(context),
                                  feedforward_target(moved, 1.05, 0.02, X_OE, P_hold)[0])
    target, _ = system._target(context)
    with pytest.raises(ValueError, match="read-only"):
        target += 1.0
    enabled.FixValue(context, [0.0])
    np.testing.assert_array_equal(system.GetOutputPort("correction_target").Eval(context), np.zeros(6))
