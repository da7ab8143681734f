"""The controller blocks of Fig. 2.3 (SPEC §1, §8): thin LeafSystems over the pure code,
and, where Drake's compiled blocks do the same (TG1's fixed quintic, the pose sum), small
diagrams of those.

Periods: TG1, TG2, IK, FK at the control period (10 ms); the visual correction at the
camera cycle (100 ms), one A/D sample after the camera finishes its cycle so that it
reads that cycle's pose. Pose 6-vectors are (x, y, z [m], alpha, beta, gamma [rad]).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.polynomial import Polynomial
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Adder, TrajectorySource, ZeroOrderHold
from pydrake.trajectories import PiecewisePolynomial

from optiguide.control_law import (
    deadband,
    diode_positions_in_base,
    object_pose_from_diodes,
    time_consistent_object_to_end_effector,
    update_object_estimate,
    visual_pose_error,
)
from optiguide import kinematics_kernels as _kernels
from optiguide.estimation import (ObjectMotionFilterConfig, ObjectMotionState, update_cycle,
                                  update_simultaneous_packed)
from optiguide.inverse_kinematics import LevenbergMarquardtIK
from optiguide.kinematics import (NUM_JOINTS, DHParameters, end_effector_pose_vector, pose_difference, pose_from_vector,
                                  pose_vector)
from optiguide.trajectory import OnlineLimits, PoseSegment, online_step


def trajectory_generator_1(P_start, P_goal, duration: float, settle_time: float, period: float) -> Diagram:
    """TG1 (seed ch. 4): the quintic move of the EE from its start pose to the goal
    X_BO* X_OE,desired (eq. 4.7-4.9, :class:`~optiguide.trajectory.PoseSegment`), then
    holding the goal, sampled every ``period``.

    The move is fixed when the diagram is built, so TG1 is Drake's compiled blocks: the
    segment's polynomial coefficients in a PiecewisePolynomial (a TrajectorySource),
    sampled by a ZeroOrderHold at the control period, as a Python LeafSystem would
    update its state. The angles follow the segment's unwrapped path (the short way,
    SPEC §2) and may leave (-pi, pi]: the same pose, and the IK takes the wrapped
    difference to it.

    Output pose_desired (6): P_soll, updated every ``period``
    Output visual_loop_enabled (1): 1 from ``duration + settle_time`` on (seed §7.1: the
           optical feedback is switched on after TG1 has placed the EE), updated every
           ``period``

    The samples start at zero: :func:`initialize_trajectory_generator_1` (which
    ``ControlDiagram.initialize`` calls) puts the start pose there, or the first IK
    target would be the zero pose.
    """
    segment = PoseSegment(P_start, P_goal, duration)
    move = np.array([[Polynomial(segment.coefficients[:, i])] for i in range(6)])
    hold = np.array([[Polynomial(np.array([value]))] for value in segment.end_position])
    far = duration + 1e9  # the hold lasts for any run
    enable_time = duration + settle_time
    builder = DiagramBuilder()
    for name, trajectory, size in (
        ("pose_desired", PiecewisePolynomial([move, hold], [0.0, duration, far]), 6),
        # 1e-9: a tick at the switch-on time counts as on, whatever its last bit.
        ("visual_loop_enabled", PiecewisePolynomial.ZeroOrderHold(
            [0.0, enable_time - 1e-9, far], np.array([[0.0, 1.0, 1.0]])), 1),
    ):
        source = builder.AddNamedSystem(f"{name}_trajectory", TrajectorySource(trajectory))
        sample = builder.AddNamedSystem(f"{name}_sample", ZeroOrderHold(period, size))
        builder.Connect(source.get_output_port(), sample.get_input_port())
        builder.ExportOutput(sample.get_output_port(), name)
    diagram = builder.Build()
    diagram.set_name("trajectory_generator_1")
    return diagram


def initialize_trajectory_generator_1(tg1: Diagram, root_context, P_start) -> None:
    """TG1's samples before its first tick: the start pose (the loop off, the default)."""
    sample = tg1.GetSubsystemByName("pose_desired_sample")
    sample.SetVectorState(sample.GetMyMutableContextFromRoot(root_context), np.asarray(P_start, dtype=float))


