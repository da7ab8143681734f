"""The operator console: the supervisor's logic alone, and the whole console driven
through the Meshcat API (the websocket messages a browser would send), no browser."""

import contextlib
import math
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest

from optiguide.supervisor import (
    HAND,
    JOINT_LIMIT_MARGIN,
    ONLINE,
    VB,
    SupervisorState,
    hand_command,
    operator_input,
    supervise,
)
from optiguide.experiments.console_run import Console
from optiguide.systems.console import DiodeScreens
from optiguide.inverse_kinematics import LevenbergMarquardtIK
from optiguide.kinematics import AMTEC_R7, forward_kinematics, pose_vector
from optiguide.reference import Q_REF
from optiguide.scenario import load_scenario
from optiguide.robot_blocks import PowerCubeCan

REPOSITORY = Path(__file__).resolve().parents[1]
STATIONARY = REPOSITORY / "diagrams" / "stationary.yaml"


def test_halt_latches_in_every_mode_until_reset():
    ik = LevenbergMarquardtIK(max_iterations=20)
    for mode in (HAND, ONLINE, VB):
        state = SupervisorState.at_start(Q_REF, mode=mode)
        moved = Q_REF + 0.1
        state, out = supervise(state, operator_input(halt=True), moved, Q_REF + 0.3, Q_REF, ik)
        assert out.halt and np.allclose(out.position_commanded, moved), "held where it was"
        for _ in range(3):  # jogs, mode changes and Init are ignored while halted
            state, out = supervise(state, operator_input(mode="online", init=True, hand_offsets_deg=[10] * 7),
                                   Q_REF, Q_REF + 0.3, Q_REF, ik)
            assert out.halt and np.allclose(out.position_commanded, moved)
        state, out = supervise(state, operator_input(reset=True), moved, moved, Q_REF, ik)
        assert not out.halt and state.mode == mode


def test_vb_s_command_passed_again_starts_at_the_measured_joints():
    """In the cycle VB's command reaches the robot again the supervisor sends the arm's
    own joints: the IK's output may still be what it solved before it saw the halt
    (a Reset in the cycle after the Halt)."""
    ik = LevenbergMarquardtIK(max_iterations=20)
    state = SupervisorState.at_start(Q_REF, mode=VB)
    q_arm, q_visual = np.asarray(Q_REF) + 0.01, np.asarray(Q_REF) + 0.05
    state, out = supervise(state, operator_input(), q_arm, q_visual, Q_REF, ik)
    assert out.visual_command_passed and np.array_equal(out.position_commanded, q_visual), "VB: the IK's"
    state, out = supervise(state, operator_input(halt=True), q_arm, q_visual, Q_REF, ik)
    assert not out.visual_command_passed and np.array_equal(out.position_commanded, q_arm)
    state, out = supervise(state, operator_input(reset=True), q_arm, q_visual, Q_REF, ik)
    assert out.visual_command_passed and np.array_equal(out.position_commanded, q_arm), "passed again: the arm's"
    state, out = supervise(state, operator_input(), q_arm, q_visual, Q_REF, ik)
    assert np.array_equal(out.position_commanded, q_visual), "from the next cycle on: the IK's"


def test_a_reset_in_the_cycle_a_fault_is_first_seen_does_not_release_it():
    """The robot halted itself (a fault over CAN) and the operator's Reset arrive in the
    same cycle: the halt is latched and stays (the Reset was for an earlier state)."""
    ik = LevenbergMarquardtIK(max_iterations=20)
    state = SupervisorState.at_start(Q_REF, mode=VB)
    state, out = supervise(state, operator_input(reset=True), Q_REF, Q_REF, Q_REF, ik, robot_halted=True)
    assert out.halt and not out.visual_command_passed and "halted itself" in out.message
    state, out = supervise(state, operator_input(reset=True), Q_REF, Q_REF, Q_REF, ik, robot_halted=True)
    assert not out.halt, "the next Reset releases it"


def test_a_reset_or_the_same_mode_while_not_halted_holds_the_arm_where_it_is():
    """The panel zeroes the jog sliders on every Reset and mode click; the supervisor
    re-references then, so the arm holds where it is (found in review: a Reset while not
    halted, or a click on the current mode, sent it back by the whole jog, 30 deg at q1)."""
    ik = LevenbergMarquardtIK(max_iterations=20)
    for press in (dict(reset=True), dict(mode="hand")):
        state = SupervisorState.at_start(Q_REF, mode=HAND)
        state, out = supervise(state, operator_input(hand_offsets_deg=[30.0, 0, 0, 0, 0, 0, -10.0]),
                               Q_REF, Q_REF, Q_REF, ik)
        moved = np.array(out.position_commanded)
        assert moved[0] - Q_REF[0] == pytest.approx(math.radians(30.0)), press
        state, out = supervise(state, operator_input(**press), moved, moved, Q_REF, ik)  # the sliders now at 0
        assert not out.halt and np.allclose(out.position_commanded, moved), press
        state, out = supervise(state, operator_input(), moved, moved, Q_REF, ik)
        assert np.allclose(out.position_commanded, moved), press
    # Init and a click on Hand in the same read: Init's start configuration stands.
    state, out = supervise(state, operator_input(init=True, mode="hand"), moved, moved, Q_REF, ik)
    assert np.allclose(out.position_commanded, Q_REF)


