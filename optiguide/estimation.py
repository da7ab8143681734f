"""Object-motion estimation for the feed-forward controller (issue 14): pure numpy.

The seed's loop (SPEC §8) accumulates a P-controlled correction once per camera cycle:
a type-1 loop, whose error at constant object speed v is about v T / k plus the loop's
delays. Feeding an estimate of the object's *velocity* forward makes it type 2 and
removes that lag (Corke & Good 1996; ViSP's moving-target servoing). This module
estimates the object's pose X_BO and twist (v, omega, both in B) on SE(3) from the
camera's time-stamped diode measurements, one diode at a time (the SCAAT idea: each
single-diode measurement updates the filter at its own instant, so that nothing waits for
a full constellation, and the instants the diodes were seen stay distinct).

Measurement of diode i at its instant t_i (the mean time of its settled A/D samples):
p_OL,i, its position in O triangulated by the stereo camera (eq. 6.63-6.65; noisy), and
p_BL,i, where the controller's FK of the *recorded* joints put the diode in B over the
same samples (:func:`optiguide.control_law.diode_positions_in_base`; the joints are
measured to the encoders' precision). The model is

    p_BL,i = R_BO(t_i) (p_OL,i - n_i) + p_BO(t_i),      n_i ~ N(0, Sigma_i)  (in O),

three equations on the six pose coordinates: one diode observes the translation and
the rotation about two axes; the four diodes of a cycle (or of a colour sample) observe
the full pose.

Filter: an error-state extended Kalman filter on (p_BO, R_BO, v, omega) with the
constant-velocity model (white acceleration and angular acceleration noise, spectral
densities q and q_w), R perturbed on the left (R = Exp(dtheta) R_hat, dtheta in B). The
error state is (dp, dtheta, dv, domega) (12). Each innovation is gated by its
Mahalanobis distance (chi-square, 3 degrees of freedom); a diode not seen (NaN) is
skipped. At constant velocity the model is exact, so the estimate is free of bias; at
constant acceleration a the position lags by about a / (q-dependent bandwidth)^2 (tests
in ``tests/test_tracking_estimator.py``).

``motion_model: constant_acceleration`` adds the object's linear acceleration a (in B)
to the state, with white *jerk* noise of spectral density q_j in place of the white
acceleration (the rotation keeps its constant-angular-velocity model: the slide does
not turn the object). The error state is then (dp, dtheta, dv, domega, da) (15), and
the estimate is free of bias at constant acceleration too, which is what lets the
feed-forward controller feed the acceleration forward (a type-3 follower, issue 14).
Both models run the same equations; the constant-velocity one is the 12-dimensional
case (no acceleration state: a = 0 always, and its numbers are those of the filter
before the option existed).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from optiguide.estimation_kernels import PACKED_HEAD, simultaneous_update

# Mahalanobis gate of one 3-vector innovation: chi-square with 3 dof at 1 - 1e-8.
# **Decision** (2026-12-16): 1 - 1e-8 (40.13), was 1 - 1e-4 (21.11). The gate is for
# gross outliers; at 21.11 it also rejected good diodes whenever the constant-velocity
# prediction lagged a manoeuvre: on fast_short (default noise, camera seed 0, per-slot
# updates) three diodes in a row while the slide braked at 0.8 m/s^2 before A, the
# filter coasted and the EE overshot the stop (acceleration / loop-on max 56.5 / 84.2
# mm; with the gate off 30.8 / 36.9). At 40.13 (and at 60, 100, 300): 30.8 / 36.9 mm;
# fast_short seeds 1-4, fast_long 0-4, Exp. 1 at 100 % seeds 0-1 and the rest
# scenario seeds 0-2 the same to the digit; per cycle fast_short seed 0 80.3 -> 53.8
# mm loop-on; the colour camera's fast_short 23.01 -> 23.05 mm, with constant
# acceleration 25.52 -> 25.50 mm (scratch runs, not kept). A diode 6.3 sigma off is
# still rejected.
CHI2_3DOF_GATE = 40.13

# The filter's motion models, and the size of the error state of each.
ERROR_STATE_SIZES = {"constant_velocity": 12, "constant_acceleration": 15}
MOTION_MODELS = tuple(ERROR_STATE_SIZES)


def state_size(motion_model: str = "constant_velocity") -> int:
    """The length of a packed filter state of ``motion_model``."""
    return PACKED_HEAD + ERROR_STATE_SIZES[motion_model] ** 2


@dataclass(frozen=True)
class ObjectMotionFilterConfig:
    """Tuning of the object-motion filter; SI units."""

    # Spectral density of the white acceleration of the object [m^2/s^3] (the
    # constant-velocity model's process noise). **Decision**: 0.003, measured on
    # synthetic slot measurements of the camera's noise level (tests/
    # test_tracking_estimator.py): a 0.7 mm lag at the slide's 0.5 m/s^2 and ~0.2 mm
    # position / ~5 mm/s velocity noise; 0.0001 would average ~1 s and lag by ~0.1 m at
    # 0.5 m/s^2 (the bandwidth is (q / r)^(1/4), r the (0.15 mm)^2 of one diode).
    acceleration_noise: float = 0.003
    # The same for the angular acceleration [rad^2/s^3] (the slide does not turn the
    # object: small, so that the rotation is averaged over seconds).
    angular_acceleration_noise: float = 1e-4
    # Initial standard deviations: position [m], angle [rad], velocity [m/s], angular
    # velocity [rad/s].
    initial_position_sigma: float = 0.01
    initial_angle_sigma: float = 0.03
    initial_velocity_sigma: float = 0.3
    initial_angular_velocity_sigma: float = 0.1
    # Innovations with a squared Mahalanobis distance above this are rejected.
    gate: float = CHI2_3DOF_GATE
    # "constant_velocity" (white acceleration noise, the default) or
    # "constant_acceleration" (the linear acceleration estimated, white jerk noise).
    motion_model: str = "constant_velocity"
    # constant_acceleration only: the spectral density of the white jerk [m^2/s^5]
    # (replaces acceleration_noise for the translation) and the initial standard
    # deviation of the acceleration [m/s^2].
    jerk_noise: float = 0.3
    initial_acceleration_sigma: float = 1.0

    def __post_init__(self):
        for name in ("acceleration_noise", "angular_acceleration_noise", "initial_position_sigma",
                     "initial_angle_sigma", "initial_velocity_sigma", "initial_angular_velocity_sigma", "gate",
                     "jerk_noise", "initial_acceleration_sigma"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"object-motion filter: {name} must be finite and > 0, got {value}")
        if self.motion_model not in MOTION_MODELS:
            raise ValueError(f"object-motion filter: motion_model must be one of {MOTION_MODELS}, "
                             f"got {self.motion_model!r}")

    @property
    def error_state_size(self) -> int:
        return ERROR_STATE_SIZES[self.motion_model]


def skew(w) -> np.ndarray:
    """[w]x, the cross-product matrix."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def so3_exp(w) -> np.ndarray:
    """Rotation matrix of the rotation vector w (Rodrigues)."""
    w = np.asarray(w, dtype=float)
    angle = float(np.linalg.norm(w))
    K = skew(w)
    if angle < 1e-9:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + math.sin(angle) / angle * K + (1.0 - math.cos(angle)) / angle**2 * K @ K


