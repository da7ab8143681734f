"""What the arm allows a follower that starts late: a lower bound on the EE's lag behind an
object that starts from rest along the slide (issue 14, docs/tracking.md "What the arm
allows a follower that starts late"). Used by scripts/tracking_bound.py.

**The elbow fixes it.** The amtec r7 has a spherical shoulder and a spherical wrist
(Table 5.1: every a_i = 0, d2 = d4 = d6 = 0): the shoulder centre S = (0, 0, d1) does not
move, the wrist centre W lies d7 behind the EE along the EE's z axis, and the elbow's
joint angle (theta_4 = q4) alone sets their distance,

    |W - S|^2 = d3^2 + d5^2 + 2 d3 d5 cos q4.

With the EE at the set orientation, W is the EE's position shifted by a constant, so q4
is a function of the slide position s alone, q4 = f(s), the same in every posture of the
arm's self-motion. The other six joints can trade their rates among themselves through
the self-motion; joint 4 cannot. Its module's limits therefore bound how fast the EE can
follow the slide, whatever the IK does with the redundancy:

    |f'(s) s'| <= V4,        |f'(s) s'' + f''(s) s'^2| <= A4,

so s'' <= (A4 - sign(f') f'' s'^2) / |f'| and s' <= V4 / |f'| while s increases
(:func:`elbow_capability`). **The whole arm** with the IK's own resolution of the
redundancy: the same for every joint, q'(s) and q''(s) from the IK's rate field
(:func:`optiguide.tracking_limits.acceleration_interval`; :func:`arm_capability`). That
bound holds for that resolution only; the elbow's for every one.

**The fastest start.** Integrating s'' at that limit from rest (capped by the speed
limit) gives, in the phase plane (s, s'), the highest speed any feasible motion from the
same start can have at each s: a feasible profile that met it from below would have to
cross it with a larger slope ds'/ds = s''/s', which the limit forbids (the argument of
time-optimal path parametrisation). So the fastest start reaches every s first, and is
ahead, at every time, of every motion the arm can make from rest at the same instant.

**The lag.** An object that starts from rest at t = 0, accelerates at a to v and then
holds v, followed by an arm that starts moving d later: the object's lead over the
fastest start is a lower bound, at every t, on the lag of any follower whose EE leaves
rest at d (the EE on the path at the set orientation). With A = A4 / |f'| and
V = V4 / |f'| constant, a >= A and v <= V the bound peaks when the fastest start reaches
v, d + v / A after the object's start, at

    v d + v^2 / 2 (1 / A - 1 / a)            (:func:`lag_peak_constant_limits`)

inside the object's constant-speed stretch: the lag the arm takes in at the start cannot
be regained until it can move faster than the object. Read the other way, a measured lag
is the delay after which a time-optimal follower would have had to start to lag that
much (:meth:`MoveBound.equivalent_delay`).

What the bound leaves out, so that it stays a bound: the other joints (elbow bound: they
can only make the arm slower), the controller's own delays (they are in d), the modules'
ramps. What it assumes: the EE on the path at the set orientation. A follower that tilts
the EE by eps moves W by up to d7 sin(eps) against the EE (3.5 mm per degree at
d7 = 200 mm); a lag bound for such a follower is the one here less that much. Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from optiguide.kinematics import AMTEC_R7, DHParameters

ELBOW = 3  # joint 4, zero-based


def _check_spherical(params: DHParameters) -> None:
    d, a, alpha = np.asarray(params.d), np.asarray(params.a), np.asarray(params.alpha)
    if np.any(a != 0.0) or np.any(d[[1, 3, 5]] != 0.0) or not np.allclose(np.abs(alpha[:6]), np.pi / 2):
        raise ValueError("tracking_bound: the elbow bound needs a spherical shoulder and wrist "
                         f"(all a_i = 0, d2 = d4 = d6 = 0, |alpha_1..6| = 90 deg); got a = {params.a}, "
                         f"d = {params.d}, alpha = {params.alpha}")
    if params.theta_offset[ELBOW] != 0.0:
        raise ValueError("tracking_bound: the elbow bound takes theta_4 = +-q4 (no offset)")


def _elbow_cosine(shoulder_to_wrist_squared, params: DHParameters):
    """cos q4 from |W - S|^2 = d3^2 + d5^2 + 2 d3 d5 cos q4."""
    d3, d5 = params.d[2], params.d[4]
    return (shoulder_to_wrist_squared - d3**2 - d5**2) / (2.0 * d3 * d5)


def _wrist_centre(X_BE: np.ndarray, params: DHParameters) -> np.ndarray:
    """The wrist centre W: d7 behind the EE along the EE's z axis [m, base frame]."""
    X_BE = np.asarray(X_BE, dtype=float)
    return X_BE[:3, 3] - params.d[6] * X_BE[:3, 2]


