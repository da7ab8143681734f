"""The controller blocks (SPEC §8) alone, and the closed loop on the simulated cell."""

import math
from pathlib import Path

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from optiguide.control_law import add_to_pose, deadband, update_object_estimate
from optiguide.experiments.closed_loop import run_closed_loop
from optiguide.scenario import load_scenario
from optiguide.control_law import visual_pose_error
from optiguide.inverse_kinematics import LevenbergMarquardtIK
from optiguide.kinematics import AMTEC_R7, forward_kinematics, pose_difference, pose_from_vector, pose_vector
from optiguide.reference import Q_REF
from optiguide.systems.control import (
    CorrectionAccumulator,
    Deadband,
    ForwardKinematicsSystem,
    InverseKinematicsSystem,
    ProportionalController,
    TrajectoryGenerator2,
    VisualPoseDifference,
    initialize_trajectory_generator_1,
    pose_sum,
    trajectory_generator_1,
)
from optiguide.trajectory import PoseSegment

EXPERIMENT_1 = Path(__file__).resolve().parents[1] / "diagrams" / "experiment1.yaml"
STILL = ["slide.position_c=0.0", "slide.position_a=0.0"]


def test_the_ik_follows_the_measured_joints_while_its_command_is_not_passed_and_then_solves_from_there():
    """The console's supervisor tells the IK when its command is not what the robot is
    sent (halted, another mode): it then follows the arm, so that it resumes from it."""
    solver = LevenbergMarquardtIK(max_iterations=10)
    ik = InverseKinematicsSystem(solver, Q_REF, period=0.01)
    simulator = Simulator(ik)
    context = simulator.get_mutable_context()
    q_arm = np.asarray(Q_REF) + np.radians([10.0, -5.0, 5.0, 10.0, -10.0, 5.0, 20.0])
    P_target = pose_vector(forward_kinematics(np.asarray(Q_REF) + np.radians(1.0)))
    ik.GetInputPort("pose_commanded").FixValue(context, P_target)
    ik.GetInputPort("position_measured").FixValue(context, q_arm)
    passed = ik.GetInputPort("command_passed").FixValue(context, [0.0])
    simulator.AdvanceTo(0.0205)
    np.testing.assert_array_equal(ik.GetOutputPort("position_commanded").Eval(context), q_arm)
    np.testing.assert_array_equal(ik.GetOutputPort("ik_status").Eval(context), [0.0, 0.0, 1.0, 0.0])
    passed.GetMutableData().set_value(np.array([1.0]))
    simulator.AdvanceTo(0.0305)
    q = ik.GetOutputPort("position_commanded").Eval(context)
    expected = solver.solve(P_target, q_arm).q  # warm-started from the arm
    np.testing.assert_array_equal(q, expected)
    assert ik.GetOutputPort("ik_status").Eval(context)[2] == 1.0


def test_tg2_rests_on_its_target_while_its_command_is_not_passed():
    """The console's supervisor: while VB's command is not passed on, TG2 is at rest on
    C(n) (the console's TG1 takes the difference off), and moves again, from there, to
    the next target when it is."""
    tg2 = TrajectoryGenerator2(0.1, 0.01)
    simulator = Simulator(tg2)
    context = simulator.get_mutable_context()
    target = tg2.GetInputPort("correction_target").FixValue(context, np.full(6, 0.002))
    passed = tg2.GetInputPort("command_passed").FixValue(context, [1.0])
    simulator.AdvanceTo(0.0305)
    moving = tg2.GetOutputPort("correction").Eval(context).copy()
    assert 0.0 < moving[0] < 0.002, "mid-segment"
    passed.GetMutableData().set_value(np.array([0.0]))
    simulator.AdvanceTo(0.0405)
    np.testing.assert_array_equal(tg2.GetOutputPort("correction").Eval(context), np.full(6, 0.002))
    passed.GetMutableData().set_value(np.array([1.0]))
    simulator.AdvanceTo(0.0805)
    np.testing.assert_array_equal(tg2.GetOutputPort("correction").Eval(context), np.full(6, 0.002), "at rest")
    target.GetMutableData().set_value(np.full(6, 0.003))
    simulator.AdvanceTo(0.0905)
    assert 0.002 < tg2.GetOutputPort("correction").Eval(context)[0] < 0.003, "from there to the next target"