@dataclass
class ObjectMotionState:
    """The filter's estimate at ``time``: X_BO = (R, p), twist (v, omega) and linear
    acceleration a in B, and the error-state covariance P (order dp, dtheta, dv, domega,
    and da in the constant-acceleration model: 12 x 12 or 15 x 15; its size is the
    model's). In the constant-velocity model a is zero."""

    time: float
    p: np.ndarray
    R: np.ndarray
    v: np.ndarray
    w: np.ndarray
    P: np.ndarray
    a: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))

    @staticmethod
    def initial(X_BO: np.ndarray, time: float, config: ObjectMotionFilterConfig,
                velocity=(0.0, 0.0, 0.0), acceleration=(0.0, 0.0, 0.0)) -> "ObjectMotionState":
        sigmas = np.repeat([config.initial_position_sigma, config.initial_angle_sigma,
                            config.initial_velocity_sigma, config.initial_angular_velocity_sigma], 3)
        a = np.zeros(3)
        if config.motion_model == "constant_acceleration":
            sigmas = np.concatenate([sigmas, np.repeat(config.initial_acceleration_sigma, 3)])
            a = np.asarray(acceleration, dtype=float).copy()
        X_BO = np.asarray(X_BO, dtype=float)
        return ObjectMotionState(float(time), X_BO[:3, 3].copy(), X_BO[:3, :3].copy(),
                                 np.asarray(velocity, dtype=float).copy(), np.zeros(3), np.diag(sigmas**2), a)

    def pack(self) -> np.ndarray:
        return np.concatenate([[self.time], self.p, self.R.ravel(), self.v, self.w, self.a, self.P.ravel()])

    @staticmethod
    def unpack(vector) -> "ObjectMotionState":
        x = np.asarray(vector, dtype=float)
        sizes = {state_size(model): n for model, n in ERROR_STATE_SIZES.items()}
        if x.ndim != 1 or x.shape[0] not in sizes:
            raise ValueError(f"a packed object-motion state has {' or '.join(map(str, sizes))} entries, "
                             f"got {x.shape}")
        n = sizes[x.shape[0]]
        return ObjectMotionState(float(x[0]), x[1:4].copy(), x[4:13].reshape(3, 3).copy(), x[13:16].copy(),
                                 x[16:19].copy(), x[PACKED_HEAD:].reshape(n, n).copy(), x[19:22].copy())

    def pose_at(self, t: float) -> np.ndarray:
        """X_BO extrapolated to time t with the constant twist and acceleration (4 x 4)."""
        dt = float(t) - self.time
        X = np.eye(4)
        X[:3, :3] = so3_exp(self.w * dt) @ self.R
        X[:3, 3] = self.p + self.v * dt + 0.5 * self.a * dt * dt
        return X