def test_halt_and_reset_read_together_while_halted_stay_halted():
    """Found in review: with the supervisor halted, a Halt and a Reset in the same 10 ms
    read released the modules."""
    ik = LevenbergMarquardtIK(max_iterations=20)
    state = SupervisorState.at_start(Q_REF, mode=HAND)
    state, out = supervise(state, operator_input(halt=True), Q_REF, Q_REF, Q_REF, ik)
    state, out = supervise(state, operator_input(halt=True, reset=True), Q_REF, Q_REF, Q_REF, ik)
    assert out.halt
    state, out = supervise(state, operator_input(reset=True), Q_REF, Q_REF, Q_REF, ik)
    assert not out.halt


def test_operator_values_out_of_range_or_not_numbers_do_not_reach_the_modules():
    """A websocket client can set a Meshcat slider to any number (found in review: 400 deg
    drove q1 53 deg past the slider's range; NaN as Vel% reached the plant's ramps, as an
    Online offset it ended the console). Jogs are clamped to the sliders' ranges, a jog
    that is not a number holds the arm, a ramp value that is not a number keeps the last."""
    from optiguide.supervisor import HAND_RANGE_DEG, MODE_REQUEST

    ik = LevenbergMarquardtIK(max_iterations=20)
    state = SupervisorState.at_start(Q_REF, mode=HAND, ramp_percent=(30.0, 40.0))
    state, out = supervise(state, operator_input(hand_offsets_deg=[400.0] + [0.0] * 6, velocity_percent=30.0,
                                                 acceleration_percent=40.0), Q_REF, Q_REF, Q_REF, ik)
    assert out.position_commanded[0] - Q_REF[0] == pytest.approx(math.radians(HAND_RANGE_DEG))
    held = np.array(out.position_commanded)
    for bad in (math.nan, math.inf):
        u = operator_input(hand_offsets_deg=[bad] + [0.0] * 6, velocity_percent=bad, acceleration_percent=55.0)
        state, out = supervise(state, u, held, held, Q_REF, ik)
        assert np.array_equal(out.position_commanded, held) and "not a number" in out.message
        assert out.ramp_percent == (30.0, 55.0), out.ramp_percent
    u = operator_input(mode="online")
    state, out = supervise(state, u, held, held, Q_REF, ik)
    u = operator_input(online_offsets=[math.nan, 0, 0, 0, 0, 0])
    u[MODE_REQUEST] = math.nan
    state, out = supervise(state, u, held, held, Q_REF, ik)
    assert state.mode == ONLINE and np.array_equal(out.position_commanded, held)
    assert np.all(np.isfinite(out.position_commanded)) and all(math.isfinite(v) for v in out.ramp_percent)


def test_hand_jog_is_clamped_inside_the_joint_limits():
    limit = AMTEC_R7.joint_limits_array
    q = hand_command(Q_REF, [400.0, -400.0, 400.0, -400.0, 400.0, -400.0, 400.0])
    np.testing.assert_allclose(np.abs(q), limit - JOINT_LIMIT_MARGIN)


def _click(meshcat, name):
    meshcat._InjectWebsocketMessage(msgpack.packb({"type": "button", "name": name}))


def _slide(meshcat, name, value):
    meshcat._InjectWebsocketMessage(msgpack.packb({"type": "slider", "name": name, "value": float(value)}))


@pytest.fixture
def console(tmp_path):
    """A console of its own for every test (about 1 s to build): no test depends on what
    another left behind."""
    scenario = load_scenario(STATIONARY, ["duration=0"])
    console = Console(scenario, tmp_path, realtime_rate=0.0, say=lambda m: None)
    console.advance(1.5)  # TG1 has nothing to do: the object rests at the start pose
    return console


def _console(tmp_path, overrides, settle: float = 1.5) -> Console:
    console = Console(load_scenario(STATIONARY, ["duration=0", *overrides]), tmp_path, realtime_rate=0.0,
                      say=lambda m: None)
    console.advance(settle)
    return console


@pytest.mark.parametrize("percent", [0.5, 12.55])
def test_the_ramp_sliders_keep_the_scenarios_vel_acc_until_moved(tmp_path, percent):
    """A scenario's Vel%/Acc% reach the modules as they are, not rounded to a slider's
    step (found in review: 0.5 % ran at 1 %, 12.5 % at 13 %); moved, the slider's value."""
    console = _console(tmp_path, [f"robot.velocity_percent={percent}", f"robot.acceleration_percent={percent}"],
                       settle=0.1)
    supervisor = console.supervisor
    ramp = supervisor.GetOutputPort("ramp_percent")
    np.testing.assert_array_equal(ramp.Eval(supervisor.GetMyContextFromRoot(console.context)), [percent, percent])
    _slide(console.meshcat, "Vel%", 30.0)
    console.advance(0.05)
    np.testing.assert_allclose(ramp.Eval(supervisor.GetMyContextFromRoot(console.context)), [30.0, percent])


def _end_effector(console) -> np.ndarray:
    return pose_vector(forward_kinematics(np.array(console.port("robot.position_measured"))))


def test_vb_off_holds_the_robot_and_vb_on_lets_the_loop_correct(tmp_path):
    """The object estimate starts 2 mm off along base x (noise off): TG1 takes the EE to
    where that estimate puts the set pose; with VB off it stays there after the loop's
    switch-on time, with VB on the visual correction moves it the 2 mm back."""
    console = _console(tmp_path, ["camera.disturbances=none", "visual.initial_offset=[0.002, 0, 0, 0, 0, 0]"],
                       settle=0.0)
    start = _end_effector(console)
    assert console.mode == "vb"
    _click(console.meshcat, "VB on/off")  # off, before TG1 has moved
    console.advance(4.0)  # TG1 done and well past the loop's switch-on
    held = _end_effector(console)
    np.testing.assert_allclose((held[:3] - start[:3]) * 1e3, [2.0, 0.0, 0.0], atol=0.05,
                               err_msg="TG1 placed the EE at the offset estimate's set pose")
    console.advance(2.0)
    np.testing.assert_allclose(_end_effector(console)[:3], held[:3], atol=1e-5,
                               err_msg="VB off: no visual correction moves the robot")
    _click(console.meshcat, "VB on/off")  # on
    console.advance(3.0)
    moved = (_end_effector(console)[:3] - held[:3]) * 1e3
    np.testing.assert_allclose(moved, [-2.0, 0.0, 0.0], atol=0.1,
                               err_msg=f"VB on: the loop removes the 2 mm offset (moved {moved} mm)")


