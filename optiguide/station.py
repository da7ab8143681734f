"""The simulated cell (SPEC §7.1, §9): the amtec r7 on a MultibodyPlant with the
PowerCube modules' own motion control, the slide carrying the object and its cameras,
and (optionally) Drake's Meshcat.

``build_station`` returns a built Diagram named ``station`` with the robot port contract
of SPEC §7 plus the cell's signals:

    input  robot.position_commanded   (7) [rad]
    input  robot.halt (1), robot.ramp_percent (2)   optional (the operator console)
    output robot.position_measured    (7) [rad]
    output robot.velocity_estimated   (7) [rad/s]
    output robot.status               (9) module state words, fault, halted
    output robot.end_effector_pose    RigidTransform X_BE (true, from the plant)
    output slide.position             (1) [m] along the slide axis (measured)
    output slide.velocity             (1) [m/s] along the slide axis (measured)
    output slide.object_pose          RigidTransform X_BO (measured)
    output cell.object_to_end_effector_samples (N * 12) the true X_OE at the last N A/D
           instants (the camera's sample period apart, 1 ms: a camera cycle and one more,
           N = ``multiplexing.record_samples``, 101), the camera's input
    output robot.position_measured_record (N * 7) the joints at the same instants

With Meshcat, it also has the optional input ``visualization.end_effector_target``
(RigidTransform), drawn as a triad. The CAN hardware station exports the same names, so
the control diagram cannot tell them apart.

Inside: a discrete MultibodyPlant (1 ms, SAP, the only solver with joint-level PD), the
robot's joint PD controllers tracking the ramp of :class:`PowerCubeRampModel` (the
PowerCube position loop), gravity compensation (``InverseDynamics`` on the plant
itself), and the slide's prismatic joint tracking the slide program under a stiff PD
(the stepper drive). PD gains are modelling choices, not seed values.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    Cylinder,
    Meshcat,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Rgba,
    Role,
    Sphere,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import PdControllerGains
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Demultiplexer, MatrixGain, Multiplexer
from pydrake.visualization import AddFrameTriadIllustration

from optiguide.camera.multiplexing import Multiplexing
from optiguide.cell import CellGeometry, reference_cell
from optiguide import kinematics_kernels as _kernels
from optiguide.kinematics import AMTEC_R7, NUM_JOINTS, forward_kinematics
from optiguide.powercube.driver import StartupRefused
from optiguide.powercube.limits import MAX_ACCELERATION, MAX_VELOCITY
from optiguide.resources import MODELS_PACKAGE_NAME, models_directory
from optiguide.scenario import Scenario
from optiguide.slide import SlideTrajectory, experiment_program
from optiguide.systems.powercube_model import PowerCubeRampModel
from optiguide.systems.sample_record import sample_record
from optiguide.systems.stereo_camera import POSE_SAMPLE_SIZE, pose_samples_from_vector
from optiguide.systems.slide_program import slide_program_source

# The cell's plant: discrete, 1 ms, SAP (the only solver with joint-level PD).
# **Decision: live output ports** (``use_sampled_output_ports=False``). With Drake's
# default, sampled ports, the plant's step is an *unrestricted* update, which the
# Simulator runs before every discrete update of the same instant: the camera's 1 ms
# record and the FK block latching at t_k read the state the step has just produced,
# q(t_k + 1 ms), so the camera saw the arm 1 ms ahead of its A/D instants. With live
# ports the step is a discrete update like the others, and every block sampling the
# arm at t_k reads q(t_k) (docs/loop_stability.md §1; tests/test_station.py). The
# plant's kinematic outputs (the state we read) are the same in both modes; only
# their timing against the other blocks changes. It is cheaper too: the sampled mode
# also computes and stores every dynamic output (reaction forces, contact results)
# each step. Measured in one run (Exp. 1, 10 s): closed loop 168
# -> 132 us per 1 ms step, cell at rest 102 -> 87 us.
PLANT_CONFIG = MultibodyPlantConfig(time_step=0.001, discrete_contact_approximation="sap",
                                    use_sampled_output_ports=False)
# Joint PD gains of the modules' position loop [N m/rad, N m s/rad] (modelling choice:
# stiff enough that the joints follow the ramp within 1 % of its speed and settle far
# inside 0.1 mm, see tests/test_station.py; SAP integrates them implicitly).
JOINT_STIFFNESS = (40000.0, 40000.0, 20000.0, 20000.0, 6000.0, 6000.0, 2000.0)
JOINT_DAMPING = (600.0, 600.0, 250.0, 250.0, 60.0, 60.0, 20.0)
# The CAN station refuses to start when a module is farther than this from the
# scenario's start configuration [rad] (the control diagram plans TG1 from q_start).
START_POSITION_TOLERANCE = np.radians(0.5)
# Slide drive PD [N/m, N s/m].
SLIDE_STIFFNESS = 2.0e5
SLIDE_DAMPING = 4.0e3


@dataclass
class Station:
    """The built station and handles into it. The simulated cell has ``plant`` and
    ``powercube``; the CAN station has ``robot_interface`` instead."""

    diagram: Diagram
    plant: MultibodyPlant | None
    powercube: PowerCubeRampModel | None
    slide_trajectory: SlideTrajectory
    cell: CellGeometry
    visualizer: MeshcatVisualizer | None
    meshcat: Meshcat | None
    robot_interface: object | None = None  # systems.powercube_can.PowerCubeCanInterface
    # The CAN station's drawing: a plant that only holds the models' geometry (not a
    # system of the diagram; it must live as long as the diagram that draws it).
    visual_plant: MultibodyPlant | None = None

    def initialize(self, context, q) -> None:
        """Puts robot (plant and ramp) at rest at q and the slide at its program start;
        ``context`` is the root context (of the station or of a diagram holding it).
        On the CAN station the robot is where its modules are: the interface starts
        from the positions its start-up measured, and ``q`` must be close to them."""
        if self.robot_interface is not None:
            driver = self.robot_interface.driver
            if not driver.started:
                raise RuntimeError("the CAN station's driver must be started before initialize")
            measured = driver.position.copy()
            miss = np.abs(measured - np.asarray(q, dtype=float))
            if miss.max() > START_POSITION_TOLERANCE:
                k = int(miss.argmax())
                raise StartupRefused(
                    f"module {driver.config.module_ids[k]} is at {np.degrees(measured[k]):.2f} deg, "
                    f"{np.degrees(miss[k]):.2f} deg from the scenario's start q_start_deg[{k}] = "
                    f"{np.degrees(q[k]):.2f}: move the robot to the start configuration first")
            self.robot_interface.set_initial_position(
                self.robot_interface.GetMyMutableContextFromRoot(context), measured)
            return
        plant_context = self.plant.GetMyMutableContextFromRoot(context)
        robot = self.plant.GetModelInstanceByName("amtec_r7")
        slide = self.plant.GetModelInstanceByName("slide")
        q = np.asarray(q, dtype=float)
        self.plant.SetPositions(plant_context, robot, q)
        self.plant.SetVelocities(plant_context, robot, np.zeros(NUM_JOINTS))
        self.plant.SetPositions(plant_context, slide, [self.slide_trajectory.position(0.0)])
        self.powercube.set_initial_position(
            self.powercube.GetMyMutableContextFromRoot(context), q
        )


def add_cell_models(plant: MultibodyPlant) -> tuple:
    """Adds the arm and the slide from the package's models (package://optiguide_models,
    found through :mod:`optiguide.resources`); returns their model instances."""
    parser = Parser(plant)
    parser.package_map().AddPackageXml(str(models_directory() / "package.xml"))
    robot = parser.AddModels(url=f"package://{MODELS_PACKAGE_NAME}/amtec_r7.urdf")[0]
    slide = parser.AddModels(url=f"package://{MODELS_PACKAGE_NAME}/slide.urdf")[0]
    return robot, slide


def add_cell_plant(builder: DiagramBuilder, X_BO_at_origin) -> tuple:
    """The cell's MultibodyPlant (:data:`PLANT_CONFIG`), finalized: the arm welded at
    the base frame, the slide's base at ``X_BO_at_origin``, the joints' and the slide
    drive's PD gains. Returns (plant, scene_graph, robot, slide). Also the floor of
    scripts/benchmark_sim.py (the same plant alone)."""
    plant, scene_graph = AddMultibodyPlant(PLANT_CONFIG, builder)
    plant.set_name("plant")
    robot, slide = add_cell_models(plant)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base", robot))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("slide_base", slide), RigidTransform(X_BO_at_origin))
    for i in range(NUM_JOINTS):
        actuator = plant.GetJointActuatorByName(f"actuator_{i + 1}", robot)
        actuator.set_controller_gains(PdControllerGains(p=JOINT_STIFFNESS[i], d=JOINT_DAMPING[i]))
    plant.GetJointActuatorByName("slide_drive", slide).set_controller_gains(
        PdControllerGains(p=SLIDE_STIFFNESS, d=SLIDE_DAMPING)
    )
    plant.Finalize()
    return plant, scene_graph, robot, slide


def build_station(scenario: Scenario, slide_start_time: float, meshcat: Meshcat | None = None,
                  publish_period: float = 0.01, camera_record: bool = True, *,
                  multiplexing: Multiplexing) -> Station:
    """Builds the simulated cell of ``scenario``; see the module docstring.
    ``multiplexing`` is the camera's diode schedule, the one its config holds
    (``camera_config.multiplexing``; without a camera
    :func:`~optiguide.camera.multiplexing.scenario_multiplexing`): the record's sample
    period and length and the drawn diodes follow it. ``camera_record=False`` leaves out
    the camera's 1 ms record (and its output ports): for measuring what the record costs
    (scripts/benchmark_sim.py)."""
    builder = DiagramBuilder()
    # The cell is built around the true arm's home pose (the plant keeps Table 5.1).
    X_BE_home = forward_kinematics(scenario.q_start, AMTEC_R7)
    cell = reference_cell(X_BE_home, scenario.slide.direction)
    plant, scene_graph, robot, slide = add_cell_plant(builder, cell.X_BO_at_origin)

    # Gravity compensation (the modules' current loops hold the arm against gravity; here
    # it is the feed-forward of the PD), from the plant itself: generalized forces for
    # all 8 velocities, of which the arm's 7 go to its actuators (the slide is
    # horizontal, its entry is zero). **Decision:** not gravity switched off for the arm
    # instead, though that is ~10 us per step cheaper and ideal compensation on paper:
    # with gravity off SAP failed to converge in 4 of Exp. 1's 5 camera seeds (at
    # 18.9-24.5 s; seed 0 ran through, its signals within 1.4e-9 rad of these). Why is
    # not established (a guess: the feed-forward enters SAP's PD constraint, which the
    # effort limits clamp, while gravity is an external force).
    gravity = builder.AddNamedSystem(
        "gravity_compensation",
        InverseDynamics(plant, InverseDynamics.InverseDynamicsMode.kGravityCompensation),
    )
    builder.Connect(plant.get_state_output_port(), gravity.get_input_port_estimated_state())
    select_arm = np.zeros((NUM_JOINTS, plant.num_velocities()))
    for i in range(NUM_JOINTS):
        joint = plant.GetJointActuatorByName(f"actuator_{i + 1}", robot).joint()
        select_arm[i, joint.velocity_start()] = 1.0
    arm_forces = builder.AddNamedSystem("arm_gravity_forces", MatrixGain(select_arm))
    builder.Connect(gravity.get_output_port_generalized_force(), arm_forces.get_input_port())
    builder.Connect(arm_forces.get_output_port(), plant.get_actuation_input_port(robot))

    # The PowerCube modules' ramp, feeding the joint PD set points.
    robot_config = scenario.robot
    powercube = builder.AddNamedSystem(
        "powercube_modules",
        PowerCubeRampModel(
            MAX_VELOCITY, MAX_ACCELERATION, AMTEC_R7.joint_limit, period=0.001,
            velocity_percent=robot_config.velocity_percent,
            acceleration_percent=robot_config.acceleration_percent,
        ),
    )
    builder.Connect(powercube.GetOutputPort("desired_state"), plant.get_desired_state_input_port(robot))

    slide_trajectory = experiment_program(scenario.slide, slide_start_time)
    slide_program = builder.AddNamedSystem("slide_program", slide_program_source(slide_trajectory))
    builder.Connect(slide_program.get_output_port(), plant.get_desired_state_input_port(slide))

    # Exported ports (SPEC §7 contract plus the cell's signals).
    builder.ExportInput(powercube.GetInputPort("position_commanded"), "robot.position_commanded")
    # Optional (the operator console): the modules' HALT and the Vel%/Acc% sliders.
    builder.ExportInput(powercube.GetInputPort("halt"), "robot.halt")
    builder.ExportInput(powercube.GetInputPort("ramp_percent"), "robot.ramp_percent")
    robot_state = builder.AddNamedSystem("robot_state", Demultiplexer([NUM_JOINTS, NUM_JOINTS]))
    builder.Connect(plant.get_state_output_port(robot), robot_state.get_input_port())
    builder.ExportOutput(robot_state.get_output_port(0), "robot.position_measured")
    builder.ExportOutput(robot_state.get_output_port(1), "robot.velocity_estimated")
    builder.ExportOutput(powercube.GetOutputPort("status"), "robot.status")
    poses = builder.AddNamedSystem("cell_poses", _CellPoses(cell, multiplexing.record_samples))
    builder.Connect(robot_state.get_output_port(0), poses.GetInputPort("position_measured"))
    builder.ExportOutput(poses.GetOutputPort("end_effector_pose"), "robot.end_effector_pose")
    builder.ExportOutput(poses.GetOutputPort("object_pose"), "slide.object_pose")
    slide_state = builder.AddNamedSystem("slide_state", Demultiplexer([1, 1]))
    builder.Connect(plant.get_state_output_port(slide), slide_state.get_input_port())
    builder.ExportOutput(slide_state.get_output_port(0), "slide.position")
    builder.ExportOutput(slide_state.get_output_port(1), "slide.velocity")
    builder.Connect(slide_state.get_output_port(0), poses.GetInputPort("slide_position"))
    if camera_record:
        _add_camera_samples(builder, robot_state.get_output_port(0), slide_state.get_output_port(0), poses,
                            multiplexing)

    visualizer = None
    if meshcat is not None:
        visualizer = _add_visualization(builder, plant, scene_graph, meshcat, cell, robot, slide,
                                        poses, publish_period, multiplexing)
    diagram = builder.Build()
    diagram.set_name("station")
    return Station(diagram, plant, powercube, slide_trajectory, cell, visualizer, meshcat)


def build_can_station(scenario: Scenario, driver, slide_start_time: float, meshcat: Meshcat | None = None,
                      publish_period: float = 0.01, *, multiplexing: Multiplexing) -> Station:
    """The station of the hardware-in-the-loop run: the robot is the PowerCube modules
    behind :class:`PowerCubeCanInterface` (``driver`` opened on a bus, not yet or already
    started), the slide is its program (simulated; the real slide's PLC runs open loop),
    and the EE pose the camera model sees is the forward kinematics of the *measured*
    joint angles. Exports the same ports as :func:`build_station` but the visualization
    (``robot.ramp_percent``, the operator's Vel%/Acc%, goes to the modules as SET_PARAM).
    With ``meshcat`` the robot is drawn from the *measured* joint angles and the slide from
    its program: a visual-only plant (geometry, no dynamics, no state in the diagram).
    ``multiplexing``: as :func:`build_station`'s."""
    from optiguide.systems.powercube_can import PowerCubeCanInterface

    builder = DiagramBuilder()
    cell = reference_cell(forward_kinematics(scenario.q_start, AMTEC_R7), scenario.slide.direction)
    interface = builder.AddNamedSystem("powercube_can", PowerCubeCanInterface(driver, period=0.001))
    builder.ExportInput(interface.GetInputPort("position_commanded"), "robot.position_commanded")
    builder.ExportInput(interface.GetInputPort("halt"), "robot.halt")  # optional (the console)
    # Optional (the console's Vel%/Acc%): SET_PARAM on the modules during the run.
    builder.ExportInput(interface.GetInputPort("ramp_percent"), "robot.ramp_percent")
    builder.ExportOutput(interface.GetOutputPort("position_measured"), "robot.position_measured")
    builder.ExportOutput(interface.GetOutputPort("velocity_estimated"), "robot.velocity_estimated")
    builder.ExportOutput(interface.GetOutputPort("status"), "robot.status")
    slide_trajectory = experiment_program(scenario.slide, slide_start_time)
    slide_program = builder.AddNamedSystem("slide_program", slide_program_source(slide_trajectory))
    slide_state = builder.AddNamedSystem("slide_state", Demultiplexer([1, 1]))
    builder.Connect(slide_program.get_output_port(), slide_state.get_input_port())
    builder.ExportOutput(slide_state.get_output_port(0), "slide.position")
    builder.ExportOutput(slide_state.get_output_port(1), "slide.velocity")
    poses = builder.AddNamedSystem("cell_poses", _CellPoses(cell, multiplexing.record_samples))
    builder.Connect(interface.GetOutputPort("position_measured"), poses.GetInputPort("position_measured"))
    builder.Connect(slide_state.get_output_port(0), poses.GetInputPort("slide_position"))
    builder.ExportOutput(poses.GetOutputPort("end_effector_pose"), "robot.end_effector_pose")
    builder.ExportOutput(poses.GetOutputPort("object_pose"), "slide.object_pose")
    _add_camera_samples(builder, interface.GetOutputPort("position_measured"),
                        slide_state.get_output_port(0), poses, multiplexing)
    visualizer = visual_plant = None
    if meshcat is not None:
        visualizer, visual_plant = _add_measured_robot_drawing(
            builder, cell, meshcat, interface.GetOutputPort("position_measured"), slide_state.get_output_port(0),
            poses, publish_period, multiplexing)
    diagram = builder.Build()
    diagram.set_name("station")
    return Station(diagram, None, None, slide_trajectory, cell, visualizer, meshcat if visualizer else None,
                   robot_interface=interface, visual_plant=visual_plant)


def _add_measured_robot_drawing(builder, cell, meshcat, position_port, slide_port, poses, publish_period,
                                multiplexing):
    """The arm drawn at ``position_port`` (the modules' measured angles) and the slide at
    ``slide_port``, with the same models, camera view and diode glow as the simulated
    cell's drawing. The plant is built for its geometry only and is not added to the
    diagram: no dynamics run, the positions set the geometry's poses directly."""
    from pydrake.geometry import SceneGraph
    from pydrake.systems.rendering import MultibodyPositionToGeometryPose

    scene_graph = builder.AddNamedSystem("visual_scene_graph", SceneGraph())
    plant = MultibodyPlant(0.0)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    robot, slide = add_cell_models(plant)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base", robot))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("slide_base", slide),
                     RigidTransform(cell.X_BO_at_origin))
    plant.Finalize()
    # The plant's positions in its own order: each joint's measured angle, the slide's.
    select = np.zeros((plant.num_positions(), NUM_JOINTS + 1))
    for i in range(NUM_JOINTS):
        select[plant.GetJointActuatorByName(f"actuator_{i + 1}", robot).joint().position_start(), i] = 1.0
    select[plant.GetJointActuatorByName("slide_drive", slide).joint().position_start(), NUM_JOINTS] = 1.0
    positions = builder.AddNamedSystem("visual_positions", Multiplexer([NUM_JOINTS, 1]))
    builder.Connect(position_port, positions.get_input_port(0))
    builder.Connect(slide_port, positions.get_input_port(1))
    order = builder.AddNamedSystem("visual_position_order", MatrixGain(select))
    builder.Connect(positions.get_output_port(), order.get_input_port())
    to_pose = builder.AddNamedSystem("visual_geometry_pose", MultibodyPositionToGeometryPose(plant))
    builder.Connect(order.get_output_port(), to_pose.get_input_port())
    builder.Connect(to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id()))
    params = MeshcatVisualizerParams(role=Role.kIllustration, publish_period=publish_period)
    visualizer = MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)
    target = cell.X_BO_at_origin[:3, 3] * np.array([0.6, 0.6, 1.0])
    meshcat.SetCameraPose(target + np.array([0.8, -0.75, 0.5]), target)
    glow = builder.AddNamedSystem("diode_glow", _DiodeGlow(meshcat, cell.p_EL, multiplexing))
    builder.Connect(poses.GetOutputPort("end_effector_pose"), glow.GetInputPort("end_effector_pose"))
    return visualizer, plant


