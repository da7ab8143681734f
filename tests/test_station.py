"""The simulated cell: models, the PowerCube ramp, the plant, the slide, Meshcat."""

from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from optiguide.kinematics import AMTEC_R7, forward_kinematics
from optiguide.camera.multiplexing import scenario_multiplexing
from optiguide.model_files import model_file_texts
from optiguide.powercube.limits import MAX_ACCELERATION, MAX_VELOCITY
from optiguide.powercube.ramp import ramp_step
from optiguide.reference import Q_REF
from optiguide.scenario import load_scenario
from optiguide.station import build_station, save_replay

REPOSITORY = Path(__file__).resolve().parents[1]
EXPERIMENT_1 = REPOSITORY / "diagrams" / "experiment1.yaml"


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(EXPERIMENT_1)


def test_committed_models_are_generated_from_the_kinematics():
    for name, text in model_file_texts().items():
        committed = (REPOSITORY / "models" / name).read_text()
        assert committed == text, f"models/{name} is stale: run scripts/generate_models.py"


def test_plant_end_effector_equals_forward_kinematics(scenario):
    station = build_station(scenario, slide_start_time=0.0, multiplexing=scenario_multiplexing(scenario))
    plant = station.plant
    context = plant.CreateDefaultContext()
    robot = plant.GetModelInstanceByName("amtec_r7")
    ee = plant.GetFrameByName("ee", robot)
    rng = np.random.default_rng(20)
    limits = AMTEC_R7.joint_limits_array
    worst_position = worst_rotation = 0.0
    for q in rng.uniform(-limits, limits, size=(1000, 7)):
        plant.SetPositions(context, robot, q)
        X_plant = plant.CalcRelativeTransform(context, plant.world_frame(), ee).GetAsMatrix4()
        X_ours = forward_kinematics(q)
        worst_position = max(worst_position, np.abs(X_plant[:3, 3] - X_ours[:3, 3]).max())
        worst_rotation = max(worst_rotation, np.abs(X_plant[:3, :3] - X_ours[:3, :3]).max())
    assert worst_position <= 1e-9, f"plant EE position differs from FK by {worst_position} m"
    assert worst_rotation <= 1e-9, f"plant EE rotation differs from FK by {worst_rotation}"


def _trapezoid_time(distance, v_max, a_max):
    """Duration of the continuous-time trapezoidal (or triangular) rest-to-rest move."""
    if distance * a_max <= v_max**2:
        return 2.0 * np.sqrt(distance / a_max)
    return distance / v_max + v_max / a_max


def test_ramp_respects_limits_is_time_optimal_and_lands_on_the_target():
    """50 random moves of 3 modules each; ramp_step works per module, so the 150 modules
    tick together (one call per tick instead of one per move and tick)."""
    rng = np.random.default_rng(21)
    dt = 1e-3
    trials = [(rng.uniform(-1, 1, 3), rng.uniform(0.2, 2.0, 3), rng.uniform(0.5, 5.0, 3), rng.uniform(-1, 1, 3))
              for _ in range(50)]
    start, v_max, a_max, target = (np.concatenate(column) for column in zip(*trials))
    q, v = start.copy(), np.zeros_like(start)
    positions, velocities = [q], [v]
    for _ in range(12000):
        q, v = ramp_step(q, v, target, v_max, a_max, dt)
        positions.append(q)
        velocities.append(v)
    positions, velocities = np.array(positions), np.array(velocities)
    assert np.all(np.abs(velocities) <= v_max * (1 + 1e-12)), "velocity limit"
    acceleration = np.abs(np.diff(velocities, axis=0)) / dt
    assert np.all(acceleration <= a_max * (1 + 1e-9)), "acceleration limit"
    np.testing.assert_array_equal(q, target, err_msg="lands exactly on the target")
    np.testing.assert_array_equal(v, 0.0)
    direction = np.sign(target - start)
    assert np.all((positions - target) * direction <= 1e-12), "never overshoots"
    for i in range(len(start)):
        first = np.argmax(positions[:, i] == target[i]) * dt
        optimal = _trapezoid_time(abs(target[i] - start[i]), v_max[i], a_max[i])
        # Whole ticks, and q += v dt after the speed update: within a few ticks.
        assert optimal - dt <= first <= optimal + 3 * dt, (
            f"trial {i // 3} joint {i % 3}: arrives after {first:.3f} s, the trapezoid takes "
            f"{optimal:.3f} s"
        )
    # Re-planning mid-motion: a new target while moving is reached within the limits.
    q, v = np.zeros(1), np.zeros(1)
    for _ in range(300):
        q, v = ramp_step(q, v, [1.0], 1.0, 2.0, dt)
    velocities = [v]
    for _ in range(5000):
        q, v = ramp_step(q, v, [-0.5], 1.0, 2.0, dt)
        velocities.append(v)
    assert q[0] == -0.5 and v[0] == 0.0
    assert np.abs(np.diff(np.array(velocities)[:, 0])).max() <= 2.0 * dt * (1 + 1e-9)