def test_deadband_zeroes_small_components_only():
    delta = np.array([0.0009, -0.0011, 0.0, np.radians(1.4), np.radians(-1.6), 0.0])
    filtered = deadband(delta, 0.001, np.radians(1.5))
    np.testing.assert_array_equal(filtered, [0.0, -0.0011, 0.0, 0.0, np.radians(-1.6), 0.0])
    system = Deadband(0.001, np.radians(1.5))
    context = system.CreateDefaultContext()
    system.get_input_port().FixValue(context, delta)
    np.testing.assert_array_equal(system.get_output_port().Eval(context), filtered)
    with pytest.raises(ValueError, match="thresholds"):
        deadband(delta, -1.0, 0.0)


def test_pose_addition_wraps_angles():
    P = np.array([0.0, 0.0, 0.0, np.radians(179.4), 0.0, 0.0])
    summed = add_to_pose(P, [0, 0, 0, np.radians(1.0), 0, 0])
    assert np.degrees(summed[3]) == pytest.approx(-179.6)


def test_pose_sum_block_adds_the_correction():
    block = pose_sum()
    context = block.CreateDefaultContext()
    P = np.array([0.4, -0.03, 0.26, np.radians(179.4), 0.01, 1.5])
    u = np.array([0.001, 0.0, -0.002, np.radians(1.0), 0.0, -0.01])
    block.GetInputPort("pose_desired").FixValue(context, P)
    block.GetInputPort("correction").FixValue(context, u)
    P_commanded = block.GetOutputPort("pose_commanded").Eval(context)
    np.testing.assert_array_equal(P_commanded, P + u)
    # Unwrapped (alpha 180.4 deg), the same pose as the wrapped sum.
    np.testing.assert_allclose(pose_from_vector(P_commanded), pose_from_vector(add_to_pose(P, u)), atol=1e-15)


def test_proportional_controller_and_visual_pose_difference_blocks():
    controller = ProportionalController(1.2)
    context = controller.CreateDefaultContext()
    controller.get_input_port().FixValue(context, [0.001, 0, 0, 0, 0, -0.02])
    np.testing.assert_allclose(controller.get_output_port().Eval(context), [0.0012, 0, 0, 0, 0, -0.024])
    with pytest.raises(ValueError, match="gain"):
        ProportionalController(0.0)
    difference = VisualPoseDifference()
    context = difference.CreateDefaultContext()
    X_OE = forward_kinematics(Q_REF)
    X_OE[:3, 3] = (0.01, -0.02, 0.15)
    P_BO = np.array([0.45, -0.05, 0.1, np.radians(179.0), 0.0, np.radians(90.0)])
    P_e = pose_vector(pose_from_vector(P_BO) @ X_OE) + np.array([0.002, 0, 0, np.radians(0.5), 0, 0])
    difference.GetInputPort("pose").FixValue(context, P_e)
    difference.GetInputPort("object_to_end_effector").FixValue(context, RigidTransform(X_OE))
    difference.GetInputPort("object_pose_estimate").FixValue(context, P_BO)
    delta = difference.GetOutputPort("delta_pose").Eval(context)
    np.testing.assert_allclose(delta, visual_pose_error(P_e, pose_from_vector(P_BO), X_OE), atol=1e-15)
    np.testing.assert_allclose(delta, [0.002, 0, 0, np.radians(0.5), 0, 0], atol=1e-12)


