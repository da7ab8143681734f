#!/usr/bin/env python
"""Benchmark of the warm-started LM inverse kinematics against the Robotics Toolbox.

Scenario (seed: visual object tracking at 10 ms cycles)
-------------------------------------------------------
The arm starts at ``optiguide.reference.Q_REF = radians(-29.6, 58.8, -111.6, 69.1, -36.3,
-83.4, 30.5)``
with end-effector pose ``P0 = pose_vector(forward_kinematics(q_ref))`` (x, y, z [m],
alpha, beta, gamma [rad], Euler convention of :mod:`optiguide.kinematics`). An object
moves back and forth along the base y axis, and the EE target pose of cycle k is the
object's pose at ``t_k = k * 10 ms`` (k = 1 .. N, N = duration / 10 ms): x, z and the
orientation stay those of P0, only y changes, ``y_k = y0 + s(t_k)`` with y0 = P0[1].

The object's motion ``s(t)`` is exactly this piecewise polynomial (C2: position,
velocity and acceleration are continuous; every piece is a 1-D
:class:`optiguide.trajectory.QuinticSegment` with zero acceleration at both ends, a
cruise the one with equal end velocities, a straight line up to the rounding of its
coefficients: its velocity is within 3e-15 m/s of 200 mm/s, its position within 1e-15 m
of the line's):

1. start blend, ``START_BLEND`` = 0.25 s: rest at s = 0 -> +200 mm/s, quintic with
   (p, v, a) = (0, 0, 0) -> (v T/2 = 25 mm, +0.2 m/s, 0); velocity 3 v (t/T)^2 -
   2 v (t/T)^3, peak acceleration 1.5 v/T = 1.2 m/s^2;
2. cruise at +200 mm/s up to s = +A - 5/16 v T_turn (A = 150 mm);
3. turnaround blend, ``TURN_BLEND`` = 0.25 s: quintic from (s, +v, 0) to (s, -v, 0),
   i.e. s(t) = s0 + v t - 2 v t^3/T^2 + v t^4/T^3; it peaks at s0 + 5/16 v T = +A
   exactly (y0 + 150 mm) at T/2, peak |acceleration| 3 v/T = 2.4 m/s^2;
4. cruise at -200 mm/s down to s = -A + 5/16 v T_turn;
5. turnaround at -A (y0 - 150 mm), cruise at +200 mm/s, and so on (3 to 4, 5, ...)
   until the duration is covered (period 2 * (2 (A - 5/16 v T)/v + T) = 3.1875 s).

All N target pose vectors (and their 4x4 transforms, built once by
``pose_from_vector``) are precomputed and are identical for every solver.

Solvers (each warm-started from its OWN previous cycle's result, also after a
reported failure, which is counted):

a. ``LevenbergMarquardtIK()``: defaults (Euler-angle error, joint-limit cost on,
   max_iterations = 10);
b. ``LevenbergMarquardtIK(orientation_error="rotation_vector")``;
c. Robotics Toolbox ``ets.ik_LM`` (compiled C++), on the ETS of the ``DHRobot`` of
   ``AMTEC_R7`` that :func:`optiguide.benchmarking.rtb_amtec_r7` builds (the model
   ``tests/test_kinematics.py`` checks against our forward kinematics, fkine and ETS
   alike): ``ilimit=10, slimit=1, tol=TOL, joint_limits=True``;
d. Robotics Toolbox ``robot.ikine_LM`` (Python) with the same arguments (plus
   ``seed``; with slimit=1 no random restart is used);
e. ``LevenbergMarquardtIK(redundancy="minimum_peak_rate")`` (issue 14: the step of least
   peak joint rate, weights 1 / v_max; ``optiguide/redundancy.py``): a's solver plus a
   Jacobian, an SVD, the exact minimax and up to two pose-only steps per call.

Both Toolbox solvers get the 4x4 ndarray target (no SE3 construction inside the
timing). Their success test is ``E = 1/2 e^T e < tol`` with e = (position error [m],
rotation-vector error [rad]); ``TOL = 0.5 * (1e-5)**2 = 5e-11`` means
``|e| < 1e-5``, which implies position < 1e-5 m and orientation < 1e-5 rad: at least
as strict as the benchmark's success test (position <= 1e-5 m and orientation <= 1e-4
rad, applied to every solver; our solver's own ``converged`` allows 2e-4 rad).

Iteration counts are what each solver reports and are NOT the same unit: ours counts
linear solves (accepted or rejected trial steps; 0 if the start already meets the
tolerance); ``ik_LM`` counts error evaluations, i.e. steps + 1 on success and
ilimit + 1 on failure; ``ikine_LM`` counts steps.

Every per-cycle metric is computed afterwards with OUR forward kinematics from the
joint vector each solver returned (not from what it reports): position error [m],
orientation error (``orientation_distance`` of the rotation parts) [rad], success
(position <= 1e-5 m and orientation <= 1e-4 rad), joint-limit violation (any
``|q_i| > joint_limit_i``) and the largest joint change between cycles.

Timing: ``time.perf_counter_ns`` around the one solver call, nothing else inside;
solvers run one after the other (a, b, c, d), each after one untimed warm-up call;
Python's garbage collector stays enabled (its pauses are part of a real loop's cost).
The first-call cost of our solver (import + first solve: numba compile or on-disk
cache load) is measured in a fresh subprocess; ``--cold-cache`` adds a second
subprocess with ``NUMBA_CACHE_DIR`` set to a new empty temporary directory, so that
the full compile is measured. The project's own cache is never deleted.

Usage::

    PYTHONPATH=. .venv/bin/python scripts/benchmark_ik.py [--out FILE]
        [--duration SECONDS] [--seed N] [--cold-cache]
"""

