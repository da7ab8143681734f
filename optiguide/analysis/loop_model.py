"""The visual loop as a sampled-data system (SPEC §8; derivation in docs/loop_stability.md).

Per camera cycle n (period T = 100 ms, cycle end t_n), linearised about the set pose,
in the 6-vector pose coordinates of SPEC §2 (the robot's target moves by u in them):

* e(n): the error of the estimate's set pose, pose(X_BO,est(n) X_OE,desired) minus the
  true set pose pose(X_BO X_OE,desired) (the object at rest).
* The estimate update (step 6): e(n) = e(n-1) + L u(n), L = I for the ``set_pose`` rule,
  L = d pose(X(P_BO) X_OE,d) / d P_BO for the ``object_vector`` rule (its angle columns
  carry the ~16 cm lever from O's origin to the EE).
* The robot: the correction C(n) = C(n-1) + u(n) is a step of u(n) at the correction
  tick; TG2, the IK, the ramps and the joints turn it into the EE motion
  E(t) = sum_j H(t - t_j) u(j), H (6 x 6) the EE's response to a unit correction step
  issued at cycle end t_j (:func:`robot_step_response`, identified on the diagram's own
  blocks).
* The measurement (steps 1-4): Delta P_o(n) = P_e(n) - P_e*(n) = m(n) - e(n-1), where
  m(n) = E(t_n) - sum_i G_i Ebar_i(n) is what the robot's own motion within the cycle
  leaves in it: P_e = FK at t_n, while the camera's pose is a fit to four diodes, diode
  i seen at the mean of its slot's settled samples (Ebar_i), G_i (6 x 6) the fit's
  sensitivity to diode i alone (sum_i G_i = I). So m(n) = sum_{m>=1} B_m u(n-m) with
  ``B_m = H(mT) - sum_i G_i mean_{s in slot i} H((m-1)T + t_s)``.
  With ``timing: per_diode`` each diode is compared with the EE pose at its own
  samples and the pose referred to t_n: m(n) = 0, B = 0.
* The control law (step 5, deadband 0): u(n) = k Delta P_o(n). With the deadband, its
  describing function per component (N_j of the amplitude A_j that component sees):
  u(n) = k diag(N) Delta P_o(n); a component with N_j = 0 (its amplitude inside its
  band) is open and drops out of the loop.

Characteristic equation: det[(1 - z^-1)(I - k B(z)) + k z^-1 L] = 0 with
B(z) = sum_m B_m z^-m. The scalar case B(z) = beta z^-1, L = 1 gives
z^2 - (1 - k + k beta) z + k beta = 0: k_crit = 1/beta (for beta > 1/4; below it the
root z = -1 comes first, at k = 2 / (1 - 2 beta)), oscillating at
the margin with period 2 pi / arccos((1 - k + k beta) / 2). For ``per_diode`` and
``set_pose``: z = 1 - k, k_crit = 2, independent of the robot.

The ramps are nonlinear (trapezoidal profiles limited by Vel% and Acc%), so H depends on
the step's size: it is identified for a stated step (by default the small-signal one,
DEFAULT_STEP_POSITION) and the model holds for oscillations of that size
(:func:`optiguide.analysis.gain_search.model_critical_gain` computes it over several).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from optiguide.cell import scenario_cell
from optiguide.control_law import update_object_estimate
from optiguide.kinematics import AMTEC_R7, forward_kinematics, pose_difference, pose_from_vector, pose_vector

# The steps the robot's response is identified with by default, per translation axis [m]
# and per angle [rad]: the small-signal linearisation, the smallest step the IK follows
# to 10 % (its convergence tolerance is 10 um; below, the joint-limit cost's ~1 um pose
# bias and the IK's stop rule distort the response). docs/loop_stability.md §3 shows
# k_crit for other step sizes: the ramps' acceleration limits make it size-dependent.
DEFAULT_STEP_POSITION = 1.0e-4
DEFAULT_STEP_ANGLE = math.radians(0.05)
# How long the robot's response is followed [s] (it has settled well before at 25 %).
RESPONSE_DURATION = 0.8


@dataclass(frozen=True)
class LoopModel:
    """The linear model of one scenario's loop: its cycle coefficients B (M, 6, 6), the
    estimate update's Jacobian L (6, 6), and what follows from them."""

    timing: str
    estimate_update: str
    B: np.ndarray
    L: np.ndarray
    cycle_period: float

    def transition_matrix(self, gain: float, channel_gain=None) -> np.ndarray:
        """The loop's state transition for gain k: state (e(n-1), u(n-1) .. u(n-M)).

        ``channel_gain`` (6,), optional: u(n) = k diag(channel_gain) Delta P_o(n), each
        component of Delta P_o passed with its own gain in [0, 1] (the deadband's
        describing function per component, :func:`deadband_describing_function`). A
        component with gain 0 is open: its u is 0 for ever, its e never moves and enters
        no other row of Delta P_o (= m - e(n-1), row by row), so it is left out of the
        state (keeping it would add its frozen integrator's pole z = 1, the error resting
        inside the band, not an oscillation). The state is then (e_S, u_S, ...) over the
        passed components S only."""
        if channel_gain is None:
            passed = np.arange(6)
            D = np.eye(6)
        else:
            channel_gain = np.asarray(channel_gain, dtype=float)
            if channel_gain.shape != (6,) or np.any(channel_gain < 0.0) or np.any(channel_gain > 1.0):
                raise ValueError(f"channel_gain must be 6 values in [0, 1], got {channel_gain}")
            passed = np.flatnonzero(channel_gain > 0.0)
            D = np.diag(channel_gain[passed])
        n = len(passed)
        M = len(self.B)
        size = n * (M + 1)
        A = np.zeros((size, size))
        if n == 0:
            return A
        B = self.B[:, passed][:, :, passed] if M else self.B
        L = self.L[np.ix_(passed, passed)]
        # u(n) = k D (sum_m B_m u(n-m) - e(n-1))
        row_u = np.zeros((n, size))
        row_u[:, :n] = -gain * D
        for m in range(M):
            row_u[:, n * (m + 1):n * (m + 2)] = gain * D @ B[m]
        # e(n) = e(n-1) + L u(n)
        A[:n] = np.eye(n, size) + L @ row_u
        if M > 0:
            A[n:2 * n] = row_u
            for m in range(1, M):
                A[n * (m + 1):n * (m + 2), n * m:n * (m + 1)] = np.eye(n)
        return A

    def poles(self, gain: float, channel_gain=None) -> np.ndarray:
        return np.linalg.eigvals(self.transition_matrix(gain, channel_gain))

    def spectral_radius(self, gain: float, channel_gain=None) -> float:
        poles = self.poles(gain, channel_gain)
        return float(np.max(np.abs(poles))) if poles.size else 0.0

    def dominant_pole(self, gain: float, channel_gain=None) -> complex:
        poles = self.poles(gain, channel_gain)
        return complex(poles[np.argmax(np.abs(poles))])

    def critical_gain(self, k_max: float = 5.0, tolerance: float = 1e-4, radius: float = 1.0,
                      channel_gain=None) -> float:
        """The smallest k > 0 at which a pole reaches |z| = ``radius`` (inf if none up to
        k_max; 0.0 if no k up to k_max brings every pole inside it: the loop is unstable,
        or undamped at that radius, at every gain): scanned, then bisected. radius = 1 is the margin; the stability verdict
        calls a loop undamped from RHO_UNSTABLE = 0.97 on, so ``radius=0.97`` is where a
        k sweep judged by the verdict should find its boundary. ``channel_gain``: as in
        :meth:`transition_matrix` (all components open: inf)."""
        if channel_gain is not None and not np.any(np.asarray(channel_gain, dtype=float) > 0.0):
            return math.inf
        # A scan in steps of k_max / 100 (0.05), then the bisection: on the models of
        # docs/loop_stability.md (5 step sizes x 3 speeds x channel gains, both radii, and
        # per_diode) the same crossings to 7e-5 as a 500-step scan, at a fifth of the
        # eigenvalue calls (the sweep map's line had spent ~6 s in them).
        gains = np.linspace(0.0, k_max, 101)[1:]
        radii = np.array([self.spectral_radius(k, channel_gain) for k in gains])
        # As k -> 0 the integrator's pole tends to 1, so a radius below 1 is also passed
        # at tiny gains: the boundary is the first crossing after the radius first drops
        # below it (found in review: "after the best-damped gain" skipped an earlier
        # crossing where the radius dips twice).
        inside = np.flatnonzero(radii < radius)
        if len(inside) == 0:
            return 0.0
        first = int(inside[0])
        unstable = first + np.flatnonzero(radii[first:] >= radius)
        if len(unstable) == 0:
            return math.inf
        high = gains[unstable[0]]
        low = gains[unstable[0] - 1]
        while high - low > tolerance:
            middle = 0.5 * (low + high)
            if self.spectral_radius(middle, channel_gain) >= radius:
                high = middle
            else:
                low = middle
        return 0.5 * (low + high)

    def period_cycles(self, gain: float) -> float:
        """The dominant pole's oscillation period in camera cycles (inf: not oscillating)."""
        angle = abs(np.angle(self.dominant_pole(gain)))
        return math.inf if angle < 1e-9 else 2.0 * math.pi / angle


