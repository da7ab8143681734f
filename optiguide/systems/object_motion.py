"""The feed-forward controller's object-motion estimate (``visual.controller:
feedforward``, issue 14; beyond the seed): the object's pose and twist in B as one
``object_motion`` vector, from the camera's diodes by the filter of
:mod:`optiguide.estimation` (:class:`ObjectMotionEstimator`), or, as a diagnostic, read
from the slide (:class:`ObjectMotionOracle`, ``visual.feedforward.object_motion:
oracle``). :mod:`optiguide.systems.feedforward` turns it into the correction.

Periods: the estimator at the camera's diode slot (20 ms, ``visual.feedforward.updates:
slot``), its cycle (100 ms, ``cycle``) or the colour camera's 1 ms sample, offset to run
after the camera's evaluation and before the joint record's next latch, as the per-diode
fit
(:class:`optiguide.systems.control.TimeConsistentObjectPose`). The oracle has no period:
it is read when evaluated.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from optiguide import kinematics_kernels
from optiguide.camera.multiplexing import NUM_DIODES, NUM_SLOTS, PAUSE_SLOT
from optiguide.control_law import diode_position_in_base, diode_positions_in_base
from optiguide.estimation import (REACQUIRE_AFTER_GATED_CYCLES, ObjectMotionFilterConfig, ObjectMotionState,
                                  update_cycle, update_simultaneous_packed)
from optiguide.estimation_imm import NUM_MODELS, ImmConfig, ImmState, imm_cycle, model_configs
from optiguide.kinematics import NUM_JOINTS, DHParameters

# The object_motion port: the estimate's time (1), p_BO (3), R_BO row-major (9), v (3),
# omega (3), a (3; zero in the constant-velocity model), all in B.
OBJECT_MOTION_SIZE = 22
# visual.feedforward.updates: when the time-multiplexed camera's diodes reach the
# filter: all four when their cycle ends, or each when its slot ends.
UPDATE_TIMINGS = ("cycle", "slot")
# Per-slot updates: re-acquire after this many single-diode frames in a row gated out
# entirely (update_cycle's reacquire_after; per cycle it is one cycle). **Decision**: a
# cycle's worth, NUM_DIODES (one diode alone is gated with 1e-8 when the estimate is
# right). Measured with the former gate (chi^2 21.11; default noise, no twin): on
# fast_short camera seed 0 the filter gated three diodes in a row while the slide
# braked at 0.8 m/s^2 before A and coasted, and the EE overshot the stop (loop-on max
# 84.2 mm; with the gate off 36.9 mm); 1 gave 53.6 mm, 2 53.0 mm; on fast_short seeds
# 1-4, fast_long 0-2, Exp. 1 0-1 and at rest 0-2, 1, 2 and 4 the same numbers to the
# digit. The gate at 40.13 (CHI2_3DOF_GATE) removed the cause: 36.9 mm.
REACQUIRE_AFTER_GATED_SLOTS = NUM_DIODES


def object_motion_vector(state: ObjectMotionState) -> np.ndarray:
    """The ``object_motion`` port's vector of an estimate."""
    return np.concatenate([[state.time], state.p, state.R.ravel(), state.v, state.w, state.a])


def object_motion_from_vector(vector) -> ObjectMotionState:
    """The estimate of an ``object_motion`` port (its covariance left empty)."""
    x = np.asarray(vector, dtype=float)
    return ObjectMotionState(float(x[0]), x[1:4], x[4:13].reshape(3, 3), x[13:16], x[16:19], np.zeros((0, 0)),
                             x[19:22])