class TrajectoryGenerator2(LeafSystem):
    """TG2 (seed §6.4, Fig. 4.8-4.9): within each camera cycle, a quintic from the
    current correction to the newest correction target, so that the jump of the 100 ms
    signal becomes a smooth 10 ms one.

    Input  correction_target (6): C(n)
    Output correction (6): P_kor
    """

    def __init__(self, move_duration: float, period: float):
        super().__init__()
        self._move_duration = move_duration
        self._period = period
        self._target = self.DeclareVectorInputPort("correction_target", 6)
        # The running segment: its start value (6), its target (6), its start time (1).
        self._segment = self.DeclareDiscreteState(13)
        self._correction = self.DeclareDiscreteState(6)  # P_kor
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareStateOutputPort("correction", self._correction)

    def _update(self, context, discrete_state):
        # discrete_state holds the current values on entry (Drake copies them in).
        segment = discrete_state.get_mutable_value(self._segment)
        start, target = segment[:6], segment[6:12]
        t = context.get_time()
        new_target = self._target.Eval(context)
        if not np.array_equal(new_target, target):
            # The new target came within the last tick: this tick is the segment's first
            # step, so C(n) is reached one camera cycle after it appeared (SPEC §8 step 7).
            start[:] = discrete_state.get_value(self._correction)
            target[:] = new_target
            segment[12] = t - self._period
            moved = True
        else:
            # Still moving, unless the last tick reached the target already (then P_kor,
            # in discrete_state, holds).
            moved = (t - self._period - segment[12]) / self._move_duration < 1.0
        if moved:
            # Rest-to-rest quintic (eq. 4.7 with zero boundary rates), in closed form.
            s = min(max((t - segment[12]) / self._move_duration, 0.0), 1.0)
            discrete_state.get_mutable_value(self._correction)[:] = (
                start + (target - start) * (s**3 * (10.0 - 15.0 * s + 6.0 * s * s)))


def pose_sum() -> Diagram:
    """P*_soll = P_soll + P_kor (SPEC §8 step 7): Drake's compiled Adder, its ports named.

    The angles are not wrapped: the sum of two pose vectors is a pose whatever the
    turns, and the IK takes the *wrapped* difference to it (SPEC §2).

    Input pose_desired (6), correction (6); Output pose_commanded (6)
    """
    builder = DiagramBuilder()
    adder = builder.AddNamedSystem("adder", Adder(2, 6))
    builder.ExportInput(adder.get_input_port(0), "pose_desired")
    builder.ExportInput(adder.get_input_port(1), "correction")
    builder.ExportOutput(adder.get_output_port(), "pose_commanded")
    diagram = builder.Build()
    diagram.set_name("pose_sum")
    return diagram