def deadband_describing_function(deadband: float, amplitude: float) -> float:
    """N(A): the first-harmonic gain of the seed's deadband (:func:`optiguide.control_law.deadband`,
    a *gate* on each component: |x| < s gives 0, |x| >= s passes x whole, nothing is
    subtracted) for x = A sin(theta). With sin(theta_0) = s / A (A > s) the gate passes
    theta_0 < theta < pi - theta_0 (and the mirror half), so
    b_1 = (4 A / pi) int_{theta_0}^{pi/2} sin^2 = A [1 - (2/pi)(theta_0 - sin theta_0 cos theta_0)],
    a_1 = 0 (odd, memoryless): N = 1 - (2/pi)(theta_0 - sin theta_0 cos theta_0).
    (A dead zone that subtracts s would have + sin theta_0 cos theta_0.) N = 1 without a
    deadband, 0 for A <= s, rising steeply: 0.51 at A = 1.1 s, 0.85 at 1.5 s, 0.94 at 2 s."""
    if deadband <= 0.0:
        return 1.0
    # At the band N has an infinite slope: an amplitude equal to the band to 1e-9 counts
    # as inside it (found in review: a deadband of 1.5 deg parsed one
    # unit in the last place below the 1.5 deg amplitude gave N = 2e-8 and a line at 0).
    if amplitude <= deadband * (1.0 + 1e-9):
        return 0.0
    theta = math.asin(deadband / amplitude)
    return 1.0 - (2.0 / math.pi) * (theta - math.sin(theta) * math.cos(theta))


