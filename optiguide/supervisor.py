"""The operator's control desk of the seed (appendix A, SPEC §10) as pure logic: modes
Hand, Online, IKP, OKP, VB; commands Reset, Init, Halt, VB on/off; Vel% and Acc%.

The supervisor decides, every 10 ms, what the robot is commanded:
- **Halt** (in every mode) latches: the modules halt at once (their HALT), the command
  is the position where the robot was, and it stays so until **Reset**.
- **Hand**: joint jogs; the sliders are offsets [deg] from the joint angles at the moment
  Hand was entered, clamped to the joint limits less a margin, so a jog never passes one.
- **Online**: Cartesian jogs through the IK; the sliders are offsets (x, y, z [mm],
  alpha, beta, gamma [deg]) from the EE pose at the moment Online was entered.
- **VB**: visual tracking, the control diagram's own IK command; VB on/off switches the
  visual correction (the loop also waits for TG1 as in every run). Whenever VB's
  command reaches the robot again (entering VB, a Reset in VB) it starts from where the
  arm is: the diagram's IK follows the measured joints while its command is not passed
  on, and TG1 makes its approach again from the arm's pose
  (:class:`~optiguide.systems.console.ConsoleTrajectoryGenerator1`); in that first
  cycle the robot is sent the arm's own joints, and the visual loop is on from the next.
- **IKP**, **OKP**: the calibration runs; the robot is held where it is meanwhile (the
  console runs them beside the real-time loop and shows their results).
- **Init**: back to the start configuration, in Hand mode with zero offsets (a move; the
  modules' HOME command is not sent: a module that lost its homing is homed outside
  OptiGuide).
- **Reset** or a click on the current mode while not halted: the panel zeroes the jog
  sliders, and the references are taken anew where the arm is, so it holds there.
- Values the panel sends are checked: jogs clamped to the sliders' ranges, a jog that is
  not a number holds the arm, a Vel%/Acc% that is not a number keeps the last one.

The operator's input arrives as one vector (:data:`OPERATOR_SIZE`), its layout below.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from optiguide.inverse_kinematics import LevenbergMarquardtIK
from optiguide.kinematics import AMTEC_R7, DHParameters, NUM_JOINTS, forward_kinematics, pose_vector
from optiguide.powercube.ramp_limits import MIN_RAMP_PERCENT

MODES = ("hand", "online", "ikp", "okp", "vb")
HAND, ONLINE, IKP, OKP, VB = range(len(MODES))
# How far inside a joint limit a Hand jog may go [rad].
JOINT_LIMIT_MARGIN = math.radians(2.0)
# The jog sliders' ranges: Hand offsets [deg]; Online offsets x, y, z [mm], alpha, beta,
# gamma [deg]. The supervisor clamps to them whatever the panel sends (found in review: a
# websocket client may set a Meshcat slider to any number, 400 deg or NaN).
HAND_RANGE_DEG = 45.0
ONLINE_RANGE = (100.0, 100.0, 100.0, 20.0, 20.0, 20.0)

# Operator input vector: events of this cycle (1 = pressed), the requested mode (-1: none),
# Vel% and Acc%, the seven Hand offsets [deg], the six Online offsets [mm, deg].
HALT, RESET, INIT, VB_TOGGLE, MODE_REQUEST, VELOCITY_PERCENT, ACCELERATION_PERCENT = range(7)
HAND_OFFSETS = slice(7, 7 + NUM_JOINTS)
ONLINE_OFFSETS = slice(7 + NUM_JOINTS, 13 + NUM_JOINTS)
OPERATOR_SIZE = 13 + NUM_JOINTS


def operator_input(halt=False, reset=False, init=False, vb_toggle=False, mode: str | None = None,
                   velocity_percent=25.0, acceleration_percent=25.0, hand_offsets_deg=None,
                   online_offsets=None) -> np.ndarray:
    """An operator input vector (for tests and scripts; the Meshcat panel builds its own)."""
    u = np.zeros(OPERATOR_SIZE)
    u[HALT], u[RESET], u[INIT], u[VB_TOGGLE] = halt, reset, init, vb_toggle
    u[MODE_REQUEST] = -1 if mode is None else MODES.index(mode)
    u[VELOCITY_PERCENT], u[ACCELERATION_PERCENT] = velocity_percent, acceleration_percent
    if hand_offsets_deg is not None:
        u[HAND_OFFSETS] = hand_offsets_deg
    if online_offsets is not None:
        u[ONLINE_OFFSETS] = online_offsets
    return u


@dataclass
class SupervisorState:
    """What the supervisor remembers between cycles (in the Context: one discrete-state
    group per field, :class:`~optiguide.systems.console.Supervisor`)."""

    mode: int = VB
    halted: bool = False
    visual_on: bool = True
    # The position held while halted or in IKP/OKP [rad].
    q_hold: np.ndarray = field(default_factory=lambda: np.zeros(NUM_JOINTS))
    # Hand's reference joint angles and Online's reference EE pose (6-vector).
    q_reference: np.ndarray = field(default_factory=lambda: np.zeros(NUM_JOINTS))
    P_reference: np.ndarray = field(default_factory=lambda: np.zeros(6))
    # The last command (Online warm-starts its IK from it) [rad].
    q_command: np.ndarray = field(default_factory=lambda: np.zeros(NUM_JOINTS))
    # The last Vel%, Acc% passed on (kept when the operator's value is not a number).
    ramp_percent: np.ndarray = field(default_factory=lambda: np.array([25.0, 25.0]))

    def copy(self) -> "SupervisorState":
        """A copy whose arrays are its own."""
        return dataclasses.replace(self, **{f.name: getattr(self, f.name).copy() for f in dataclasses.fields(self)
                                            if isinstance(getattr(self, f.name), np.ndarray)})

    @classmethod
    def at_start(cls, q_start, params: DHParameters = AMTEC_R7, mode: int = VB,
                 ramp_percent=(25.0, 25.0)) -> "SupervisorState":
        q = np.asarray(q_start, dtype=float)
        return cls(mode, False, True, q.copy(), q.copy(), pose_vector(forward_kinematics(q, params)), q.copy(),
                   np.array(ramp_percent, dtype=float))


@dataclass(frozen=True)
class SupervisorOutput:
    position_commanded: np.ndarray
    halt: bool
    visual_loop_enabled: bool
    ramp_percent: tuple[float, float]
    message: str = ""
    # VB's command is what the robot is sent (mode VB, not halted; in the first such
    # cycle the command is the arm's own joints, and the visual loop waits a cycle).
    visual_command_passed: bool = False


def hand_command(q_reference, offsets_deg, params: DHParameters = AMTEC_R7) -> np.ndarray:
    """Hand mode: reference + offsets, never beyond a joint limit less the margin."""
    limit = params.joint_limits_array - JOINT_LIMIT_MARGIN
    return np.clip(np.asarray(q_reference) + np.radians(offsets_deg), -limit, limit)


def online_target(P_reference, offsets) -> np.ndarray:
    """Online mode: the EE target pose from the reference pose and offsets (mm, deg)."""
    offsets = np.asarray(offsets, dtype=float)
    return np.asarray(P_reference, dtype=float) + np.concatenate([offsets[:3] * 1e-3, np.radians(offsets[3:])])


def supervise(state: SupervisorState, operator, q_measured, q_visual, q_start,
              ik: LevenbergMarquardtIK, robot_halted: bool = False) -> tuple[SupervisorState, SupervisorOutput]:
    """One 10 ms supervisor cycle: the new state and what the robot is commanded.
    ``robot_halted``: the robot block's own halted flag (a fault HALT over CAN). Whenever
    it is up while the supervisor is not halted, the supervisor latches a Halt, so that the
    operator sees it and his Reset releases it. (In the cycle of a Reset the supervisor is
    still halted when it looks; by its next cycle, 10 ms on, the modules have answered
    the RESET, or they are halted indeed.)"""
    u = np.asarray(operator, dtype=float)
    q_measured = np.asarray(q_measured, dtype=float)
    # Jogs that are not numbers hold the arm; finite ones are clamped to the sliders' ranges.
    jogs_valid = bool(np.all(np.isfinite(u[HAND_OFFSETS])) and np.all(np.isfinite(u[ONLINE_OFFSETS])))
    hand_offsets = np.clip(np.nan_to_num(u[HAND_OFFSETS]), -HAND_RANGE_DEG, HAND_RANGE_DEG)
    online_offsets = np.clip(np.nan_to_num(u[ONLINE_OFFSETS]), -np.array(ONLINE_RANGE), ONLINE_RANGE)
    was_passed = state.mode == VB and not state.halted
    s = state.copy()
    message = ""
    if robot_halted and not s.halted:
        s.halted, s.q_hold = True, q_measured.copy()
        message = "the robot halted itself (a fault, see its status); Reset releases it"
    if u[HALT] > 0.5 and not s.halted:
        s.halted, s.q_hold = True, q_measured.copy()
        message = "HALT: all modules stopped; Reset releases them"
    elif u[RESET] > 0.5 and state.halted and not u[HALT] > 0.5:
        # (not a halt latched in this very cycle, nor a Halt pressed with it: found in
        # review, Halt and Reset in one read released the modules)
        s.halted = False
        s.q_hold = q_measured.copy()
        _enter(s, s.mode, q_measured, ik.params)  # jogs continue from where the robot is
        message = "Reset: modules released"
    elif u[RESET] > 0.5 and not s.halted:
        # The panel zeroes the jog sliders on every Reset: re-referenced here, the arm holds
        # where it is (found in review: a Reset while not halted sent it back by the whole
        # jog, 30 deg at q1).
        _enter(s, s.mode, q_measured, ik.params)
        message = "Reset: not halted; jogs start from here"
    if not s.halted:
        if u[INIT] > 0.5:
            s.mode = HAND
            s.q_reference = np.asarray(q_start, dtype=float).copy()
            message = "Init: to the start configuration (Hand mode)"
        requested = int(round(u[MODE_REQUEST])) if math.isfinite(u[MODE_REQUEST]) else -1
        # The current mode asked again re-references too (the panel zeroed the jogs), but
        # not over an Init read with it: Init's start configuration stands.
        if 0 <= requested < len(MODES) and not (requested == s.mode and u[INIT] > 0.5):
            _enter(s, requested, q_measured, ik.params)
            message = f"mode {MODES[requested]}"
        if u[VB_TOGGLE] > 0.5:
            s.visual_on = not s.visual_on
            message = f"visual correction {'on' if s.visual_on else 'off'}"
    if s.halted:
        command = s.q_hold
    elif s.mode in (HAND, ONLINE) and not jogs_valid:
        command = s.q_command
        message = message or "a jog slider is not a number; holding"
    elif s.mode == HAND:
        command = hand_command(s.q_reference, hand_offsets, ik.params)
    elif s.mode == ONLINE:
        result = ik.solve(online_target(s.P_reference, online_offsets), s.q_command)
        # An unreachable jog target leaves the robot where it was commanded last.
        command = hand_command(result.q, np.zeros(NUM_JOINTS), ik.params) if result.converged else s.q_command
        if not result.converged:
            message = message or "Online: jog target out of reach; holding"
    elif s.mode == VB:
        # In the cycle VB's command is passed again, the IK's output may still be what it
        # solved before it last saw the command not passed (a Reset in the cycle after
        # the Halt: a 1.8 deg step for 10 ms, found in review): the arm's own joints.
        command = np.asarray(q_visual if was_passed else q_measured, dtype=float)
    else:  # IKP, OKP: held while the calibration runs beside the loop
        command = s.q_hold
    s.q_command = np.array(command, dtype=float)
    # Within the modules' (0, 100] (check_ramp_percent), the scenario's value unchanged
    # (found in review: a clip at 1 % ran a scenario's 0.5 % at 1 %).
    # A value that is not a number keeps the last one (found in review: NaN passed np.clip
    # and reached the plant's ramps).
    for index, slot in ((VELOCITY_PERCENT, 0), (ACCELERATION_PERCENT, 1)):
        if math.isfinite(u[index]):
            s.ramp_percent[slot] = float(np.clip(u[index], MIN_RAMP_PERCENT, 100.0))
    velocity, acceleration = float(s.ramp_percent[0]), float(s.ramp_percent[1])
    passed = s.mode == VB and not s.halted
    # The visual loop from the cycle after VB's command is passed again on: in this one
    # TG1 has not yet seen it not passed, and its "approach done" is still the old one
    # (found in review: a correction of 4.5 mm applied in the first tick after a Reset).
    return s, SupervisorOutput(s.q_command.copy(), s.halted, s.visual_on and passed and was_passed,
                               (velocity, acceleration), message, visual_command_passed=passed)


def _enter(s: SupervisorState, mode: int, q_measured, params: DHParameters) -> None:
    s.mode = mode
    s.q_reference = q_measured.copy()
    s.P_reference = pose_vector(forward_kinematics(q_measured, params))
    s.q_command = q_measured.copy()
    s.q_hold = q_measured.copy()


__all__ = ["HAND_RANGE_DEG", "MODES", "ONLINE_RANGE", "OPERATOR_SIZE", "SupervisorOutput", "SupervisorState", "hand_command",
           "online_target", "operator_input", "supervise"]