def _add_camera_samples(builder, position_port, slide_port, poses, multiplexing: Multiplexing) -> None:
    """Records joint and slide positions at every A/D sample of ``multiplexing`` (1 ms;
    compiled), its ``record_samples`` latest, and exports the poses of E in O at those
    instants, ``cell.object_to_end_effector_samples``, and the joints,
    ``robot.position_measured_record``."""
    length = multiplexing.record_samples
    positions = builder.AddNamedSystem("cell_positions", Multiplexer([NUM_JOINTS, 1]))
    builder.Connect(position_port, positions.get_input_port(0))
    builder.Connect(slide_port, positions.get_input_port(1))
    record = builder.AddNamedSystem(
        "camera_sample_record", sample_record(multiplexing.sample_period, NUM_JOINTS + 1, length))
    builder.Connect(positions.get_output_port(), record.GetInputPort("signal"))
    builder.Connect(record.GetOutputPort("record"), poses.GetInputPort("recent_positions"))
    builder.ExportOutput(poses.GetOutputPort("object_to_end_effector_samples"),
                         "cell.object_to_end_effector_samples")
    joints = builder.AddNamedSystem("joint_record", _JointRecord(length))
    builder.Connect(record.GetOutputPort("record"), joints.GetInputPort("recent_positions"))
    builder.ExportOutput(joints.GetOutputPort("position_measured_record"), "robot.position_measured_record")