def critical_gain_with_deadband(k_crit: float, deadband: float, amplitude: float) -> float:
    """The boundary in k for a deadband ``deadband`` on signals of ``amplitude`` (same
    units), when every component of Delta P_o sees the same describing function N(A)
    (:func:`deadband_describing_function`): it scales the loop gain, so oscillations of
    amplitude A grow only where k N(A) > k_crit. N <= 1: a deadband never lowers the
    boundary; below A = s nothing passes (inf). With different N per component (the
    position and the angle deadband) use ``LoopModel.critical_gain(channel_gain=...)``."""
    gain = deadband_describing_function(deadband, amplitude)
    if gain <= 0.0:
        return math.inf
    return k_crit / gain


def measurement_sensitivities(camera_config, X_BO: np.ndarray, X_OE: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """G (4, 6, 6): how the camera's pose (as P_e* = pose(X_BO X_OE,est)) moves when only
    diode i sees the EE displaced by a pose-vector step (noise-free; the triangulation is
    then exact and only the pose fit matters). Central differences."""
    from optiguide.camera.pose_estimation import pose_linear, pose_svd

    p_EL = camera_config.p_EL
    P = pose_vector(X_BO @ X_OE)
    X_OB = np.linalg.inv(X_BO)

    def fitted(displaced_diode: int, delta: np.ndarray) -> np.ndarray:
        p_OL = np.empty((len(p_EL), 3))
        for j, p_E in enumerate(p_EL):
            X_BE = pose_from_vector(P + (delta if j == displaced_diode else 0.0))
            p_OL[j] = (X_OB @ X_BE @ np.r_[p_E, 1.0])[:3]
        X_fit = pose_linear(p_EL, p_OL) if camera_config.estimator == "linear" else pose_svd(p_EL, p_OL)
        return pose_vector(X_BO @ X_fit)

    G = np.zeros((len(p_EL), 6, 6))
    for i in range(len(p_EL)):
        for j in range(6):
            delta = np.zeros(6)
            delta[j] = step
            G[i, :, j] = pose_difference(fitted(i, delta), fitted(i, -delta)) / (2 * step)
    return G


def estimate_update_jacobian(P_BO: np.ndarray, X_OE_desired: np.ndarray, rule: str, step: float = 1e-6) -> np.ndarray:
    """L (6, 6): how the estimate's set pose moves per correction step u under ``rule``."""
    def set_pose(P):
        return pose_vector(pose_from_vector(P) @ X_OE_desired)

    L = np.zeros((6, 6))
    for j in range(6):
        u = np.zeros(6)
        u[j] = step
        plus = set_pose(update_object_estimate(P_BO, u, X_OE_desired, rule))
        minus = set_pose(update_object_estimate(P_BO, -u, X_OE_desired, rule))
        L[:, j] = pose_difference(plus, minus) / (2 * step)
    return L


def robot_step_response(scenario, amplitudes=None, duration: float = RESPONSE_DURATION):
    """(tau, H) of :func:`robot_step_responses` for one set of step sizes ``amplitudes``
    (6,) [m, rad] (default: DEFAULT_STEP_POSITION / DEFAULT_STEP_ANGLE)."""
    if amplitudes is None:
        amplitudes = np.r_[np.full(3, DEFAULT_STEP_POSITION), np.full(3, DEFAULT_STEP_ANGLE)]
    return robot_step_responses(scenario, [amplitudes], duration)[0]


@dataclass(frozen=True)
class RobotChain:
    """The diagram's own robot chain (TG2 -> pose sum -> IK -> the station's ramps and
    joints), the object at rest at C and the EE at its set pose there: what the robot's
    responses are identified on (:func:`robot_step_responses`, and the sinusoidal drive of
    :mod:`optiguide.analysis.describing_function`)."""

    scenario: object
    rest: object  # the scenario with the slide held at C
    multiplexing: object
    P_set: np.ndarray
    q_rest: np.ndarray

    def run(self, target, duration: float):
        """Drives TG2's ``correction_target`` from the system ``target`` (one vector output
        port of 6) for ``duration`` [s] from t = 0. Returns the EE's true pose (n, 6) at
        the camera's A/D instants (every 1 ms) and those instants (n,)."""
        from pydrake.systems.analysis import Simulator
        from pydrake.systems.framework import DiagramBuilder
        from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

        from optiguide.control_diagram import make_inverse_kinematics_system
        from optiguide.station import build_station
        from optiguide.systems.control import TrajectoryGenerator2, pose_sum

        scenario = self.scenario
        builder = DiagramBuilder()
        station = build_station(self.rest, slide_start_time=1e9, multiplexing=self.multiplexing)
        cell_system = builder.AddSystem(station.diagram)
        target = builder.AddSystem(target)
        # TG2's move lasts one camera cycle.
        tg2 = builder.AddSystem(TrajectoryGenerator2(self.multiplexing.cycle_duration, scenario.controller.period))
        total = builder.AddSystem(pose_sum())
        set_pose = builder.AddSystem(ConstantVectorSource(self.P_set))
        ik_system = builder.AddSystem(make_inverse_kinematics_system(scenario, self.q_rest))
        builder.Connect(target.get_output_port(), tg2.GetInputPort("correction_target"))
        builder.Connect(set_pose.get_output_port(), total.GetInputPort("pose_desired"))
        builder.Connect(tg2.GetOutputPort("correction"), total.GetInputPort("correction"))
        builder.Connect(total.GetOutputPort("pose_commanded"), ik_system.GetInputPort("pose_commanded"))
        builder.Connect(ik_system.GetOutputPort("position_commanded"),
                        cell_system.GetInputPort("robot.position_commanded"))
        # At the camera's A/D instants (what the camera's slots average over).
        logger = LogVectorOutput(cell_system.GetOutputPort("robot.position_measured"), builder,
                                 self.multiplexing.sample_period)
        diagram = builder.Build()
        simulator = Simulator(diagram)
        context = simulator.get_mutable_context()
        station.initialize(context, self.q_rest)
        ik_system.set_initial_position(ik_system.GetMyMutableContextFromRoot(context), self.q_rest)
        simulator.AdvanceTo(duration)
        log = logger.FindLog(context)
        return np.array([pose_vector(forward_kinematics(q, AMTEC_R7)) for q in log.data().T]), log.sample_times()


def robot_chain(scenario) -> RobotChain:
    """The :class:`RobotChain` of ``scenario``: its set pose at C and the joints the IK
    reaches it with (raises ValueError when it is unreachable)."""
    from optiguide.control_diagram import make_camera_config, make_inverse_kinematics

    # The robot rests at the set pose with the object at C (where the loop starts).
    rest = dataclasses.replace(scenario, slide=dataclasses.replace(
        scenario.slide, position_b=scenario.slide.position_c, position_a=scenario.slide.position_c))
    cell = scenario_cell(scenario)
    multiplexing = make_camera_config(scenario, cell).multiplexing
    P_set = pose_vector(cell.X_BO(scenario.slide.position_c) @ cell.X_OE_desired)
    ik = make_inverse_kinematics(scenario, max_iterations=500, per_cycle_limits=False)
    start = ik.solve(P_set, scenario.q_start)
    if not start.converged:
        raise ValueError("the set pose at C is unreachable: no robot response to identify")
    return RobotChain(scenario, rest, multiplexing, P_set, start.q)


def robot_step_responses(scenario, amplitude_sets, duration: float = RESPONSE_DURATION) -> list:
    """H: the EE's response to a unit correction step, identified on the diagram's own
    robot chain (:class:`RobotChain`), the object at rest and the EE at the set pose of
    the object at C.

    The step C = a e_j enters TG2 as the correction would at a cycle end t_c (TG2's first
    tick after it starts the quintic at t_c). Returns a list of (tau, H), one per entry
    of ``amplitude_sets`` (each (6,): the step along each component [m, rad]): tau (n,)
    [s] after t_c at the 1 ms A/D instants, H (n, 6, 6) with column j the EE pose change
    (true arm, 6-vector) per unit step along j, minus the run without a step (the IK's
    own null-space drift is not a response to the correction). That run does not depend
    on the step and is made once for all the entries.
    """
    from pydrake.systems.primitives import ConstantVectorSource

    amplitude_sets = [np.asarray(amplitudes, dtype=float) for amplitudes in amplitude_sets]
    for amplitudes in amplitude_sets:
        if amplitudes.shape != (6,) or not np.all(np.isfinite(amplitudes)) or np.any(amplitudes == 0.0):
            raise ValueError(f"a step's sizes must be 6 finite, non-zero values, not {amplitudes!r}")
    period = scenario.controller.period
    chain = robot_chain(scenario)

    def run(step: np.ndarray):
        return chain.run(ConstantVectorSource(step), duration)

    baseline, times = run(np.zeros(6))
    # TG2's first tick (t = 0 here) starts the quintic at t - period: the correction's
    # cycle end lies at t_c = -period; the sample at time t is at tau = t + period.
    tau = times + period
    responses = []
    for amplitudes in amplitude_sets:
        H = np.zeros((len(times), 6, 6))
        for j in range(6):
            step = np.zeros(6)
            step[j] = amplitudes[j]
            moved, _ = run(step)
            H[:, :, j] = np.array([pose_difference(a, b) for a, b in zip(moved, baseline)]) / amplitudes[j]
        responses.append((tau, H))
    return responses


def response_at(tau: np.ndarray, H: np.ndarray, t: float) -> np.ndarray:
    """H at time t after the step's cycle end (zero before the response starts, the last
    sample's value after the record ends)."""
    if t < tau[0] - 1e-9:
        return np.zeros((6, 6))
    index = int(round((t - tau[0]) / (tau[1] - tau[0])))
    return H[min(index, len(H) - 1)]


def seen_by_camera(value_at, G, multiplexing, cycle_start: float) -> np.ndarray:
    """sum_i G_i mean_{s in slot i} value_at(cycle_start + t_s): what the seed timing's
    pose fit sees of a quantity (the EE's pose, or its response H) that ``value_at`` gives
    at each instant, diode i at its slot's settled sample instants t_s."""
    dt = multiplexing.sample_period
    seen = 0.0
    for i in range(len(G)):
        mean = np.mean([value_at(cycle_start + s * dt) for s in multiplexing.settled_slot_samples(i)], axis=0)
        seen = seen + G[i] @ mean
    return seen


def cycle_coefficients(tau, H, G, camera_config, cycles: int | None = None) -> np.ndarray:
    """B_m (M, 6, 6) of the seed timing: B_m = H(mT) - sum_i G_i mean_{s in slot i}
    H((m-1)T + t_s), t_s the settled sample instants of diode i's slot."""
    schedule = camera_config.multiplexing
    T = schedule.cycle_duration
    if cycles is None:
        cycles = int(math.ceil((tau[-1] + 1e-9) / T))
    B = np.zeros((cycles, 6, 6))
    for m in range(1, cycles + 1):
        seen = seen_by_camera(lambda t: response_at(tau, H, t), G, schedule, (m - 1) * T)
        B[m - 1] = response_at(tau, H, m * T) - seen
    return B


def loop_model(scenario, response=None) -> LoopModel:
    """The linear model of ``scenario``'s loop (its timing, estimator, estimate update and
    robot). ``response`` = (tau, H) reuses an identified robot response."""
    from optiguide.control_diagram import make_camera_config

    if scenario.visual.controller != "seed" or scenario.camera.multiplexing != "time":
        raise ValueError(f"the loop model is the seed's controller on the time-multiplexed camera; this "
                         f"scenario has visual.controller {scenario.visual.controller!r}, camera.multiplexing "
                         f"{scenario.camera.multiplexing!r}")
    cell = scenario_cell(scenario)
    camera_config = make_camera_config(scenario, cell)
    X_BO = cell.X_BO(scenario.slide.position_c)
    L = estimate_update_jacobian(pose_vector(X_BO), cell.X_OE_desired, scenario.visual.estimate_update)
    if scenario.visual.timing == "per_diode":
        B = np.zeros((0, 6, 6))  # the robot's motion drops out of Delta P_o
    else:
        tau, H = robot_step_response(scenario) if response is None else response
        G = measurement_sensitivities(camera_config, X_BO, cell.X_OE_desired)
        B = cycle_coefficients(tau, H, G, camera_config)
    return LoopModel(scenario.visual.timing, scenario.visual.estimate_update, B, L,
                     camera_config.multiplexing.cycle_duration)


def superposed_response(times: np.ndarray, correction: np.ndarray, tau: np.ndarray, H: np.ndarray,
                        period: float) -> np.ndarray:
    """What the linear model says the EE did: E(t) = sum_j H(t - t_j) u_j (n, 6), for the
    correction target ``correction`` (n, 6) logged at ``times`` (n,) every control period,
    u_j its jumps and t_j = (the first sample showing jump j) - period, the cycle end TG2
    starts from (as in :func:`robot_step_response`). Relative to the EE before the
    first jump. Comparing it with the EE's actual motion tests the model's one
    assumption about the robot: that its response to the loop's own sequence of
    corrections is the sum of its step responses."""
    times = np.asarray(times, dtype=float)
    correction = np.asarray(correction, dtype=float)
    predicted = np.zeros_like(correction)
    jumps = np.flatnonzero(np.any(np.diff(correction, axis=0) != 0.0, axis=1)) + 1
    for i in jumps:
        u = correction[i] - correction[i - 1]
        t_j = times[i] - period
        for k in range(i, len(times)):
            predicted[k] += response_at(tau, H, times[k] - t_j) @ u
    return predicted