def test_inverse_and_forward_kinematics_blocks_update_every_10_ms():
    params = AMTEC_R7.with_d(4, 0.303)  # the controller's model need not be the plant's
    q_target = np.asarray(Q_REF) + np.radians([1.0, -0.5, 0.5, 1.0, -1.0, 0.5, 2.0])
    P_target = pose_vector(forward_kinematics(q_target, params))
    solver = LevenbergMarquardtIK(params, max_iterations=10)
    ik = InverseKinematicsSystem(solver, Q_REF, period=0.01)
    fk = ForwardKinematicsSystem(params, Q_REF, period=0.01)
    for block in (ik, fk):
        timing = block.GetUniquePeriodicDiscreteUpdateAttribute()
        assert (timing.period_sec(), timing.offset_sec()) == (0.01, 0.0)
    simulator = Simulator(ik)
    context = simulator.get_mutable_context()
    ik.GetInputPort("pose_commanded").FixValue(context, P_target)
    simulator.AdvanceTo(0.0005)  # the tick at 0
    q = ik.GetOutputPort("position_commanded").Eval(context).copy()
    iterations, residual, converged, step_limited = ik.GetOutputPort("ik_status").Eval(context)
    assert converged == 1.0 and 1 <= iterations <= 10 and step_limited == 0.0
    error = pose_difference(pose_vector(forward_kinematics(q, params)), P_target)
    assert np.linalg.norm(error[:3]) <= solver.position_tolerance, "IK -> FK round trip (position)"
    assert np.abs(error[3:]).max() <= solver.orientation_tolerance, "IK -> FK round trip (angles)"
    simulator.AdvanceTo(0.0095)
    np.testing.assert_array_equal(ik.GetOutputPort("position_commanded").Eval(context), q, "nothing between ticks")
    simulator = Simulator(fk)
    context = simulator.get_mutable_context()
    np.testing.assert_allclose(fk.GetOutputPort("pose").Eval(context), pose_vector(forward_kinematics(Q_REF, params)))
    fk.GetInputPort("position_measured").FixValue(context, q_target)
    simulator.AdvanceTo(0.0095)
    np.testing.assert_allclose(fk.GetOutputPort("pose").Eval(context), P_target, atol=1e-15)


def test_accumulator_skips_invalid_cycles_and_counts_them():
    X_OE_desired = pose_from_vector([0.01, -0.02, 0.15, np.radians(179.4), 0.0, np.radians(10.0)])
    accumulator = CorrectionAccumulator(np.zeros(6), period=0.1, offset=0.001, X_OE_desired=X_OE_desired)
    timing = accumulator.GetUniquePeriodicDiscreteUpdateAttribute()
    assert (timing.period_sec(), timing.offset_sec()) == (0.1, 0.001)
    simulator = Simulator(accumulator)
    context = simulator.get_mutable_context()
    accumulator.GetInputPort("correction_step").FixValue(context, [0.001, 0, 0, 0, 0, 0])
    accumulator.GetInputPort("visual_loop_enabled").FixValue(context, [1.0])
    accumulator.GetInputPort("delta_pose").FixValue(context, [0.0012, 0, 0, 0, 0, 0])
    valid = accumulator.GetInputPort("pose_valid")
    valid.FixValue(context, [1.0])
    simulator.AdvanceTo(0.05)
    np.testing.assert_array_equal(accumulator.GetOutputPort("cycle_counts").Eval(context), [0, 0, 0],
                                  "the event at 0.001 s: no camera cycle has ended, none counted")
    simulator.AdvanceTo(0.35)  # updates at 0.101, 0.201, 0.301
    np.testing.assert_array_equal(accumulator.GetOutputPort("last_cycle").Eval(context),
                                  [0.0012, 0, 0, 0, 0, 0, 1.0], "the Delta P_o a valid cycle used")
    valid.FixValue(context, [0.0])
    simulator.AdvanceTo(0.45)  # 0.401: invalid
    last_cycle = accumulator.GetOutputPort("last_cycle").Eval(context)
    assert np.isnan(last_cycle[:6]).all() and last_cycle[6] == 0.0, "an invalid cycle used no Delta P_o"
    correction = accumulator.GetOutputPort("correction_target").Eval(context)
    np.testing.assert_allclose(correction[0], 0.003, err_msg="three valid cycles accumulate")
    np.testing.assert_array_equal(accumulator.GetOutputPort("cycle_counts").Eval(context), [3, 1, 0])
    # X_BO,est(n) = X_BO,est(n-1) (+) u(n) (SPEC §8), three times: a pure translation of
    # the set pose translates the estimate by the same.
    np.testing.assert_allclose(
        accumulator.GetOutputPort("object_pose_estimate").Eval(context), [0.003, 0, 0, 0, 0, 0],
        atol=1e-15,
    )