def elbow_angle(X_BE: np.ndarray, params: DHParameters = AMTEC_R7, sign: float = 1.0) -> float:
    """q4 [rad] of every posture that puts the EE at ``X_BE`` (4x4, base frame): the
    elbow angle the shoulder-to-wrist distance fixes. ``sign``: the posture family's
    sign of q4 (the arm cannot pass q4 = 0, the stretched elbow, while tracking)."""
    _check_spherical(params)
    shoulder = np.array([0.0, 0.0, params.d[0]])
    c = float(_elbow_cosine(np.sum((_wrist_centre(X_BE, params) - shoulder) ** 2), params))
    if not -1.0 <= c <= 1.0:
        raise ValueError(f"tracking_bound: the wrist centre is out of the arm's reach (cos q4 = {c:.4f})")
    return float(np.sign(sign) * np.arccos(c))


@dataclass(frozen=True)
class ElbowAlongSlide:
    """q4 = f(s) along a straight slide, the EE translating with the object at the set
    orientation: the wrist centre at ``wrist_at_zero`` + s ``direction``."""

    wrist_at_zero: np.ndarray  # W at s = 0, base frame [m]
    direction: np.ndarray  # the slide's unit direction, base frame
    sign: float  # the sign of q4 along the path (|q4| = |theta_4| = arccos of the distance's cosine)
    params: DHParameters = AMTEC_R7

    def __post_init__(self):
        _check_spherical(self.params)
        object.__setattr__(self, "wrist_at_zero", np.asarray(self.wrist_at_zero, dtype=float))
        object.__setattr__(self, "direction", np.asarray(self.direction, dtype=float))
        if self.direction.shape != (3,) or not np.isclose(np.linalg.norm(self.direction), 1.0):
            raise ValueError(f"tracking_bound: direction must be a unit 3-vector, got {self.direction}")
        if self.sign not in (1.0, -1.0):
            raise ValueError(f"tracking_bound: sign must be +1 or -1, got {self.sign}")

    def derivatives(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(f, f', f'') at slide positions ``s`` [m]: rad, rad/m, rad/m^2."""
        p = self.params
        s = np.asarray(s, dtype=float)
        relative = self.wrist_at_zero[None, :] - np.array([0.0, 0.0, p.d[0]])[None, :] + s.reshape(-1, 1) * self.direction
        r2 = np.sum(relative**2, axis=1)
        dr2 = 2.0 * relative @ self.direction
        scale = 2.0 * p.d[2] * p.d[4]
        c = _elbow_cosine(r2, p)
        dc, ddc = dr2 / scale, 2.0 / scale  # |direction| = 1: d^2 r^2 / ds^2 = 2
        root = np.sqrt(1.0 - c**2)
        sign = self.sign
        f = sign * np.arccos(c)
        df = -sign * dc / root
        ddf = -sign * (ddc / root + c * dc**2 / root**3)
        return f.reshape(s.shape), df.reshape(s.shape), ddf.reshape(s.shape)

    def acceleration_limit(self, s, speed, max_acceleration: float, direction: float = 1.0) -> np.ndarray:
        """The highest acceleration [m/s^2] along ``direction`` (+1: towards +s, -1:
        towards -s) at slide position s, moving that way at ``speed`` >= 0 [m/s], that
        keeps |q4''| <= ``max_acceleration``: with w = direction s, dq4/dw = direction f'
        and d^2q4/dw^2 = f'', so w'' <= (A4 - sign(direction f') f'' w'^2) / |f'|."""
        _, df, ddf = self.derivatives(s)
        return (max_acceleration - np.sign(direction * df) * ddf * np.asarray(speed, dtype=float) ** 2) / np.abs(df)

    def speed_limit(self, s, max_velocity: float) -> np.ndarray:
        """The highest s' [m/s] at slide position s that keeps |q4'| <= ``max_velocity``."""
        _, df, _ = self.derivatives(s)
        return max_velocity / np.abs(df)


def elbow_along_slide(scenario) -> ElbowAlongSlide:
    """f(s) for a scenario's cell: the true arm (Table 5.1's parameters, what the plant
    has), the EE at the set pose relative to the object, the object along the slide."""
    from optiguide.cell import scenario_cell

    cell = scenario_cell(scenario)
    wrist = _wrist_centre(cell.X_BO(0.0) @ cell.X_OE_desired, AMTEC_R7)
    direction = cell.X_BO(0.0)[:3, 0]
    sign = float(np.sign(scenario.q_start[ELBOW]))
    if sign == 0.0:
        raise ValueError("tracking_bound: the start posture has the elbow stretched (q4 = 0)")
    return ElbowAlongSlide(wrist, direction / np.linalg.norm(direction), sign)


def elbow_capability(elbow: ElbowAlongSlide, velocity_percent: float, acceleration_percent: float,
                     direction: float):
    """(acceleration_limit, speed_limit) of :func:`fastest_start` from joint 4's limits
    alone at Vel% / Acc%: a bound that holds for every resolution of the redundancy."""
    V4, A4 = joint_limits(velocity_percent, acceleration_percent)
    return (lambda s, u: float(elbow.acceleration_limit(s, u, A4, direction)),
            lambda s: float(elbow.speed_limit(s, V4)))


def arm_capability(limits, direction: float):
    """(acceleration_limit, speed_limit) of :func:`fastest_start` from every joint, the
    redundancy resolved for that direction of motion as ``limits`` (a
    :class:`~optiguide.tracking_limits.SpeedLimit` from ``kinematic_speed_limit``) was
    read, at its postures: the bound of that resolution and those postures only."""
    from optiguide.tracking_limits import acceleration_interval, speed_limit_moving

    if direction not in (1.0, -1.0, 1, -1):
        raise ValueError(f"arm_capability: direction must be +1 or -1, got {direction}")

    def acceleration_limit(s, u):
        lowest, highest = acceleration_interval(limits, s, direction * u, direction)
        return highest if direction > 0 else -lowest

    return acceleration_limit, lambda s: speed_limit_moving(limits, s, direction)


@dataclass(frozen=True)
class FastestStart:
    """The fastest motion the arm can make along the slide from rest (the EE at the set
    orientation): time from leaving rest [s], distance travelled along the motion's
    direction [m] and speed [m/s]."""

    time: np.ndarray
    distance: np.ndarray
    speed: np.ndarray

    def distance_at(self, t) -> np.ndarray:
        """Distance travelled ``t`` after leaving rest (0 before it)."""
        return np.interp(np.asarray(t, dtype=float), self.time, self.distance, left=0.0)


def fastest_start(acceleration_limit, speed_limit, start: float, direction: float, duration: float,
                  dt: float = 1e-4, end: float | None = None) -> FastestStart:
    """Integrate the largest acceleration from rest at slide position ``start`` [m]
    along ``direction`` (+1 or -1) for ``duration`` [s]: ``acceleration_limit(s, u)``
    the largest acceleration along the direction at slide position s moving that way at
    speed u >= 0, ``speed_limit(s)`` the largest speed (:func:`elbow_capability`,
    :func:`arm_capability`). At the speed limit the motion stays on it (it may only
    fall); where no acceleration is left (a limit <= 0 while moving) the speed is held,
    which can only overstate the arm. Past ``end`` (the move's end: the limits need not
    exist beyond it) the speed is held too; the object, which stops at ``end``, is never
    there while it cruises, so that cannot lower the bound. Trapezoidal steps of
    ``dt``."""
    if direction not in (1.0, -1.0, 1, -1):
        raise ValueError(f"fastest_start: direction must be +1 or -1, got {direction}")
    if not (duration > 0.0 and dt > 0.0):
        raise ValueError("fastest_start: duration and dt must be > 0")
    steps = int(np.ceil(duration / dt))
    time = np.arange(steps + 1) * dt
    distance, speed = np.empty(steps + 1), np.empty(steps + 1)
    s, w, u = float(start), 0.0, 0.0
    reach = np.inf if end is None else direction * (float(end) - float(start))
    for k in range(steps + 1):
        distance[k], speed[k] = w, u
        if w >= reach:
            u_next = u
        else:
            u_next = min(u + max(acceleration_limit(s, u), 0.0) * dt, speed_limit(s))
        step = (u + u_next) * dt / 2.0
        w, s, u = w + step, s + direction * step, u_next
    return FastestStart(time, distance, speed)


@dataclass(frozen=True)
class LagBound:
    """The object's lead over the fastest start, the arm leaving rest ``delay`` after
    the object: its peak over the object's constant-speed stretch [m], and when [s after
    the object's start]."""

    delay: float
    constant_speed_peak: float
    constant_speed_peak_time: float


def _search_end(start: "FastestStart", object_acceleration: float, object_speed: float,
                cruise_duration: float | None) -> float:
    """The longest delay [s] :func:`lag_bound` can judge with ``start``: it must last
    until the end of the constant-speed stretch."""
    return float(start.time[-1] - object_speed / object_acceleration
                 - (0.0 if cruise_duration is None else cruise_duration))


def lag_bound(start: FastestStart, object_acceleration: float, object_speed: float, delay: float,
              cruise_duration: float | None = None) -> LagBound:
    """The lower bound on the lag of any follower that leaves rest ``delay`` [s] after
    the object, which starts from rest where the follower is, accelerates at
    ``object_acceleration`` [m/s^2] to ``object_speed`` [m/s] and holds it for
    ``cruise_duration`` [s] (default: as long as ``start`` lasts after the delay). A
    lead of the object below 0 (the fastest start ahead) counts as 0."""
    if not (object_acceleration > 0.0 and object_speed > 0.0 and delay >= 0.0):
        raise ValueError("lag_bound: the object's acceleration and speed must be > 0 and the delay >= 0")
    ramp = object_speed / object_acceleration
    end = start.time[-1] + delay if cruise_duration is None else ramp + float(cruise_duration)
    if end <= ramp or end > start.time[-1] + delay + 1e-12:
        raise ValueError(f"lag_bound: the stretch judged must end after the object's ramp ({ramp:.3f} s) and "
                         f"within the fastest start ({start.time[-1] + delay:.3f} s), got {end:.3f} s")
    t = np.arange(0.0, end + 5e-5, 1e-4)
    along = np.where(t < ramp, 0.5 * object_acceleration * t**2,
                     0.5 * object_speed * ramp + object_speed * (t - ramp))
    lead = along - start.distance_at(t - delay)
    cruising = t >= ramp
    k = int(np.argmax(np.where(cruising, lead, -np.inf)))
    return LagBound(float(delay), float(max(lead[k], 0.0)), float(t[k]))


def latest_start(start: FastestStart, object_acceleration: float, object_speed: float, lag: float,
                 cruise_duration: float | None = None, resolution: float = 1e-4) -> float:
    """The longest delay [s] after which a follower can still leave rest and keep its
    lag during the constant-speed stretch within ``lag`` [m] (the bound of
    :func:`lag_bound`, bisected to ``resolution``; the bound never falls as the delay
    grows). At most the longest delay ``start`` can judge (:func:`_search_end`): a
    result equal to it means "at least that". NaN if not even an immediate start keeps
    within ``lag``."""
    def peak(d):
        return lag_bound(start, object_acceleration, object_speed, d, cruise_duration).constant_speed_peak

    low, high = 0.0, _search_end(start, object_acceleration, object_speed, cruise_duration)
    if high <= 0.0:
        raise ValueError("latest_start: the fastest start is too short for the object's ramp and cruise")
    if peak(low) > lag:
        return float("nan")
    if peak(high) <= lag:
        return float(high)
    while high - low > resolution:
        middle = 0.5 * (low + high)
        low, high = (middle, high) if peak(middle) <= lag else (low, middle)
    return float(low)


def lag_peak_constant_limits(object_acceleration: float, object_speed: float, arm_acceleration: float,
                             delay: float) -> float:
    """The closed form of :func:`lag_bound`'s constant-speed peak when the arm's
    acceleration limit is constant, at most the object's, and its speed limit above
    the object's speed: v d + v^2 / 2 (1 / A - 1 / a) [m]. The peak is when the arm
    reaches v, d + v / A after the object's start: the form holds while that lies within
    the object's constant-speed stretch."""
    a, v, A = object_acceleration, object_speed, arm_acceleration
    if not 0.0 < A <= a:
        raise ValueError("lag_peak_constant_limits: the closed form needs 0 < A <= a")
    return v * delay + v**2 / 2.0 * (1.0 / A - 1.0 / a)


def joint_limits(velocity_percent: float, acceleration_percent: float) -> tuple[float, float]:
    """Joint 4's module limits at Vel% / Acc% (``ramp_values``) [rad/s, rad/s^2]."""
    from optiguide.powercube.ramp_limits import ramp_values

    velocity, acceleration = ramp_values(velocity_percent, acceleration_percent)
    return float(velocity[ELBOW]), float(acceleration[ELBOW])


@dataclass(frozen=True)
class MoveBound:
    """The bound for one move of a slide program that starts from rest: the move's
    label, its start [m], direction, acceleration [m/s^2], cruise speed [m/s] and
    constant-speed stretch [s]; per start delay [s] the constant-speed lag bound [m],
    for the arm (every joint, the scenario's resolution of the redundancy) and for the
    elbow alone (any resolution)."""

    label: str
    start: float
    direction: float
    acceleration: float
    speed: float
    cruise_duration: float
    delays: np.ndarray
    arm: np.ndarray
    elbow: np.ndarray
    arm_start: FastestStart
    elbow_start: FastestStart

    @property
    def longest_delay_searched(self) -> float:
        """The longest delay [s] :meth:`latest_start` looks at: a result equal to it means
        "at least that"."""
        return _search_end(self.arm_start, self.acceleration, self.speed, self.cruise_duration)

    def latest_start(self, lag: float, which: str = "arm") -> float:
        """The longest start delay [s] that keeps the constant-speed lag within ``lag``
        (at most :attr:`longest_delay_searched`)."""
        start = {"arm": self.arm_start, "elbow": self.elbow_start}[which]
        return latest_start(start, self.acceleration, self.speed, lag, self.cruise_duration)

    def equivalent_delay(self, lag: float, which: str = "arm") -> float:
        """The start delay [s] at which a time-optimal follower's constant-speed lag would
        be ``lag`` [m]: a measured lag read as a delay (the inverse of the bound). NaN for
        a lag below the bound of an immediate start: a measurement that beats the bound."""
        return self.latest_start(lag, which)


def move_bounds(scenario, delays, samples: int = 51, horizon: float | None = None) -> list[MoveBound]:
    """:class:`MoveBound` for every move of ``scenario``'s slide program (each starts
    from rest after its dwell), the arm at the scenario's Vel% / Acc%."""
    from optiguide.slide import experiment_program
    from optiguide.tracking_limits import kinematic_speed_limit

    program = experiment_program(scenario.slide, 0.0)
    ends = [p for move in program.moves for p in (move.start, move.end)]
    limits = kinematic_speed_limit(scenario, min(ends), max(ends), samples=samples, motion=True)
    elbow = elbow_along_slide(scenario)
    delays = np.asarray(delays, dtype=float)
    bounds = []
    for move in program.moves:
        direction = 1.0 if move.end > move.start else -1.0
        cruise = move.duration - 2.0 * move.ramp_time
        if cruise <= 1e-9:  # a triangular move: no constant-speed stretch to bound
            continue
        duration = (horizon if horizon is not None else
                    move.ramp_time + cruise + float(delays.max()) + 0.05)
        starts = {}
        for which, capability in (("arm", arm_capability(limits, direction)),
                                  ("elbow", elbow_capability(elbow, scenario.robot.velocity_percent,
                                                             scenario.robot.acceleration_percent, direction))):
            starts[which] = fastest_start(*capability, move.start, direction, duration, end=move.end)
        peaks = {which: np.array([lag_bound(start, move.acceleration, move.peak_speed, d, cruise).constant_speed_peak
                                  for d in delays]) for which, start in starts.items()}
        bounds.append(MoveBound(move.label, move.start, direction, move.acceleration, move.peak_speed, cruise, delays,
                                peaks["arm"], peaks["elbow"], starts["arm"], starts["elbow"]))
    return bounds