def _check_model(state: ObjectMotionState, config: ObjectMotionFilterConfig) -> int:
    n = config.error_state_size
    if state.P.shape != (n, n):
        raise ValueError(f"the estimate's covariance is {state.P.shape}, the {config.motion_model} model's "
                         f"{(n, n)}")
    return n


def predict(state: ObjectMotionState, t: float, config: ObjectMotionFilterConfig) -> ObjectMotionState:
    """The estimate propagated to time t (t >= state.time) by the model: constant
    velocity, or constant acceleration (for the translation; the rotation at constant
    angular velocity in both)."""
    dt = float(t) - state.time
    if dt < -1e-12:
        raise ValueError(f"the filter cannot predict backwards ({state.time} -> {t})")
    dt = max(dt, 0.0)
    n = _check_model(state, config)
    F = np.eye(n)
    F[0:3, 6:9] = np.eye(3) * dt
    F[3:6, 9:12] = np.eye(3) * dt
    Q = np.zeros((n, n))
    for position, rate, q in ((slice(0, 3), slice(6, 9), config.acceleration_noise),
                              (slice(3, 6), slice(9, 12), config.angular_acceleration_noise)):
        Q[position, position] = np.eye(3) * q * dt**3 / 3.0
        Q[position, rate] = Q[rate, position] = np.eye(3) * q * dt**2 / 2.0
        Q[rate, rate] = np.eye(3) * q * dt
    p, v = state.p + state.v * dt, state.v.copy()
    if n == 15:
        # White jerk of density q_j on (p, v, a): the integrated-random-acceleration
        # model's covariance, in place of the white acceleration's.
        F[0:3, 12:15] = np.eye(3) * dt**2 / 2.0
        F[6:9, 12:15] = np.eye(3) * dt
        q = config.jerk_noise
        blocks = {(0, 0): dt**5 / 20.0, (0, 6): dt**4 / 8.0, (0, 12): dt**3 / 6.0,
                  (6, 6): dt**3 / 3.0, (6, 12): dt**2 / 2.0, (12, 12): dt}
        for (row, column), factor in blocks.items():
            Q[row:row + 3, column:column + 3] = Q[column:column + 3, row:row + 3] = np.eye(3) * q * factor
        p = p + 0.5 * state.a * dt * dt
        v = v + state.a * dt
    P = F @ state.P @ F.T + Q
    return ObjectMotionState(float(t), p, so3_exp(state.w * dt) @ state.R,
                             v, state.w.copy(), 0.5 * (P + P.T), state.a.copy())