def test_trajectory_generator_1_samples_the_quintic_every_10_ms_and_switches_the_loop_on():
    # Across alpha = 180 deg (the reference pose's neighbourhood): the short way.
    P_start = np.array([0.48, -0.03, 0.26, np.radians(179.4), np.radians(-0.3), np.radians(89.2)])
    P_goal = np.array([0.50, 0.01, 0.25, np.radians(-179.0), np.radians(0.5), np.radians(88.0)])
    tg1 = trajectory_generator_1(P_start, P_goal, duration=0.5, settle_time=0.2, period=0.01)
    simulator = Simulator(tg1)
    context = simulator.get_mutable_context()
    initialize_trajectory_generator_1(tg1, context, P_start)
    np.testing.assert_array_equal(tg1.GetOutputPort("pose_desired").Eval(context), P_start,
                                  err_msg="the start pose before the first tick")
    segment = PoseSegment(P_start, P_goal, 0.5)
    for k in range(1, 100):
        simulator.AdvanceTo(k * 0.01 - 0.0005)  # between the ticks at (k-1) and k
        P = tg1.GetOutputPort("pose_desired").Eval(context)
        error = pose_difference(P, segment.position((k - 1) * 0.01))
        assert np.abs(error).max() < 1e-12, f"tick {k - 1}: TG1 is the quintic sampled there ({error})"
        enabled = tg1.GetOutputPort("visual_loop_enabled").Eval(context)[0]
        assert enabled == (1.0 if (k - 1) * 0.01 >= 0.7 - 1e-9 else 0.0), f"loop switch at tick {k - 1}"
    held = pose_difference(tg1.GetOutputPort("pose_desired").Eval(context), P_goal)
    assert np.abs(held).max() < 1e-12, "holds the goal after the move (alpha the short way, +1.6 deg)"
    for name in ("pose_desired_sample", "visual_loop_enabled_sample"):
        timing = tg1.GetSubsystemByName(name).GetUniquePeriodicDiscreteUpdateAttribute()
        assert (timing.period_sec(), timing.offset_sec()) == (0.01, 0.0), name


def test_trajectory_generator_2_moves_smoothly_to_each_new_target():
    tg2 = TrajectoryGenerator2(move_duration=0.1, period=0.01)
    assert tg2.GetUniquePeriodicDiscreteUpdateAttribute().period_sec() == 0.01
    simulator = Simulator(tg2)
    context = simulator.get_mutable_context()
    target = tg2.GetInputPort("correction_target")
    target.FixValue(context, np.zeros(6))
    simulator.AdvanceTo(0.101)
    target.FixValue(context, [0.01, 0, 0, 0, 0, 0])  # C(n) appears at t_n + 1 ms
    values = {}
    for k in range(11, 22):
        simulator.AdvanceTo(k * 0.01 + 0.005)
        values[k] = tg2.get_output_port().Eval(context)[0]
    series = np.array(list(values.values()))
    assert np.all(np.diff(series) >= -1e-15), "monotonic"
    assert 0.0 < values[11] < 0.0005, "moves from the first tick on, gently (quintic)"
    assert values[20] == pytest.approx(0.01), "reaches C(n) one camera cycle after it appeared"


def test_noise_off_object_still_the_loop_holds_the_set_pose():
    scenario = load_scenario(EXPERIMENT_1, STILL + ["duration=6.0", "camera.disturbances=none"])
    summary = run_closed_loop(scenario, progress=False)
    loop_on = summary["tracking_error"]["loop_on"]
    assert loop_on["max_position_mm"] <= 0.1 and loop_on["max_angle_deg"] <= 0.05, loop_on