def test_vb_off_holds_the_feedforward_controllers_correction(tmp_path):
    """With ``visual.controller: feedforward`` VB off holds the correction the loop had
    reached (as the seed's accumulator does), instead of driving the EE back to TG1's
    goal (the offset estimate's set pose, 2 mm off)."""
    console = _console(tmp_path, ["camera.disturbances=none", "visual.controller=feedforward",
                                  "visual.initial_offset=[0.002, 0, 0, 0, 0, 0]"], settle=0.0)
    start = _end_effector(console)
    console.advance(6.0)  # TG1 to the offset pose, the loop on, the offset removed
    corrected = _end_effector(console)
    np.testing.assert_allclose((corrected[:3] - start[:3]) * 1e3, 0.0, atol=0.2,
                               err_msg="the feed-forward loop put the EE back on the set pose")
    _click(console.meshcat, "VB on/off")  # off
    console.advance(3.0)
    np.testing.assert_allclose((_end_effector(console)[:3] - corrected[:3]) * 1e3, 0.0, atol=0.05,
                               err_msg="VB off holds the correction")


def test_okp_runs_the_calibration_and_mode_vb_gives_the_robot_back_to_the_loop(tmp_path):
    console = _console(tmp_path, ["camera.disturbances=none"])
    _click(console.meshcat, "Mode: Hand")
    console.advance(0.05)
    _slide(console.meshcat, "Hand q1 [deg]", 3.0)
    console.advance(1.0)
    jogged = np.array(console.port("robot.position_measured"))
    _click(console.meshcat, "Mode: OKP")
    console.advance(0.5)
    assert console.mode == "okp"
    console.wait_for_calibration(timeout=120)
    console.advance(0.2)
    assert console.calibration_result is not None and console.calibration_error is None, console.calibration_error
    assert any(name.startswith("IKP/OKP done") for name in console.meshcat.GetButtonNames())
    np.testing.assert_allclose(console.port("robot.position_measured"), jogged, atol=np.radians(0.05),
                               err_msg="held during OKP")
    _click(console.meshcat, "Mode: VB")
    console.advance(3.0)
    assert console.mode == "vb"
    q = np.array(console.port("robot.position_measured"))
    assert abs(math.degrees(q[0] - jogged[0])) > 2.5, "Mode: VB: the loop's IK takes the jog back"


def test_hand_jog_moves_halt_holds_reset_releases(console):
    meshcat = console.meshcat
    _click(meshcat, "Mode: Hand")
    console.advance(0.05)
    assert console.mode == "hand"
    q0 = np.array(console.port("robot.position_measured"))
    _slide(meshcat, "Hand q1 [deg]", 10.0)
    console.advance(0.4)
    moving = np.array(console.port("robot.velocity_estimated"))
    assert abs(moving[0]) > 0.05, "joint 1 jogs"
    _click(meshcat, "Halt")
    clicked = console.context.get_time()
    while not console.halted:
        console.advance(0.001)
    # The panel reads every 10 ms (offset 5 ms) and the supervisor acts at its next 10 ms.
    assert console.context.get_time() - clicked <= 0.0151
    q_at_halt = np.array(console.port("robot.position_measured"))
    console.advance(0.010)  # one 10 ms cycle: the modules' HALT has stopped the arm
    stopped = np.array(console.port("robot.velocity_estimated"))
    assert abs(stopped[0]) < 0.05 * abs(moving[0]), f"joint 1 still at {stopped[0]:.4f} rad/s after Halt"
    # What is left is the position loop settling on the held set point: within 0.05 deg.
    assert abs(console.port("robot.position_measured")[0] - q_at_halt[0]) < math.radians(0.05)
    q_halt = np.array(console.port("robot.position_measured"))
    _slide(meshcat, "Hand q1 [deg]", 30.0)  # jogging while halted does nothing
    console.advance(0.5)
    np.testing.assert_allclose(console.port("robot.position_measured"), q_halt, atol=math.radians(0.05),
                               err_msg="Halt holds the robot until Reset")
    _click(meshcat, "Reset")
    console.advance(0.05)
    assert not console.halted
    _slide(meshcat, "Hand q1 [deg]", 5.0)
    console.advance(1.0)
    q = np.array(console.port("robot.position_measured"))
    assert q[0] - q_halt[0] == pytest.approx(math.radians(5.0), abs=math.radians(0.05)), "Reset releases it"
    assert q[0] > q0[0]


def test_online_jog_moves_the_end_effector_by_the_commanded_amount(console):
    meshcat = console.meshcat
    _click(meshcat, "Mode: Online")
    console.advance(0.05)
    assert console.mode == "online"
    P0 = pose_vector(forward_kinematics(np.array(console.port("robot.position_measured"))))
    _slide(meshcat, "Online x [mm]", 20.0)
    _slide(meshcat, "Online z [mm]", -10.0)
    console.advance(3.0)
    P = pose_vector(forward_kinematics(np.array(console.port("robot.position_measured"))))
    np.testing.assert_allclose((P[:3] - P0[:3]) * 1e3, [20.0, 0.0, -10.0], atol=0.2,
                               err_msg="EE moved by the commanded x, z (mm)")
    np.testing.assert_allclose(P[3:], P0[3:], atol=math.radians(0.05), err_msg="orientation kept")