class ObjectMotionEstimator(LeafSystem):
    """The object's pose and twist from the camera's diodes, one diode at a time
    (:mod:`optiguide.estimation`). ``updates="cycle"``: once per camera cycle, after the
    camera has evaluated it (``offset``, before the joint record's next latch, as the
    per-diode fit), each
    diode the camera saw updates the filter at its slot's mean time, with p_BL from the
    controller's FK of the recorded joints over that slot's settled samples. Background
    compensation needs the cycle's pause slot, so the four updates are run when the
    cycle ends; each at its own instant. A diode not seen is skipped; an innovation
    outside the gate is rejected (both counted); a cycle rejected entirely makes the
    filter re-acquire (:func:`~optiguide.estimation.update_cycle`). Cycles
    that end before ``start_time`` (TG1's arrival at the set pose) are not used: the
    estimate is held at ``X_BO_initial``, at rest.

    With the colour camera (``camera_config.multiplexing.colour``) a frame is one
    A/D sample: the estimator runs every sample period (1 ms, as the camera), at the
    same offset after the camera's evaluation and before the record's next latch; the
    four diodes of the sample, all seen at its instant, are one update at that instant
    (:func:`~optiguide.estimation.update_simultaneous`), with p_BL from the controller's
    FK of the joints recorded at that same sample (the record's newest). The counts are
    then per sample (a dark sample counts as one without an accepted diode).

    ``imm`` (an :class:`~optiguide.estimation_imm.ImmConfig`; time-multiplexed camera,
    constant-velocity model): two filters, steady and manoeuvre, mixed by their evidence
    each cycle (:mod:`optiguide.estimation_imm`); the output is their mixture, the
    counts the more probable model's.

    ``updates="slot"`` (time multiplexing; ``visual.feedforward.updates``):
    each diode updates the filter as soon as its slot ends (the camera's
    ``slot_results``, compensated against the previous cycle's pause), every slot
    period at the same offset after the camera's slot evaluation, with p_BL from FK of
    the joints recorded over that slot's settled samples: the diode of slot i reaches
    the filter 20 (4 - i) ms earlier than at the cycle's end. Two kinds of frame: a
    diode slot (one diode, counted in diode_counts) and the pause slot, at which the
    cycle's counts and last_cycle are written (a cycle counts as accepted when any of
    its diodes was). Re-acquisition takes NUM_DIODES slots in a row rejected
    (``update_cycle``'s ``reacquire_after``); with ``imm`` the models are mixed at every
    diode slot (``imm_cycle``'s ``frames_per_cycle``). Inputs slot_point (3), slot_time
    (1) and slot_index (1) of the camera in place of the three cycle inputs.

    Input  diode_points (12), cycle_index (1), slot_times (5) of the camera
    Input  position_measured_record (N * 7): the station's 1 ms joint record
    Output object_motion (22): the estimate (its time, X_BO, v, omega, a)
    Output cycle_counts (3): cycles with an accepted diode, cycles without one, 0 (the
           accumulator's layout: applied, invalid, before loop-on)
    Output last_cycle (7): NaN (6) and the cycle's valid flag (the accumulator's layout)
    Output diode_counts (3): diodes accepted, gated out, not seen
    """

    def __init__(self, params: DHParameters, camera_config, filter_config: ObjectMotionFilterConfig,
                 X_BO_initial: np.ndarray, covariances_O: np.ndarray, offset: float, start_time: float = 0.0,
                 imm: ImmConfig | None = None, updates: str = "cycle"):
        super().__init__()
        if imm is not None and camera_config.multiplexing.colour:
            raise ValueError("the IMM estimator runs per camera cycle; the colour camera's per-sample updates "
                             "are not covered")
        if updates not in UPDATE_TIMINGS:
            raise ValueError(f"updates must be one of {UPDATE_TIMINGS}, got {updates!r}")
        if updates == "slot" and camera_config.multiplexing.colour:
            raise ValueError("updates='slot' is for the time-multiplexed camera (the colour camera has no slots)")
        self._per_slot = updates == "slot"
        self._params = params
        self._X_BO_initial = np.array(X_BO_initial, dtype=float)
        self._start_time = float(start_time)
        self._camera = camera_config
        self._filter = filter_config
        self._covariances = np.asarray(covariances_O, dtype=float)
        if self._per_slot:
            self._slot_point = self.DeclareVectorInputPort("slot_point", 3)
            self._slot_time = self.DeclareVectorInputPort("slot_time", 1)
            self._slot_index = self.DeclareVectorInputPort("slot_index", 1)
        else:
            self._points = self.DeclareVectorInputPort("diode_points", NUM_DIODES * 3)
            self._cycle = self.DeclareVectorInputPort("cycle_index", 1)
            self._slot_times = self.DeclareVectorInputPort("slot_times", NUM_SLOTS)
        self._record = self.DeclareVectorInputPort("position_measured_record",
                                                   camera_config.multiplexing.record_samples * NUM_JOINTS)
        initial = ObjectMotionState.initial(X_BO_initial, 0.0, filter_config)
        # The held initial estimate, packed (its time set when it is stored).
        self._initial_packed = initial.pack()
        self._state = self.DeclareDiscreteState(initial.pack())
        self._imm = imm
        if imm is not None:
            self._model_configs = model_configs(filter_config, imm)
            self._initial_imm = ImmState.initial(initial)
            self._imm_state = self.DeclareDiscreteState(self._initial_imm.pack())
            self._imm_gated = self.DeclareDiscreteState(NUM_MODELS)
        # Colour: the FK kernel's input (the newest joints, slide 0) and output, and X_BE.
        self._fk_sample, self._fk_pose, self._X_BE = np.zeros(NUM_JOINTS + 1), np.empty(12), np.zeros((4, 4))
        self._X_BE[3, 3] = 1.0
        self._eye3, self._zero3 = np.eye(3), np.zeros(3)
        self._counts = self.DeclareDiscreteState(3)
        self._diode_counts = self.DeclareDiscreteState(3)
        self._gated_cycles = self.DeclareDiscreteState(1)  # cycles in a row fully gated out
        self._last_cycle = self.DeclareDiscreteState(np.r_[np.full(6, np.nan), 0.0])
        if self._per_slot:
            self._cycle_accepted = self.DeclareDiscreteState(1)  # diodes accepted in the current cycle
            self._camera_has_pause = self.DeclareDiscreteState(1)  # 1 once a pause slot has ended
            self.DeclarePeriodicDiscreteUpdateEvent(camera_config.multiplexing.slot_duration, offset,
                                                   self._update_slot)
        else:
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
            self._hold_initial(discrete_state, frame_time)
            last_cycle[6] = 0.0
            return
        if schedule.colour:
            self._update_colour(context, discrete_state, last_cycle)
            return
        Q = self._record.Eval(context).reshape(-1, NUM_JOINTS)[:-1]
        p_BL = diode_positions_in_base(Q, camera.p_EL, self._params, schedule)
        p_OL = self._points.Eval(context).reshape(NUM_DIODES, 3)
        times = self._slot_times.Eval(context)[:NUM_DIODES]
        counts = self._filter_frame(discrete_state, times, p_OL, p_BL, self._covariances, frames_per_cycle=1)
        cycle_counts = discrete_state.get_mutable_value(self._counts)
        cycle_counts[0 if counts.accepted > 0 else 1] += 1
        last_cycle[6] = float(counts.accepted > 0)

    def _update_slot(self, context, discrete_state):
        """``updates="slot"``: the slot that has just ended (see the class's docstring)."""
        camera = self._camera
        schedule = camera.multiplexing
        slot_number = int(round(self._slot_index.Eval(context)[0]))
        newest = int(np.floor(context.get_time() / schedule.sample_period + 1e-9))
        if slot_number < 0 or newest != (slot_number + 1) * schedule.samples_per_slot:
            return  # not the slot that just ended (none yet)
        slot = slot_number % NUM_SLOTS
        last_cycle = discrete_state.get_mutable_value(self._last_cycle)
        cycle_accepted = discrete_state.get_mutable_value(self._cycle_accepted)
        # The camera compensates a diode slot against the last pause: before the run's
        # first pause it has none, and the cycle counts for nothing (found in review: it
        # was counted as a cycle without a diode seen).
        background = discrete_state.get_mutable_value(self._camera_has_pause)
        first_pause = slot == PAUSE_SLOT and background[0] == 0.0
        if slot == PAUSE_SLOT and np.isfinite(self._slot_time.Eval(context)[0]):
            background[0] = 1.0  # (a pause the run took no sample of leaves the camera none: NaN time)
        if (slot_number + 1) * schedule.slot_duration <= self._start_time + 1e-9:
            # Before the EE has reached the set pose: held, as _update holds it.
            self._hold_initial(discrete_state, (slot_number + 1) * schedule.slot_duration)
            last_cycle[6] = 0.0
            cycle_accepted[0] = 0.0
            return
        if slot == PAUSE_SLOT:  # the cycle's end: its counts
            if not first_pause:
                discrete_state.get_mutable_value(self._counts)[0 if cycle_accepted[0] > 0 else 1] += 1
            last_cycle[6] = float(cycle_accepted[0] > 0)
            cycle_accepted[0] = 0.0
            return
        if background[0] == 0.0:
            return  # no pause yet to compensate this diode against
        # One diode: the frame's rows (1).
        times = self._slot_time.Eval(context)[:1]
        p_OL = self._slot_point.Eval(context).reshape(1, 3)
        p_BL = np.full((1, 3), np.nan)
        if np.all(np.isfinite(p_OL)):
            # The slot's samples: the record's newest is the next slot's first.
            Q = self._record.Eval(context).reshape(-1, NUM_JOINTS)[-schedule.samples_per_slot - 1:-1]
            p_BL[0] = diode_position_in_base(Q[schedule.first_settled_sample:], camera.p_EL[slot], self._params)
        counts = self._filter_frame(discrete_state, times, p_OL, p_BL, self._covariances[slot:slot + 1],
                                    frames_per_cycle=NUM_DIODES)
        cycle_accepted[0] += counts.accepted

    def _hold_initial(self, discrete_state, time: float) -> None:
        """The estimate held at the initial one (both models with the IMM), stamped
        ``time``: ObjectMotionState.initial(X_BO_initial, time, filter), packed."""
        state = discrete_state.get_mutable_value(self._state)
        state[:] = self._initial_packed
        state[0] = time
        if self._imm is not None:
            discrete_state.get_mutable_value(self._imm_state)[:] = ImmState.initial(
                ObjectMotionState.unpack(state), self._initial_imm.probabilities).pack()

    def _filter_frame(self, discrete_state, times, p_OL, p_BL, covariances, frames_per_cycle: int):
        """One frame of diodes through the filter (the IMM's two, or the one): a cycle's
        four (``frames_per_cycle`` 1) or a slot's one (NUM_DIODES frames per cycle, with
        their re-acquisition rule); stores the estimate, adds the diode counts and
        returns them."""
        if self._imm is not None:
            gated = discrete_state.get_mutable_value(self._imm_gated)
            imm_state, counts, gated[:] = imm_cycle(
                ImmState.unpack(discrete_state.get_value(self._imm_state)), gated, times, p_OL, p_BL, covariances,
                self._model_configs, self._imm, frames_per_cycle=frames_per_cycle)
            discrete_state.get_mutable_value(self._imm_state)[:] = imm_state.pack()
            estimate = imm_state.combined()
        else:
            estimate = ObjectMotionState.unpack(discrete_state.get_value(self._state))
            gated = discrete_state.get_mutable_value(self._gated_cycles)
            reacquire_after = REACQUIRE_AFTER_GATED_CYCLES if frames_per_cycle == 1 else REACQUIRE_AFTER_GATED_SLOTS
            estimate, counts, gated[0] = update_cycle(estimate, times, p_OL, p_BL, covariances, self._filter,
                                                      int(gated[0]), reacquire_after=reacquire_after)
        discrete_state.get_mutable_value(self._state)[:] = estimate.pack()
        discrete_state.get_mutable_value(self._diode_counts)[:] += (counts.accepted, counts.gated, counts.invalid)
        return counts

    def _update_colour(self, context, discrete_state, last_cycle):
        """The colour camera's sample (every millisecond): what :meth:`_update` does with
        ``update_cycle(..., simultaneous=True)``, on the packed state in place and with
        the FK kernel on preallocated arrays, the same numbers with fewer Python calls
        (tests/test_colour_camera.py compares the two)."""
        camera = self._camera
        # The EE at the sample's instant: the record's newest joints (control_law.
        # end_effector_poses, by the controller's kinematics).
        sample, pose, X_BE = self._fk_sample, self._fk_pose, self._X_BE
        sample[:NUM_JOINTS] = self._record.Eval(context)[-NUM_JOINTS:]
        kinematics_kernels.end_effector_on_slide_samples_into(sample, *self._params.kernel_arrays, self._eye3, self._zero3,
                                                    pose)
        X_BE[:3, :3] = pose[:9].reshape(3, 3)
        X_BE[:3, 3] = pose[9:]
        p_BL = camera.p_EL @ X_BE[:3, :3].T + X_BE[:3, 3]
        p_OL = self._points.Eval(context).reshape(NUM_DIODES, 3)
        times = self._slot_times.Eval(context)[:NUM_DIODES]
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