from __future__ import annotations

import optiguide  # noqa: F401  (first: one BLAS thread, see optiguide/__init__.py)
import argparse
import glob
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

from optiguide.benchmarking import machine_info, package_version, rtb_amtec_r7, write_json
from optiguide.inverse_kinematics import LevenbergMarquardtIK
from optiguide.kinematics import (
    AMTEC_R7,
    NUM_JOINTS,
    forward_kinematics,
    orientation_distance,
    pose_from_vector,
    pose_vector,
)
from optiguide.powercube.limits import MAX_VELOCITY
from optiguide.reference import Q_REF
from optiguide.trajectory import QuinticSegment

REPO_ROOT = Path(__file__).resolve().parents[1]

# --- scenario -----------------------------------------------------------------------
CYCLE = 0.010  # s
SPEED = 0.200  # m/s, object speed on the straight parts
AMPLITUDE = 0.150  # m, the object turns at y0 +- AMPLITUDE
START_BLEND = 0.25  # s, rest -> +SPEED
TURN_BLEND = 0.25  # s, +-SPEED -> -+SPEED

# --- solver settings ----------------------------------------------------------------
POSITION_TOLERANCE = 1e-5  # m
ORIENTATION_TOLERANCE = 1e-4  # rad
MAX_ITERATIONS = 10
RTB_TOL = 0.5 * (1e-5) ** 2  # E = 1/2 |e|^2 < tol  <=>  |e| < 1e-5
RTB_SLIMIT = 1