def test_hand_jog_never_passes_a_joint_limit(console):
    meshcat = console.meshcat
    _click(meshcat, "Init")  # back to the start configuration, Hand mode
    console.advance(2.0)
    assert console.mode == "hand"
    _slide(meshcat, "Hand q4 [deg]", 45.0)  # 69.1 + 45 deg would pass the 109 deg limit
    console.advance(2.5)
    q4 = math.degrees(console.port("robot.position_measured")[3])
    assert q4 == pytest.approx(109.0 - math.degrees(JOINT_LIMIT_MARGIN), abs=0.05)


def test_vel_percent_slider_sets_the_ramp_speed(console):
    meshcat = console.meshcat
    _click(meshcat, "Init")
    console.advance(2.5)
    _slide(meshcat, "Vel%", 50.0)
    _slide(meshcat, "Acc%", 100.0)  # 2 rad/s^2: at cruise speed after 0.25 s
    _slide(meshcat, "Hand q1 [deg]", 30.0)
    console.advance(0.6)
    speed = abs(console.port("robot.velocity_estimated")[0])
    assert speed == pytest.approx(1.0 * 0.5, rel=0.02), "module 1 cruises at 50 % of its 1 rad/s"


def test_diode_screens_show_the_cameras_spots(console):
    """Every spot drawn on the two screens sits where the camera block's output puts it:
    the background-corrected chip point of each diode (eq. 6.15) and the raw centroids,
    read back from what Meshcat holds, in the screen's frame, at the screen's scale."""
    from optiguide.camera.psd import volts_to_chip

    console.advance(0.25)  # past a camera cycle's publish
    screens = console.control.diagram.GetSubsystemByName("diode_screens")
    context = screens.GetMyContextFromRoot(console.context)
    X_BO = screens.GetInputPort("object_pose").Eval(context).GetAsMatrix4()
    signals = screens.GetInputPort("diode_signals").Eval(context)
    corrected = signals[30:].reshape(2, 4, 2)
    raw = signals[:30].reshape(2, 5, 3)
    for k in range(2):
        X_BS = screens.screen_pose(X_BO, k)
        x, y = volts_to_chip(raw[k, :, 0], raw[k, :, 1], screens._psd)
        expected = {f"corrected_{i + 1}": corrected[k, i] for i in range(4)}
        expected.update({f"raw_{i + 1}": (x[i], y[i]) for i in range(4)})
        for name, chip in expected.items():
            message = msgpack.unpackb(console.meshcat._GetPackedTransform(f"/diode_screens/camera_{k + 1}/{name}"))
            p_W = np.array(message["matrix"], dtype=float).reshape(4, 4).T[:3, 3]
            p_S = X_BS[:3, :3].T @ (p_W - X_BS[:3, 3])
            drawn = p_S[:2] / (DiodeScreens.SCREEN / screens._psd.active_length)
            np.testing.assert_allclose(drawn, chip, atol=1e-9, err_msg=f"camera {k + 1} {name}")
        # And the spots are the diodes': all four on the chip, distinct.
        assert np.all(np.abs(corrected[k]) < screens._psd.active_length / 2)
        assert min(np.linalg.norm(corrected[k, i] - corrected[k, j]) for i in range(4) for j in range(i)) > 1e-4


@contextlib.contextmanager
def _can_console(tmp_path):
    """The console with the CAN robot block, stepped: the emulated modules on a virtual
    bus, the driver started as the console's first step; shut down on leaving."""
    from optiguide.experiments.hil_run import stepped_can_side

    scenario = load_scenario(STATIONARY, ["duration=0"], robot_block=PowerCubeCan)
    with contextlib.ExitStack() as stack:
        driver, emulator, clock = stepped_can_side(scenario, (), None, stack)
        stack.callback(driver.shutdown)

        def start():
            driver.start()
            clock.wait_until(0.0)

        yield (Console(scenario, tmp_path, realtime_rate=0.0, say=lambda m: None, robot_driver=driver,
                       hardware_step=emulator.advance_to, before_start=start), driver, emulator)


def test_console_with_the_can_robot_block_halts_and_resets_the_modules(tmp_path):
    """The same console over CAN (stepped, the emulator on a virtual bus): Halt HALTs
    every module, Reset RESETs them and the jogs move them again."""
    with _can_console(tmp_path) as (console, driver, emulator):
        console.advance(0.5)
        meshcat = console.meshcat
        _click(meshcat, "Mode: Hand")
        console.advance(0.05)
        _slide(meshcat, "Hand q2 [deg]", 5.0)
        console.advance(0.3)
        _click(meshcat, "Halt")
        console.advance(0.03)
        assert console.halted and driver.halted and emulator.all_halted(), "every module got its HALT"
        q_halt = emulator.positions()
        console.advance(0.3)
        np.testing.assert_array_equal(emulator.positions(), q_halt, err_msg="halted modules do not move")
        _click(meshcat, "Reset")
        console.advance(0.05)
        assert not driver.halted and not any(m.halted for m in emulator.modules), "RESET released them"
        _slide(meshcat, "Hand q2 [deg]", 2.0)
        console.advance(1.0)
        assert emulator.positions()[1] - q_halt[1] == pytest.approx(math.radians(2.0), abs=1e-6)


