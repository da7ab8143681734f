"""The PowerCube module's FRAMP motion (seed ch. 3; SPEC §7.1): pure numpy.

A module given a new target position moves there on a trapezoidal velocity profile
limited by its maximum velocity and acceleration (each scaled by the Vel% / Acc%
settings), re-planning from its current state whenever the target changes. This is the
discrete-time form used at the module's tick ``dt``: per tick the velocity changes by at
most ``a_max dt`` and never exceeds ``v_max``; the position advances by ``v dt``.

The braking rule is exact in discrete time: from speed ``n a dt`` a module stops after
``a dt^2 n (n + 1) / 2``, so it keeps its speed no higher than the one from which whole
braking ticks (plus the remainder spread over them) end exactly on the target: it never
overshoots and it lands on the target exactly.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


def ramp_step(q, v, target, v_max, a_max, dt):
    """One tick of the FRAMP profile for every module at once.

    Args:
        q, v: current position [rad] and velocity [rad/s], arrays of equal shape.
        target: target positions [rad].
        v_max, a_max: limits [rad/s], [rad/s^2] (already scaled by Vel%, Acc%), > 0.
        dt: tick [s], > 0.
    Returns:
        (q_next, v_next), new arrays.
    """
    q_next = np.array(q, dtype=float)
    v_next = np.array(v, dtype=float)
    shape = q_next.shape
    target, v_max, a_max = (
        np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=float), shape)).ravel()
        for x in (target, v_max, a_max)
    )
    ramp_step_into(q_next.ravel(), v_next.ravel(), target, v_max, a_max, float(dt))
    return q_next, v_next


@njit(cache=True, nogil=True)
def ramp_step_into(q, v, target, v_max, a_max, dt):
    """:func:`ramp_step` in place on contiguous, writable float64 arrays (compiled: the
    station runs it every millisecond)."""
    for i in range(q.shape[0]):
        error = target[i] - q[i]
        distance = abs(error)
        step = a_max[i] * dt
        tiny = 1e-12 * step * dt
        if distance <= step * dt + tiny and abs(v[i]) <= step + tiny:
            # Land exactly: the rest of the way fits into this tick at no more than one
            # tick's speed change, and the module is slow enough to stop now.
            q[i] = target[i]
            v[i] = 0.0
            continue
        # Fastest speed that still stops exactly at the target: n whole braking ticks
        # cover a dt^2 n (n + 1) / 2; the rest of the way is spread evenly over the n + 1
        # ticks, so the module never overshoots.
        n = math.floor(math.sqrt(0.25 + 2.0 * distance / (step * dt)) - 0.5)
        braking_speed = step * n + (distance - step * dt * n * (n + 1) / 2.0) / ((n + 1) * dt)
        desired = min(v_max[i], braking_speed)
        if error < 0.0:
            desired = -desired
        v[i] += min(max(desired - v[i], -step), step)
        q[i] += v[i] * dt


@njit(cache=True, nogil=True)
def clamp_to_limits_into(command, joint_limit, out):
    """``out`` = ``command`` clamped to +-``joint_limit``, as the modules' FMINPOS/FMAXPOS
    do (a NaN stays NaN, as with np.minimum / np.maximum); returns ``out``."""
    for i in range(command.shape[0]):
        t = command[i]
        if t > joint_limit[i]:
            t = joint_limit[i]
        elif t < -joint_limit[i]:
            t = -joint_limit[i]
        out[i] = t
    return out


@njit(cache=True, nogil=True)
def ramp_tick_into(state, command, joint_limit, v_max, a_max, dt):
    """One module tick on ``state`` = [q, v] (2n, in place): the command clamped
    (:func:`clamp_to_limits_into`), then :func:`ramp_step_into`. One compiled call per
    tick for the station's ramp block."""
    n = command.shape[0]
    target = clamp_to_limits_into(command, joint_limit, np.empty(n))
    ramp_step_into(state[:n], state[n:], target, v_max, a_max, dt)


@njit(cache=True, nogil=True)
def ramp_tick_at_percent_into(state, limits, command, joint_limit, v_full, a_full, velocity_percent,
                              acceleration_percent, at_target, dt):
    """:func:`ramp_tick_into` with the limits each module holds, in place: ``limits`` =
    [v_max, a_max, last target] (3n). A module at rest (no velocity, at its last target
    to ``at_target``; a NaN target counts as reached) first takes ``v_full`` and
    ``a_full`` at ``velocity_percent`` and ``acceleration_percent``; the clamped command
    becomes the next last target. One compiled call per tick for the console's ramp
    block (the percentages already clipped by the caller)."""
    n = command.shape[0]
    for i in range(n):
        if state[n + i] == 0.0 and not abs(state[i] - limits[2 * n + i]) > at_target:
            limits[i] = v_full[i] * (velocity_percent / 100.0)
            limits[n + i] = a_full[i] * (acceleration_percent / 100.0)
    target = clamp_to_limits_into(command, joint_limit, limits[2 * n:])  # also the next last target
    ramp_step_into(state[:n], state[n:], target, limits[:n], limits[n:2 * n], dt)