SOLVER_ORDER = ("ours_euler", "ours_rotation_vector", "rtb_ik_LM", "rtb_ikine_LM", "ours_minimum_peak_rate")
SOLVER_LABELS = {
    "ours_euler": "ours LM (Euler, defaults)",
    "ours_rotation_vector": "ours LM (rotation_vector)",
    "rtb_ik_LM": "rtb ets.ik_LM (C++)",
    "rtb_ikine_LM": "rtb robot.ikine_LM (Python)",
    "ours_minimum_peak_rate": "ours LM (minimum_peak_rate)",
}
ITERATION_CONVENTIONS = {
    "ours_euler": "linear solves (accepted + rejected trial steps); 0 if already converged",
    "ours_rotation_vector": "linear solves (accepted + rejected trial steps); 0 if already converged",
    "rtb_ik_LM": "error evaluations: steps + 1 on success, ilimit + 1 on failure",
    "rtb_ikine_LM": "steps taken",
    "ours_minimum_peak_rate": "linear solves, the pose-only correction's included (at most max_iterations)",
}


# --- trajectory -----------------------------------------------------------------------
def _state(segment: QuinticSegment, t: float) -> tuple[float, float]:
    """(s, ds/dt) of a 1-D segment at its own time t."""
    state = segment.evaluate(t)
    return float(state.position[0]), float(state.velocity[0])


def object_pieces(duration: float) -> list[tuple[float, str, QuinticSegment]]:
    """(start time, kind, segment) covering [0, duration] of the object's s(t), see
    module: every piece a 1-D QuinticSegment; a cruise is the quintic with equal end
    velocities and zero end accelerations over the distance v T, the line p0 + v t."""
    v, A, Ts, Tt = SPEED, AMPLITUDE, START_BLEND, TURN_BLEND
    excursion = 5.0 / 16.0 * v * Tt  # overshoot of a turnaround beyond its start
    turn_point = A - excursion
    start_end = v * Ts / 2.0
    if not (0.0 < start_end < turn_point):
        raise ValueError("start blend and turnaround do not fit into the amplitude")
    pieces: list[tuple[float, str, QuinticSegment]] = []
    t = 0.0

    def add(kind: str, p0: float, pe: float, piece_duration: float, v0: float, ve: float) -> None:
        nonlocal t
        segment = QuinticSegment(p0, pe, piece_duration, v0=v0, ve=ve)
        pieces.append((t, kind, segment))
        t += segment.duration

    add("start blend 0 -> +v", 0.0, start_end, Ts, 0.0, v)
    add("cruise +v", start_end, start_end + v * ((turn_point - start_end) / v),
        (turn_point - start_end) / v, v, v)
    direction = 1.0
    while t <= duration + CYCLE:
        s_turn = direction * turn_point
        add(f"turnaround at {direction * A * 1e3:+.0f} mm", s_turn, s_turn, Tt, direction * v, -direction * v)
        add(f"cruise {'-' if direction > 0 else '+'}v", s_turn, s_turn - direction * v * (2.0 * turn_point / v),
            2.0 * turn_point / v, -direction * v, -direction * v)
        direction = -direction
    return pieces


def object_offset(pieces, t: float) -> tuple[float, float]:
    """(s, ds/dt) at time t."""
    for index, (start, _, piece) in enumerate(pieces):
        last = index == len(pieces) - 1
        if t < start + piece.duration or last:
            if last and t > start + piece.duration + 1e-12:
                raise ValueError(f"t = {t} s is beyond the built trajectory")
            return _state(piece, t - start)
    raise AssertionError("unreachable")