class _JointRecord(LeafSystem):
    """The measured joint angles of the camera's sample record, without the slide: what
    the controller's own 1 ms read-out of the joints holds (the per-diode timing of the
    visual loop, SPEC §8 step 2, needs the EE pose at each diode's samples). Evaluated
    only when read (once per camera cycle).

    Input  recent_positions (N * 8): joints [rad] and slide [m] at the last N A/D
           instants, oldest first (N = ``record_samples``, the multiplexing's: 101)
    Output position_measured_record (N * 7): the joints alone [rad], oldest first
    """

    def __init__(self, record_samples: int):
        super().__init__()
        self._record_samples = int(record_samples)
        self._recent = self.DeclareVectorInputPort("recent_positions", self._record_samples * (NUM_JOINTS + 1))
        self.DeclareVectorOutputPort("position_measured_record", self._record_samples * NUM_JOINTS, self._calc,
                                     prerequisites_of_calc={self._recent.ticket()})

    def _calc(self, context, output):
        samples = self._recent.Eval(context).reshape(self._record_samples, NUM_JOINTS + 1)
        output.SetFromVector(samples[:, :NUM_JOINTS].ravel())


class _CellPoses(LeafSystem):
    """X_BE and X_BO from the joint and slide positions (frames E = body ``ee``, O =
    ``carriage``): the arm's forward kinematics with the plant's own (true) DH
    parameters, and the slide's pose along its axis.

    Computed from the state vectors rather than from the plant's body-poses list: the
    camera once asked for both every millisecond, and turning that list into Python objects
    cost ~30 us a time. ``tests/test_station.py`` checks that this is the plant's EE pose.

    Input  position_measured (7) [rad]; slide_position (1) [m]
    Input  recent_positions (N * 8): joint [rad] and slide [m] positions at the last
           N A/D instants, oldest first (the camera's sample record; N =
           ``record_samples``, the multiplexing's: 101)
    Output end_effector_pose, object_pose (RigidTransform)
    Output object_to_end_effector_samples (N * 12): X_OE at those instants, for the
           stereo camera (``systems.stereo_camera.pose_samples_vector``)
    """

    def __init__(self, cell: CellGeometry, record_samples: int):
        super().__init__()
        self._cell = cell
        self._q = self.DeclareVectorInputPort("position_measured", NUM_JOINTS)
        self._slide = self.DeclareVectorInputPort("slide_position", 1)
        self._recent = self.DeclareVectorInputPort("recent_positions",
                                                   int(record_samples) * (NUM_JOINTS + 1))
        # The last evaluation of object_to_end_effector_samples: (its input, its output).
        self._samples_memo = (None, None)
        # Each output a function of its input alone (Drake need not invalidate it when
        # time moves or another input changes).
        self.DeclareAbstractOutputPort("end_effector_pose", _abstract_transform, self._calc_ee,
                                       prerequisites_of_calc={self._q.ticket()})
        self.DeclareAbstractOutputPort("object_pose", _abstract_transform, self._calc_object,
                                       prerequisites_of_calc={self._slide.ticket()})
        self.DeclareVectorOutputPort("object_to_end_effector_samples", int(record_samples) * POSE_SAMPLE_SIZE,
                                     self._calc_samples, prerequisites_of_calc={self._recent.ticket()})

    def _calc_ee(self, context, output):
        output.set_value(RigidTransform(forward_kinematics(self._q.Eval(context), AMTEC_R7)))

    def _calc_object(self, context, output):
        output.set_value(RigidTransform(self._cell.X_BO(self._slide.Eval(context)[0])))

    def _calc_samples(self, context, output):
        recent = self._recent.Eval(context)  # (a fresh array of its own)
        width = NUM_JOINTS + 1
        memo_tail, memo_samples = self._samples_memo
        # Compared bit for bit (not by value: -0.0 and 0.0, NaN).
        if memo_tail is not None and recent[:-width].tobytes() == memo_tail:
            # The record moved on by one sample since the last evaluation (the colour
            # camera reads it every millisecond): the older poses are the last
            # evaluation's, only the newest is new. Each pose is a function of its own
            # sample alone (one pass of the kernel's loop), so this is the full
            # evaluation's vector, bit for bit (tests/test_station.py).
            samples = np.empty_like(memo_samples)
            samples[:-POSE_SAMPLE_SIZE] = memo_samples[POSE_SAMPLE_SIZE:]
            samples[-POSE_SAMPLE_SIZE:] = _object_to_end_effector_samples(self._cell, recent[-width:])
        else:
            samples = _object_to_end_effector_samples(self._cell, recent)
        # A memo of a pure function of the input, keyed by the input's bits: right for
        # any context. (The input's newest samples, to match the next one's oldest.)
        self._samples_memo = (recent[width:].tobytes(), samples)
        output.SetFromVector(samples)