def _simulate_step_response(scenario, q_target, duration):
    station = build_station(scenario, slide_start_time=100.0, multiplexing=scenario_multiplexing(scenario))
    diagram = station.diagram
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    station.initialize(context, scenario.q_start)
    diagram.GetInputPort("robot.position_commanded").FixValue(context, q_target)
    ramp_context = station.powercube.GetMyContextFromRoot(context)
    ramp_output = station.powercube.GetOutputPort("desired_state")
    measured = diagram.GetOutputPort("robot.velocity_estimated")
    desired, plant_velocity, times = [], [], []
    for k in range(int(round(duration / 0.001))):
        # Sample between ticks, so that each sample sees exactly one more ramp update.
        simulator.AdvanceTo((k + 0.5) * 0.001)
        desired.append(ramp_output.Eval(ramp_context).copy())
        plant_velocity.append(measured.Eval(context).copy())
        times.append(context.get_time())
    return station, diagram, context, np.array(times), np.array(desired), np.array(plant_velocity)


def test_joint_step_within_module_limits_and_settles_within_a_tenth_of_a_millimetre(scenario):
    q_target = scenario.q_start + np.radians([8.0, -6.0, 10.0, 7.0, -12.0, 9.0, 15.0])
    station, diagram, context, times, desired, plant_velocity = _simulate_step_response(
        scenario, q_target, duration=2.5
    )
    ee_body = station.plant.EvalBodyPoseInWorld(
        station.plant.GetMyContextFromRoot(context), station.plant.GetBodyByName("ee")
    )
    np.testing.assert_allclose(
        diagram.GetOutputPort("robot.end_effector_pose").Eval(context).GetAsMatrix4(),
        ee_body.GetAsMatrix4(), atol=1e-12, err_msg="the EE output is the plant's ee body",
    )
    scale_v = scenario.robot.velocity_percent / 100.0
    scale_a = scenario.robot.acceleration_percent / 100.0
    v_max = np.array(MAX_VELOCITY) * scale_v
    a_max = np.array(MAX_ACCELERATION) * scale_a
    ramp_velocity = desired[:, 7:]
    assert np.all(np.abs(ramp_velocity) <= v_max * (1 + 1e-12)), "ramp exceeds Vel% x max"
    ramp_acceleration = np.abs(np.diff(ramp_velocity, axis=0)) / 0.001
    assert np.all(ramp_acceleration <= a_max * (1 + 1e-9)), "ramp exceeds Acc% x max"
    # Each joint's peak speed is the scaled limit, or sqrt(d a) on a move too short to
    # reach it: Vel% and Acc% are applied once, not twice or not at all.
    distance = np.abs(q_target - scenario.q_start)
    peak = np.minimum(v_max, np.sqrt(distance * a_max))
    np.testing.assert_allclose(np.abs(ramp_velocity).max(axis=0), peak, rtol=0.01)
    np.testing.assert_allclose(ramp_acceleration.max(axis=0), a_max, rtol=1e-6)
    # The joints themselves (the plant) follow the ramp; allow the position loop 1 %.
    assert np.all(np.abs(plant_velocity) <= v_max * 1.01), (
        f"plant joint speed {np.abs(plant_velocity).max(axis=0)} vs limit {v_max}"
    )
    q = diagram.GetOutputPort("robot.position_measured").Eval(context)
    X_BE = diagram.GetOutputPort("robot.end_effector_pose").Eval(context).GetAsMatrix4()
    error = np.linalg.norm(X_BE[:3, 3] - forward_kinematics(q_target)[:3, 3])
    assert error <= 1e-4, f"EE settles {error * 1e3:.4f} mm from the commanded pose"
    np.testing.assert_allclose(q, q_target, atol=1e-4)
    status = diagram.GetOutputPort("robot.status").Eval(context)
    assert np.all(status[:7].astype(int) & 0x8000), "RAMP_END set once the ramp has arrived"
    assert np.all((status[:7].astype(int) & 0x800) == 0), "no MOTION flag at rest"