def build_targets(duration: float):
    """Target pose vectors (N, 6), transforms (N, 4, 4), times, q_ref, P0, description."""
    q_ref = np.array(Q_REF)
    P0 = pose_vector(forward_kinematics(q_ref))
    n_cycles = int(round(duration / CYCLE))
    if n_cycles < 1:
        raise ValueError(f"--duration {duration} s gives no 10 ms cycle")
    pieces = object_pieces(n_cycles * CYCLE)
    times = CYCLE * np.arange(1, n_cycles + 1)
    states = np.array([object_offset(pieces, t) for t in times])
    s, s_dot = states[:, 0], states[:, 1]

    # Check the trajectory is what the docstring says (fail loudly otherwise).
    # Continuity at the joins: position and velocity of consecutive pieces agree.
    for (start_a, _, a), (start_b, _, b) in zip(pieces[:-1], pieces[1:]):
        pa, va = _state(a, a.duration)
        pb, vb = _state(b, 0.0)
        if abs(pa - pb) > 1e-12 or abs(va - vb) > 1e-12:
            raise AssertionError(f"trajectory is discontinuous at t = {start_b} s")
    if np.max(np.abs(s)) > AMPLITUDE + 1e-12:
        raise AssertionError(f"object leaves +-{AMPLITUDE} m: max |s| = {np.max(np.abs(s))}")
    if np.max(np.abs(s_dot)) > SPEED * (1.0 + 1e-9):
        raise AssertionError(f"object faster than {SPEED} m/s: {np.max(np.abs(s_dot))}")
    step = np.abs(np.diff(np.concatenate([[0.0], s])))
    if np.max(step) > SPEED * CYCLE * (1.0 + 1e-9):
        raise AssertionError(f"a 10 ms step moves {np.max(step)} m > {SPEED * CYCLE} m")

    P_targets = np.repeat(P0[None, :], n_cycles, axis=0)
    P_targets[:, 1] += s
    P_targets = np.ascontiguousarray(P_targets)
    T_targets = np.ascontiguousarray(np.array([pose_from_vector(P) for P in P_targets]))
    cruising = np.abs(np.abs(s_dot) - SPEED) < 1e-12
    description = {
        "text": (
            "Object moves back and forth along base y; EE target = P0 with y = y0 + s(t), "
            "sampled every 10 ms (t_k = k*10 ms, k = 1..N). s(t): quintic start blend "
            f"({START_BLEND} s, rest -> +{SPEED * 1e3:.0f} mm/s over {START_BLEND * SPEED / 2 * 1e3:.1f} mm), "
            f"then straight cruises at {SPEED * 1e3:.0f} mm/s joined by quintic turnaround "
            f"blends ({TURN_BLEND} s, +-v -> -+v, peak |a| = {3 * SPEED / TURN_BLEND:.2f} m/s^2) "
            f"whose extremes are exactly y0 +- {AMPLITUDE * 1e3:.0f} mm. x, z and orientation fixed at P0."
        ),
        "cycle_s": CYCLE,
        "speed_m_per_s": SPEED,
        "amplitude_m": AMPLITUDE,
        "start_blend_s": START_BLEND,
        "turn_blend_s": TURN_BLEND,
        "period_s": 2.0 * (2.0 * (AMPLITUDE - 5.0 / 16.0 * SPEED * TURN_BLEND) / SPEED + TURN_BLEND),
        "q_ref_deg": [float(v) for v in np.degrees(Q_REF)],
        "P0": P0.tolist(),
        "P0_readable": {
            "xyz_mm": (P0[:3] * 1e3).tolist(),
            "alpha_beta_gamma_deg": np.degrees(P0[3:]).tolist(),
        },
        "y_range_m": [float(P0[1] + s.min()), float(P0[1] + s.max())],
        "fraction_of_cycles_cruising": float(np.mean(cruising)),
        "max_step_per_cycle_mm": float(np.max(step) * 1e3),
        "pieces": [
            {"start_s": round(start, 9), "duration_s": round(piece.duration, 9), "kind": kind}
            for start, kind, piece in pieces
            if start < n_cycles * CYCLE
        ],
    }
    return P_targets, T_targets, times, q_ref, P0, description