def test_ikp_mode_runs_the_calibration_and_shows_its_result(console):
    meshcat = console.meshcat
    _click(meshcat, "Mode: IKP")
    console.advance(1.5)  # a jog still running brakes to where the mode was entered
    assert console.mode == "ikp"
    q = np.array(console.port("robot.position_measured"))
    console.wait_for_calibration(timeout=120)
    console.advance(0.2)
    assert console.calibration_result is not None, "IKP/OKP ran"
    report = console.out_dir / "calibration" / "report.md"
    assert report.exists()
    from optiguide.experiments.calibration_report import render_calibration_report

    assert render_calibration_report(console.calibration_result) == report.read_text(), \
        "the console shows the report `optiguide calibrate` writes"
    assert any(name.startswith("IKP/OKP done") for name in meshcat.GetButtonNames()), "the result is on the panel"
    np.testing.assert_allclose(console.port("robot.position_measured"), q, atol=np.radians(0.05),
                               err_msg="the robot is held while the calibration runs")


def test_a_robot_that_halts_again_after_reset_is_latched():
    ik = LevenbergMarquardtIK(max_iterations=20)
    state = SupervisorState.at_start(Q_REF, mode=HAND)
    state, out = supervise(state, operator_input(), Q_REF, Q_REF, Q_REF, ik, robot_halted=True)
    assert out.halt, "a fault HALT of the robot block is latched"
    state, out = supervise(state, operator_input(reset=True), Q_REF, Q_REF, Q_REF, ik, robot_halted=True)
    assert not out.halt, "Reset releases (the modules get the RESET)"
    state, out = supervise(state, operator_input(), Q_REF, Q_REF, Q_REF, ik, robot_halted=True)
    assert out.halt, "still (or again) halted after the grace: latched again"


def _drawn_rotation(meshcat, path):
    """The rotation Meshcat holds for ``path`` (what a browser would draw)."""
    message = msgpack.unpackb(meshcat._GetPackedTransform(path))
    matrix = np.array(message["matrix"], dtype=float).reshape(4, 4).T  # column-major
    return matrix[:3, :3]


def test_console_over_can_sets_vel_acc_on_the_modules_and_draws_the_measured_robot(tmp_path):
    """Over CAN (stepped, the emulator on a virtual bus): the Vel%/Acc% sliders reach every
    module as SET_PARAM during the run, echoed and checked, and the jog runs at the new
    speed; the arm in Meshcat is drawn from the modules' measured angles."""
    from optiguide.powercube.limits import MAX_ACCELERATION, MAX_VELOCITY

    with _can_console(tmp_path) as (console, driver, emulator):
        meshcat = console.meshcat
        assert {"Vel%", "Acc%"} <= set(meshcat.GetSliderNames()), "the CAN console offers Vel%/Acc%"
        console.advance(0.5)
        np.testing.assert_allclose(emulator._v_ramp, np.array(MAX_VELOCITY) * 0.25, err_msg="start-up's Vel% 25")
        _click(meshcat, "Mode: Hand")
        console.advance(0.05)
        _slide(meshcat, "Vel%", 50.0)
        _slide(meshcat, "Acc%", 100.0)
        console.advance(0.1)  # two SET_PARAMs per module, in its slots of the schedule
        np.testing.assert_allclose(emulator._v_ramp, np.array(MAX_VELOCITY) * 0.5, rtol=1e-6,
                                   err_msg="every module's FRAMP_VEL set during the run")
        np.testing.assert_allclose(emulator._a_ramp, np.array(MAX_ACCELERATION), rtol=1e-6)
        report = driver.report()
        assert report["ramp_percent"]["acknowledged_by_every_module"] == [50.0, 100.0], report["ramp_percent"]
        assert not driver.halted and report["counters"]["replies_missed"] == 0
        assert report["counters"]["unexpected_replies"] == 0, "every echo matched its SET_PARAM"

        link_1 = "/drake/visualizer/amtec_r7/link_1"
        assert meshcat.HasPath(link_1), "the arm is drawn"
        station = console.control.station
        plant = station.visual_plant
        plant_context = plant.CreateDefaultContext()

        def pose_of_link_1(q):  # the model's pose of link 1 at the joint angles q
            plant.SetPositions(plant_context, plant.GetModelInstanceByName("amtec_r7"), q)
            return plant.EvalBodyPoseInWorld(plant_context, plant.GetBodyByName("link_1")).rotation().matrix()

        _slide(meshcat, "Hand q1 [deg]", 30.0)
        console.advance(0.6)
        speed = abs(driver.velocity[0])
        assert speed == pytest.approx(MAX_VELOCITY[0] * 0.5, rel=0.02), "module 1 cruises at the new Vel% 50"
        console.advance(1.0)
        # Drawn at the angles the modules reported (the joint turned 30 deg on the way).
        np.testing.assert_allclose(_drawn_rotation(meshcat, link_1), pose_of_link_1(driver.position), atol=1e-6,
                                   err_msg="link 1 drawn at the measured angles")
        assert abs(driver.position[0] - console.scenario.q_start[0]) == pytest.approx(math.radians(30.0), abs=1e-3)
        assert not np.allclose(pose_of_link_1(driver.position), pose_of_link_1(console.scenario.q_start), atol=1e-3)


def test_a_module_that_sets_another_ramp_limit_halts_every_module(tmp_path):
    """The echo of a SET_PARAM during the run is checked: a module that clamps the value
    (here its maximum below the one asked for) HALTs all."""
    from optiguide.experiments.hil_run import stepped_can_side

    scenario = load_scenario(STATIONARY, ["duration=0"], robot_block=PowerCubeCan)
    with contextlib.ExitStack() as stack:
        driver, emulator, clock = stepped_can_side(scenario, (), None, stack)
        stack.callback(driver.shutdown)
        driver.start()
        clock.wait_until(0.0)
        emulator.modules[2].max_velocity *= 0.5  # module 3 takes no more than half its rated speed
        t = 0.0
        driver.request_ramp_percent(80.0, 25.0)
        while not driver.halted and t < 0.1:
            driver.tick(t, scenario.q_start)
            emulator.advance_to(t + 0.001)
            t += 0.001
        assert driver.halted and "module 3 set FRAMP_VEL to" in driver.halt_reason, driver.halt_reason
        driver.shutdown()
        assert driver.halt_acknowledged == set(range(1, 8)) and emulator.all_halted()