def update_diode(state: ObjectMotionState, p_OL, p_BL, covariance_O, config: ObjectMotionFilterConfig
                 ) -> tuple[ObjectMotionState, bool, float, float]:
    """One diode's measurement at ``state.time`` (predict first): p_OL (3) seen in O with
    noise covariance ``covariance_O`` (3 x 3, in O), p_BL (3) where FK put it in B.
    Returns (state, accepted, squared Mahalanobis distance d^2, log-likelihood); a
    gated innovation leaves the state unchanged. The log-likelihood is that of the
    innovation, log N(residual; 0, S), with d^2 capped at the gate: an outlier counts
    as a gated diode, not as evidence of any size (the model probabilities of
    :mod:`optiguide.estimation_imm`)."""
    p_OL, p_BL = np.asarray(p_OL, dtype=float), np.asarray(p_BL, dtype=float)
    n = _check_model(state, config)
    lever = state.R @ p_OL  # the diode relative to O's origin, in B
    residual = p_BL - (lever + state.p)
    H = np.zeros((3, n))
    H[:, 0:3] = np.eye(3)
    H[:, 3:6] = -skew(lever)  # d(Exp(dtheta) R p)/d dtheta = -[R p]x
    noise = state.R @ np.asarray(covariance_O, dtype=float) @ state.R.T
    S = H @ state.P @ H.T + noise
    S_inverse = np.linalg.inv(S)
    distance2 = float(residual @ S_inverse @ residual)
    sign, log_determinant = np.linalg.slogdet(S)
    # (An S that is not positive definite, or NaN, gives -inf: no evidence for the model.)
    log_likelihood = (-0.5 * (min(distance2, config.gate) + log_determinant + 3.0 * math.log(2.0 * math.pi))
                      if sign > 0 and math.isfinite(log_determinant) and math.isfinite(distance2) else -math.inf)
    if not distance2 <= config.gate:
        return state, False, distance2, log_likelihood
    K = state.P @ H.T @ S_inverse
    dx = K @ residual
    # Joseph form: the covariance stays symmetric positive definite.
    A = np.eye(n) - K @ H
    P = A @ state.P @ A.T + K @ noise @ K.T
    a = state.a + dx[12:15] if n == 15 else state.a.copy()
    return ObjectMotionState(state.time, state.p + dx[0:3], so3_exp(dx[3:6]) @ state.R, state.v + dx[6:9],
                             state.w + dx[9:12], 0.5 * (P + P.T), a), True, distance2, log_likelihood


@dataclass(frozen=True)
class UpdateCounts:
    """What a batch of diode measurements did: accepted, rejected by the gate, not seen;
    and the sum of the seen diodes' innovation log-likelihoods (:func:`update_diode`;
    computed by the sequential updates, 0 where not)."""

    accepted: int
    gated: int
    invalid: int
    log_likelihood: float = 0.0


def update_measurements(state: ObjectMotionState, times, p_OL, p_BL, covariances_O,
                        config: ObjectMotionFilterConfig) -> tuple[ObjectMotionState, UpdateCounts]:
    """Sequential single-diode updates in time order: ``times`` (k,), ``p_OL`` and
    ``p_BL`` (k, 3), ``covariances_O`` (k, 3, 3). A row with a NaN (a diode not seen, or
    not placed) is skipped and counted invalid; a measurement older than the estimate is
    also counted invalid (the filter does not run backwards)."""
    times = np.asarray(times, dtype=float)
    p_OL, p_BL = np.asarray(p_OL, dtype=float), np.asarray(p_BL, dtype=float)
    accepted = gated = invalid = 0
    log_likelihood = 0.0
    for k in np.argsort(times, kind="stable"):
        if not (np.isfinite(times[k]) and np.all(np.isfinite(p_OL[k])) and np.all(np.isfinite(p_BL[k]))) \
                or times[k] < state.time - 1e-12:
            invalid += 1
            continue
        state = predict(state, times[k], config)
        state, ok, _, diode_log_likelihood = update_diode(state, p_OL[k], p_BL[k], covariances_O[k], config)
        accepted += ok
        gated += not ok
        log_likelihood += diode_log_likelihood
    return state, UpdateCounts(accepted, gated, invalid, log_likelihood)


def update_simultaneous(state: ObjectMotionState, t: float, p_OL, p_BL, covariances_O,
                        config: ObjectMotionFilterConfig) -> tuple[ObjectMotionState, UpdateCounts]:
    """The diodes of one colour sample, all seen at the same instant ``t``, as one
    update (the multi-colour camera, issue 14 item 5): the estimate predicted to t
    (:func:`predict`), each diode's innovation gated on its own (its 3 x 3 block of the
    innovation covariance, chi-square with 3 dof: one bad diode does not take the others
    with it), and the accepted ones stacked into one 3n-dimensional Kalman update with
    the Joseph-form covariance (the diodes' noises are independent: separate colour
    channels). ``p_OL``, ``p_BL`` (k, 3), ``covariances_O`` (k, 3, 3); a row with a NaN
    is counted invalid and skipped; a sample older than the estimate is not used (all
    counted invalid). One compiled call (it runs every millisecond); the same equations
    as :func:`predict` and :func:`update_diode`, stacked (tests/test_colour_camera.py
    checks it against them written out in numpy). :func:`update_simultaneous_packed`
    is the same on the packed state, in place."""
    if not math.isfinite(t) or t < state.time - 1e-12:
        return state, UpdateCounts(0, 0, len(np.asarray(p_OL)))
    x = state.pack()
    counts = UpdateCounts(*update_simultaneous_packed(x, t, p_OL, p_BL, covariances_O, config))
    return ObjectMotionState.unpack(x), counts


