"""The robot chain's describing function for a sinusoidal correction sequence, and the
harmonic balance of the seed timing's loop with it (docs/loop_stability.md §4.2).

The linear model (:mod:`optiguide.analysis.loop_model`) takes the robot's response to the
loop's corrections as the sum of its step responses, identified one axis and one step
size at a time. Its large-amplitude boundary (§3: k_crit about 0.78 at 1 mm and
Vel/Acc 25 %) comes from steps, while the loop oscillates. Here the chain is driven the
way an oscillating loop drives it: the correction target C(n) = A cos(omega n) along
one component, renewed at each cycle end's correction tick (t_n + 1 ms, as the correction
block does; TG2 then starts its quintic at t_n). After the transient, the first harmonic
of the measurement's robot part m(n) (what the seed timing's Delta P_o sees of the
robot's own motion, docs/loop_stability.md §2) over that of the correction step
u(n) = C(n) - C(n-1) is the describing function B(e^{j omega}; A): at small A it is the
linear model's B(z) on the unit circle. The harmonic balance is the loop's
characteristic equation det[(1 - z^-1)(I - k B) + k z^-1 L] = 0 at z = e^{j omega} with B
the describing function: a real k > 0 solving it is a gain at which an oscillation of
that amplitude and period sustains itself.

Pure functions (the harmonic fit, the camera's view per cycle, the balance) and one that
runs the chain (:func:`sine_describing_function`).
"""

from __future__ import annotations

import math

import numpy as np

from optiguide.analysis.loop_model import RobotChain, seen_by_camera
from optiguide.kinematics import pose_difference

# Cycles of the drive left out before the harmonic fit (the transient from rest), and
# cycles fitted, in periods of the drive. Two periods settle the ramps at every period
# from 2 to 10 cycles (the fit over periods 3-5 and 2-5 agree to 1 % at Vel/Acc 25 %).
WARM_UP_PERIODS = 2
FITTED_PERIODS = 3
# The correction block's tick after a cycle end [s] (docs/loop_stability.md §1): C(n)
# changes there and TG2's next tick starts the quintic at t_n (so it must come before
# that tick: the chain refuses a control period not above it).
CORRECTION_DELAY = 0.001
# The drive's phase [rad]: C(n) = A sin(omega n + DRIVE_PHASE) = A cos(omega n), of
# amplitude A at every period; at period 2 (omega = pi) it alternates +-A (a sine would
# be sin(pi n) = 0 there and leave the chain still).
DRIVE_PHASE = math.pi / 2.0


def first_harmonic(x: np.ndarray, omega: float, n: np.ndarray) -> complex:
    """X with x(n) ~ c + Re(X e^{j omega n}) by least squares over the samples n; x may be
    (len(n),) or (len(n), m) (then X is (m,))."""
    n = np.asarray(n, dtype=float)
    if not (0.0 < omega <= math.pi):
        raise ValueError(f"omega must lie in (0, pi] rad per cycle, not {omega!r}")
    if omega == math.pi:  # the sine column vanishes at period 2
        A = np.c_[np.ones(len(n)), np.cos(omega * n)]
        coefficients, *_ = np.linalg.lstsq(A, x, rcond=None)
        return coefficients[1] + 0j
    A = np.c_[np.ones(len(n)), np.cos(omega * n), np.sin(omega * n)]
    coefficients, *_ = np.linalg.lstsq(A, x, rcond=None)
    return coefficients[1] - 1j * coefficients[2]