# --- solvers ------------------------------------------------------------------------------
def make_solvers(robot, ets, seed: int):
    """name -> call(P_vector, T_4x4, q_prev) -> (q, iterations, reported_success)."""
    ours_euler = LevenbergMarquardtIK()
    ours_rotvec = LevenbergMarquardtIK(orientation_error="rotation_vector")
    ours_peak = LevenbergMarquardtIK(redundancy="minimum_peak_rate", peak_rate_weights=1.0 / np.asarray(MAX_VELOCITY))
    for ik in (ours_euler, ours_rotvec, ours_peak):
        # The success test below is the benchmark's own, the same for every solver (our
        # solver's own `converged` allows 2e-4 rad; the benchmark asks 1e-4 rad of all).
        if (
            ik.max_iterations != MAX_ITERATIONS
            or ik.position_tolerance > POSITION_TOLERANCE
            or not ik.joint_limit_cost
        ):
            raise RuntimeError("LevenbergMarquardtIK defaults are not what this benchmark assumes")

    def call_ours(ik):
        def call(P, T, q_prev):
            result = ik.solve(P, q_prev)
            return result.q, result.iterations, result.converged

        return call

    def call_ik_LM(P, T, q_prev):
        sol = ets.ik_LM(
            T, q0=q_prev, ilimit=MAX_ITERATIONS, slimit=RTB_SLIMIT, tol=RTB_TOL, joint_limits=True
        )
        return sol.q, sol.iterations, sol.success

    def call_ikine_LM(P, T, q_prev):
        sol = robot.ikine_LM(
            T, q0=q_prev, ilimit=MAX_ITERATIONS, slimit=RTB_SLIMIT, tol=RTB_TOL,
            joint_limits=True, seed=seed,
        )
        return sol.q, sol.iterations, sol.success

    return {
        "ours_euler": call_ours(ours_euler),
        "ours_rotation_vector": call_ours(ours_rotvec),
        "rtb_ik_LM": call_ik_LM,
        "rtb_ikine_LM": call_ikine_LM,
        "ours_minimum_peak_rate": call_ours(ours_peak),
    }


def run_solver(name, call, P_targets, T_targets, q_ref):
    """Warm-up call, then the timed tracking sequence. Returns raw per-cycle arrays."""
    n = len(P_targets)
    q_start = q_ref.copy()
    t0 = time.perf_counter_ns()
    try:
        q_w, _, _ = call(P_targets[0], T_targets[0], q_start)
    except RuntimeError as error:
        raise RuntimeError(f"{name}: warm-up call failed: {error}") from error
    warmup_ns = time.perf_counter_ns() - t0
    q_w = np.asarray(q_w, dtype=float)
    if q_w.shape != (NUM_JOINTS,) or not np.all(np.isfinite(q_w)):
        raise RuntimeError(f"{name}: warm-up returned q with shape {q_w.shape}: {q_w}")

    times_ns = np.empty(n, dtype=np.int64)
    qs = np.empty((n, NUM_JOINTS))
    iterations = np.empty(n, dtype=np.int64)
    reported = np.empty(n, dtype=bool)
    q_prev = q_ref.copy()
    perf = time.perf_counter_ns
    for k in range(n):
        P = P_targets[k]
        T = T_targets[k]
        t0 = perf()
        q, its, ok = call(P, T, q_prev)
        t1 = perf()
        times_ns[k] = t1 - t0
        q = np.asarray(q, dtype=float)
        if q.shape != (NUM_JOINTS,) or not np.all(np.isfinite(q)):
            raise RuntimeError(f"{name}: cycle {k} returned q with shape {q.shape}: {q}")
        qs[k] = q
        iterations[k] = its
        reported[k] = bool(ok)
        q_prev = q  # warm start from what the solver returned, success or not
    return {"warmup_ns": warmup_ns, "times_ns": times_ns, "q": qs,
            "iterations": iterations, "reported_success": reported}