@pytest.mark.realtime
@pytest.mark.parametrize("stop, started_ignoring_sigint", [("SIGINT", True), ("SIGTERM", False)])
def test_a_stop_signal_ends_the_console_over_can_through_its_shutdown(tmp_path, stop, started_ignoring_sigint):
    """``optiguide console --interface virtual``: Ctrl-C ends it even when it was started
    with SIGINT ignored (a background job of a script; found in review: it ignored the
    Ctrl-C and went on moving), and SIGTERM to its process group ends it the same way
    (the run's shutdown, which HALTs the modules), exit 0, no traceback."""
    from optiguide.powercube import driver_process
    from stopped_run import REPOSITORY, run_and_stop, signal_group

    code, printed = run_and_stop(
        ["console", "--scenario", str(REPOSITORY / "diagrams" / "experiment1.yaml"), "--interface", "virtual",
         "--duration", "120", "--out", str(tmp_path), "--set", "robot.can.stale_command_limit=1.0"],
        "OptiGuide console: open", signal_group(stop), settle=1.0, ignore_sigint=started_ignoring_sigint,
        timeout=2.0 * (driver_process.SHUTDOWN_TIMEOUT + driver_process.JOIN_TIMEOUT))
    assert code == 0, printed
    assert "Traceback" not in printed, printed
    assert f"console: {'Ctrl-C' if stop == 'SIGINT' else stop}" in printed, printed
    simulated = float(printed.split("console: ")[-1].split(" s simulated")[0])
    assert simulated < 60.0, "ended by the signal, not by --duration"


def test_a_reset_after_a_halt_in_vb_makes_the_approach_again_from_where_the_arm_stopped(tmp_path):
    """Halted 0.5 s into TG1's approach of Exp. 1 and released 7 s later: VB's command
    starts from the arm, not from wherever the IK had followed TG1 meanwhile (before:
    1.0 deg and 4.8 mm within 0.2 s of the Reset, 39 deg after 3 s, joints at 28 deg/s).
    TG1 makes its approach again, a quintic from the halted pose, straight to its goal;
    the visual loop waits for its end. (VB off: the EE follows TG1 alone.)"""
    console = Console(load_scenario(REPOSITORY / "diagrams" / "experiment1.yaml", ["duration=0"]), tmp_path,
                      realtime_rate=0.0, say=lambda m: None)
    tg1 = console.control.systems["trajectory_generator_1"]
    tg1_context = tg1.GetMyContextFromRoot(console.context)

    def tg1_output(name):
        return np.array(tg1.GetOutputPort(name).Eval(tg1_context))

    _click(console.meshcat, "VB on/off")  # off
    console.advance(0.5)
    _click(console.meshcat, "Halt")
    console.advance(7.0)
    q_halt = np.array(console.port("robot.position_measured"))
    p_halt = _end_effector(console)[:3]
    _click(console.meshcat, "Reset")
    positions = []
    while tg1_output("visual_loop_enabled")[0] < 0.5:
        console.advance(0.01)
        positions.append(_end_effector(console)[:3])
        assert len(positions) < 3000, "the new approach ends"
    positions = np.array(positions)
    goal = tg1_output("pose_desired")
    moved_early = 1e3 * np.linalg.norm(positions[19] - p_halt)
    assert moved_early < 0.1, f"the EE moved {moved_early:.3f} mm within 0.2 s of the Reset"
    line = (goal[:3] - p_halt) / np.linalg.norm(goal[:3] - p_halt)
    off_line = np.linalg.norm((positions - p_halt) - np.outer((positions - p_halt) @ line, line), axis=1)
    assert 1e3 * np.linalg.norm(goal[:3] - p_halt) > 50.0, "a long way left to go"
    # As on the run's first approach, from q_start (270 mm): 2.16 mm off its line at most.
    assert 1e3 * off_line.max() < 3.0, f"the EE left the straight line by {1e3 * off_line.max():.2f} mm"
    np.testing.assert_allclose(positions[-1], goal[:3], atol=5e-4, err_msg="the approach ends at TG1's goal")
    assert np.degrees(np.abs(q_halt - console.port("robot.position_measured"))).max() > 5.0