def test_noise_off_object_stepped_10_mm_ee_follows_and_settles():
    """Deadband 1 mm / 1.5 deg (Exp. 1). Measured, not asserted here: with the deadband
    at 0 even the noise-free loop keeps moving by a few mm (see the closing note: the
    IK's null-space steps, executed by seven independent FRAMP ramps, move the EE)."""
    scenario = load_scenario(EXPERIMENT_1, [
        "slide.position_c=0.0", "slide.position_a=0.010", "slide.dwell=4.0",
        "camera.disturbances=none",
    ])
    summary = run_closed_loop(scenario, progress=False)
    final = summary["tracking_error"]["final_second"]["max_abs_component"]
    assert summary["stable"]
    # Settles inside the deadband, component by component; 0.2 mm / 0.2 deg allow for
    # what the noise-free camera still gets wrong (diodes seen at four instants, A/D).
    assert max(final["x_mm"], final["y_mm"], final["z_mm"]) <= 1.0 + 0.2, final
    assert max(final["alpha_deg"], final["beta_deg"], final["gamma_deg"]) <= 1.5 + 0.2, final
    moved = summary["tracking_error"]["per_segment"]["B->A"]
    assert moved["max_position_mm"] > 2.0, "the step did disturb the EE (else this shows nothing)"


def test_wrong_d5_is_absorbed_by_the_accumulating_correction():
    """Controller d5 = 303 mm (true 305), deadband 1 mm, object still: the EE's true pose
    relative to the object stays within the deadband plus noise of the set pose."""
    scenario = load_scenario(EXPERIMENT_1, STILL + [
        "duration=12.0", "controller.d=[0.335, 0, 0.3, 0, 0.303, 0, 0.2]",
    ])
    summary = run_closed_loop(scenario, progress=False)
    assert summary["stable"]
    assert summary["tracking_error"]["loop_on"]["max_position_mm"] > 1.5, (
        "the wrong model puts the EE ~2 mm off at first (else this shows nothing)"
    )
    assert summary["tracking_error"]["final_second"]["max_position_mm"] <= 1.0 + 1.0
    assert summary["corrections_applied"] > 100


def test_reference_pose_with_noise_never_corrects_by_a_full_turn():
    scenario = load_scenario(EXPERIMENT_1, STILL + ["duration=8.0", "visual.deadband_position=0.0",
                                                    "visual.deadband_angle=0.0"])
    summary = run_closed_loop(scenario, progress=False)
    assert summary["tracking_error"]["loop_on"]["max_angle_deg"] < 5.0, (
        "alpha ~ 179.4 deg: a naive angle difference would correct by ~360 deg"
    )


def test_block_periods_follow_spec_section_1():
    """IK, FK, TG1, TG2 every 10 ms; the correction every 100 ms (one A/D sample after
    the camera's cycle ends); the robot block and the camera's A/D record every 1 ms, the
    camera's evaluation of the record once per 100 ms cycle."""
    from optiguide.control_diagram import build_control_diagram

    scenario = load_scenario(EXPERIMENT_1)
    control = build_control_diagram(scenario)
    expected = {
        "inverse_kinematics": (0.01, 0.0), "forward_kinematics": (0.01, 0.0),
        "trajectory_generator_2": (0.01, 0.0),
        "correction": (0.1, 0.001), "stereo_camera": (0.1, 0.0005),
    }
    for name, timing in expected.items():
        attribute = control.systems[name].GetUniquePeriodicDiscreteUpdateAttribute()
        assert (attribute.period_sec(), attribute.offset_sec()) == pytest.approx(timing), name
    for name in ("pose_desired_sample", "visual_loop_enabled_sample"):
        attribute = control.systems["trajectory_generator_1"].GetSubsystemByName(name) \
            .GetUniquePeriodicDiscreteUpdateAttribute()
        assert (attribute.period_sec(), attribute.offset_sec()) == (0.01, 0.0), f"TG1 {name}"
    record = control.station.diagram.GetSubsystemByName("camera_sample_record").GetSubsystemByName("hold")
    timing = record.GetUniquePeriodicDiscreteUpdateAttribute()
    assert (timing.period_sec(), timing.offset_sec()) == (0.001, 0.0), "the A/D samples every 1 ms"
    ramp = control.station.powercube.GetUniquePeriodicDiscreteUpdateAttribute()
    assert ramp.period_sec() == 0.001, "the robot block ticks every 1 ms"
    assert control.station.plant.time_step() == 0.001