def update_simultaneous_packed(x: np.ndarray, t: float, p_OL, p_BL, covariances_O,
                               config: ObjectMotionFilterConfig) -> tuple[int, int, int]:
    """:func:`update_simultaneous` in place on a packed state ``x`` (:func:`state_size`
    of the config's model, contiguous float64, as :meth:`ObjectMotionState.pack`; the compiled kernel works on
    views of it: no unpacking, no copies, the same numbers). Returns the counts
    (accepted, gated, invalid); ``x`` is left as it was when the sample is not used:
    too old, or no diode in it usable (a dark sample, the diodes out of view). As
    :func:`update_measurements` skips such rows, the estimate's time then stays that of
    the last sample that had a diode, which is what tells the feed-forward target how
    stale the estimate is (``feedforward_target``'s ``max_extrapolation``; the constant-
    velocity prediction over the gap is the same as over its single milliseconds)."""
    p_OL = np.ascontiguousarray(p_OL, dtype=float)
    p_BL = np.ascontiguousarray(p_BL, dtype=float)
    time = float(x[0])
    if not math.isfinite(t) or t < time - 1e-12:
        return 0, 0, len(p_OL)
    if not np.any(np.isfinite(p_OL).all(axis=1) & np.isfinite(p_BL).all(axis=1)):
        return 0, 0, len(p_OL)
    if x.shape != (state_size(config.motion_model),):
        raise ValueError(f"a packed {config.motion_model} state has {state_size(config.motion_model)} entries, "
                         f"got {x.shape}")
    counts = np.zeros(3, dtype=np.int64)
    simultaneous_update(max(float(t) - time, 0.0), config.acceleration_noise,
                         config.angular_acceleration_noise, config.jerk_noise, config.gate, p_OL, p_BL,
                         np.ascontiguousarray(covariances_O, dtype=float), x, counts)
    x[0] = float(t)
    return int(counts[0]), int(counts[1]), int(counts[2])


# Cycles in a row whose every seen diode was gated out before the filter re-acquires.
# **Decision** (2026-12-16): 1. The four diodes of a cycle are seen in four different
# slots, so a cycle in which *every* seen diode disagrees with the prediction says the
# prediction is off (the constant-velocity model while the object brakes hard), not
# the measurements. With 2, on fast_short (default noise) the filter coasted through
# the cycle at 1.8 s, in which all four diodes were rejected while the slide braked at
# 0.8 m/s^2, ran 20-30 mm past the object at 400 mm/s, and the EE diverged (273 mm);
# with 1 (or the gate off) the same run is stable, loop-on max 97 mm (a scratch
# run, not kept: the gate at chi^2 21.1 with REACQUIRE 1 vs 2, and 1e9 with 2; the
# gate is 40.13 since, CHI2_3DOF_GATE).
REACQUIRE_AFTER_GATED_CYCLES = 1