def test_the_consoles_tg1_without_a_restart_is_the_compiled_tg1_sample_for_sample():
    """The console's TG1 (it can start its approach again) gives, while VB's command is
    passed all along, the compiled TG1's samples: the same approach, the same switch-on."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from optiguide.systems.console import ConsoleTrajectoryGenerator1
    from optiguide.systems.control import initialize_trajectory_generator_1, trajectory_generator_1

    P_start = np.array([0.4, -0.27, 0.3, math.radians(179.0), 0.1, -0.2])
    P_goal = np.array([0.5, -0.2, 0.25, math.radians(-179.5), -0.05, 0.1])
    builder = DiagramBuilder()
    compiled = builder.AddSystem(trajectory_generator_1(P_start, P_goal, 1.23, 0.5, 0.01))
    console = builder.AddSystem(ConsoleTrajectoryGenerator1(P_start, P_goal, 1.23, 0.5, 0.01,
                                                            duration=lambda start, goal: 99.0, params=AMTEC_R7))
    for port, value in (("visual_command_passed", [1.0]), ("position_measured", Q_REF),
                        ("correction_target", np.zeros(6))):
        builder.Connect(builder.AddSystem(ConstantVectorSource(value)).get_output_port(), console.GetInputPort(port))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    initialize_trajectory_generator_1(compiled, context, P_start)
    simulator.Initialize()
    for t in np.arange(0.0, 2.0, 0.01) + 0.005:
        simulator.AdvanceTo(t)
        for name, atol in (("pose_desired", 1e-12), ("visual_loop_enabled", 0.0)):
            expected = compiled.GetOutputPort(name).Eval(compiled.GetMyContextFromRoot(context))
            got = console.GetOutputPort(name).Eval(console.GetMyContextFromRoot(context))
            np.testing.assert_allclose(got, expected, rtol=0, atol=atol, err_msg=f"{name} at {t:.3f} s")
    assert console.GetOutputPort("visual_loop_enabled").Eval(console.GetMyContextFromRoot(context))[0] == 1.0


def test_the_consoles_tg1_follows_the_arm_while_vb_is_not_passed_and_then_approaches_from_there():
    from pydrake.systems.analysis import Simulator

    from optiguide.systems.console import ConsoleTrajectoryGenerator1
    from optiguide.trajectory import PoseSegment

    P_start, P_goal = np.zeros(6), np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.2])
    durations = []
    tg1 = ConsoleTrajectoryGenerator1(P_start, P_goal, 1.0, 0.5, 0.01,
                                      duration=lambda start, goal: durations.append((start, goal)) or 2.0,
                                      params=AMTEC_R7)
    context = tg1.CreateDefaultContext()
    q_arm = np.asarray(Q_REF) + 0.1
    arm, correction = pose_vector(forward_kinematics(q_arm)), np.array([0.001, 0.0, 0.0, 0.0, 0.0, 0.01])
    tg1.GetInputPort("position_measured").FixValue(context, q_arm)
    tg1.GetInputPort("correction_target").FixValue(context, correction)
    passed = tg1.GetInputPort("visual_command_passed").FixValue(context, [0.0])
    simulator = Simulator(tg1, context)
    simulator.AdvanceTo(0.305)
    np.testing.assert_allclose(tg1.GetOutputPort("pose_desired").Eval(context), arm - correction, rtol=0,
                               atol=1e-15, err_msg="not passed: the pose sum asks for the arm's pose")
    assert tg1.GetOutputPort("visual_loop_enabled").Eval(context)[0] == 0.0
    passed.GetMutableData().set_value(np.array([1.0]))
    simulator.AdvanceTo(0.315)  # the tick at 0.31 s sees it passed: a new approach from the arm
    start = durations[0][0]
    np.testing.assert_allclose(start, arm - correction, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(durations[0][1], P_goal)
    segment = PoseSegment(start, P_goal, 2.0)
    for t in (1.0, 1.9):
        simulator.AdvanceTo(0.31 + t + 0.005)
        np.testing.assert_allclose(tg1.GetOutputPort("pose_desired").Eval(context), segment.position(t), atol=1e-12)
        assert tg1.GetOutputPort("visual_loop_enabled").Eval(context)[0] == 0.0, "the loop waits for the approach"
    assert len(durations) == 1, "one approach per restart"
    simulator.AdvanceTo(0.31 + 2.0 + 0.005)
    assert tg1.GetOutputPort("visual_loop_enabled").Eval(context)[0] == 1.0, \
        "on at the new approach's end (no settle_time wait after a restart)"


def _port(console, system: str, port: str) -> np.ndarray:
    block = console.control.systems[system]
    return np.array(block.GetOutputPort(port).Eval(block.GetMyContextFromRoot(console.context)))


@pytest.mark.parametrize("controller, halt, phase", [("seed", 1.0, 0.0), ("feedforward", 0.05, 0.0),
                                                     ("seed", 0.02, 0.0), ("feedforward", 0.02, 0.0),
                                                     ("seed", 0.01, 0.05), ("feedforward", 0.01, 0.05)])
def test_a_reset_while_the_loop_tracks_starts_from_rest_and_the_loop_gets_the_object_back(tmp_path, controller,
                                                                                          halt, phase):
    """Exp. 1, halted 2 s into tracking (the object moving on), released ``halt`` s later.
    No step in the command at the Reset, with either controller (the feed-forward TG2
    parks on its target meanwhile and the ramp lead leads nothing the arm did itself:
    before, a 0.86 deg command step, and the EE at 47 mm/s before the loop was back),
    and the loop corrects again (before the restart skipped its settle wait, the seed
    controller lost the object after a 1 s halt: every camera cycle invalid). A Reset in
    the cycle right after the Halt, at the phase where the accumulator updates in the
    next tick, applied no correction in that tick (before: 4.5 mm, the joints at 7 deg/s)."""
    console = Console(load_scenario(REPOSITORY / "diagrams" / "experiment1.yaml",
                                    ["duration=0", f"visual.controller={controller}"]), tmp_path,
                      realtime_rate=0.0, say=lambda m: None)
    counts = "object_motion_estimator" if controller == "feedforward" else "correction"
    console.advance(console.control.enable_time + 2.0 + phase)
    _click(console.meshcat, "Halt")
    console.advance(halt)
    q_halt = np.array(console.port("robot.position_measured"))
    applied = _port(console, counts, "cycle_counts")[0]
    _click(console.meshcat, "Reset")
    commands, arm, speeds = [], [], []
    for _ in range(50):
        console.advance(0.01)
        commands.append(_port(console, "supervisor", "position_commanded"))
        arm.append(np.array(console.port("robot.position_measured")))
        speeds.append(np.linalg.norm(np.asarray(console.port("robot.velocity_estimated"))))
    if controller == "seed":
        # (the feed-forward estimator counts its own updates, which go on meanwhile)
        assert _port(console, counts, "cycle_counts")[0] == applied, "no correction during the new approach's start"
    # From the arm as it is (after a halt of 10 ms it still settles by a few 0.01 deg).
    step = np.degrees(np.abs(np.array(commands[:5]) - np.array(arm[:5]))).max()
    assert step < 0.05, f"the command stepped {step:.3f} deg from the arm at the Reset"
    assert np.degrees(np.abs(np.array(arm[:5]) - q_halt)).max() < 0.2
    # The feed-forward TG2 then catches up with its target (the object moved on during the
    # halt) within its arm-capped acceleration: 1.94 deg/s at most with the cap read from
    # finite differences (0.54 m/s^2 at C, at 100 %), 2.16 with the arm's true 0.49 (the
    # IK's rate, since 2026-12-17), 1.88 uncapped (limits_from_arm=false). The faults
    # this guards against reached 7 deg/s, and a 0.86 deg step in the command.
    assert max(speeds[:20]) < np.radians(2.5), f"the joints reached {np.degrees(max(speeds[:20])):.2f} deg/s in 0.2 s"
    console.advance(2.5)
    assert _port(console, counts, "cycle_counts")[0] >= applied + 10, "the loop corrects again"


def test_entering_vb_while_a_jog_still_moves_sends_no_lead_from_the_arms_own_motion(tmp_path):
    """Feed-forward controller: a Hand jog of q1 still cruising (Vel% 50, Acc% 100) when
    "Mode: VB" is clicked. VB's first commands are the arm's own joints (the IK copied
    them), not pushed ahead by the ramp lead's braking distance of the arm's own speed
    (before: 3.2 deg ahead of the arm here), and without the one-tick step forward
    of TG1 reading an older FK sample than the IK (before: q(t-1), q(t), q(t-1))."""
    console = _console(tmp_path, ["visual.controller=feedforward"])
    _click(console.meshcat, "Mode: Hand")
    console.advance(0.05)
    _slide(console.meshcat, "Vel%", 50.0)
    _slide(console.meshcat, "Acc%", 100.0)
    _slide(console.meshcat, "Hand q1 [deg]", 30.0)
    console.advance(0.5)
    assert abs(np.degrees(console.port("robot.velocity_estimated")[0])) > 20.0, "q1 still cruising"
    _click(console.meshcat, "Mode: VB")
    ahead = []
    for _ in range(12):
        console.advance(0.005)
        if _port(console, "supervisor", "visual_command_passed")[0] > 0.5:  # (before: Hand's jog target)
            ahead.append(np.degrees(_port(console, "supervisor", "position_commanded")[0]
                                    - console.port("robot.position_measured")[0]))
    assert len(ahead) >= 8 and max(ahead) < 0.5, f"VB's command ran {max(ahead):.2f} deg ahead of the arm"


def test_the_console_says_when_the_cameras_lose_the_diodes_in_vb_and_when_they_see_them_again(tmp_path):
    """A Hand jog of 25 deg takes the diodes out of the cameras' view; back in VB the
    console tells the operator at once that the loop holds (nothing said in Hand mode),
    and once TG1's new approach has brought the EE back, that they see them again."""
    said = []
    console = Console(load_scenario(STATIONARY, ["duration=0"]), tmp_path, realtime_rate=0.0, say=said.append)
    console.advance(1.5)
    _click(console.meshcat, "Mode: Hand")
    console.advance(0.05)
    _slide(console.meshcat, "Hand q1 [deg]", 25.0)
    for _ in range(40):
        console.advance(0.1)  # as optiguide console does
    lost = [m for m in said if "have not seen the four diodes" in m]
    assert not lost, "not in Hand mode"
    _click(console.meshcat, "Mode: VB")
    console.advance(0.1)
    lost = [m for m in said if "have not seen the four diodes" in m]
    assert len(lost) == 1, said[-3:]
    for _ in range(80):
        console.advance(0.1)
    assert any("see the diodes again" in m for m in said), said[-3:]
    assert len([m for m in said if "have not seen the four diodes" in m]) == 1, "said once"


