"""The scenario's sections (``slide:``, ``controller:``, ``visual:``, ``camera:``), each
a dataclass that validates its own keys; :class:`optiguide.scenario.Scenario` holds them,
checks what one section needs of another, and reads the file. SI units throughout.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from optiguide.camera.multiplexing import MULTIPLEXING_MODES
from optiguide.camera.parameters import LIGHT_MODELS
from optiguide.control_law import ESTIMATE_UPDATES
from optiguide.errors import ConfigurationError
from optiguide.estimation import MOTION_MODELS
from optiguide.inverse_kinematics import ORIENTATION_ERRORS
from optiguide.kinematics import AMTEC_R7, NUM_JOINTS
from optiguide.model_files import SLIDE_TRAVEL
from optiguide.redundancy import REDUNDANCY_RESOLUTIONS

VISUAL_TIMINGS = ("seed", "per_diode")
VISUAL_CONTROLLERS = ("seed", "feedforward")
NOISE_ADAPTATIONS = ("none", "imm")
NULL_SPACE_BUDGETS = ("per_call", "with_target_motion")
# When the time-multiplexed camera's diodes reach the feed-forward controller's filter
# (FeedforwardConfig.updates; systems/object_motion.py UPDATE_TIMINGS).
FEEDFORWARD_UPDATES = ("cycle", "slot")
CAMERA_MULTIPLEXINGS = MULTIPLEXING_MODES
# The feed-forward controller's source of the object's motion (FeedforwardConfig.object_motion).
OBJECT_MOTION_SOURCES = ("filter", "oracle")
# The fastest slide a scenario may program [m/s] (the arm follows at most ~0.6 m/s; a
# larger value is a unit slip, mm/s for m/s).
MAX_SLIDE_SPEED = 5.0


class ScenarioError(ConfigurationError):
    """A scenario file or override is malformed or out of range."""


def require(condition: bool, key: str, message: str) -> None:
    """Raises ScenarioError naming ``key`` unless ``condition`` holds."""
    if not condition:
        raise ScenarioError(f"scenario key '{key}' {message}")


@dataclass
class SlideConfig:
    # Positions C, B, A along the slide axis relative to the slide origin [m] (SPEC §9).
    position_c: float = -0.270
    position_b: float = 0.0
    position_a: float = 0.230
    # Cruise speeds of the moves C->B, B->A, A->B [m/s] (Table 7.2).
    speed_c_to_b: float = 0.050
    speed_b_to_a: float = 0.075
    speed_a_to_b: float = 0.100
    # The program: positions C, B, A joined by "->" (SPEC §9: C->B->A->B at the three
    # speeds above); another program (e.g. "C->A->C", issue 14) takes its speeds from
    # ``speeds``, one per move [m/s].
    program: str = "C->B->A->B"
    speeds: list[float] = field(default_factory=list)
    # Rest after each move [s] (an assumption: Fig. 7.5 shows dwells, not their length).
    dwell: float = 3.0
    # The slide's own acceleration limit [m/s^2] (an assumption: the seed gives none).
    acceleration: float = 0.5
    # Unit direction of the slide axis in the robot base frame B (horizontal). Base y,
    # not x as SPEC §9 says: see diagrams/experiment1.yaml (reach of the arm).
    direction: list[float] = field(default_factory=lambda: [0.0, 1.0, 0.0])

    def validate(self) -> None:
        for key in ("speed_c_to_b", "speed_b_to_a", "speed_a_to_b", "acceleration"):
            value = getattr(self, key)
            require(value > 0.0 and math.isfinite(value), f"slide.{key}", f"must be > 0, got {value}")
        # Unit slips (found in review: speed_b_to_a=100, meant as mm/s, ran at 100 m/s): SI.
        for key in ("speed_c_to_b", "speed_b_to_a", "speed_a_to_b", *(["speeds"] if self.speeds else [])):
            values = self.speeds if key == "speeds" else [getattr(self, key)]
            require(all(not (v > MAX_SLIDE_SPEED) for v in values), f"slide.{key}",
                    f"is in m/s: {values} beyond {MAX_SLIDE_SPEED:g} m/s (100 mm/s is 0.1)")
        from optiguide.slide import program_waypoints

        try:
            _, _, program_speeds = program_waypoints(self)
        except ValueError as error:
            raise ScenarioError(f"scenario key 'slide.program' / 'slide.speeds': {error}") from None
        require(all(math.isfinite(v) and v > 0.0 for v in program_speeds), "slide.speeds",
                f"must all be > 0, got {program_speeds}")
        require(math.isfinite(self.dwell) and self.dwell >= 0.0, "slide.dwell",
                f"must be finite and >= 0, got {self.dwell}")
        for key in ("position_c", "position_b", "position_a"):
            value = getattr(self, key)
            require(math.isfinite(value) and SLIDE_TRAVEL[0] <= value <= SLIDE_TRAVEL[1],
                    f"slide.{key}", f"must lie within the rail's travel {SLIDE_TRAVEL} m, got {value}")
        require(len(self.direction) == 3, "slide.direction", "must have 3 entries")
        norm = float(np.linalg.norm(self.direction))
        require(abs(norm - 1.0) < 1e-6, "slide.direction", f"must be a unit vector, |.| = {norm}")
        require(abs(self.direction[2]) < 1e-9, "slide.direction",
                "must be horizontal (the slide drive carries no gravity load)")


@dataclass
class InverseKinematicsConfig:
    # Linear solves per 10 ms cycle (seed: 10).
    max_iterations: int = 10
    # "euler" (the seed's wrapped 6-vector) or "rotation_vector".
    orientation_error: str = "euler"
    # Include the joint-limit cost of Table 5.3 (eq. 5.71).
    joint_limit_cost: bool = True
    # How fast the joint-limit cost may move the arm along its null space [rad/s per
    # joint], beyond what the pose needs (.inf: unbounded, the seed's solver). Unbounded,
    # any new target lets it walk ~15 deg in ~1 s at the ramps' limit and the seven
    # ramps push the EE ~7 mm off (issue 13); at 0.01 rad/s (1e-4 rad per 10 ms) a
    # ramp model of the modules kept the EE at its noise floor, and the closed loop's
    # loop-on transient fell from ~7 mm to 0.02 mm (docs/loop_stability.md §6).
    null_space_rate_limit: float = 0.01
    # How a call spends that budget: "per_call" (every call that iterates spends it in
    # full) or "with_target_motion" (scaled with how far the IK's target moved since the
    # previous call, in full from null_space_full_budget_step mm or deg per call; at rest
    # nothing). Per call, the budget is a burst of fixed size with every correction, which
    # keeps the seed-timing loop at rest in a limit cycle whose size follows the budget
    # (docs/loop_stability.md §6.1); "with_target_motion" is the default since
    # 2026-12-17 (ibid., "Decision"), "per_call" the behaviour before it.
    null_space_budget: str = "with_target_motion"
    null_space_full_budget_step: float = 0.1
    # Keep the IK's joint steps per control period within what the modules' ramps can
    # execute (Vel% x v_max x period per joint, the step scaled as a whole so that its
    # direction is kept).
    limit_joint_steps: bool = True
    # How the IK spends the arm's seventh degree of freedom on the task's motion:
    # "least_squares" (the seed's LM step) or "minimum_peak_rate" (the step whose
    # busiest joint is least busy relative to its velocity limit, kept off the joint
    # limits; optiguide/redundancy.py; issue 14: it raises the arm's acceleration limit
    # along the slide at B from 0.89 to 1.16 m/s^2; diagrams/fast_short.yaml uses it).
    redundancy: str = "least_squares"

    def validate(self) -> None:
        key = "controller.inverse_kinematics"
        require(self.redundancy in REDUNDANCY_RESOLUTIONS, f"{key}.redundancy",
                f"must be one of {REDUNDANCY_RESOLUTIONS}, got {self.redundancy!r}")
        require(self.max_iterations >= 1, f"{key}.max_iterations", f"must be >= 1, got {self.max_iterations}")
        require(self.null_space_rate_limit >= 0.0 and not math.isnan(self.null_space_rate_limit),
                f"{key}.null_space_rate_limit", f"must be >= 0 (.inf: unbounded), got {self.null_space_rate_limit}")
        require(self.null_space_budget in NULL_SPACE_BUDGETS, f"{key}.null_space_budget",
                f"must be one of {NULL_SPACE_BUDGETS}, got {self.null_space_budget!r}")
        require(math.isfinite(self.null_space_full_budget_step) and self.null_space_full_budget_step > 0.0,
                f"{key}.null_space_full_budget_step", f"must be finite and > 0, got {self.null_space_full_budget_step}")
        require(self.orientation_error in ORIENTATION_ERRORS, f"{key}.orientation_error",
                f"must be one of {ORIENTATION_ERRORS}, got {self.orientation_error!r}")


@dataclass
class ControllerConfig:
    # DH offsets d_1..d_7 the controller believes [m] (Table 5.1); the plant keeps the
    # true values. The seed's robustness runs use d5 = 0.303 and 0.300.
    d: list[float] = field(default_factory=lambda: list(AMTEC_R7.d))
    # The controller's cycle (TG1, TG2, IK, FK) [s] (SPEC §1).
    period: float = 0.01
    # TG1's Cartesian limits for the approach move [m/s, m/s^2] and [rad/s, rad/s^2].
    approach_max_velocity: float = 0.05
    approach_max_acceleration: float = 0.1
    approach_max_angular_velocity: float = 0.2
    approach_max_angular_acceleration: float = 0.4
    inverse_kinematics: InverseKinematicsConfig = field(default_factory=InverseKinematicsConfig)

    def validate(self) -> None:
        require(len(self.d) == NUM_JOINTS, "controller.d", "must have 7 entries")
        require(all(math.isfinite(v) for v in self.d), "controller.d", f"must be finite, got {self.d}")
        require(math.isfinite(self.period) and self.period > 0.0, "controller.period",
                f"must be finite and > 0, got {self.period}")
        for key in ("approach_max_velocity", "approach_max_acceleration", "approach_max_angular_velocity",
                    "approach_max_angular_acceleration"):
            value = getattr(self, key)
            require(math.isfinite(value) and value > 0.0, f"controller.{key}", f"must be finite and > 0, got {value}")
        self.inverse_kinematics.validate()


@dataclass
class FeedforwardConfig:
    # The object-motion filter's process noise: white acceleration [m^2/s^3] and angular
    # acceleration [rad^2/s^3] (optiguide/estimation.py: the trade between lag at the
    # slide's acceleration and noise).
    acceleration_noise: float = 0.003
    angular_acceleration_noise: float = 0.0001
    # The filter's model of the object's translation: "constant_velocity" (white
    # acceleration, acceleration_noise) or "constant_acceleration" (its acceleration
    # estimated, white jerk of density jerk_noise [m^2/s^5], and fed forward to TG2: a
    # type-3 follower; optiguide/estimation.py, docs/tracking.md).
    # **Decision** (2026-12-16): jerk_noise 0.3, from colour-camera runs of fast_short
    # and fast_long (default noise; camera seeds 0-2 on fast_short), q_j in 0.1 ... 300:
    # constant-speed max on fast_short 9.3 / 12.9 / 10.5 mm (constant velocity: 14.7 /
    # 16.7 / 14.5), fast_long 13.5 (14.2), last-second RMS at rest 0.29-0.35 mm; 1.0
    # gave 8.1 / 13.3 / 8.0 and fast_long 14.5 at 0.31-0.57 mm at rest, 30 and more
    # were worse everywhere. With the 100 ms camera the model does not help at any q_j
    # tried (0.003-300: fast_long unstable, fast_short 53-314 mm): its acceleration
    # estimate is a camera cycle or more late and noisy.
    motion_model: str = "constant_velocity"
    jerk_noise: float = 0.3
    # "none" (one filter) or "imm": two constant-velocity filters, the one above
    # ("manoeuvre") and one with rest_acceleration_noise ("steady"), mixed each camera
    # cycle (per-slot updates: each diode slot, with the fourth root of the cycle's
    # switch matrix) by their evidence (optiguide/estimation_imm.py; the time-multiplexed camera
    # and the constant-velocity model only; the steady one's angular density is
    # rest_angular_acceleration_noise). imm_switch_probability: the chance per camera
    # cycle that the object switches between the two.
    noise_adaptation: str = "none"
    # When the time-multiplexed camera's diodes update the filter: "slot" (each as soon
    # as its 20 ms slot ends, compensated against the previous cycle's pause; issue 14
    # item 1's per-slot updates) or "cycle" (all four when the cycle ends, after its
    # pause slot: diode i then waits 20 (4 - i) ms more). Ignored with the colour camera
    # (no slots: a frame per A/D sample). **Decision** (2026-12-16): "slot". Measured
    # (default noise, camera seeds 0 / 1 / 2, no twin; constant-speed max mm, cycle ->
    # slot): fast_short 53.4 / 56.4 / 54.5 -> 28.4 / 31.2 / 27.9, fast_long 34.2 /
    # 46.6 / 36.4 -> 17.6 / 26.8 / 19.5, Exp. 1 at Vel/Acc 100 % 13.9 / 14.9 / 14.4 ->
    # 7.6 / 8.1 / 7.8; at rest (stationary_no_deadband, feed-forward, 100 %) last-second
    # RMS 0.94 / 1.19 / 0.79 -> 0.51 / 0.49 / 0.46 mm; all judged stable
    # (docs/tracking.md).
    updates: str = "slot"
    rest_acceleration_noise: float = 3e-5
    rest_angular_acceleration_noise: float = 1e-6
    imm_switch_probability: float = 0.05
    # How far ahead the target is predicted [s]: the delay from the predicted target to
    # the EE (TG2's output reaches the IK one control period later; the modules' ramps
    # are pushed ahead by ramp_lead). **Decision** (2026-12-17): 0.01, the delay as
    # measured: with 0.02 (the value before, "one period and a few ms") the EE *led* the
    # object at every constant speed of Exp. 1 at Vel/Acc 100 % by 10 ms of its motion
    # (+0.46, +0.73, -1.04 mm at 50, 75, -100 mm/s, mean over each stretch's second
    # half, camera seed 0); with 0.01: -0.03, -0.01, -0.04 mm. Maxima, camera seeds 0-2
    # (constant speed / accelerations mm, 0.02 -> 0.01): fast_short 27.9-31.2 /
    # 27.3-30.8 -> 28.5-31.8 / 28.0-31.3; fast_long 17.6-26.8 / 19.6-26.1 -> 17.9-25.9 /
    # 18.6-25.3; Exp. 1 7.6-8.1 / 7.6-8.6 -> 7.7-8.1 / 6.6-7.6; at rest 0.46-0.51 ->
    # 0.44-0.50 mm last-second RMS; colour (seeds 0-1) fast_short 14.6-16.7 / 19.7-21.8 ->
    # 15.7-17.5 / 17.3-18.4, fast_long 13.1-14.2 / 13.1-14.2 -> 13.4-14.3 / 13.4-14.3;
    # all stable. The constant-speed maxima (at the start of each stretch, where TG2 is
    # still at its acceleration limit) move by -0.9...+1.1 mm; the accelerations' (the
    # stops) fall on fast_long, Exp. 1 and with colour, and on fast_short by -2.4, +0.7,
    # +0.7 mm; 0.03 and 0.04 raised Exp. 1's accelerations to 8.2-10.6 mm with the limits
    # along the path (docs/tracking.md).
    lead_time: float = 0.01
    # How far past its own time the estimate is extrapolated, in camera cycles: one
    # cycle and its evaluation are always within (the estimate is renewed every cycle
    # the diodes are seen); beyond it the target holds (systems/feedforward.py
    # feedforward_target).
    max_extrapolation_cycles: float = 2.0
    # The online TG2's limits per coordinate of the pose 6-vector: position [m/s, m/s^2,
    # m/s^3] and angles [rad/s, rad/s^2, rad/s^3].
    # **Decision** (2026-12-16): acceleration 2.0 and jerk 50, so that with
    # limits_from_arm the arm decides (0.54 m/s^2 at C on fast_long, 0.92 at B on
    # fast_short; the modules' ramps have no jerk limit of their own). With the former
    # 0.6 m/s^2 and 5 m/s^3, fast_long (default noise) lagged 39.5 mm on C->A and
    # held 35.4 mm RMS in its last second; with 2.0 and 50: 34.1 mm and 9.2 mm.
    # **Decision** (2026-12-18): jerk 200 (was 50; never tried above it). From rest a
    # follower ramping its acceleration to A at J gives up A^2 / 2J of speed against a
    # step (13 mm/s at fast_short's 1.13 m/s^2 and J = 50), which it only regains when
    # it is faster than the object. Camera seeds 0-4, no twin, all stable,
    # constant-speed max mm (/tmp/s20/track.py batches of run_closed_loop_with_signals),
    # 50 -> 200: fast_short 9.78-11.63 -> 9.06-10.84 (each seed 0.6-0.9 lower; 1000:
    # 8.97-10.75), with the colour camera 5.91-6.03 -> 5.57-5.70; Exp. 1 at Vel/Acc
    # 100 % 5.58-6.78 -> 5.61-6.79, with colour 3.36-3.58 -> 3.13-3.60; fast_long
    # 17.98-24.62 -> 17.89-24.78, with colour 13.51-17.84 -> 13.37-17.80; at rest
    # (stationary_no_deadband, feed-forward, 100 %) last-second RMS 0.380-0.502 ->
    # 0.385-0.507 mm, 0.138-0.303 deg both. The modules' FRAMP ramps have no jerk limit,
    # so the arm's own jerk is not TG2's either way.
    max_velocity: float = 0.6
    max_acceleration: float = 2.0
    max_jerk: float = 200.0
    # TG2's closing time constant [s] (trajectory.online_step's time_constant): near the
    # target it closes the distance at distance / tau, the velocity gap in tau / 2.
    # **Decision** (2026-12-17): 0.08, online_step's 8 control periods at the seed's
    # 10 ms period (bit-identical runs; with another controller.period it was 8 periods
    # before this field, and is 0.08 s now). Exp. 1 with the feed-forward controller at Vel/Acc 100 %,
    # camera seeds 0-1, no twin, constant-speed max / last-second RMS mm, tau 0.03 /
    # 0.04 / 0.06 / 0.08: 7.47-7.97 / 1.19-1.56, 5.30-5.90 / 0.94-1.08, 5.51-6.18 /
    # 0.56-0.66, 5.81-6.40 / 0.49-0.55: a faster TG2 gains at most 0.5 mm at the moves'
    # starts and passes the camera's noise on (docs/tracking.md).
    closing_time_constant: float = 0.08
    # The largest acceleration the object may have [m/s^2, rad/s^2]: TG2 closes in on
    # the target no faster than it could still stop relative to it if the object braked
    # that hard (trajectory.online_step: the braking curves of A - a_object, at least
    # A / 10); 0: the braking curves of A. **Decision** (2026-12-17): 0 (it was 1.0, which
    # with the arm's A below 1.0 on every path meant the floor, A / 10: a catch-up at a
    # tenth of the arm's acceleration). The 1.0 of 2026-12-16 kept fast_short stable (4
    # of 4 seeds against 2 of 4 with 0), with per-cycle updates and the arm's limits from
    # finite differences; re-measured with today's loop (per-slot updates, the limits from
    # the IK's rate, fast_short's redundancy), judged with the noise-free twin, camera
    # seeds 0-4, constant-speed / acceleration max mm, 1.0 -> 0: fast_short 22.3-22.9 /
    # 21.8-22.6 -> 10.2-12.0 / 19.0-21.4, all stable; fast_long 20.7-24.8 / 19.2-22.9 ->
    # 20.1-24.8 / 19.2-22.9; Exp. 1 at Vel/Acc 100 % 8.1-9.4 / 6.9-7.9 -> 7.6-9.4 /
    # 6.8-7.9; at rest the same to the digit (nothing to catch up). Colour camera (seeds
    # 0-1): fast_short 12.8-13.1 -> 5.9-6.0, with the object's acceleration fed forward
    # 1.26-2.05 / 6.4-7.9 -> 1.12-1.25 / 5.4-5.7; fast_long and Exp. 1 within 0.1 mm.
    # With per-cycle updates (updates: cycle) set 1.0: with the estimate a cycle late,
    # fast_short at 431 mm/s passes the stop at A by 129 mm with 0 (diverged), 63.5 mm
    # with 1.0 (docs/tracking.md, "Measured").
    object_max_acceleration: float = 0.0
    object_max_angular_acceleration: float = 0.0
    max_angular_velocity: float = 0.5
    max_angular_acceleration: float = 2.0
    max_angular_jerk: float = 20.0
    # The target's speed above which TG2 takes it for moving one way and does not move
    # the other way [m/s, rad/s]. **Decision**: about 3.5 sigma of the estimate's
    # velocity noise at rest (run d_fl, fast_long with default noise, A's dwell: std
    # 3-6 mm/s, max 11 mm/s; 0.1-0.2 deg/s, max 0.44 deg/s). With the former 1e-9 a
    # rate of -1 um/s held TG2 39 mm past the target at C for 0.4 s (run d_fl_nf).
    moving_velocity: float = 0.02
    # Cap TG2's translational velocity and acceleration at what the arm allows along the
    # slide's program (control_diagram.arm_limited_tg2_limits).
    limits_from_arm: bool = True
    # With limits_from_arm: the limits where TG2's output puts the set pose along the
    # slide (tracking_limits.PathLimits), not their minimum over the program.
    # **Decision** (2026-12-17): on (it was off: with object_max_acceleration 1.0 the
    # stop at A overshot more, fast_short seed 0 went unstable in 2026-12-16's loop and
    # two seeds passed 25 mm at the stops in 2026-12-17's). With object_max_acceleration
    # 0, judged with the noise-free twin, camera seeds 0-4, constant-speed / acceleration
    # max mm, off -> on: fast_short 10.2-12.0 / 19.0-21.4 -> 9.8-11.6 / 16.2-21.2;
    # Exp. 1 at Vel/Acc 100 % 7.6-9.4 / 6.8-7.9 -> 5.6-6.8 / 5.5-7.4 (its moves B->A and
    # A->B start where the arm allows 0.89 and 1.13 m/s^2, not C's 0.49); fast_long
    # 20.1-24.8 / 19.2-22.9 -> 18.0-24.2 / 19.2-23.3; all stable.
    limits_along_path: bool = True
    moving_angular_velocity: float = 0.01
    # Push the IK's joints ahead by the modules' FRAMP braking distance (systems/
    # feedforward.py: RampLead), so that a streamed ramp runs at the commanded speed.
    ramp_lead: bool = True
    # Where the object's motion comes from: "filter" (the object-motion estimator on the
    # camera's diodes) or "oracle", a diagnostic: the true pose and velocity of the
    # object from the slide, with no delay and no noise (systems/object_motion.py
    # ObjectMotionOracle). With it the errors left are TG2's, the IK's and the modules'
    # for an exact pose-and-velocity estimate, the target still predicted at constant
    # velocity (docs/tracking.md).
    object_motion: str = "filter"

    def validate(self) -> None:
        """Its own keys; what they need of the other sections is checked by the Scenario."""
        key = "visual.feedforward"
        require(self.motion_model in MOTION_MODELS, f"{key}.motion_model",
                f"must be one of {MOTION_MODELS}, got {self.motion_model!r}")
        require(self.noise_adaptation in NOISE_ADAPTATIONS, f"{key}.noise_adaptation",
                f"must be one of {NOISE_ADAPTATIONS}, got {self.noise_adaptation!r}")
        require(self.updates in FEEDFORWARD_UPDATES, f"{key}.updates",
                f"must be one of {FEEDFORWARD_UPDATES}, got {self.updates!r}")
        if self.noise_adaptation == "imm":
            require(math.isfinite(self.imm_switch_probability) and 0.0 < self.imm_switch_probability < 0.5,
                    f"{key}.imm_switch_probability", f"must lie in (0, 0.5), got {self.imm_switch_probability}")
        for name in ("acceleration_noise", "angular_acceleration_noise", "jerk_noise", "rest_acceleration_noise",
                     "rest_angular_acceleration_noise", "max_velocity", "max_acceleration", "max_jerk",
                     "max_angular_velocity", "max_angular_acceleration", "max_angular_jerk", "moving_velocity",
                     "moving_angular_velocity", "max_extrapolation_cycles"):
            value = getattr(self, name)
            require(math.isfinite(value) and value > 0.0, f"{key}.{name}", f"must be finite and > 0, got {value}")
        require(math.isfinite(self.lead_time) and 0.0 <= self.lead_time <= 0.5, f"{key}.lead_time",
                f"must lie in [0, 0.5] s, got {self.lead_time}")
        require(math.isfinite(self.closing_time_constant) and 0.0 < self.closing_time_constant <= 1.0,
                f"{key}.closing_time_constant", f"must lie in (0, 1] s, got {self.closing_time_constant}")
        for name in ("object_max_acceleration", "object_max_angular_acceleration"):
            value = getattr(self, name)
            require(math.isfinite(value) and value >= 0.0, f"{key}.{name}", f"must be finite and >= 0, got {value}")
        require(self.object_motion in OBJECT_MOTION_SOURCES, f"{key}.object_motion",
                f"must be one of {OBJECT_MOTION_SOURCES}, got {self.object_motion!r}")


@dataclass
class VisualConfig:
    # P-controller gain k (seed ch. 7: 1, and 1.2 for the wider range).
    gain: float = 1.0
    # Deadband ("Schranke") on the position components [m] and the angles [rad]
    # (seed: 1 mm / 1.5 deg for Exp. 1; 2 mm / 2 deg at rest; 0.5 mm; 0).
    deadband_position: float = 0.001
    deadband_angle: float = 0.026179938779914945
    # When Delta P_o is measured (SPEC §8 step 2): "seed" (X_OE of the cycle's four
    # diodes against P_e = FK at the correction tick, the seed's architecture) or
    # "per_diode" (each diode against the EE pose at the instants it was sampled; the
    # robot's own motion within a cycle drops out). docs/loop_stability.md.
    timing: str = "seed"
    # How a correction step moves the object estimate (SPEC §8 step 6): "set_pose" (its
    # set pose X_BO,est X_OE,desired moves by u, as the robot's target does) or
    # "object_vector" (u added to the estimate's 6-vector; the rule before 2026-12-16).
    estimate_update: str = "set_pose"
    # The controller's first object estimate is off the true object by this, in the set
    # pose's coordinates (x, y, z [m], alpha, beta, gamma [rad]): TG1 places the EE
    # there and the loop starts from that error (the stability analysis starts its runs
    # with 2 mm / 1 deg; docs/loop_stability.md). Zero: the object's pose is known.
    initial_offset: list[float] = field(default_factory=lambda: [0.0] * 6)
    # The visual controller: "seed" (deadband, P gain, accumulating correction, TG2's
    # quintic per camera cycle; SPEC §8) or "feedforward" (issue 14: the object's pose
    # and velocity estimated diode by diode, the predicted set pose and its rate to an
    # online jerk-limited TG2; the gain, deadband, estimate_update and timing are not
    # used: it always compares each diode with the EE at the instants it was sampled).
    controller: str = "seed"
    feedforward: FeedforwardConfig = field(default_factory=FeedforwardConfig)

    def validate(self) -> None:
        require(math.isfinite(self.gain) and self.gain > 0.0, "visual.gain", f"must be > 0, got {self.gain}")
        for key in ("deadband_position", "deadband_angle"):
            value = getattr(self, key)
            require(math.isfinite(value) and value >= 0.0, f"visual.{key}", f"must be finite and >= 0, got {value}")
        # Unit slips (found in review: deadband_position=2, meant as mm, ran a 2 m band): SI,
        # and no band wider than the verdict's divergence bounds (100 mm, 20 deg).
        require(self.deadband_position <= 0.1, "visual.deadband_position",
                f"is in metres: {self.deadband_position} m is beyond 100 mm (1 mm is 0.001)")
        require(self.deadband_angle <= math.radians(20.0), "visual.deadband_angle",
                f"is in radians: {self.deadband_angle} rad is beyond 20 deg (1.5 deg is 0.02618)")
        require(len(self.initial_offset) == 6 and all(math.isfinite(v) for v in self.initial_offset)
                and np.linalg.norm(self.initial_offset[:3]) <= 0.05
                and np.max(np.abs(self.initial_offset[3:])) <= math.radians(10.0),
                "visual.initial_offset", f"must be 6 finite values within 50 mm and 10 deg, got {self.initial_offset}")
        require(self.timing in VISUAL_TIMINGS, "visual.timing", f"must be one of {VISUAL_TIMINGS}, got {self.timing!r}")
        require(self.controller in VISUAL_CONTROLLERS, "visual.controller",
                f"must be one of {VISUAL_CONTROLLERS}, got {self.controller!r}")
        require(self.estimate_update in ESTIMATE_UPDATES, "visual.estimate_update",
                f"must be one of {ESTIMATE_UPDATES}, got {self.estimate_update!r}")
        self.feedforward.validate()


@dataclass
class CameraConfig:
    # The camera's light model (camera/parameters.py LIGHT_MODELS): "default" (SPEC
    # §5.3's disturbances, the seed's stationary band), "noise_free" (the same light
    # without the Gaussian A/D noise: the noise-free twin's camera), "none" (no
    # disturbances; the A/D still quantises) or "ideal" (no disturbances, no
    # quantisation).
    disturbances: str = "default"
    # Seed of the camera noise (the same seed gives the same run).
    seed: int = 0
    # Pose from the diodes: "linear" (eq. 6.73) or "svd".
    estimator: str = "linear"
    # Scale of the default disturbances' Gaussian A/D noise (X, Y and S); 1 is the
    # SPEC §5.3 band. For studies of what more (or less) noise does to the loop.
    noise_scale: float = 1.0
    # Diode multiplexing: "time" (the seed's: one diode per 20 ms slot, then a pause; a
    # pose per 100 ms) or "colour" (issue 14 item 5: four wavelengths on
    # wavelength-separating PSDs, all diodes at every 1 ms A/D sample, a 6 ms dark
    # interval every 100 ms for the background; optiguide/camera/colour_camera.py).
    # Colour needs visual.controller: feedforward.
    multiplexing: str = "time"

    def validate(self) -> None:
        require(self.multiplexing in CAMERA_MULTIPLEXINGS, "camera.multiplexing",
                f"must be one of {CAMERA_MULTIPLEXINGS}, got {self.multiplexing!r}")
        require(self.disturbances in LIGHT_MODELS, "camera.disturbances",
                f"must be one of {LIGHT_MODELS}, got {self.disturbances!r}")
        require(math.isfinite(self.noise_scale) and self.noise_scale >= 0.0, "camera.noise_scale",
                f"must be finite and >= 0, got {self.noise_scale}")
        require(self.estimator in ("linear", "svd"), "camera.estimator",
                f"must be 'linear' or 'svd', got {self.estimator!r}")
        require(isinstance(self.seed, int) and self.seed >= 0, "camera.seed",
                f"must be an integer >= 0 (it keys the noise generator), got {self.seed!r}")