def evaluate(raw, P_targets, T_targets, q_ref):
    """Per-solver statistics, errors by OUR forward kinematics."""
    n = len(P_targets)
    limits = AMTEC_R7.joint_limits_array
    pos_err = np.empty(n)
    ori_err = np.empty(n)
    for k in range(n):
        X = forward_kinematics(raw["q"][k])
        pos_err[k] = np.linalg.norm(X[:3, 3] - T_targets[k][:3, 3])
        ori_err[k] = orientation_distance(X[:3, :3], T_targets[k][:3, :3])
    success = (pos_err <= POSITION_TOLERANCE) & (ori_err <= ORIENTATION_TOLERANCE)
    violation = np.any(np.abs(raw["q"]) > limits, axis=1)
    q_all = np.vstack([q_ref, raw["q"]])
    joint_step = np.max(np.abs(np.diff(q_all, axis=0)), axis=1)
    times_us = raw["times_ns"] / 1e3
    failed = np.flatnonzero(~success)
    return {
        "time_us": {
            "median": float(np.median(times_us)),
            "p99": float(np.percentile(times_us, 99)),
            "max": float(np.max(times_us)),
            "mean": float(np.mean(times_us)),
            "min": float(np.min(times_us)),
        },
        "warmup_call_us": raw["warmup_ns"] / 1e3,
        "iterations_mean": float(np.mean(raw["iterations"])),
        "iterations_max": int(np.max(raw["iterations"])),
        "iterations_convention": None,  # filled in by the caller
        "success_rate": float(np.mean(success)),
        "failures": int(np.count_nonzero(~success)),
        "first_failed_cycles": failed[:10].tolist(),
        "reported_failures": int(np.count_nonzero(~raw["reported_success"])),
        "max_position_error_m": float(np.max(pos_err)),
        "max_orientation_error_rad": float(np.max(ori_err)),
        "joint_limit_violations": int(np.count_nonzero(violation)),
        "max_joint_step_per_cycle_rad": float(np.max(joint_step)),
    }


# --- first call in a fresh process ---------------------------------------------------------
_FIRST_CALL_CODE = r"""
import time
t = time.perf_counter()
from optiguide.inverse_kinematics import LevenbergMarquardtIK
t_import = time.perf_counter()
import json, sys
import numpy as np
q = np.array(json.loads(sys.argv[1]), dtype=float)
P = np.array(json.loads(sys.argv[2]), dtype=float)
ik = LevenbergMarquardtIK()
t_build = time.perf_counter()
result = ik.solve(P, q)
t_first = time.perf_counter()
ik.solve(P, q)
t_second = time.perf_counter()
from optiguide import inverse_kinematics_kernels
import numba
stats = inverse_kinematics_kernels.lm_solve.stats
print(json.dumps({
    "first_call_seconds": t_first - t,
    "import_seconds": t_import - t,
    "construct_seconds": t_build - t_import,
    "first_solve_seconds": t_first - t_build,
    "second_solve_seconds": t_second - t_first,
    "first_solve_converged": bool(result.converged),
    "lm_solve_cache_path": stats.cache_path,
    "lm_solve_cache_hits": int(sum(stats.cache_hits.values())),
    "lm_solve_cache_misses": int(sum(stats.cache_misses.values())),
    "numba_cache_dir_env": numba.config.CACHE_DIR or None,
}))
"""