def camera_measurement_per_cycle(E: np.ndarray, sample_period: float, G: np.ndarray, multiplexing,
                                 cycles: int) -> np.ndarray:
    """m(n) (cycles, 6), n = 1 ... cycles - 1 (m(0) = 0): E(t_n) - sum_i G_i mean E over
    diode i's settled samples of cycle n, E (s, 6) the EE's pose change sampled every
    ``sample_period`` from t_0 = 0 (the seed timing's view of the robot's own motion)."""
    T = multiplexing.cycle_duration
    if int(round(T * cycles / sample_period)) >= len(E):
        raise ValueError(f"the record ({len(E)} samples) ends before cycle {cycles - 1}")

    def at(t: float) -> np.ndarray:
        return E[int(round(t / sample_period))]

    m = np.zeros((cycles, 6))
    for n in range(1, cycles):
        m[n] = at(n * T) - seen_by_camera(at, G, multiplexing, (n - 1) * T)
    return m


def sine_describing_function(chain: RobotChain, G: np.ndarray, amplitudes: np.ndarray, periods,
                             baseline=None, co_excited: bool = False,
                             components=range(6)) -> tuple[np.ndarray, np.ndarray]:
    """B (len(periods), 6, 6) complex: column j the first harmonic of m(n) per that of u_j(n)
    with C(n) = amplitudes[j] sin(2 pi n / P + DRIVE_PHASE) along component j alone, for each period P
    [camera cycles] of ``periods``. ``co_excited``: all six components driven at once, in
    phase (then only the diagonal is a response per component, and it holds the others'
    share; the rest of B is NaN). ``components``: the columns driven (the others NaN).
    ``baseline``: a run without a drive, at least as long as the longest (the IK's own
    drift; made when None). Returns (B, baseline)."""
    from pydrake.systems.primitives import TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    amplitudes = np.asarray(amplitudes, dtype=float)
    periods = [float(P) for P in periods]
    if amplitudes.shape != (6,) or not np.all(np.isfinite(amplitudes)) or np.any(amplitudes == 0.0):
        raise ValueError(f"the drive's amplitudes must be 6 finite, non-zero values, not {amplitudes!r}")
    components = sorted(set(int(j) for j in components))
    if not components or components[0] < 0 or components[-1] > 5:
        raise ValueError(f"components must be pose components 0-5, not {components!r}")
    if not periods or any(not (math.isfinite(P) and P >= 2.0) for P in periods):
        raise ValueError(f"the drive's periods must be at least 2 camera cycles, not {periods!r}")
    multiplexing = chain.multiplexing
    T = multiplexing.cycle_duration
    dt = multiplexing.sample_period
    control_period = chain.scenario.controller.period
    if not control_period > CORRECTION_DELAY or abs(T / control_period - round(T / control_period)) > 1e-9:
        raise ValueError(f"the drive renews C {CORRECTION_DELAY} s after each cycle end, before TG2's next tick: "
                         f"the control period ({control_period} s) must exceed that and divide the camera cycle "
                         f"({T} s)")

    def cycles_for(P: float) -> int:
        return int(math.ceil(P * (WARM_UP_PERIODS + FITTED_PERIODS))) + 1

    def run(C: np.ndarray):
        breaks = np.r_[0.0, np.arange(1, len(C)) * T + CORRECTION_DELAY]
        source = TrajectorySource(PiecewisePolynomial.ZeroOrderHold(breaks, C.T))
        poses, _ = chain.run(source, (len(C) + 0.5) * T)
        return poses

    longest = max(cycles_for(P) for P in periods)
    if baseline is None or len(baseline) < int(round((longest + 0.5) * T / dt)):
        baseline = run(np.zeros((longest, 6)))
    B = np.full((len(periods), 6, 6), np.nan + 0j)
    drives = [None] if co_excited else components
    for p, P in enumerate(periods):
        omega = 2.0 * math.pi / P
        cycles = cycles_for(P)
        n = np.arange(cycles)
        fitted = n[int(math.ceil(P * WARM_UP_PERIODS)):]
        for j in drives:
            C = np.zeros((cycles, 6))
            shape = amplitudes if j is None else amplitudes * (np.arange(6) == j)
            C[1:] = shape[None, :] * np.sin(omega * n[1:] + DRIVE_PHASE)[:, None]
            poses = run(C)
            moved = np.array([pose_difference(a, b) for a, b in zip(poses, baseline)])
            m = camera_measurement_per_cycle(moved, dt, G, multiplexing, cycles)
            u = np.vstack([np.zeros((1, 6)), np.diff(C, axis=0)])
            if j is None:
                for i in range(6):
                    B[p, i, i] = first_harmonic(m[fitted, i], omega, fitted) / first_harmonic(
                        u[fitted, i], omega, fitted)
            else:
                B[p, :, j] = first_harmonic(m[fitted], omega, fitted) / first_harmonic(u[fitted, j], omega, fitted)
    return B, baseline