def test_ik_block_updates_exactly_every_10_ms():
    from optiguide.control_diagram import build_control_diagram

    control = build_control_diagram(load_scenario(EXPERIMENT_1))
    simulator = Simulator(control.diagram)
    context = simulator.get_mutable_context()
    control.initialize(context)
    ik = control.systems["inverse_kinematics"]
    ik_context = ik.GetMyContextFromRoot(context)
    previous = ik.GetOutputPort("position_commanded").Eval(ik_context).copy()
    changes = []
    for k in range(1, 61):
        simulator.AdvanceTo(k * 0.001 + 0.0005)
        q = ik.GetOutputPort("position_commanded").Eval(ik_context).copy()
        if not np.array_equal(q, previous):
            changes.append(k)
        previous = q
    assert changes and all(k % 10 == 0 for k in changes), f"IK output changed at ms {changes}"



def test_the_estimate_update_moves_the_set_pose_by_the_correction_step():
    """SPEC §8 step 6 on SE(3): pose(X_BO,est(n) X_OE,desired) = pose(X_BO,est(n-1)
    X_OE,desired) + u, so the estimate stays where the robot is sent (P_soll + C); the
    old rule (u added to the estimate's own 6-vector) turns an angle step about O's
    origin and moves the set pose's position by the lever (~16 cm x angle)."""
    X_OE_desired = pose_from_vector([-0.01, 0.0, 0.16, np.radians(179.4), np.radians(-0.3), np.radians(89.2)])
    P_BO = np.array([0.48, -0.03, 0.1, 0.0, 0.0, np.radians(90.0)])
    u = np.array([0.001, -0.0005, 0.0002, np.radians(0.5), np.radians(-0.3), np.radians(0.2)])
    set_pose = pose_vector(pose_from_vector(P_BO) @ X_OE_desired)
    moved = update_object_estimate(P_BO, u, X_OE_desired, "set_pose")
    np.testing.assert_allclose(pose_vector(pose_from_vector(moved) @ X_OE_desired), set_pose + u, atol=1e-12)
    old = update_object_estimate(P_BO, u, X_OE_desired, "object_vector")
    np.testing.assert_allclose(old, P_BO + u, atol=1e-15)
    lever = np.linalg.norm(pose_vector(pose_from_vector(old) @ X_OE_desired)[:3] - (set_pose + u)[:3])
    assert lever > 0.5e-3, f"the old rule moves the set pose's position by the lever, {lever * 1e3:.2f} mm"
    with pytest.raises(ValueError, match="estimate update"):
        update_object_estimate(P_BO, u, X_OE_desired, "sideways")


def test_the_accumulator_counts_no_cycle_before_the_first_one_ends_in_a_run_started_late():
    """Started at t0 = 5 s: its event at 5.001 s precedes the run's first camera cycle
    (it ends at 5.1 s) and is not counted or applied (found in review: the guard was on
    the absolute time)."""
    accumulator = CorrectionAccumulator(np.zeros(6), period=0.1, offset=0.001, X_OE_desired=np.eye(4))
    simulator = Simulator(accumulator)
    context = simulator.get_mutable_context()
    context.SetTime(5.0)
    for name, value in (("correction_step", [0.001, 0, 0, 0, 0, 0]), ("visual_loop_enabled", [1.0]),
                        ("delta_pose", np.zeros(6)), ("pose_valid", [1.0])):
        accumulator.GetInputPort(name).FixValue(context, value)
    simulator.Initialize()
    simulator.AdvanceTo(5.05)
    np.testing.assert_array_equal(accumulator.GetOutputPort("cycle_counts").Eval(context), [0, 0, 0])
    simulator.AdvanceTo(5.15)
    np.testing.assert_array_equal(accumulator.GetOutputPort("cycle_counts").Eval(context), [1, 0, 0])


def test_the_ik_block_reports_a_step_cut_to_what_the_modules_can_execute():
    """ik_status[3]: the step was cut to the per-period joint limit (the modules' Vel%),
    and the IK then says not converged (the run summary counts these apart)."""
    params = AMTEC_R7
    q_target = np.asarray(Q_REF) + np.radians([5.0, -3.0, 3.0, 5.0, -5.0, 3.0, 8.0])
    solver = LevenbergMarquardtIK(params, max_iterations=10, max_joint_step=np.radians(0.1))
    ik = InverseKinematicsSystem(solver, Q_REF, period=0.01)
    simulator = Simulator(ik)
    context = simulator.get_mutable_context()
    ik.GetInputPort("pose_commanded").FixValue(context, pose_vector(forward_kinematics(q_target, params)))
    simulator.AdvanceTo(0.0005)
    _, _, converged, step_limited = ik.GetOutputPort("ik_status").Eval(context)
    assert step_limited == 1.0 and converged == 0.0
    q = ik.GetOutputPort("position_commanded").Eval(context)
    assert np.abs(q - Q_REF).max() <= np.radians(0.1) + 1e-12