def first_call(q_ref, P_first, cold: bool):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        [str(REPO_ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])
    )
    if env.get("NUMBA_DISABLE_JIT", "0") not in ("", "0"):
        raise RuntimeError("NUMBA_DISABLE_JIT is set: the first-call cost would be meaningless")
    args = [sys.executable, "-c", _FIRST_CALL_CODE, json.dumps(q_ref.tolist()),
            json.dumps(P_first.tolist())]
    if cold:
        with tempfile.TemporaryDirectory(prefix="numba_cold_cache_") as cache_dir:
            env["NUMBA_CACHE_DIR"] = cache_dir
            completed = subprocess.run(args, env=env, cwd=REPO_ROOT, capture_output=True,
                                       text=True, timeout=600)
        cache_before = "fresh empty NUMBA_CACHE_DIR (deleted afterwards)"
        index_files_before = 0
    else:
        cache_dir = env.get("NUMBA_CACHE_DIR") or str(REPO_ROOT / "optiguide" / "__pycache__")
        index_files_before = len(glob.glob(os.path.join(cache_dir, "**", "inverse_kinematics_kernels.lm_solve-*.nbi"),
                                           recursive=True))
        cache_before = f"{index_files_before} lm_solve index file(s) in {cache_dir}"
        completed = subprocess.run(args, env=env, cwd=REPO_ROOT, capture_output=True,
                                   text=True, timeout=600)
    if completed.returncode != 0:
        raise RuntimeError(
            f"first-call subprocess failed (exit {completed.returncode}):\n{completed.stderr}"
        )
    try:
        report = json.loads(completed.stdout.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError) as error:
        raise RuntimeError(
            f"first-call subprocess printed no JSON:\n{completed.stdout}\n{completed.stderr}"
        ) from error
    report["mode"] = "cold (fresh NUMBA_CACHE_DIR)" if cold else "default cache"
    report["cache_before"] = cache_before
    # Warm = lm_solve came from the on-disk cache and nothing had to be compiled.
    report["numba_cache_warm"] = bool(
        report["lm_solve_cache_hits"] > 0 and report["lm_solve_cache_misses"] == 0
    )
    return report


