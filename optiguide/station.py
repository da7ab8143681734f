"""The station (SPEC §7, §9): the robot block (the simulated cell, or the PowerCube
modules over CAN), the slide carrying the object and its cameras, and (optionally)
Drake's Meshcat.

``build_station`` returns a built Diagram named ``station`` with the robot port contract
of SPEC §7 plus the cell's signals:

    input  robot.position_commanded   (7) [rad]
    input  robot.halt (1), robot.ramp_percent (2)   optional (the operator console)
    output robot.position_measured    (7) [rad]
    output robot.velocity_estimated   (7) [rad/s]
    output robot.status               (9) module state words, fault, halted
    output robot.end_effector_pose    RigidTransform X_BE (FK of the true DH parameters at
           the measured joints: the plant's, or the modules' on the CAN block)
    output slide.position             (1) [m] along the slide axis (measured; on the CAN
           block the slide program, the real slide's PLC runs open loop)
    output slide.velocity             (1) [m/s] along the slide axis (measured)
    output slide.object_pose          RigidTransform X_BO (measured)
    output record.object_to_end_effector_samples (N * 12) the true X_OE at the last N A/D
           instants (the camera's sample period apart, 1 ms: a camera cycle and one more,
           N = ``multiplexing.record_samples``, 101), the camera's input
    output record.position_measured (N * 7) the joints at the same instants

(``record.``: the station's 1 ms sample record, which exists for the camera and the
controllers that read the arm at the camera's A/D instants; it is neither the robot's
contract nor the slide's.)

With Meshcat, it also has the optional input ``visualization.end_effector_target``
(RigidTransform), drawn as a triad.

The robot is the block ``scenario.robot`` names (:mod:`optiguide.robot_blocks`: the
simulated modules on a MultibodyPlant, or the modules over CAN with a driver); this
module wires what every block shares once: the slide program, the poses of E and O, the
camera's sample record, the ports and the drawing around the robot's own.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Cylinder, Meshcat, MeshcatVisualizer, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Demultiplexer, Multiplexer

from optiguide.camera.multiplexing import Multiplexing
from optiguide.cell import CellGeometry, scenario_cell
from optiguide import kinematics_kernels
from optiguide.kinematics import AMTEC_R7, NUM_JOINTS, forward_kinematics
from optiguide.robot_blocks import RobotBlock, add_robot_block
from optiguide.scenario import Scenario
from optiguide.slide import SlideTrajectory, experiment_program
from optiguide.systems.powercube_model import PowerCubeRampModel
from optiguide.systems.sample_record import sample_record
from optiguide.systems.stereo_camera import POSE_SAMPLE_SIZE, pose_samples_from_vector
from optiguide.systems.slide_program import slide_program_source

@dataclass
class Station:
    """The built station and handles into it: ``robot`` is its robot block (the
    simulated cell has ``plant`` and ``powercube``; the CAN station ``robot_interface``
    and, drawn, ``visual_plant``)."""

    diagram: Diagram
    robot: RobotBlock
    slide_trajectory: SlideTrajectory
    cell: CellGeometry
    visualizer: MeshcatVisualizer | None
    meshcat: Meshcat | None

    @property
    def plant(self) -> MultibodyPlant | None:
        return self.robot.plant

    @property
    def powercube(self) -> PowerCubeRampModel | None:
        return self.robot.powercube

    @property
    def robot_interface(self):
        return self.robot.robot_interface

    @property
    def visual_plant(self) -> MultibodyPlant | None:
        return self.robot.visual_plant

    def initialize(self, context, q) -> None:
        """Puts the robot at rest at q and the slide at its program start; ``context`` is
        the root context (of the station or of a diagram holding it). On the CAN station
        the robot is where its modules are: the interface starts from the positions its
        start-up measured, and ``q`` must be close to them."""
        self.robot.initialize(context, q, self.slide_trajectory.position(0.0))


def build_station(scenario: Scenario, slide_start_time: float, meshcat: Meshcat | None = None,
                  publish_period: float = 0.01, camera_record: bool = True, *,
                  multiplexing: Multiplexing, driver=None, cell: CellGeometry | None = None) -> Station:
    """Builds the station of ``scenario``: its robot block (``scenario.robot``, with
    ``driver``, a :class:`~optiguide.powercube.robot_driver.RobotDriver` opened on a bus,
    for ``robot: !PowerCubeCan``), the slide program from ``slide_start_time``, and the
    ports of the module docstring. ``multiplexing``: the camera's diode schedule (its
    ``sample_period`` and ``record_samples`` set the record the station keeps for it),
    the camera config's own (``camera_config.multiplexing``), or for a station without
    a camera :func:`~optiguide.camera.multiplexing.scenario_multiplexing`.
    ``camera_record=False`` leaves out the camera's record (and its output ports): for
    measuring what the record costs (scripts/benchmark_sim.py). ``cell``: the scenario's
    (:func:`~optiguide.cell.scenario_cell`), when the caller has built it already."""
    builder = DiagramBuilder()
    cell = scenario_cell(scenario) if cell is None else cell
    slide_trajectory = experiment_program(scenario.slide, slide_start_time)
    slide_program = builder.AddNamedSystem("slide_program", slide_program_source(slide_trajectory))
    robot = add_robot_block(builder, scenario.robot, cell, slide_program.get_output_port(), driver)

    # Exported ports (SPEC §7 contract plus the cell's signals).
    builder.ExportInput(robot.position_commanded, "robot.position_commanded")
    # Optional (the operator console): the modules' HALT and the Vel%/Acc% sliders.
    builder.ExportInput(robot.halt, "robot.halt")
    builder.ExportInput(robot.ramp_percent, "robot.ramp_percent")
    builder.ExportOutput(robot.position_measured, "robot.position_measured")
    builder.ExportOutput(robot.velocity_estimated, "robot.velocity_estimated")
    builder.ExportOutput(robot.status, "robot.status")
    poses = builder.AddNamedSystem("cell_poses", _CellPoses(cell, multiplexing.record_samples))
    builder.Connect(robot.position_measured, poses.GetInputPort("position_measured"))
    builder.ExportOutput(poses.GetOutputPort("end_effector_pose"), "robot.end_effector_pose")
    builder.ExportOutput(poses.GetOutputPort("object_pose"), "slide.object_pose")
    slide_state = builder.AddNamedSystem("slide_state", Demultiplexer([1, 1]))
    builder.Connect(robot.slide_state, slide_state.get_input_port())
    builder.ExportOutput(slide_state.get_output_port(0), "slide.position")
    builder.ExportOutput(slide_state.get_output_port(1), "slide.velocity")
    builder.Connect(slide_state.get_output_port(0), poses.GetInputPort("slide_position"))
    if camera_record:
        _add_camera_samples(builder, robot.position_measured, slide_state.get_output_port(0), poses, multiplexing)

    visualizer = None
    if meshcat is not None:
        visualizer = robot.draw(builder, meshcat, publish_period)
        _add_cell_drawing(builder, meshcat, cell, poses, publish_period, multiplexing)
    diagram = builder.Build()
    diagram.set_name("station")
    return Station(diagram, robot, slide_trajectory, cell, visualizer, meshcat if visualizer else None)


def _add_camera_samples(builder, position_port, slide_port, poses, multiplexing: Multiplexing) -> None:
    """Records joint and slide positions at every A/D sample of ``multiplexing`` (1 ms;
    compiled), its ``record_samples`` latest, and exports the poses of E in O at those
    instants, ``record.object_to_end_effector_samples``, and the joints,
    ``record.position_measured``."""
    length = multiplexing.record_samples
    positions = builder.AddNamedSystem("cell_positions", Multiplexer([NUM_JOINTS, 1]))
    builder.Connect(position_port, positions.get_input_port(0))
    builder.Connect(slide_port, positions.get_input_port(1))
    record = builder.AddNamedSystem(
        "camera_sample_record", sample_record(multiplexing.sample_period, NUM_JOINTS + 1, length))
    builder.Connect(positions.get_output_port(), record.GetInputPort("signal"))
    builder.Connect(record.GetOutputPort("record"), poses.GetInputPort("recent_positions"))
    builder.ExportOutput(poses.GetOutputPort("object_to_end_effector_samples"),
                         "record.object_to_end_effector_samples")
    joints = builder.AddNamedSystem("joint_record", _JointRecord(length))
    builder.Connect(record.GetOutputPort("record"), joints.GetInputPort("recent_positions"))
    builder.ExportOutput(joints.GetOutputPort("position_measured_record"), "record.position_measured")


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
    kinematics_kernels.end_effector_on_slide_samples_into(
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


def _add_cell_drawing(builder, meshcat, cell, poses, publish_period, multiplexing):
    """What every robot block's drawing shares: the view, the lit diodes and the EE
    target's triad (input ``visualization.end_effector_target``)."""
    # Look at the cell from the front right, slightly above the EE's working height.
    target = cell.X_BO_at_origin[:3, 3] * np.array([0.6, 0.6, 1.0])
    meshcat.SetCameraPose(target + np.array([0.8, -0.75, 0.5]), target)
    glow = builder.AddNamedSystem("diode_glow", _DiodeGlow(meshcat, cell.p_EL, multiplexing))
    builder.Connect(poses.GetOutputPort("end_effector_pose"), glow.GetInputPort("end_effector_pose"))
    triad = builder.AddNamedSystem("target_triad", _TargetTriad(meshcat, publish_period))
    builder.ExportInput(triad.GetInputPort("end_effector_target"), "visualization.end_effector_target")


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