class ObjectMotionOracle(LeafSystem):
    """A diagnostic in place of the object-motion estimator (``visual.feedforward.
    object_motion: oracle``): the true object motion, read from the slide with no delay
    and no noise, as the estimator's ``object_motion`` vector stamped with the time it
    is read. The slide translates O along its own x axis (cell.CellGeometry.X_BO), so
    v = R_BO e_x * ds/dt and omega = 0. With it, what is left of the tracking error is
    TG2's, the IK's and the modules' for an exact estimate of pose and velocity.

    ``slide_program`` (:class:`~optiguide.slide.SlideTrajectory`, the station's): also
    the acceleration, a = R_BO e_x * d^2s/dt^2 of the program (the constant-
    acceleration model's oracle); without it a = 0 (the constant-velocity model's: the
    target then predicted at constant velocity).

    Input  object_pose (RigidTransform): X_BO, the true object pose
    Input  slide_velocity (1): ds/dt [m/s]
    Output object_motion (22): time, p_BO, R_BO (row-major), v, omega, a, all in B
    """

    def __init__(self, slide_program=None):
        super().__init__()
        self._program = slide_program
        self._pose = self.DeclareAbstractInputPort("object_pose", AbstractValue.Make(RigidTransform()))
        self._velocity = self.DeclareVectorInputPort("slide_velocity", 1)
        self.DeclareVectorOutputPort("object_motion", OBJECT_MOTION_SIZE, self._calc_motion)

    def _calc_motion(self, context, output: BasicVector):
        X_BO = self._pose.Eval(context)
        R = X_BO.rotation().matrix()
        speed = float(self._velocity.Eval(context)[0])
        acceleration = 0.0 if self._program is None else self._program.acceleration(context.get_time())
        output.SetFromVector(np.concatenate([[context.get_time()], X_BO.translation(), R.ravel(),
                                             R[:, 0] * speed, np.zeros(3), R[:, 0] * acceleration]))
