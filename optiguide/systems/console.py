"""The operator console's LeafSystems (SPEC §10, seed appendix A): the supervisor that
holds mode and commands, the TG1 that starts its approach again from the arm, the Meshcat
panel that reads the operator's buttons and sliders, and the diode screens of the seed's
Fig. A.5 drawn beside the cameras."""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box, Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from optiguide.camera.psd import PsdConfig, volts_to_chip
from optiguide.cell import CellGeometry
from optiguide.supervisor import (
    ACCELERATION_PERCENT,
    HALT,
    HAND_OFFSETS,
    HAND_RANGE_DEG,
    INIT,
    MODE_REQUEST,
    MODES,
    ONLINE_OFFSETS,
    ONLINE_RANGE,
    OPERATOR_SIZE,
    RESET,
    VB_TOGGLE,
    VELOCITY_PERCENT,
    VB,
    SupervisorState,
    operator_input,
    supervise,
)
from optiguide.inverse_kinematics import LevenbergMarquardtIK
from optiguide.kinematics import NUM_JOINTS, DHParameters, end_effector_pose_vector
from optiguide.powercube.state import status_halted_index, status_size
from optiguide.trajectory import PoseSegment, QuinticSegment

CONSOLE_PERIOD = 0.01


class Supervisor(LeafSystem):
    """Mode and commands as state; every 10 ms :func:`optiguide.supervisor.supervise`.

    Input  operator (OPERATOR_SIZE): this cycle's buttons and sliders (see console.py)
    Input  position_measured (7) [rad]
    Input  visual_position_commanded (7) [rad]: the control diagram's IK (VB mode)
    Input  approach_done (1): TG1 has placed the EE (the visual loop may start)
    Input  robot_status (9): the robot block's status (its halted flag latches a Halt)
    Output position_commanded (7) [rad]; halt (1); visual_loop_enabled (1);
           ramp_percent (2): Vel%, Acc%; mode (1): index into console.MODES
    Output visual_command_passed (1): 1 while VB's command is what the robot is sent
           (mode VB, not halted; in its first cycle the arm's own joints are): the
           diagram's IK and TG1 start again from the arm when it rises
    """

    def __init__(self, ik: LevenbergMarquardtIK, q_start, period: float = CONSOLE_PERIOD,
                 velocity_percent: float = 25.0, acceleration_percent: float = 25.0):
        super().__init__()
        self._ik = ik
        self._q_start = np.asarray(q_start, dtype=float)
        self._operator = self.DeclareVectorInputPort("operator", OPERATOR_SIZE)
        self._measured = self.DeclareVectorInputPort("position_measured", NUM_JOINTS)
        self._visual = self.DeclareVectorInputPort("visual_position_commanded", NUM_JOINTS)
        self._approach = self.DeclareVectorInputPort("approach_done", 1)
        self._robot_status = self.DeclareVectorInputPort("robot_status", status_size(NUM_JOINTS))
        self._ramp_percent = (float(velocity_percent), float(acceleration_percent))
        initial = SupervisorState.at_start(self._q_start, ik.params, ramp_percent=self._ramp_percent)
        # One discrete-state group per field of SupervisorState, by name.
        self._fields = dataclasses.fields(SupervisorState)
        self._groups = {f.name: self.DeclareDiscreteState(_as_group(getattr(initial, f.name))) for f in self._fields}
        self._command = self.DeclareDiscreteState(self._q_start.copy())
        # halt, visual loop enabled, Vel%, Acc%, mode, VB's command passed
        self._flags = self.DeclareDiscreteState(
            np.array([0.0, 0.0, velocity_percent, acceleration_percent, initial.mode, float(initial.mode == VB)]))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareStateOutputPort("position_commanded", self._command)
        self.DeclareVectorOutputPort("halt", 1, lambda c, o: o.SetAtIndex(0, self._flag(c, 0)),
                                     prerequisites_of_calc={self.discrete_state_ticket(self._flags)})
        self.DeclareVectorOutputPort("visual_loop_enabled", 1, lambda c, o: o.SetAtIndex(0, self._flag(c, 1)),
                                     prerequisites_of_calc={self.discrete_state_ticket(self._flags)})
        self.DeclareVectorOutputPort(
            "ramp_percent", 2, lambda c, o: o.SetFromVector(c.get_discrete_state(self._flags).get_value()[2:4]),
            prerequisites_of_calc={self.discrete_state_ticket(self._flags)})
        self.DeclareVectorOutputPort("mode", 1, lambda c, o: o.SetAtIndex(0, self._flag(c, 4)),
                                     prerequisites_of_calc={self.discrete_state_ticket(self._flags)})
        self.DeclareVectorOutputPort("visual_command_passed", 1, lambda c, o: o.SetAtIndex(0, self._flag(c, 5)),
                                     prerequisites_of_calc={self.discrete_state_ticket(self._flags)})
        self.messages: list[tuple[float, str]] = []  # for the terminal; not state

    def set_initial_position(self, context, q) -> None:
        state = SupervisorState.at_start(q, self._ik.params, ramp_percent=self._ramp_percent)
        for name, index in self._groups.items():
            context.SetDiscreteState(index, _as_group(getattr(state, name)))
        context.SetDiscreteState(self._command, np.asarray(q, dtype=float))

    def _read_state(self, context) -> SupervisorState:
        values = {}
        for f in self._fields:
            group = context.get_discrete_state(self._groups[f.name]).get_value()
            # The field's annotation says what its group holds (a string: postponed).
            values[f.name] = int(round(group[0])) if f.type == "int" else bool(group[0] > 0.5) \
                if f.type == "bool" else group.copy()
        return SupervisorState(**values)

    def _flag(self, context, index: int) -> float:
        return context.get_discrete_state(self._flags).get_value()[index]

    def _update(self, context, discrete_state):
        state = self._read_state(context)
        operator = self._operator.Eval(context) if self._operator.HasValue(context) else operator_input()
        robot_halted = (self._robot_status.HasValue(context)
                        and self._robot_status.Eval(context)[status_halted_index(NUM_JOINTS)] > 0.5)
        state, output = supervise(state, operator, self._measured.Eval(context), self._visual.Eval(context),
                                  self._q_start, self._ik, robot_halted)
        approach = self._approach.Eval(context)[0] > 0.5 if self._approach.HasValue(context) else True
        for name, index in self._groups.items():
            discrete_state.set_value(index, _as_group(getattr(state, name)))
        discrete_state.set_value(self._command, output.position_commanded)
        discrete_state.set_value(self._flags, np.array([
            float(output.halt), float(output.visual_loop_enabled and approach), *output.ramp_percent, state.mode,
            float(output.visual_command_passed)]))
        if output.message:
            self.messages.append((context.get_time(), output.message))