def test_slide_follows_its_program(scenario):
    from optiguide.scenario import apply_override

    short = apply_override(scenario, "slide.dwell=0.8")
    station = build_station(short, slide_start_time=0.2, multiplexing=scenario_multiplexing(short))
    diagram = station.diagram
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    station.initialize(context, short.q_start)
    diagram.GetInputPort("robot.position_commanded").FixValue(context, short.q_start)
    program = station.slide_trajectory
    output = diagram.GetOutputPort("slide.position")
    times, positions = [], []
    dt = 0.002
    for k in range(int(program.end_time / dt)):
        # Between plant steps, so that every sample interval holds exactly two steps.
        simulator.AdvanceTo(k * dt + 0.0005)
        times.append(context.get_time())
        positions.append(output.Eval(context)[0])
    times, positions = np.array(times), np.array(positions)
    speed = np.gradient(positions, times)
    programmed = np.array([program.position(t) for t in times])
    assert np.abs(positions - programmed).max() < 2e-4, "the carriage follows the program"
    for move, expected in zip(program.moves, [0.050, 0.075, 0.100]):
        cruise = (times > move.t_begin + move.ramp_time + 0.1) & (times < move.t_end - move.ramp_time - 0.1)
        assert cruise.sum() > 50, f"{move.label} has a cruise phase to measure"
        np.testing.assert_allclose(
            np.abs(speed[cruise]), expected, rtol=0.01, err_msg=f"{move.label} cruise speed"
        )
        at_end = (times > move.t_end + 0.2) & (times < move.t_end + 0.8 - 0.05)
        assert at_end.sum() > 100, f"{move.label}: the dwell is sampled"
        np.testing.assert_allclose(
            positions[at_end], move.end, atol=2e-5, err_msg=f"{move.label} end position and dwell"
        )
    plant = station.plant
    plant_context = plant.GetMyContextFromRoot(context)
    carriage = plant.EvalBodyPoseInWorld(plant_context, plant.GetBodyByName("carriage"))
    np.testing.assert_allclose(
        diagram.GetOutputPort("slide.object_pose").Eval(context).GetAsMatrix4(),
        carriage.GetAsMatrix4(), atol=1e-12,
        err_msg="slide.object_pose is the plant's carriage (frame O) pose",
    )
    ee = plant.EvalBodyPoseInWorld(plant_context, plant.GetBodyByName("ee"))
    np.testing.assert_allclose(
        diagram.GetOutputPort("robot.end_effector_pose").Eval(context).GetAsMatrix4(),
        ee.GetAsMatrix4(), atol=1e-12,
        err_msg="robot.end_effector_pose is the plant's ee body pose",
    )


def test_replay_html_contains_the_scene(scenario, tmp_path):
    from optiguide.servers import make_meshcat

    meshcat = make_meshcat()
    station = build_station(scenario, slide_start_time=0.0, meshcat=meshcat,
                            multiplexing=scenario_multiplexing(scenario))
    simulator = Simulator(station.diagram)
    context = simulator.get_mutable_context()
    station.initialize(context, scenario.q_start)
    station.diagram.GetInputPort("robot.position_commanded").FixValue(context, scenario.q_start)
    station.visualizer.StartRecording()
    simulator.AdvanceTo(0.3)
    path = save_replay(station, tmp_path / "replay.html")
    commands = _replay_commands(path.read_text())
    for name in (b"amtec_r7/link_7", b"amtec_r7/ee", b"slide/carriage", b"slide/slide_base",
                 b"/diodes/lit_1", b"/targets/end_effector", b"set_animation"):
        assert name in commands, f"the replay lacks {name!r}"
    for k in (1, 2):
        for part in (b"body", b"lens"):
            assert b"slide/carriage/slide/camera_%d_%s" % (k, part) in commands, f"camera {k} {part}"


def _replay_commands(html: str) -> bytes:
    """The Meshcat commands a static replay carries (base64 msgpack blobs), joined."""
    import base64
    import re

    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    assert blobs, "no embedded Meshcat commands"
    return b"".join(base64.b64decode(blob) for blob in blobs)


def test_the_cell_alone_replays_a_closed_loop_run_exactly(tmp_path):
    """The benchmark's baseline (scripts/benchmark_sim.py): the station replaying a
    closed-loop run's logged IK output makes the same motion, joint for joint."""
    from optiguide.experiments.closed_loop import run_closed_loop
    from optiguide.experiments.station_run import replay_simulator

    scenario = load_scenario(EXPERIMENT_1)
    summary = run_closed_loop(scenario, out_dir=tmp_path, progress=False, end_time=2.0)
    signals = np.load(tmp_path / "signals.npz")
    simulator, _, joints = replay_simulator(scenario, signals["time"], signals["position_commanded"],
                                            summary["visual_loop_on_at_s"], scenario.controller.period)
    simulator.AdvanceTo(2.0)
    log = joints.FindLog(simulator.get_context())
    replayed = log.data().T[np.searchsorted(log.sample_times(), signals["time"])]
    # TG1's first 2 s move q1 by ~2 deg (before the IK's null-space rate was bounded, its
    # walk moved q3 by more than 5 deg in that time).
    assert np.ptp(signals["joints"], axis=0).max() > np.radians(1.0), "the arm must move (TG1's approach)"
    # All but the run's final instant: there the two runs' last samples come one plant
    # step apart (how each run's final AdvanceTo ends), not from a different motion.
    np.testing.assert_allclose(replayed[:-1], signals["joints"][:-1], rtol=0, atol=1e-12,
                               err_msg="the replay must make the closed loop's motion")