# --- reporting -------------------------------------------------------------------------------
def print_table(results, ratio, first_calls, n_cycles):
    header = (f"{'solver':<29}{'median':>9}{'p99':>9}{'max':>9}{'it mean':>8}{'it max':>7}"
              f"{'success':>9}{'rep.fail':>9}{'max pos':>10}{'max ori':>11}{'JL viol':>8}")
    units = (f"{'':<29}{'[us]':>9}{'[us]':>9}{'[us]':>9}{'':>8}{'':>7}{'[%]':>9}{'':>9}"
             f"{'[mm]':>10}{'[deg]':>11}{'':>8}")
    print(f"\nIK tracking benchmark: {n_cycles} cycles of 10 ms, object at 200 mm/s along y\n")
    print(header)
    print(units)
    print("-" * len(header))
    for name in SOLVER_ORDER:
        r = results[name]
        t = r["time_us"]
        print(
            f"{SOLVER_LABELS[name]:<29}{t['median']:>9.1f}{t['p99']:>9.1f}{t['max']:>9.1f}"
            f"{r['iterations_mean']:>8.2f}{r['iterations_max']:>7d}"
            f"{100 * r['success_rate']:>9.1f}{r['reported_failures']:>9d}"
            f"{r['max_position_error_m'] * 1e3:>10.5f}"
            f"{math.degrees(r['max_orientation_error_rad']):>11.6f}"
            f"{r['joint_limit_violations']:>8d}"
        )
    print("-" * len(header))
    print("iterations are each solver's own count (ours: linear solves; ik_LM: steps+1; "
          "ikine_LM: steps)")
    print(f"median time ratio ours(Euler) / ik_LM          = {ratio['ours_euler']:.3f}")
    print(f"median time ratio ours(rotation_vector) / ik_LM = {ratio['ours_rotation_vector']:.3f}")
    for report in first_calls:
        print(
            f"first call in a fresh process [{report['mode']}]: "
            f"{report['first_call_seconds']:.3f} s (import {report['import_seconds']:.3f} s, "
            f"first solve {report['first_solve_seconds']:.3f} s, second solve "
            f"{report['second_solve_seconds'] * 1e6:.0f} us); numba cache warm: "
            f"{report['numba_cache_warm']} (hits {report['lm_solve_cache_hits']}, "
            f"misses {report['lm_solve_cache_misses']})"
        )


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="results/benchmark_ik.json",
                        help="JSON output file (default: %(default)s)")
    parser.add_argument("--duration", type=float, default=6.0,
                        help="tracked time in seconds; cycles = duration / 10 ms (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed for ikine_LM's RNG (default: %(default)s)")
    parser.add_argument("--cold-cache", action="store_true",
                        help="also measure the first call with NUMBA_CACHE_DIR set to a fresh "
                             "temporary directory (full numba compile)")
    args = parser.parse_args(argv)
    if not (math.isfinite(args.duration) and args.duration >= CYCLE):
        parser.error(f"--duration must be finite and >= {CYCLE} s, got {args.duration}")
    if args.duration > 3600:
        parser.error("--duration above 3600 s is not sensible for this benchmark")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if numba.config.DISABLE_JIT:
        raise SystemExit("benchmark_ik: NUMBA_DISABLE_JIT is set; timings would be meaningless")
    out = Path(args.out)
    if not out.is_absolute():
        out = Path.cwd() / out

    P_targets, T_targets, times, q_ref, P0, description = build_targets(args.duration)
    n_cycles = len(P_targets)
    try:
        robot = rtb_amtec_r7()
    except ImportError as error:  # no silent fallback: the comparison is the point
        raise SystemExit(f"benchmark_ik: {error}") from error
    solvers = make_solvers(robot, robot.ets(), args.seed)

    # First call of ours in a fresh process (before this process has touched anything
    # that it could compile into the cache with a new signature).
    first_calls = [first_call(q_ref, P_targets[0], cold=False)]
    if args.cold_cache:
        first_calls.append(first_call(q_ref, P_targets[0], cold=True))

    results = {}
    for name in SOLVER_ORDER:
        raw = run_solver(name, solvers[name], P_targets, T_targets, q_ref)
        results[name] = evaluate(raw, P_targets, T_targets, q_ref)
        results[name]["label"] = SOLVER_LABELS[name]
        results[name]["iterations_convention"] = ITERATION_CONVENTIONS[name]
    results["ours_euler"]["first_call_seconds"] = first_calls[-1]["first_call_seconds"]

    ik_lm_median = results["rtb_ik_LM"]["time_us"]["median"]
    ratio = {
        name: results[name]["time_us"]["median"] / ik_lm_median
        for name in ("ours_euler", "ours_rotation_vector")
    }
    report = {
        "benchmark": "warm-started IK tracking, scripts/benchmark_ik.py",
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": machine_info(roboticstoolbox=package_version("roboticstoolbox-python"),
                                spatialmath=package_version("spatialmath-python")),
        "trajectory": description,
        "n_cycles": n_cycles,
        "settings": {
            "seed": args.seed,
            "max_iterations_or_ilimit": MAX_ITERATIONS,
            "rtb_slimit": RTB_SLIMIT,
            "rtb_tol": RTB_TOL,
            "rtb_tol_meaning": "E = 0.5*|e|^2 < tol, e = (position [m], rotation vector [rad]) "
                               "<=> |e| < 1e-5",
            "success_criterion": {"position_m": POSITION_TOLERANCE,
                                  "orientation_rad": ORIENTATION_TOLERANCE,
                                  "evaluated_with": "optiguide forward_kinematics, "
                                                    "orientation_distance"},
            "rtb_target_type": "4x4 numpy.ndarray (prebuilt, identical for all solvers)",
            "timing": "time.perf_counter_ns around the single solver call; solvers run "
                      "sequentially in the listed order; one untimed warm-up call each; "
                      "gc enabled",
            "rtb_model": "optiguide.benchmarking.rtb_amtec_r7 (its FK, fkine and ETS, matches ours "
                         "to 1e-12: tests/test_kinematics.py)",
        },
        "solver_order": list(SOLVER_ORDER),
        "solvers": results,
        "median_time_ratio_ours_over_ik_LM": ratio["ours_euler"],
        "median_time_ratio_ours_rotation_vector_over_ik_LM": ratio["ours_rotation_vector"],
        "first_call_seconds": first_calls[-1]["first_call_seconds"],
        "first_call": first_calls,
    }
    write_json(out, report)

    print_table(results, ratio, first_calls, n_cycles)
    print(f"\nwritten {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