def test_the_null_space_budget_scales_with_the_targets_step():
    """null_space_budget_with_target_step: nothing for a target at rest (also unbounded),
    in proportion below the full-budget step (mm or deg, the larger, angles wrapped), the
    whole budget from it on; bad input refused."""
    from optiguide.redundancy import null_space_budget_with_target_step as budget

    assert budget(1e-4, np.zeros(6), 0.1) == 0.0
    assert budget(math.inf, np.zeros(6), 0.1) == 0.0
    assert budget(1e-4, [0.02e-3, 0, 0, 0, 0, 0], 0.1) == pytest.approx(0.2e-4)
    assert budget(1e-4, [0, -0.05e-3, 0, 0, math.radians(0.08), 0], 0.1) == pytest.approx(0.8e-4)
    assert budget(1e-4, [0, 0, 3e-3, 0, 0, 0], 0.1) == pytest.approx(1e-4)
    assert budget(math.inf, [0, 0, 3e-3, 0, 0, 0], 0.1) == math.inf
    for bad in ([0.0] * 5, [math.nan] + [0.0] * 5):
        with pytest.raises(ValueError, match="target_step"):
            budget(1e-4, bad, 0.1)
    with pytest.raises(ValueError, match="full_budget_step"):
        budget(1e-4, np.zeros(6), 0.0)
    with pytest.raises(ValueError, match="step_limit"):
        budget(-1.0, np.zeros(6), 0.1)


def test_the_ik_block_spends_the_null_space_budget_with_the_targets_motion():
    """With null_space_full_budget_step the IK block passes the scaled budget: the first
    call, a target step of a tenth of the full-budget step, is the solver's with a tenth
    of the budget; then, under +-1 um of target jitter (steps of at most 2 um, a fiftieth
    of the full step), the arm walks along its null space about a fiftieth as fast as
    with the per-call budget (measured: 2.0e-3 against 4.0e-5 rad over 20 calls)."""
    from optiguide.redundancy import null_space_budget_with_target_step

    solver = LevenbergMarquardtIK(max_iterations=10, null_space_step_limit=1e-4)
    P_start = pose_vector(forward_kinematics(Q_REF))
    P_target = P_start + np.r_[0.01e-3, 0.0, 0.0, 0.0, 0.0, 0.0]  # 0.01 mm: a tenth of 0.1
    runs = {}
    for full_step in (None, 0.1):
        ik = InverseKinematicsSystem(solver, Q_REF, period=0.01, null_space_full_budget_step=full_step)
        simulator = Simulator(ik)
        context = simulator.get_mutable_context()
        target = ik.GetInputPort("pose_commanded").FixValue(context, P_target)
        simulator.AdvanceTo(0.0005)  # the first call only
        first = ik.GetOutputPort("position_commanded").Eval(context).copy()
        for k in range(1, 21):
            target.GetMutableData().set_value(P_target + np.r_[(-1) ** k * 1e-6, 0.0, 0.0, 0.0, 0.0, 0.0])
            simulator.AdvanceTo(0.0005 + 0.01 * k)
        runs[full_step] = first, np.abs(ik.GetOutputPort("position_commanded").Eval(context) - first).max()
    expected = solver.solve(P_target, Q_REF, null_space_step_limit=null_space_budget_with_target_step(
        1e-4, P_target - P_start, 0.1)).q
    np.testing.assert_array_equal(runs[0.1][0], expected)
    per_call = solver.solve(P_target, Q_REF)
    np.testing.assert_array_equal(runs[None][0], per_call.q)
    assert per_call.null_space_motion > 0.0 and not np.array_equal(expected, per_call.q)
    walked, scaled = runs[None][1], runs[0.1][1]
    assert walked > 1e-3, f"the per-call budget should walk under jitter (moved {walked:.2e} rad)"
    assert scaled < 0.03 * walked, (scaled, walked)


