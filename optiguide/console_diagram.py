"""The operator console's blocks wired into the control diagram (``build_control_diagram(
..., console=True)``, SPEC §10): the supervisor between the controller and the robot,
the Meshcat panel, the diode screens, and the console's TG1, which makes its approach
again from the arm whenever VB's command reaches the robot again."""

from __future__ import annotations

from optiguide.control_diagram import approach_duration, make_inverse_kinematics
from optiguide.scenario import Scenario
from optiguide.systems.console import ConsoleTrajectoryGenerator1, DiodeScreens, MeshcatOperatorPanel, Supervisor


def console_trajectory_generator_1(scenario: Scenario, P_start, P_goal, tg1_duration: float):
    """The console's TG1: the build-time approach (``tg1_duration``), and each approach
    made again after it within the scenario's approach limits."""
    return ConsoleTrajectoryGenerator1(P_start, P_goal, tg1_duration, scenario.settle_time, scenario.controller.period,
                                       duration=lambda start, goal: approach_duration(scenario, start, goal),
                                       params=scenario.controller_parameters())


def add_console(builder, scenario, meshcat, station_system, camera, camera_config, s, q_start, station,
                position_commanded) -> None:
    """Adds the console's blocks to ``builder`` and wires them between the controller's
    blocks ``s`` (by name; the supervisor and the panel are added to it) and the
    station: the supervisor sends the robot ``position_commanded`` (VB's) or its own."""
    # The Online mode's IK: the scenario's (orientation error, joint-limit cost), solved
    # to convergence (20 solves, no per-cycle step limits: the supervisor keeps a jog
    # only when its solve converges, and the modules' ramps then execute it).
    supervisor = builder.AddNamedSystem("supervisor", Supervisor(
        make_inverse_kinematics(scenario, max_iterations=20, per_cycle_limits=False), q_start,
        velocity_percent=scenario.robot.velocity_percent, acceleration_percent=scenario.robot.acceleration_percent))
    panel = builder.AddNamedSystem("operator_panel", MeshcatOperatorPanel(
        meshcat, scenario.robot.velocity_percent, scenario.robot.acceleration_percent))
    screens = builder.AddNamedSystem("diode_screens", DiodeScreens(
        meshcat, station.cell, camera_config.psd, camera_config.multiplexing.cycle_duration,
        offset=camera_config.multiplexing.sample_period))
    connect = builder.Connect
    connect(panel.GetOutputPort("operator"), supervisor.GetInputPort("operator"))
    connect(position_commanded, supervisor.GetInputPort("visual_position_commanded"))
    connect(station_system.GetOutputPort("robot.position_measured"), supervisor.GetInputPort("position_measured"))
    connect(s["trajectory_generator_1"].GetOutputPort("visual_loop_enabled"), supervisor.GetInputPort("approach_done"))
    connect(supervisor.GetOutputPort("visual_loop_enabled"), s["correction"].GetInputPort("visual_loop_enabled"))
    # VB's command starts again from the arm when it reaches the robot again: the IK
    # follows the arm while it does not, and TG1 makes its approach again.
    passed = supervisor.GetOutputPort("visual_command_passed")
    tg1, ik = s["trajectory_generator_1"], s["inverse_kinematics"]
    measured = station_system.GetOutputPort("robot.position_measured")
    connect(passed, tg1.GetInputPort("visual_command_passed"))
    connect(measured, tg1.GetInputPort("position_measured"))
    connect(s["correction"].GetOutputPort("correction_target"), tg1.GetInputPort("correction_target"))
    connect(passed, ik.GetInputPort("command_passed"))
    connect(measured, ik.GetInputPort("position_measured"))
    # TG2 rests on its target C meanwhile, where TG1's sample takes it off (so the pose
    # sum is the arm's pose whatever TG2 read in the same tick), and the feed-forward
    # controller's ramp lead adds no lead from the arm's own motion.
    for name in ("trajectory_generator_2", "ramp_lead"):
        if name in s and s[name].HasInputPort("command_passed"):
            connect(passed, s[name].GetInputPort("command_passed"))
    connect(supervisor.GetOutputPort("position_commanded"), station_system.GetInputPort("robot.position_commanded"))
    connect(supervisor.GetOutputPort("halt"), station_system.GetInputPort("robot.halt"))
    connect(station_system.GetOutputPort("robot.status"), supervisor.GetInputPort("robot_status"))
    # The simulated modules' ramps, or SET_PARAM on the CAN modules during the run.
    connect(supervisor.GetOutputPort("ramp_percent"), station_system.GetInputPort("robot.ramp_percent"))
    # **Decision:** what the controller asks of the modules (the IK's per-cycle joint-step
    # bound, the feed-forward TG2's limits, the ramp lead's acceleration) keeps the
    # scenario's Vel%/Acc%; it does not follow the sliders. Tried and reverted (three
    # reviews, 2026-12-17): over CAN a module takes a new value only at rest, which under
    # the visual loop can take seconds or never come (ramp_limits), and limits following
    # the slider meanwhile put the EE 35 mm ahead of the object (Exp. 1, feed-forward,
    # 50 mm/s, Acc% 25 -> 5; 1 mm unscaled); with the simulated modules the TG2 and the
    # lead scaled made a 6 deg command step, and the IK's bound alone a 1.3 deg step
    # and 151 mm of error against 112 mm unscaled (Vel/Acc 25 -> 5/5). Following the
    # values in force in each module needs the driver to report them (not built).
    connect(station_system.GetOutputPort("slide.object_pose"), screens.GetInputPort("object_pose"))
    connect(camera.GetOutputPort("diode_signals"), screens.GetInputPort("diode_signals"))
    s["supervisor"], s["operator_panel"] = supervisor, panel