def _object_to_end_effector_samples(cell: CellGeometry, samples: np.ndarray) -> np.ndarray:
    """Flat (n * 8) joint and slide positions -> flat (n * 12) X_OE of the true arm, in
    the camera's pose-sample layout; one compiled call."""
    out = np.empty(len(samples) // (NUM_JOINTS + 1) * POSE_SAMPLE_SIZE)
    _kernels.end_effector_on_slide_samples_into(
        np.array(samples, dtype=float), *AMTEC_R7.kernel_arrays, cell.R_BO, cell.p_BO_at_origin, out)
    return out


def object_to_end_effector(cell: CellGeometry, Q, slide_positions) -> np.ndarray:
    """X_OE (n, 4, 4) of the true arm at joint vectors Q (n, 7) with the slide at
    ``slide_positions`` (n) [m]: X_BO(s)^-1 X_BE(q), as the camera's samples see it."""
    Q = np.asarray(Q, dtype=float)
    slide_positions = np.asarray(slide_positions, dtype=float)
    if Q.ndim != 2 or Q.shape[1] != NUM_JOINTS or slide_positions.shape != (len(Q),):
        raise ValueError(f"Q must be (n, {NUM_JOINTS}) and the slide positions (n), got {Q.shape} "
                         f"and {slide_positions.shape}")
    samples = np.concatenate([Q, slide_positions[:, None]], axis=1).ravel()
    return pose_samples_from_vector(_object_to_end_effector_samples(cell, samples))


def _abstract_transform():
    return AbstractValue.Make(RigidTransform())


class _TargetTriad(LeafSystem):
    """Draws the EE target frame in Meshcat (and in the recording) when its input is
    connected: a triad at X_BE_target, published every ``period``.

    Input end_effector_target (RigidTransform), optional.
    """

    PATH = "/targets/end_effector"

    def __init__(self, meshcat: Meshcat, period: float):
        super().__init__()
        self._meshcat = meshcat
        self._target = self.DeclareAbstractInputPort("end_effector_target", _abstract_transform())
        length, radius = 0.08, 0.0015
        axes = {
            "x": (RotationMatrix.MakeYRotation(np.pi / 2), Rgba(1, 0, 0, 0.6)),
            "y": (RotationMatrix.MakeXRotation(-np.pi / 2), Rgba(0, 1, 0, 0.6)),
            "z": (RotationMatrix(), Rgba(0, 0, 1, 0.6)),
        }
        for name, (R, colour) in axes.items():
            meshcat.SetObject(f"{self.PATH}/{name}", Cylinder(radius, length), colour)
            # The cylinder's axis is its z; turn it onto the triad axis, from the origin out.
            meshcat.SetTransform(
                f"{self.PATH}/{name}", RigidTransform(R, R.col(2) * length / 2)
            )
        meshcat.SetProperty(self.PATH, "visible", False)
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)

    def _publish(self, context):
        t = context.get_time()
        if not self._target.HasValue(context):
            return
        self._meshcat.SetTransform(self.PATH, self._target.Eval(context), t)
        self._meshcat.SetProperty(self.PATH, "visible", True, t)