def test_the_ik_block_measures_the_targets_step_with_its_angles_wrapped():
    """The reference pose has alpha near 179.4 deg: a target whose alpha is given 2 pi
    further on (the same pose) is no step at all, and a 0.01 mm step beside it gets the
    same scaled budget as without the 2 pi."""
    solver = LevenbergMarquardtIK(max_iterations=10, null_space_step_limit=1e-4)
    P_target = pose_vector(forward_kinematics(Q_REF)) + np.r_[0.01e-3, 0.0, 0.0, 0.0, 0.0, 0.0]
    first = []
    for turn in (0.0, 2.0 * math.pi):
        ik = InverseKinematicsSystem(solver, Q_REF, period=0.01, null_space_full_budget_step=0.1)
        simulator = Simulator(ik)
        context = simulator.get_mutable_context()
        ik.GetInputPort("pose_commanded").FixValue(context, P_target + np.r_[0.0, 0.0, 0.0, turn, 0.0, 0.0])
        simulator.AdvanceTo(0.0005)
        first.append(ik.GetOutputPort("position_commanded").Eval(context).copy())
    np.testing.assert_allclose(first[1], first[0], atol=1e-12)


def test_the_scenario_option_reaches_the_ik_block():
    """controller.inverse_kinematics.null_space_budget: per_call gives the block no scaling
    (the solver's budget in every call), with_target_motion the configured full step."""
    from optiguide.control_diagram import make_inverse_kinematics_system

    for option, expected in (("per_call", None), ("with_target_motion", 0.1)):
        scenario = load_scenario(EXPERIMENT_1, [f"controller.inverse_kinematics.null_space_budget={option}"])
        assert make_inverse_kinematics_system(scenario, Q_REF)._full_budget_step == expected, option
    scenario = load_scenario(EXPERIMENT_1, ["controller.inverse_kinematics.null_space_budget=with_target_motion",
                                            "controller.inverse_kinematics.null_space_full_budget_step=0.4"])
    assert make_inverse_kinematics_system(scenario, Q_REF)._full_budget_step == 0.4


def test_the_run_logs_tgs_output_one_camera_cycle_behind_its_target():
    # signals["correction"] is the correction target C(n); signals["correction_tg2"] is
    # TG2's P_kor, the quintic that reaches C(n) one camera cycle after it appears
    # (SPEC §8 step 7). Noise off, started 2 mm off, k = 0.5, a small deadband: the loop corrects
    # for a few cycles, then C holds and TG2 arrives on it.
    import dataclasses

    from optiguide.analysis.gain_search import START_OFFSET
    from optiguide.experiments.closed_loop import run_closed_loop_with_signals

    scenario = load_scenario("stationary_no_deadband", ["duration=5", "camera.disturbances=none", "visual.gain=0.5"])
    scenario = dataclasses.replace(scenario, visual=dataclasses.replace(
        scenario.visual, initial_offset=list(START_OFFSET), deadband_position=5e-4,
        deadband_angle=math.radians(0.3))).validate()
    _, signals = run_closed_loop_with_signals(scenario, progress=False, twin=False)
    target, tg2, times = signals["correction"], signals["correction_tg2"], signals["time"]
    jumps = np.flatnonzero(np.any(np.diff(target, axis=0) != 0.0, axis=1)) + 1
    assert 2 <= len(jumps) and times[jumps[-1]] < times[-1] - 0.5, "the loop must correct, then hold"
    last = jumps[-1]
    assert not np.allclose(tg2[last], target[last], atol=1e-7), "TG2 must not be on a new target at once"
    later = int(np.searchsorted(times, times[last] + 0.1 - 1e-9))
    np.testing.assert_allclose(tg2[later:], np.broadcast_to(target[last], tg2[later:].shape), atol=1e-12,
                               err_msg="TG2 must reach C(n) one camera cycle after it appeared and stay")
    np.testing.assert_array_less(1e-7, np.abs(tg2[last:later] - target[last]).max(axis=1),
                                 err_msg="and not before")