class ConsoleTrajectoryGenerator1(LeafSystem):
    """TG1 of the console (seed ch. 4): the quintic approach of
    :func:`~optiguide.systems.control.trajectory_generator_1`, made again from the arm's
    pose whenever VB's command reaches the robot again (entering VB, a Reset in VB). The
    compiled TG1 cannot start over; without that, a Reset after a halt sent the modules,
    at their Vel%, to wherever the IK had followed TG1 meanwhile (Exp. 1, a 7 s halt
    during the approach: 4.8 mm within 0.2 s of the Reset, 39 deg at joint 1 after 3 s).

    While VB's command is not passed on it follows the arm: its sample is the EE pose
    (the controller's FK of the measured joints the IK copies meanwhile, read in the
    same tick) less the correction C that TG2 rests on meanwhile, so that the pose sum
    asks the IK for the pose the arm has. In the tick it sees the command passed again
    it starts a new approach from that sample to the goal, as long as
    ``duration(start, goal)`` says (the scenario's approach limits). The visual loop
    waits for the end of that approach (not for ``settle_time`` more, as after the
    first: the object may be moving, and after a short halt the approach is short).
    From the start it is the build-time approach, sample for sample.

    Input  visual_command_passed (1): the supervisor's
    Input  position_measured (7) [rad]
    Input  correction_target (6): C, TG2's target (where TG2 rests while VB's command
           is not passed)
    Output pose_desired (6): P_soll, updated every ``period`` (angles along the
           segment's unwrapped path, as the compiled TG1's)
    Output visual_loop_enabled (1): 1 from the first approach's end + ``settle_time``
           on, and from a later approach's end; 0 while VB's command is not passed
    """

    def __init__(self, P_start, P_goal, approach_duration: float, settle_time: float, period: float, duration,
                 params: DHParameters):
        super().__init__()
        self._goal = np.array(P_goal, dtype=float)
        self._settle_time = float(settle_time)
        self._duration = duration
        self._params = params
        self._passed = self.DeclareVectorInputPort("visual_command_passed", 1)
        self._measured = self.DeclareVectorInputPort("position_measured", NUM_JOINTS)
        self._correction = self.DeclareVectorInputPort("correction_target", 6)
        P_start = np.array(P_start, dtype=float)
        # The approach: its start pose, start time, duration and the wait after it;
        # whether VB's command was passed at the last tick; the samples.
        self._start = self.DeclareDiscreteState(P_start)
        self._start_time = self.DeclareDiscreteState(np.zeros(1))
        self._approach_duration = self.DeclareDiscreteState(np.array([float(approach_duration)]))
        self._wait = self.DeclareDiscreteState(np.array([float(settle_time)]))
        self._was_passed = self.DeclareDiscreteState(np.ones(1))
        self._sample = self.DeclareDiscreteState(P_start)
        self._enabled = self.DeclareDiscreteState(1)
        self._segment = None  # a memo of the approach's segment: (key, segment); not state
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareStateOutputPort("pose_desired", self._sample)
        self.DeclareStateOutputPort("visual_loop_enabled", self._enabled)

    def _update(self, context, discrete_state):
        t = context.get_time()
        start = discrete_state.get_mutable_value(self._start)
        start_time = discrete_state.get_mutable_value(self._start_time)
        duration = discrete_state.get_mutable_value(self._approach_duration)
        wait = discrete_state.get_mutable_value(self._wait)
        sample = discrete_state.get_mutable_value(self._sample)
        was_passed = discrete_state.get_mutable_value(self._was_passed)
        enabled = discrete_state.get_mutable_value(self._enabled)
        if self._passed.Eval(context)[0] < 0.5:
            pose = end_effector_pose_vector(self._measured.Eval(context), self._params)
            sample[:] = pose - self._correction.Eval(context)
            was_passed[0] = enabled[0] = 0.0
            return
        if was_passed[0] < 0.5:  # passed again: a new approach from the arm
            start[:], start_time[0], wait[0] = sample, t, 0.0
            duration[0] = self._duration(sample.copy(), self._goal)
            was_passed[0] = 1.0
        # The segment is a function of (start, duration), both state: made once per
        # approach, not every tick (34 us per 1 ms step, scripts/benchmark_console.py).
        key = (start.tobytes(), float(duration[0]))
        if self._segment is None or self._segment[0] != key:
            self._segment = (key, PoseSegment(start.copy(), self._goal, duration[0]))
        sample[:] = QuinticSegment.position(self._segment[1], t - start_time[0])  # unwrapped, as the compiled TG1's
        # 1e-9: a tick at the switch-on time counts as on, as in the compiled TG1.
        enabled[0] = float(t >= start_time[0] + duration[0] + wait[0] - 1e-9)