def test_the_camera_record_poses_are_the_cells_forward_kinematics_and_slide():
    from optiguide.cell import reference_cell
    from optiguide.station import object_to_end_effector

    cell = reference_cell(forward_kinematics(Q_REF), [1.0, 0.0, 0.0])
    rng = np.random.default_rng(7)
    Q = Q_REF + rng.uniform(-0.3, 0.3, (20, 7))
    slide = rng.uniform(-0.3, 0.3, 20)
    expected = np.array([np.linalg.inv(cell.X_BO(s)) @ forward_kinematics(q, AMTEC_R7) for q, s in zip(Q, slide)])
    np.testing.assert_allclose(object_to_end_effector(cell, Q, slide), expected, atol=1e-12)


def test_the_camera_record_poses_read_every_millisecond_are_the_full_evaluations_bit_for_bit(scenario, monkeypatch):
    """The station's pose record evaluates only the newest sample when its input moved on
    by one since the last evaluation (the colour camera reads it every millisecond): at
    every millisecond, and at the camera's 100 ms reads, the port's vector is bit for bit
    the full evaluation of all 101 samples (the arm moving, the slide on its program)."""
    import optiguide.station as station_module
    from optiguide.station import _object_to_end_effector_samples

    evaluated = []  # samples per evaluation of the station's poses

    def counting(cell, recent):
        evaluated.append(len(recent) // 8)
        return _object_to_end_effector_samples(cell, recent)

    monkeypatch.setattr(station_module, "_object_to_end_effector_samples", counting)
    station = build_station(scenario, slide_start_time=0.0, multiplexing=scenario_multiplexing(scenario))
    diagram = station.diagram
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    station.initialize(context, scenario.q_start)
    diagram.GetInputPort("robot.position_commanded").FixValue(context, np.asarray(scenario.q_start) + 0.2)
    poses = diagram.GetSubsystemByName("cell_poses")
    poses_context = poses.GetMyContextFromRoot(context)
    record = poses.GetInputPort("recent_positions")
    samples = poses.GetOutputPort("object_to_end_effector_samples")
    reads = 0
    for k in range(1, 400):
        simulator.AdvanceTo((k + 0.5) * 0.001)
        if k < 150 or k % 100 == 0:  # every millisecond, then once per camera cycle
            full = _object_to_end_effector_samples(station.cell, record.Eval(poses_context))
            read = samples.Eval(poses_context)
            assert read.tobytes() == full.tobytes(), f"at {k} ms"
            reads += 1
    assert reads == 151
    assert evaluated.count(1) >= 140 and evaluated.count(101) <= 12, "mostly the newest sample alone"
    assert np.ptp(record.Eval(poses_context).reshape(-1, 8)[:, 0]) > 0.01, "the arm moved within the record"


def test_the_camera_record_latches_the_arm_at_its_own_instant_not_a_step_later(scenario):
    """The sample the record latches at t_k is q(t_k), the arm as Simulator.AdvanceTo(t_k)
    leaves it before that instant's updates; with Drake's sampled output ports the plant's
    step ran first (an unrestricted update) and the record held q(t_k + 1 ms): the camera
    saw the arm one step ahead (robot_blocks.PLANT_CONFIG)."""
    station = build_station(scenario, slide_start_time=100.0, multiplexing=scenario_multiplexing(scenario))
    diagram = station.diagram
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    station.initialize(context, scenario.q_start)
    diagram.GetInputPort("robot.position_commanded").FixValue(context, scenario.q_start + np.radians(10.0))
    simulator.Initialize()
    position = diagram.GetOutputPort("robot.position_measured")
    record = diagram.GetOutputPort("record.position_measured")
    for k in (200, 201, 202):  # the arm moving at about 0.2 mrad per step
        simulator.AdvanceTo(k * 0.001)
        q_at_tick = position.Eval(context).copy()
        simulator.AdvanceTo((k + 0.5) * 0.001)
        newest = record.Eval(context)[-7:]
        assert np.abs(position.Eval(context) - q_at_tick).max() > 1e-4  # it did move
        np.testing.assert_array_equal(newest, q_at_tick)
