"""The linear slide's motion program (seed §3, Fig. 7.5, Table 7.2): pure numpy.

The slide is stepper driven and runs each segment at a programmed constant speed; it
gets there with a trapezoidal velocity profile under its own acceleration limit, and
dwells between segments. Positions are along the slide axis relative to the slide
origin (B = 0) [m].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SlideMove:
    """One trapezoidal move from ``start`` to ``end`` [m] at cruise ``speed`` [m/s]."""

    label: str
    start: float
    end: float
    speed: float
    acceleration: float
    t_begin: float

    @property
    def distance(self) -> float:
        return abs(self.end - self.start)

    @property
    def ramp_time(self) -> float:
        """Time to reach the peak speed (the cruise speed, or less on a short move)."""
        return self.peak_speed / self.acceleration

    @property
    def peak_speed(self) -> float:
        return min(self.speed, math.sqrt(self.distance * self.acceleration))

    @property
    def duration(self) -> float:
        if self.distance == 0.0:
            return 0.0
        return self.distance / self.peak_speed + self.ramp_time

    @property
    def t_end(self) -> float:
        return self.t_begin + self.duration

    def acceleration_at(self, t: float) -> float:
        """The programmed acceleration [m/s^2] at absolute time t (0 outside the move;
        at a corner of the profile, the value of the phase that starts there)."""
        tau = t - self.t_begin
        if self.distance == 0.0 or tau < 0.0 or tau >= self.duration:
            return 0.0
        direction = 1.0 if self.end >= self.start else -1.0
        if tau < self.ramp_time:
            return direction * self.acceleration
        if tau < self.duration - self.ramp_time:
            return 0.0
        return -direction * self.acceleration

    def state(self, t: float) -> tuple[float, float]:
        """(position [m], velocity [m/s]) at absolute time t, clamped to the move."""
        tau = min(max(t - self.t_begin, 0.0), self.duration)
        direction = 1.0 if self.end >= self.start else -1.0
        v, a, T, ramp = self.peak_speed, self.acceleration, self.duration, self.ramp_time
        if tau < ramp:
            s, ds = 0.5 * a * tau * tau, a * tau
        elif tau <= T - ramp:
            s, ds = 0.5 * a * ramp * ramp + v * (tau - ramp), v
        else:
            remaining = T - tau
            s, ds = self.distance - 0.5 * a * remaining * remaining, a * remaining
        return self.start + direction * s, direction * ds


class SlideTrajectory:
    """The program C -> B -> A -> B (SPEC §9) as a sequence of moves with dwells.

    Args:
        waypoints: positions visited in order [m], the first is the start.
        speeds: cruise speed of each move [m/s] (len(waypoints) - 1 entries).
        labels: name of each move, e.g. "C->B".
        acceleration: the slide's acceleration limit [m/s^2].
        dwell: rest time after each move [s].
        start_time: time of the first move [s]; before it the slide rests at the start.
    """

    def __init__(self, waypoints, speeds, labels, acceleration, dwell, start_time=0.0):
        waypoints = [float(w) for w in waypoints]
        speeds = [float(v) for v in speeds]
        if len(waypoints) < 2 or len(speeds) != len(waypoints) - 1 or len(labels) != len(speeds):
            raise ValueError(
                f"need n >= 2 waypoints with n - 1 speeds and labels, got {len(waypoints)}, "
                f"{len(speeds)}, {len(labels)}"
            )
        for name, value in [("acceleration", acceleration), *(("speed", v) for v in speeds)]:
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"slide {name} must be positive and finite, got {value}")
        if not (math.isfinite(dwell) and dwell >= 0.0):
            raise ValueError(f"slide dwell must be >= 0, got {dwell}")
        if not all(math.isfinite(w) for w in waypoints):
            raise ValueError(f"slide waypoints must be finite, got {waypoints}")
        self.moves: list[SlideMove] = []
        t = float(start_time)
        for label, start, end, speed in zip(labels, waypoints[:-1], waypoints[1:], speeds):
            move = SlideMove(label, start, end, speed, float(acceleration), t)
            self.moves.append(move)
            t = move.t_end + dwell
        self.end_time = t

    def state(self, t: float) -> tuple[float, float]:
        """(position [m], velocity [m/s]) at time t."""
        for move in self.moves:
            if t < move.t_end:
                return move.state(t)
        return self.moves[-1].end, 0.0

    def position(self, t: float) -> float:
        return self.state(t)[0]

    def acceleration(self, t: float) -> float:
        """The programmed acceleration [m/s^2] at time t (:meth:`SlideMove.acceleration_at`)."""
        for move in self.moves:
            if t < move.t_end:
                return move.acceleration_at(t)
        return 0.0

    def knots(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(times, positions, velocities) at every corner of the profile (ramp starts
        and ends, dwells). Between knots the position is at most quadratic in time, so a
        cubic Hermite spline through them reproduces the profile exactly."""
        times = [0.0]
        for move in self.moves:
            ramp = move.ramp_time
            times += [move.t_begin, move.t_begin + ramp, move.t_end - ramp, move.t_end]
        times.append(max(self.end_time, times[-1]) + 1.0)
        times = np.unique(np.array(times))
        states = np.array([self.state(t) for t in times])
        return times, states[:, 0], states[:, 1]

    def segment_label(self, t: float) -> str:
        """The move under way at t, or "rest" before, between and after moves."""
        for move in self.moves:
            if move.t_begin <= t < move.t_end:
                return move.label
        return "rest"


DEFAULT_PROGRAM = "C->B->A->B"


def program_waypoints(config) -> tuple[list[str], list[float], list[float]]:
    """(letters, positions [m], speeds [m/s]) of a scenario's ``slide`` program: the
    seed's C -> B -> A -> B at speed_c_to_b, speed_b_to_a, speed_a_to_b (SPEC §9), or
    any other sequence of C, B and A (``slide.program``, e.g. "C->A->C") at
    ``slide.speeds`` (one per move)."""
    letters = [part.strip() for part in config.program.split("->")]
    if len(letters) < 2 or any(letter not in ("A", "B", "C") for letter in letters):
        raise ValueError(f"slide.program must be positions C, B, A joined by '->', got {config.program!r}")
    positions = {"C": config.position_c, "B": config.position_b, "A": config.position_a}
    if config.program == DEFAULT_PROGRAM and not config.speeds:
        speeds = [config.speed_c_to_b, config.speed_b_to_a, config.speed_a_to_b]
    else:
        speeds = list(config.speeds)
        if len(speeds) != len(letters) - 1:
            raise ValueError(f"slide.speeds must have one speed per move of {config.program!r} "
                             f"({len(letters) - 1}), got {speeds}")
    return letters, [positions[letter] for letter in letters], [float(v) for v in speeds]


def experiment_program(config, start_time: float) -> SlideTrajectory:
    """The slide program of a scenario's ``slide`` section (by default the C -> B -> A
    -> B of SPEC §9; positions, speeds, dwell, acceleration), starting at ``start_time``
    [s]."""
    letters, positions, speeds = program_waypoints(config)
    return SlideTrajectory(
        waypoints=positions,
        speeds=speeds,
        labels=[f"{a}->{b}" for a, b in zip(letters[:-1], letters[1:])],
        acceleration=config.acceleration,
        dwell=config.dwell,
        start_time=start_time,
    )