class InverseKinematicsSystem(LeafSystem):
    """The LM inverse kinematics (seed §5.2.3), warm-started from its last solution.

    Input  pose_commanded (6): P*_soll
    Output position_commanded (7): theta_soll [rad]
    Output ik_status (3): iterations, residual (mm or deg), converged (0/1) of the last call
    """

    def __init__(self, ik: LevenbergMarquardtIK, q_start, period: float):
        super().__init__()
        self._ik = ik
        self._target = self.DeclareVectorInputPort("pose_commanded", 6)
        self._q = self.DeclareDiscreteState(np.asarray(q_start, dtype=float))
        self._status = self.DeclareDiscreteState(np.array([0.0, 0.0, 1.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareStateOutputPort("position_commanded", self._q)
        self.DeclareStateOutputPort("ik_status", self._status)

    def set_initial_position(self, context, q) -> None:
        context.SetDiscreteState(self._q, np.asarray(q, dtype=float))

    def _update(self, context, discrete_state):
        q = discrete_state.get_mutable_value(self._q)  # holds the previous solution
        result = self._ik.solve(self._target.Eval(context), q)
        q[:] = result.q
        status = discrete_state.get_mutable_value(self._status)
        status[0], status[1], status[2] = result.iterations, result.residual, float(result.converged)


class ForwardKinematicsSystem(LeafSystem):
    """P_e = FK(theta_ist) with the controller's kinematic model, sampled every period.

    Input position_measured (7); Output pose (6)
    """

    def __init__(self, params: DHParameters, q_start, period: float):
        super().__init__()
        self._params = params
        self._q = self.DeclareVectorInputPort("position_measured", 7)
        self._pose = self.DeclareDiscreteState(end_effector_pose_vector(q_start, params))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareStateOutputPort("pose", self._pose)

    def _update(self, context, discrete_state):
        discrete_state.get_mutable_vector(self._pose).SetFromVector(
            end_effector_pose_vector(self._q.Eval(context), self._params))


class VisualPoseDifference(LeafSystem):
    """Delta P_o = P_e (-) X_BO,est X_OE (SPEC §8 steps 2-4).

    Input pose (6): P_e; object_to_end_effector (RigidTransform): X_OE from the camera;
          object_pose_estimate (6): X_BO,est as a 6-vector
    Output delta_pose (6)
    """

    def __init__(self):
        super().__init__()
        self._pose = self.DeclareVectorInputPort("pose", 6)
        self._X_OE = self.DeclareAbstractInputPort(
            "object_to_end_effector", AbstractValue.Make(RigidTransform())
        )
        self._estimate = self.DeclareVectorInputPort("object_pose_estimate", 6)
        # A function of the inputs alone (Drake need not invalidate it when time moves).
        self.DeclareVectorOutputPort("delta_pose", 6, self._calc,
                                     prerequisites_of_calc={self.all_input_ports_ticket()})

    def _calc(self, context, output: BasicVector):
        output.SetFromVector(visual_pose_error(
            self._pose.Eval(context), pose_from_vector(self._estimate.Eval(context)),
            self._X_OE.Eval(context).GetAsMatrix4(),
        ))


class Deadband(LeafSystem):
    """Zeroes pose-difference components below a threshold (the seed's "Schranke").

    Input delta_pose (6): x, y, z [m], alpha, beta, gamma [rad]
    Output delta_pose_filtered (6)
    """

    def __init__(self, position_threshold: float, angle_threshold: float):
        super().__init__()
        deadband(np.zeros(6), position_threshold, angle_threshold)  # validates
        self._thresholds = (position_threshold, angle_threshold)
        self._input = self.DeclareVectorInputPort("delta_pose", 6)
        self.DeclareVectorOutputPort("delta_pose_filtered", 6, self._calc,
                                     prerequisites_of_calc={self.all_input_ports_ticket()})

    def _calc(self, context, output: BasicVector):
        output.SetFromVector(deadband(self._input.Eval(context), *self._thresholds))


class ProportionalController(LeafSystem):
    """u = k Delta P_o (the seed's P-controller).

    Input delta_pose_filtered (6); Output correction_step (6)
    """

    def __init__(self, gain: float):
        super().__init__()
        if not gain > 0.0:
            raise ValueError(f"the P gain k must be > 0, got {gain}")
        self._gain = gain
        self._input = self.DeclareVectorInputPort("delta_pose_filtered", 6)
        self.DeclareVectorOutputPort("correction_step", 6, self._calc,
                                     prerequisites_of_calc={self.all_input_ports_ticket()})

    def _calc(self, context, output: BasicVector):
        output.SetFromVector(self._gain * self._input.Eval(context))


class CorrectionAccumulator(LeafSystem):
    """The accumulating correction of SPEC §8 step 6, once per camera cycle:
    C(n) = C(n-1) + u(n) and X_BO,est(n) = X_BO,est(n-1) (+) u(n) by the rule
    ``estimate_update`` (:func:`~optiguide.control_law.update_object_estimate`: by
    default the estimate's set pose X_BO,est X_OE,desired moves by u, as the robot's
    target does); an invalid camera cycle, or the loop not yet enabled, leaves both
    unchanged (and is counted).

    Input  correction_step (6): u(n); pose_valid (1); visual_loop_enabled (1)
    Input  delta_pose (6), optional: Delta P_o(n) before the deadband, only kept for the
           record (``last_cycle``)
    Output correction_target (6): C(n)
    Output object_pose_estimate (6): X_BO,est(n) as a 6-vector
    Output cycle_counts (3): applied cycles, invalid cycles, cycles before the loop was on
    Output last_cycle (7): the last cycle as the correction saw it: Delta P_o (6; NaN when
           it was not used: loop off, invalid cycle, or ``delta_pose`` unconnected) and
           the camera's valid flag (1)
    """

    def __init__(self, P_BO_initial, period: float, offset: float, X_OE_desired: np.ndarray | None = None,
                 estimate_update: str = "set_pose"):
        super().__init__()
        if estimate_update == "set_pose" and X_OE_desired is None:
            raise ValueError("the set_pose estimate update needs X_OE_desired")
        update_object_estimate(np.zeros(6), np.zeros(6), np.eye(4), estimate_update)  # validates
        self._X_OE_desired = None if X_OE_desired is None else np.array(X_OE_desired, dtype=float)
        self._estimate_update = estimate_update
        self._step = self.DeclareVectorInputPort("correction_step", 6)
        self._valid = self.DeclareVectorInputPort("pose_valid", 1)
        self._enabled = self.DeclareVectorInputPort("visual_loop_enabled", 1)
        self._delta = self.DeclareVectorInputPort("delta_pose", 6)
        self._correction = self.DeclareDiscreteState(6)
        self._estimate = self.DeclareDiscreteState(np.asarray(P_BO_initial, dtype=float))
        self._counts = self.DeclareDiscreteState(3)
        self._last_cycle = self.DeclareDiscreteState(np.r_[np.full(6, np.nan), 0.0])
        self.DeclarePeriodicDiscreteUpdateEvent(period, offset, self._update)
        self.DeclareStateOutputPort("correction_target", self._correction)
        self.DeclareStateOutputPort("object_pose_estimate", self._estimate)
        self.DeclareStateOutputPort("cycle_counts", self._counts)
        self.DeclareStateOutputPort("last_cycle", self._last_cycle)

    def _update(self, context, discrete_state):
        # (discrete_state holds the current values on entry: Drake copies them in.)
        counts = discrete_state.get_mutable_value(self._counts)
        last_cycle = discrete_state.get_mutable_value(self._last_cycle)
        valid = self._valid.Eval(context)[0] >= 0.5
        last_cycle[:6] = np.nan
        last_cycle[6] = float(valid)
        if self._enabled.Eval(context)[0] < 0.5:
            counts[2] += 1
        elif not valid:
            counts[1] += 1
        else:
            u = self._step.Eval(context)
            correction = discrete_state.get_mutable_value(self._correction)
            correction += u
            estimate = discrete_state.get_mutable_value(self._estimate)
            estimate[:] = update_object_estimate(estimate, u, self._X_OE_desired, self._estimate_update)
            counts[0] += 1
            if self._delta.HasValue(context):
                last_cycle[:6] = self._delta.Eval(context)


class TimeConsistentObjectPose(LeafSystem):
    """The per-diode timing of the visual loop (SPEC §8 step 2, ``visual.timing:
    per_diode``): the object pose fitted to each diode's stereo position in O matched
    with where the controller's FK put that diode in B *while it was sampled*, and the
    camera's X_OE referred to the instant of P_e.

    Once per camera cycle, after the camera has evaluated it (``offset``, between the
    camera's result and the next 1 ms latch of the joint record), the diodes' positions
    in B are averaged over each slot's settled samples from the measured joints of the
    record (:func:`~optiguide.control_law.diode_positions_in_base`), and X_BO,meas is
    the rigid fit to the camera's p_OL (three diodes or more;
    :func:`~optiguide.control_law.object_pose_from_diodes`).

    Input  diode_points (12): p_OL of the camera's last cycle [m] (NaN: not seen)
    Input  cycle_index (1): that cycle's index c (samples c W .. c W + W - 1)
    Input  position_measured_record (N * 7): measured joints at the last N = W + 1 A/D
           instants, oldest first, the newest at the cycle's end instant
    Input  pose (6): P_e, the controller's FK pose the correction compares with
    Output object_to_end_effector (RigidTransform): X_BO,meas^-1 X(P_e)
    Output pose_valid (1): 1 when the last cycle gave a fit
    Output object_pose_measured (6): X_BO,meas as a 6-vector (NaN before the first fit)
    """

    def __init__(self, params: DHParameters, camera_config, offset: float):
        super().__init__()
        self._params = params
        self._camera = camera_config  # StereoCameraParameters: the diodes and (multiplexing) their timing
        self._points = self.DeclareVectorInputPort("diode_points", 12)
        self._cycle = self.DeclareVectorInputPort("cycle_index", 1)
        self._record = self.DeclareVectorInputPort("position_measured_record",
                                                   camera_config.multiplexing.record_samples * NUM_JOINTS)
        self._pose = self.DeclareVectorInputPort("pose", 6)
        # X_BO,meas: rotation row-major (9), translation (3); valid flag; the cycle fitted.
        initial = np.r_[np.eye(3).ravel(), np.zeros(3), 0.0, -1.0]
        self._state = self.DeclareDiscreteState(initial)
        self.DeclarePeriodicDiscreteUpdateEvent(camera_config.multiplexing.cycle_duration, offset, self._update)
        state = {self.discrete_state_ticket(self._state)}
        self.DeclareAbstractOutputPort(
            "object_to_end_effector", lambda: AbstractValue.Make(RigidTransform()), self._calc_X_OE,
            prerequisites_of_calc={self.discrete_state_ticket(self._state), self._pose.ticket()})
        self.DeclareVectorOutputPort("pose_valid", 1, self._calc_valid, prerequisites_of_calc=state)
        self.DeclareVectorOutputPort("object_pose_measured", 6, self._calc_measured, prerequisites_of_calc=state)

    def _update(self, context, discrete_state):
        state = discrete_state.get_mutable_value(self._state)
        cycle = int(round(self._cycle.Eval(context)[0]))
        # The record's newest sample must be this cycle's end instant, else the camera's
        # result is not the cycle that just ended (none yet, or a skipped one).
        camera = self._camera
        schedule = camera.multiplexing
        newest = int(np.floor(context.get_time() / schedule.sample_period + 1e-9))
        if cycle < 0 or newest != (cycle + 1) * schedule.samples_per_cycle:
            state[12] = 0.0
            return
        Q = self._record.Eval(context).reshape(-1, NUM_JOINTS)[:-1]
        p_BL = diode_positions_in_base(Q, camera.p_EL, self._params, schedule)
        X_BO = object_pose_from_diodes(self._points.Eval(context).reshape(4, 3), p_BL)
        if X_BO is None:
            state[12] = 0.0
            return
        state[:9] = X_BO[:3, :3].ravel()
        state[9:12] = X_BO[:3, 3]
        state[12] = 1.0
        state[13] = cycle

    def _X_BO(self, context) -> np.ndarray:
        values = context.get_discrete_state(self._state).get_value()
        X = np.eye(4)
        X[:3, :3] = values[:9].reshape(3, 3)
        X[:3, 3] = values[9:12]
        return X

    def _calc_X_OE(self, context, output):
        output.set_value(RigidTransform(time_consistent_object_to_end_effector(
            self._X_BO(context), self._pose.Eval(context))))

    def _calc_valid(self, context, output: BasicVector):
        output.SetAtIndex(0, context.get_discrete_state(self._state).get_value()[12])

    def _calc_measured(self, context, output: BasicVector):
        values = context.get_discrete_state(self._state).get_value()
        if values[13] < 0:
            output.SetFromVector(np.full(6, np.nan))
        else:
            output.SetFromVector(pose_vector(self._X_BO(context)))


# ---------------------------------------------------------------------------------------
# The feed-forward controller (``visual.controller: feedforward``, issue 14).

# The object_motion port: the estimate's time (1), p_BO (3), R_BO row-major (9), v (3),
# omega (3), all in B.
OBJECT_MOTION_SIZE = 19


def object_motion_vector(state: ObjectMotionState) -> np.ndarray:
    return np.concatenate([[state.time], state.p, state.R.ravel(), state.v, state.w])


def object_motion_from_vector(vector) -> ObjectMotionState:
    """The estimate of an ``object_motion`` port (its covariance left empty)."""
    x = np.asarray(vector, dtype=float)
    return ObjectMotionState(float(x[0]), x[1:4], x[4:13].reshape(3, 3), x[13:16], x[16:19], np.zeros((12, 12)))


class ObjectMotionEstimator(LeafSystem):
    """The object's pose and twist from the camera's diodes, one diode at a time
    (:mod:`optiguide.estimation`): once per camera cycle, after the camera has evaluated
    it (``offset``, before the joint record's next latch, as the per-diode fit), each
    diode the camera saw updates the filter at its slot's mean time, with p_BL from the
    controller's FK of the recorded joints over that slot's settled samples. Background
    compensation needs the cycle's pause slot, so the four updates are run when the
    cycle ends; each at its own instant. A diode not seen is skipped; an innovation
    outside the gate is rejected (both counted); two cycles in a row rejected entirely
    make the filter re-acquire (:func:`~optiguide.estimation.update_cycle`). Cycles
    that end before ``start_time`` (TG1's arrival at the set pose) are not used: the
    estimate is held at ``X_BO_initial``, at rest.

    With the colour camera (``camera_config.multiplexing.colour``) a frame is one
    A/D sample: the estimator runs every sample period (1 ms, as the camera), at the
    same offset after the camera's evaluation and before the record's next latch; the
    four diodes of the sample, all seen at its instant, are one update at that instant
    (:func:`~optiguide.estimation.update_simultaneous`), with p_BL from the controller's
    FK of the joints recorded at that same sample (the record's newest). The counts are
    then per sample (a dark sample counts as one without an accepted diode).

    Input  diode_points (12), cycle_index (1), slot_times (5) of the camera
    Input  position_measured_record (N * 7): the station's 1 ms joint record
    Output object_motion (19): the estimate (its time, X_BO, v, omega)
    Output cycle_counts (3): cycles with an accepted diode, cycles without one, 0 (the
           accumulator's layout: applied, invalid, before loop-on)
    Output last_cycle (7): NaN (6) and the cycle's valid flag (the accumulator's layout)
    Output diode_counts (3): diodes accepted, gated out, not seen
    """

    def __init__(self, params: DHParameters, camera_config, filter_config: ObjectMotionFilterConfig,
                 X_BO_initial: np.ndarray, covariances_O: np.ndarray, offset: float, start_time: float = 0.0):
        super().__init__()
        self._params = params
        self._X_BO_initial = np.array(X_BO_initial, dtype=float)
        self._start_time = float(start_time)
        self._camera = camera_config
        self._filter = filter_config
        self._covariances = np.asarray(covariances_O, dtype=float)
        self._points = self.DeclareVectorInputPort("diode_points", 12)
        self._cycle = self.DeclareVectorInputPort("cycle_index", 1)
        self._slot_times = self.DeclareVectorInputPort("slot_times", 5)
        self._record = self.DeclareVectorInputPort("position_measured_record",
                                                   camera_config.multiplexing.record_samples * NUM_JOINTS)
        initial = ObjectMotionState.initial(X_BO_initial, 0.0, filter_config)
        # The held initial estimate, packed (its time set when it is stored).
        self._initial_packed = initial.pack()
        self._state = self.DeclareDiscreteState(initial.pack())
        # Colour: the FK kernel's input (the newest joints, slide 0) and output, and X_BE.
        self._fk_sample, self._fk_pose, self._X_BE = np.zeros(8), np.empty(12), np.zeros((4, 4))
        self._X_BE[3, 3] = 1.0
        self._eye3, self._zero3 = np.eye(3), np.zeros(3)
        self._counts = self.DeclareDiscreteState(3)
        self._diode_counts = self.DeclareDiscreteState(3)
        self._gated_cycles = self.DeclareDiscreteState(1)  # cycles in a row fully gated out
        self._last_cycle = self.DeclareDiscreteState(np.r_[np.full(6, np.nan), 0.0])
        self.DeclarePeriodicDiscreteUpdateEvent(camera_config.multiplexing.frame_period, offset, self._update)
        state = {self.discrete_state_ticket(self._state)}
        self.DeclareVectorOutputPort("object_motion", OBJECT_MOTION_SIZE, self._calc_motion,
                                     prerequisites_of_calc=state)
        self.DeclareStateOutputPort("cycle_counts", self._counts)
        self.DeclareStateOutputPort("last_cycle", self._last_cycle)
        self.DeclareStateOutputPort("diode_counts", self._diode_counts)

    def _update(self, context, discrete_state):
        camera = self._camera
        schedule = camera.multiplexing
        cycle = int(round(self._cycle.Eval(context)[0]))
        newest = int(np.floor(context.get_time() / schedule.sample_period + 1e-9))
        last_cycle = discrete_state.get_mutable_value(self._last_cycle)
        if cycle < 0 or newest != schedule.frame_end_sample(cycle):
            last_cycle[6] = 0.0
            return  # not the frame that just ended (none yet, or a partial first one)
        frame_time = newest * schedule.sample_period if schedule.colour else (cycle + 1) * schedule.cycle_duration
        if frame_time <= self._start_time + 1e-9:
            # Before the EE has reached the set pose: the estimate stays the initial one
            # (its time moved to the cycle's end), no diode is used. Far from the set
            # pose the diodes are seen off the cameras' axes, with a noise (and a bias)
            # the filter's covariances, computed at the set pose, do not describe:
            # fed those, the filter's orientation ran off by 15-28 deg during TG1's
            # approach (run d_fl_start, issue 14).
            # (ObjectMotionState.initial(self._X_BO_initial, frame_time, self._filter), packed.)
            state = discrete_state.get_mutable_value(self._state)
            state[:] = self._initial_packed
            state[0] = frame_time
            last_cycle[6] = 0.0
            return
        if schedule.colour:
            self._update_colour(context, discrete_state, last_cycle)
            return
        Q = self._record.Eval(context).reshape(-1, NUM_JOINTS)[:-1]
        p_BL = diode_positions_in_base(Q, camera.p_EL, self._params, schedule)
        p_OL = self._points.Eval(context).reshape(4, 3)
        times = self._slot_times.Eval(context)[:4]
        estimate = ObjectMotionState.unpack(discrete_state.get_value(self._state))
        gated = discrete_state.get_mutable_value(self._gated_cycles)
        estimate, counts, gated_in_a_row = update_cycle(estimate, times, p_OL, p_BL, self._covariances,
                                                        self._filter, int(gated[0]))
        gated[0] = gated_in_a_row
        discrete_state.get_mutable_value(self._state)[:] = estimate.pack()
        discrete_state.get_mutable_value(self._diode_counts)[:] += (counts.accepted, counts.gated, counts.invalid)
        cycle_counts = discrete_state.get_mutable_value(self._counts)
        cycle_counts[0 if counts.accepted > 0 else 1] += 1
        last_cycle[6] = float(counts.accepted > 0)

    def _update_colour(self, context, discrete_state, last_cycle):
        """The colour camera's sample (every millisecond): what :meth:`_update` does with
        ``update_cycle(..., simultaneous=True)``, on the packed state in place and with
        the FK kernel on preallocated arrays, the same numbers with fewer Python calls
        (tests/test_colour_camera.py compares the two)."""
        camera = self._camera
        # The EE at the sample's instant: the record's newest joints (control_law.
        # end_effector_poses, by the controller's kinematics).
        sample, pose, X_BE = self._fk_sample, self._fk_pose, self._X_BE
        sample[:7] = self._record.Eval(context)[-7:]
        _kernels.end_effector_on_slide_samples_into(sample, *self._params.kernel_arrays, self._eye3, self._zero3,
                                                    pose)
        X_BE[:3, :3] = pose[:9].reshape(3, 3)
        X_BE[:3, 3] = pose[9:]
        p_BL = camera.p_EL @ X_BE[:3, :3].T + X_BE[:3, 3]
        p_OL = self._points.Eval(context).reshape(4, 3)
        times = self._slot_times.Eval(context)[:4]
        t = float(times[0])  # all four diodes at the sample's instant
        stored = discrete_state.get_mutable_value(self._state)
        gated = discrete_state.get_mutable_value(self._gated_cycles)
        x = stored.copy()
        accepted, rejected, invalid = update_simultaneous_packed(x, t, p_OL, p_BL, self._covariances, self._filter)
        if accepted == 0 and rejected > 0:
            # Every seen diode gated out: update_cycle decides on re-acquisition (rare).
            estimate, counts, gated_in_a_row = update_cycle(
                ObjectMotionState.unpack(stored), times, p_OL, p_BL, self._covariances, self._filter,
                int(gated[0]), simultaneous=True)
            x = estimate.pack()
            accepted, rejected, invalid = counts.accepted, counts.gated, counts.invalid
            gated[0] = gated_in_a_row
        else:
            gated[0] = 0
        stored[:] = x
        discrete_state.get_mutable_value(self._diode_counts)[:] += (accepted, rejected, invalid)
        discrete_state.get_mutable_value(self._counts)[0 if accepted > 0 else 1] += 1
        last_cycle[6] = float(accepted > 0)

    def _calc_motion(self, context, output: BasicVector):
        output.SetFromVector(object_motion_vector(
            ObjectMotionState.unpack(context.get_discrete_state(self._state).get_value())))


def feedforward_target(motion: ObjectMotionState, t: float, lead_time: float, X_OE_desired: np.ndarray,
                       P_hold, step: float = 0.005, max_extrapolation: float = np.inf
                       ) -> tuple[np.ndarray, np.ndarray]:
    """The correction target C and its rate for the feed-forward controller at time t:
    the set pose of the object predicted ``lead_time`` ahead (the delay from TG2's output
    to the EE being there), pose(X_BO(t + lead) X_OE,desired), as a wrapped difference
    from TG1's held pose ``P_hold`` (P*_soll = P_soll + C reaches it); the rate by a
    central difference over +-``step`` (the Euler-angle rates of the twist).

    The prediction reaches at most ``max_extrapolation`` past the estimate's own time;
    beyond it the target holds there, at rest (rate 0). **Decision**: an estimate that
    no diode has updated for a while (the diodes out of view) must not drive the arm on
    with its last velocity, on a real arm without end. It happens: with the diodes out of
    view for 0.7 s after an overshoot at A the estimate ran 39 mm past the resting
    object at 50 mm/s (fast_short, slide 0.7 m/s^2, default noise, 2026-12-16). That run
    diverged with the cap too (211.8 against 164.3 mm): the cap is a safety bound, not
    what decides fast_short."""
    horizon = motion.time + max_extrapolation

    def set_pose(time):
        return pose_vector(motion.pose_at(min(time, horizon)) @ X_OE_desired)

    ahead = t + lead_time
    correction = pose_difference(set_pose(ahead), P_hold)
    if ahead + step > horizon:
        return correction, np.zeros(6)
    rate = pose_difference(set_pose(ahead + step), set_pose(ahead - step)) / (2.0 * step)
    return correction, rate


class ObjectMotionOracle(LeafSystem):
    """A diagnostic in place of the object-motion estimator (``visual.feedforward.
    object_motion: oracle``): the true object motion, read from the slide with no delay
    and no noise, as the estimator's ``object_motion`` vector stamped with the time it
    is read. The slide translates O along its own x axis (cell.CellGeometry.X_BO), so
    v = R_BO e_x * ds/dt and omega = 0. With it, what is left of the tracking error is
    TG2's, the IK's and the modules' for an exact estimate of pose and velocity (the
    target is still predicted at constant velocity: no acceleration is given).

    Input  object_pose (RigidTransform): X_BO, the true object pose
    Input  slide_velocity (1): ds/dt [m/s]
    Output object_motion (19): time, p_BO, R_BO (row-major), v, omega, all in B
    """

    def __init__(self):
        super().__init__()
        self._pose = self.DeclareAbstractInputPort("object_pose", AbstractValue.Make(RigidTransform()))
        self._velocity = self.DeclareVectorInputPort("slide_velocity", 1)
        self.DeclareVectorOutputPort("object_motion", OBJECT_MOTION_SIZE, self._calc_motion)

    def _calc_motion(self, context, output: BasicVector):
        X_BO = self._pose.Eval(context)
        R = X_BO.rotation().matrix()
        speed = float(self._velocity.Eval(context)[0])
        output.SetFromVector(np.concatenate([[context.get_time()], X_BO.translation(), R.ravel(),
                                             R[:, 0] * speed, np.zeros(3)]))


class FeedforwardTarget(LeafSystem):
    """The feed-forward controller's target for TG2 (issue 14): the predicted set pose
    relative to TG1's held goal, and its rate (:func:`feedforward_target`); zero while
    the visual loop is off before it was ever on (TG1 alone places the EE); switched
    off later (the console's VB off), the last correction is held, at rest, as the
    seed's accumulator holds its own (not driven back to zero, TG1's goal).

    Input  object_motion (19): the object-motion estimate
    Input  visual_loop_enabled (1)
    Output correction_target (6): C(t), computed at the time it is read
    Output correction_rate (6): dC/dt (the object's velocity fed forward)
    Output object_pose_estimate (6): X_BO predicted to now, as a 6-vector (the log's
           "visually determined object")
    """

    def __init__(self, X_OE_desired: np.ndarray, P_hold, lead_time: float, period: float = 0.01,
                 max_extrapolation: float = np.inf):
        super().__init__()
        self._max_extrapolation = float(max_extrapolation)
        self._X_OE_desired = np.array(X_OE_desired, dtype=float)
        self._P_hold = np.array(P_hold, dtype=float)
        self._lead_time = float(lead_time)
        self._motion = self.DeclareVectorInputPort("object_motion", OBJECT_MOTION_SIZE)
        self._enabled = self.DeclareVectorInputPort("visual_loop_enabled", 1)
        # [the correction while the loop was last on (6), whether it has been on (1)],
        # latched every control period.
        self._held = self.DeclareDiscreteState(7)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._latch)
        self.DeclareVectorOutputPort("correction_target", 6, lambda c, o: o.SetFromVector(self._target(c)[0]))
        self.DeclareVectorOutputPort("correction_rate", 6, lambda c, o: o.SetFromVector(self._target(c)[1]))
        self.DeclareVectorOutputPort("object_pose_estimate", 6, self._calc_estimate)

    def _latch(self, context, state):
        if self._enabled.Eval(context)[0] >= 0.5:
            target, _ = self._target(context)
            state.get_mutable_vector(self._held).SetFromVector(np.r_[target, 1.0])

    def _target(self, context):
        if self._enabled.Eval(context)[0] < 0.5:
            held = context.get_discrete_state(self._held).get_value()
            return (held[:6].copy() if held[6] > 0.5 else np.zeros(6)), np.zeros(6)
        return feedforward_target(object_motion_from_vector(self._motion.Eval(context)), context.get_time(),
                                  self._lead_time, self._X_OE_desired, self._P_hold,
                                  max_extrapolation=self._max_extrapolation)

    def _calc_estimate(self, context, output: BasicVector):
        motion = object_motion_from_vector(self._motion.Eval(context))
        output.SetFromVector(pose_vector(motion.pose_at(context.get_time())))


class OnlineTrajectoryGenerator2(LeafSystem):
    """The online TG2 of the feed-forward controller (issue 14): every control period one
    step of :func:`~optiguide.trajectory.online_step` towards the moving target, its
    rate fed forward, within velocity, acceleration and jerk limits per coordinate;
    with ``path_limits`` (:class:`~optiguide.tracking_limits.PathLimits`) the
    translational velocity and acceleration limits are those the arm allows where the
    output puts the set pose along the slide (at most the constant ones).

    Input  correction_target (6), correction_rate (6)
    Output correction (6): P_kor
    """

    def __init__(self, limits: OnlineLimits, period: float, path_limits=None, target_max_acceleration=None):
        super().__init__()
        self._target_max_acceleration = target_max_acceleration
        self._limits = limits
        self._path_limits = path_limits
        self._period = period
        self._target = self.DeclareVectorInputPort("correction_target", 6)
        self._rate = self.DeclareVectorInputPort("correction_rate", 6)
        self._correction = self.DeclareDiscreteState(6)
        self._motion = self.DeclareDiscreteState(12)  # velocity, acceleration
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareStateOutputPort("correction", self._correction)

    def _step_limits(self, p, v) -> OnlineLimits:
        if self._path_limits is None:
            return self._limits
        speed, acceleration = self._path_limits.at(p[:3], v[:3])
        V, A = self._limits.max_velocity.copy(), self._limits.max_acceleration.copy()
        V[:3] = np.minimum(V[:3], speed)
        A[:3] = np.minimum(A[:3], acceleration)
        return dataclasses.replace(self._limits, max_velocity=V, max_acceleration=A)

    def _update(self, context, discrete_state):
        p = discrete_state.get_mutable_value(self._correction)
        motion = discrete_state.get_mutable_value(self._motion)
        p_next, v_next, a_next = online_step(p, motion[:6], motion[6:], self._target.Eval(context),
                                             self._rate.Eval(context), self._step_limits(p, motion[:6]),
                                             self._period, target_max_acceleration=self._target_max_acceleration)
        p[:] = p_next
        motion[:6], motion[6:] = v_next, a_next


def ramp_lead(q, q_previous, period: float, max_acceleration, joint_limits) -> np.ndarray:
    """The IK's joints q pushed ahead by each module's FRAMP braking distance at the
    commanded joint speed, v |v| / (2 a) (v = (q - q_previous) / period): a module
    streamed a FRAMP target runs at speed v only while its target is at least that far
    ahead (it brakes to stop *at* the target, SPEC §7.1), so without the lead it lags
    the commanded motion by v^2 / (2 a) (~0.02 rad at 0.3 rad/s and 2 rad/s^2). Clipped
    to the joint limits."""
    v = (np.asarray(q, dtype=float) - np.asarray(q_previous, dtype=float)) / period
    lead = v * np.abs(v) / (2.0 * np.asarray(max_acceleration, dtype=float))
    limits = np.asarray(joint_limits, dtype=float)
    return np.clip(q + lead, -limits, limits)


class RampLead(LeafSystem):
    """Between the IK and the robot (feed-forward controller): the IK's output pushed
    ahead by the modules' braking distance (:func:`ramp_lead`). It adds no delay: the
    output is computed from the IK's current output and the one before it (state,
    latched every control period).

    Input  position_commanded (7): the IK's theta_soll
    Output position_commanded (7): the target sent to the modules
    """

    def __init__(self, q_start, period: float, max_acceleration, joint_limits):
        super().__init__()
        self._period = period
        self._max_acceleration = np.asarray(max_acceleration, dtype=float)
        self._joint_limits = np.asarray(joint_limits, dtype=float)
        self._q = self.DeclareVectorInputPort("position_commanded", 7)
        # The IK's output of the control period before its latest.
        self._history = self.DeclareDiscreteState(np.asarray(q_start, dtype=float))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareVectorOutputPort("position_commanded_with_lead", 7, self._calc)

    def set_initial_position(self, context, q) -> None:
        context.SetDiscreteState(self._history, np.asarray(q, dtype=float))

    def _update(self, context, discrete_state):
        # Runs at the IK's tick and reads its output before the IK's update: that is the
        # solution of the last tick, which becomes "the one before" the new solution.
        discrete_state.get_mutable_value(self._history)[:] = self._q.Eval(context)

    def _calc(self, context, output: BasicVector):
        q_previous = context.get_discrete_state(self._history).get_value()
        output.SetFromVector(ramp_lead(self._q.Eval(context), q_previous, self._period, self._max_acceleration, self._joint_limits))