def interpolate_response(omegas, B: np.ndarray, fine) -> np.ndarray:
    """B (len(omegas), d, d) interpolated (real and imaginary parts, linearly) at ``fine``."""
    omegas = np.asarray(omegas, dtype=float)
    order = np.argsort(omegas)
    omegas, B = omegas[order], np.asarray(B)[order]
    d = B.shape[1]
    out = np.empty((len(fine), d, d), complex)
    for i in range(d):
        for j in range(d):
            out[:, i, j] = np.interp(fine, omegas, B[:, i, j].real) + 1j * np.interp(fine, omegas, B[:, i, j].imag)
    return out


def harmonic_balance(omegas, B: np.ndarray, L: np.ndarray) -> list[tuple[float, float]]:
    """The (k, period [cycles]) at which det[(1 - z^-1)(I - k B) + k z^-1 L] = 0 has a
    solution on z = e^{j omega}, omega over the ascending grid ``omegas`` [rad per cycle],
    B (len(omegas), d, d) there, L (d, d); smallest k first.

    Rewritten, 1/k is an eigenvalue mu of B(e^{j omega}) - L / (e^{j omega} - 1); a
    solution is a real, positive mu: each eigenvalue is followed over the grid (matched
    to its nearest one at the previous omega; no continuity check, so the grid must be
    fine enough that tracks do not swap) and its imaginary part's sign changes are
    interpolated linearly. At omega = pi (period 2) a real B gives a real matrix, and
    its real eigenvalues are solutions there."""
    omegas = np.asarray(omegas, dtype=float)
    if omegas.ndim != 1 or len(omegas) < 2 or np.any(np.diff(omegas) <= 0.0):
        raise ValueError("omegas must be an ascending grid of at least two frequencies")
    tracks = []
    for omega, response in zip(omegas, B):
        if omega == math.pi and np.all(np.imag(response) == 0.0):
            # z = -1 exactly: a real matrix, whose real eigenvalues are real (a period-2
            # solution needs no sign change).
            mu = np.linalg.eigvals(np.real(response) + 0.5 * L).astype(complex)
        else:
            mu = np.linalg.eigvals(response - L / (np.exp(1j * omega) - 1.0))
        if tracks:
            free = list(range(len(mu)))
            order = []
            for previous in tracks[-1]:
                nearest = min(free, key=lambda i: abs(mu[i] - previous))
                order.append(nearest)
                free.remove(nearest)
            mu = mu[order]
        tracks.append(mu)
    tracks = np.array(tracks)
    solutions = []
    for track in tracks.T:
        imaginary = track.imag
        crossings = [(a, 0.0) for a in range(len(omegas)) if imaginary[a] == 0.0]  # real there (e.g. at pi)
        crossings += [(a, imaginary[a] / (imaginary[a] - imaginary[a + 1])) for a in range(len(omegas) - 1)
                      if imaginary[a] * imaginary[a + 1] < 0.0]
        for a, f in crossings:
            b = min(a + 1, len(omegas) - 1)
            mu = track[a] + f * (track[b] - track[a])
            if mu.real > 0.0:
                solutions.append((1.0 / mu.real, 2.0 * math.pi / (omegas[a] + f * (omegas[b] - omegas[a]))))
    return sorted(solutions)