@pytest.mark.realtime
def test_the_console_over_can_holds_no_long_garbage_collection(tmp_path, monkeypatch):
    """``optiguide console --interface virtual``: what the console built before the
    modules start is frozen out of the cyclic garbage collector, so a full collection
    while they run no longer holds the GIL near the 40 ms stale-command limit (found in
    review: one of the console's ~176k objects took 90-112 ms and HALTed the modules 1-2 s
    into every start). A full collection is forced right after the modules' start-up
    and timed (without the freeze: about 100 ms); the console then runs 1 s (its limit
    widened to 1 s, so that a busy machine cannot end it)."""
    import gc

    from optiguide.experiments.console_run import _run_console
    from optiguide.powercube.driver_process import DriverProcess
    from optiguide.robot_blocks import PowerCubeCan

    full = []
    start_modules = DriverProcess.start

    def start(driver):
        positions = start_modules(driver)
        began = time.perf_counter()
        gc.collect()
        full.append(time.perf_counter() - began)
        return positions

    monkeypatch.setattr(DriverProcess, "start", start)
    scenario = load_scenario(STATIONARY, ["robot.can.stale_command_limit=1.0"], robot_block=PowerCubeCan)
    assert _run_console(scenario, tmp_path, 1.0, 1.0, "virtual", "127.0.0.1") == 0
    assert gc.get_freeze_count() == 0, "the frozen objects are given back after the run"
    assert len(full) == 1 and full[0] < 0.03, f"a full collection took {full[0] * 1e3:.1f} ms"