# The Vel% / Acc% sliders' step and lowest value [%].
RAMP_SLIDER_STEP = 0.1


class MeshcatOperatorPanel(LeafSystem):
    """The control desk in Meshcat's control panel, read every 10 ms (offset 5 ms, so
    the supervisor acts on a click within one cycle): buttons Halt, Reset, Init, VB on/off
    and one per mode; sliders Vel% and Acc%, seven Hand sliders [deg] and six Online
    sliders (x, y, z [mm], alpha, beta, gamma [deg]). The jog sliders return to zero when
    the mode changes (the supervisor then re-references them).

    Output operator (OPERATOR_SIZE): the events since the last read and the slider values.
    """

    BUTTONS = ("Halt", "Reset", "Init", "VB on/off")
    HAND_RANGE_DEG = HAND_RANGE_DEG
    ONLINE_RANGE = ONLINE_RANGE  # mm, mm, mm, deg, deg, deg

    def __init__(self, meshcat: Meshcat, velocity_percent: float = 25.0, acceleration_percent: float = 25.0,
                 period: float = CONSOLE_PERIOD):
        super().__init__()
        self._meshcat = meshcat
        self._mode_buttons = tuple(f"Mode: {mode.upper() if mode in ('ikp', 'okp', 'vb') else mode.capitalize()}"
                                   for mode in MODES)
        for name in self.BUTTONS + self._mode_buttons:
            meshcat.AddButton(name)
        # Until the operator moves them, the ramp sliders give the scenario's own values:
        # Meshcat rounds a slider's value to its step, and over CAN the value reaches the
        # modules (found in review: a scenario's 0.5 % ran at 1 %, its 12.5 % at 13 %).
        self._ramp_sliders = {}
        for name, value in (("Vel%", velocity_percent), ("Acc%", acceleration_percent)):
            meshcat.AddSlider(name, RAMP_SLIDER_STEP, 100.0, RAMP_SLIDER_STEP, value)
            self._ramp_sliders[name] = (meshcat.GetSliderValue(name), float(value))
        self._hand = tuple(f"Hand q{i + 1} [deg]" for i in range(NUM_JOINTS))
        for name in self._hand:
            meshcat.AddSlider(name, -self.HAND_RANGE_DEG, self.HAND_RANGE_DEG, 0.5, 0.0)
        self._online = ("Online x [mm]", "Online y [mm]", "Online z [mm]",
                        "Online alpha [deg]", "Online beta [deg]", "Online gamma [deg]")
        for name, bound in zip(self._online, self.ONLINE_RANGE):
            meshcat.AddSlider(name, -bound, bound, 0.5, 0.0)
        self._clicks = self.DeclareDiscreteState(len(self.BUTTONS) + len(self._mode_buttons))
        self._operator = self.DeclareDiscreteState(operator_input(
            velocity_percent=velocity_percent, acceleration_percent=acceleration_percent))
        self.DeclarePeriodicDiscreteUpdateEvent(period, period / 2.0, self._update)
        self.DeclareStateOutputPort("operator", self._operator)

    def _update(self, context, discrete_state):
        names = self.BUTTONS + self._mode_buttons
        clicks = np.array([self._meshcat.GetButtonClicks(name) for name in names], dtype=float)
        previous = context.get_discrete_state(self._clicks).get_value()
        pressed = clicks > previous
        u = np.zeros(OPERATOR_SIZE)
        u[HALT], u[RESET], u[INIT], u[VB_TOGGLE] = pressed[:4]
        modes = np.flatnonzero(pressed[4:])
        u[MODE_REQUEST] = modes[-1] if modes.size else -1
        if modes.size or pressed[INIT] or pressed[RESET]:
            for name in self._hand + self._online:  # new reference: jogs start at zero
                self._meshcat.SetSliderValue(name, 0.0)
        for index, name in ((VELOCITY_PERCENT, "Vel%"), (ACCELERATION_PERCENT, "Acc%")):
            shown, own = self._ramp_sliders[name]
            value = self._meshcat.GetSliderValue(name)
            u[index] = own if value == shown else value
        u[HAND_OFFSETS] = [self._meshcat.GetSliderValue(name) for name in self._hand]
        u[ONLINE_OFFSETS] = [self._meshcat.GetSliderValue(name) for name in self._online]
        # Meshcat keeps whatever a websocket message sets (400 deg, NaN): passed on as it
        # is, and checked where the command is made (supervisor.supervise: the sliders'
        # ranges, a value that is not a number).
        discrete_state.set_value(self._clicks, clicks)
        discrete_state.set_value(self._operator, u)