class _DiodeGlow(LeafSystem):
    """Shows the lit diodes in Meshcat (and in the recording): a bright sphere at each
    diode that is on, updated whenever the schedule switches (``multiplexing``: each
    20 ms slot of the 100 ms cycle, seed §6.4; colour: the dark interval's start and end)."""

    def __init__(self, meshcat: Meshcat, p_EL: np.ndarray, multiplexing: Multiplexing):
        super().__init__()
        self._meshcat = meshcat
        self._p_EL = np.asarray(p_EL)
        self._multiplexing = multiplexing
        self._pose = self.DeclareAbstractInputPort("end_effector_pose", _abstract_transform())
        for i in range(len(self._p_EL)):
            meshcat.SetObject(f"/diodes/lit_{i + 1}", Sphere(0.007), Rgba(1.0, 0.15, 0.1, 0.9))
        for period, offset in multiplexing.switching_events:
            self.DeclarePeriodicPublishEvent(period, offset, self._publish)

    def _publish(self, context):
        X_BE = self._pose.Eval(context)
        t = context.get_time()
        lit = self._multiplexing.diodes_lit(t)
        for i, p_EL in enumerate(self._p_EL):
            path = f"/diodes/lit_{i + 1}"
            self._meshcat.SetTransform(path, RigidTransform(X_BE.multiply(p_EL)), t)
            self._meshcat.SetProperty(path, "visible", lit[i], t)