def update_cycle(state: ObjectMotionState, times, p_OL, p_BL, covariances_O, config: ObjectMotionFilterConfig,
                 gated_cycles: int, simultaneous: bool = False,
                 reacquire_after: int = REACQUIRE_AFTER_GATED_CYCLES) -> tuple[ObjectMotionState, UpdateCounts, int]:
    """:func:`update_measurements` for one camera cycle, with re-acquisition: a gate
    only protects an estimate that is right. When ``REACQUIRE_AFTER_GATED_CYCLES``
    cycles in a row had every seen diode rejected (the estimate, not the measurements,
    is off: e.g. biased while the diodes were seen far off the cameras' axes during
    TG1's approach), the covariance is reset to its initial spread and the cycle is
    applied again from the state before it. Returns (state, counts, gated cycles in a
    row).

    ``simultaneous``: the frame is one colour sample, its diodes all seen at
    ``times[0]`` (:func:`update_simultaneous`); a "cycle" is then one sample, and
    re-acquisition follows ``REACQUIRE_AFTER_GATED_CYCLES`` samples in a row rejected
    entirely. With the estimate right the gate passes each diode with 1 - 1e-8, so a
    sample with all four diodes seen is rejected entirely with a chance of 1e-32, but
    one with a single diode seen with 1e-8 (a reset about every 1e5 s at 1 kHz while
    only one diode is in view; found in review with the former 1e-4, then every 10 s).

    ``reacquire_after``: how many frames in a row must be rejected entirely. A frame of
    one diode slot (``visual.feedforward.updates: slot``) passes ``NUM_DIODES``, so that
    a reset still takes a cycle's worth of rejected diodes (one alone is rejected with
    1e-8 when the estimate is right). Then a frame without a seen diode neither counts
    nor breaks the run: with a diode out of view, four rejected ones in a row across
    the gap reset (found in review: breaking the run there, a 30 mm step with diode 4
    hidden, the setup of tests/test_slot_updates.py, gated 20 diodes and took 0.74 s to
    within 1 mm, against 3 diodes and 0.12 s)."""
    def update(start):
        if simultaneous:
            return update_simultaneous(start, float(np.asarray(times, dtype=float)[0]), p_OL, p_BL,
                                       covariances_O, config)
        return update_measurements(start, times, p_OL, p_BL, covariances_O, config)

    updated, counts = update(state)
    if counts.accepted == 0 and counts.gated > 0:
        gated_cycles += 1
        if gated_cycles >= reacquire_after:
            reset = ObjectMotionState.initial(state.pose_at(state.time), state.time, config, velocity=state.v,
                                              acceleration=state.a)
            updated, counts = update(reset)
            gated_cycles = 0
    elif counts.accepted > 0 or reacquire_after == 1:
        gated_cycles = 0
    # (else: a frame of several per cycle in which no diode was seen leaves the count as
    # it is: with a diode out of view the others' rejections still add up to a reset.)
    return updated, counts, gated_cycles


def diode_point_covariances(camera_config, X_OE: np.ndarray, cycles: int = 100, seed: int = 2024) -> np.ndarray:
    """Covariance (4, 3, 3) [m^2] in O of each diode's triangulated position p_OL of one
    camera cycle (its slot's settled samples averaged), with the EE still at X_OE: a
    Monte Carlo over ``cycles`` cycles of the camera model's own noise. The filter's
    measurement noise (the PSD noise, through the optics and the stereo geometry: the
    depth along the cameras' mean axis is the noisiest direction). Zero noise gives a
    floor of (10 um)^2 so that the filter stays well posed.

    Colour camera (``camera_config.multiplexing.colour``): the covariance of one
    A/D sample's triangulated diodes, the PSD model's linear prediction
    (:func:`~optiguide.camera.colour_camera.predicted_sample_covariances`, which
    tests/test_colour_camera.py checks against the camera's own scatter), plus the
    same floor; ``cycles`` and ``seed`` are then not used."""
    from optiguide.camera.multiplexing import NUM_SLOTS
    from optiguide.camera.colour_camera import predicted_sample_covariances
    from optiguide.camera.cycle_processing import process_cycle
    from optiguide.camera.light_model import accumulate_samples
    from optiguide.camera.parameters import NUM_CAMERAS

    if camera_config.multiplexing.colour:
        return predicted_sample_covariances(camera_config, X_OE) + (1e-5) ** 2 * np.eye(3)

    per_cycle = camera_config.multiplexing.samples_per_cycle
    poses = np.repeat(np.asarray(X_OE, dtype=float)[None], per_cycle, axis=0)

    def points(cycle: int, noise: np.ndarray) -> np.ndarray:
        sums, counts, times = np.zeros((NUM_CAMERAS, NUM_SLOTS, 3)), np.zeros(NUM_SLOTS), np.zeros(NUM_SLOTS)
        accumulate_samples(cycle * per_cycle, poses, noise, camera_config, sums, counts, times)
        return process_cycle(sums / counts[None, :, None], camera_config).p_OL

    reference = points(1, np.zeros((per_cycle, NUM_CAMERAS, 3)))
    rng = np.random.default_rng(seed)
    errors = np.array([points(c, rng.standard_normal((per_cycle, NUM_CAMERAS, 3))) - reference
                       for c in range(1, cycles + 1)])
    covariances = np.array([np.cov(errors[:, i].T) for i in range(errors.shape[1])])
    floor = (1e-5) ** 2 * np.eye(3)
    return np.nan_to_num(covariances) + floor