class DiodeScreens(LeafSystem):
    """The seed's diode views (Fig. A.5) in the Meshcat scene: beside each camera a small
    screen showing its chip, with the four diode spots raw (red: the lit slots' centroid,
    background included) and background-corrected (green, eq. 6.15), and the pause slot's
    background centroid (grey); updated every camera cycle.

    Input object_pose (RigidTransform X_BO); diode_signals (46) of the camera block
    """

    PATH = "/diode_screens"
    SCREEN = 0.08  # [m] edge of a screen (the 20 mm chip, magnified 4x)

    def __init__(self, meshcat: Meshcat, cell: CellGeometry, psd: PsdConfig, period: float, offset: float):
        super().__init__()
        self._meshcat = meshcat
        self._cell = cell
        self._psd = psd
        self._scale = self.SCREEN / psd.active_length
        self._object = self.DeclareAbstractInputPort("object_pose", AbstractValue.Make(RigidTransform()))
        self._signals = self.DeclareVectorInputPort("diode_signals", 46)
        for k in range(2):
            base = f"{self.PATH}/camera_{k + 1}"
            meshcat.SetObject(f"{base}/screen", Box(self.SCREEN, self.SCREEN, 0.001), Rgba(0.1, 0.1, 0.15, 0.85))
            for i in range(4):
                meshcat.SetObject(f"{base}/raw_{i + 1}", Sphere(0.0025), Rgba(1.0, 0.2, 0.1, 1.0))
                meshcat.SetObject(f"{base}/corrected_{i + 1}", Sphere(0.0025), Rgba(0.2, 1.0, 0.3, 1.0))
            meshcat.SetObject(f"{base}/background", Sphere(0.002), Rgba(0.7, 0.7, 0.7, 1.0))
        self.DeclarePeriodicPublishEvent(period, offset, self._publish)

    def screen_pose(self, X_BO: np.ndarray, camera: int) -> np.ndarray:
        """The screen of camera ``camera`` (0, 1): 0.1 m beside the camera along its x
        axis (outwards, away from the other camera), facing the same way."""
        X_BK = X_BO @ self._cell.X_OK[camera]
        side = 1.0 if camera == 1 else -1.0
        X_KS = np.eye(4)
        X_KS[0, 3] = side * 0.1
        return X_BK @ X_KS

    def _publish(self, context):
        X_BO = self._object.Eval(context).GetAsMatrix4()
        signals = self._signals.Eval(context)
        raw = signals[:30].reshape(2, 5, 3)
        corrected = signals[30:].reshape(2, 4, 2)
        t = context.get_time()
        for k in range(2):
            base = f"{self.PATH}/camera_{k + 1}"
            X_BS = self.screen_pose(X_BO, k)
            self._meshcat.SetTransform(f"{base}/screen", RigidTransform(X_BS), t)
            x, y = volts_to_chip(raw[k, :, 0], raw[k, :, 1], self._psd)
            points = {f"raw_{i + 1}": (x[i], y[i]) for i in range(4)}
            points["background"] = (x[4], y[4])
            points.update({f"corrected_{i + 1}": tuple(corrected[k, i]) for i in range(4)})
            for name, (u, v) in points.items():
                visible = bool(np.isfinite(u) and np.isfinite(v))
                p_S = np.array([u, v, -0.002]) * np.array([self._scale, self._scale, 1.0]) if visible else np.zeros(3)
                self._meshcat.SetTransform(f"{base}/{name}", RigidTransform(X_BS[:3, :3] @ p_S + X_BS[:3, 3]), t)
                self._meshcat.SetProperty(f"{base}/{name}", "visible", visible, t)


def _as_group(value) -> np.ndarray:
    """A SupervisorState field as its discrete-state group: a float vector (an int or a
    bool as one entry)."""
    return np.atleast_1d(np.asarray(value, dtype=float)).copy()