def _add_visualization(builder, plant, scene_graph, meshcat, cell, robot, slide, poses,
                       publish_period, multiplexing):
    params = MeshcatVisualizerParams(role=Role.kIllustration, publish_period=publish_period)
    visualizer = MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)
    # Look at the cell from the front right, slightly above the EE's working height.
    target = cell.X_BO_at_origin[:3, 3] * np.array([0.6, 0.6, 1.0])
    meshcat.SetCameraPose(target + np.array([0.8, -0.75, 0.5]), target)
    AddFrameTriadIllustration(
        scene_graph=scene_graph, plant=plant, frame=plant.GetFrameByName("ee", robot),
        length=0.06, radius=0.002, name="E",
    )
    AddFrameTriadIllustration(
        scene_graph=scene_graph, plant=plant, frame=plant.GetFrameByName("carriage", slide),
        length=0.06, radius=0.002, name="O",
    )
    glow = builder.AddNamedSystem("diode_glow", _DiodeGlow(meshcat, cell.p_EL, multiplexing))
    builder.Connect(poses.GetOutputPort("end_effector_pose"), glow.GetInputPort("end_effector_pose"))
    target = builder.AddNamedSystem("target_triad", _TargetTriad(meshcat, publish_period))
    builder.ExportInput(target.GetInputPort("end_effector_target"), "visualization.end_effector_target")
    return visualizer


def save_replay(station: Station, path: str | Path) -> Path:
    """Publishes the recording and writes Meshcat's self-contained HTML to ``path``."""
    if station.visualizer is None:
        raise ValueError("the station was built without Meshcat; there is nothing to replay")
    station.visualizer.StopRecording()
    station.visualizer.PublishRecording()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(station.meshcat.StaticHtml())
    return path
