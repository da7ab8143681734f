"""The stability verdict judged from the loop's dynamics (optiguide.analysis.verdict):
constructed tracking-error traces with known poles, sampled every 10 ms with the visual
loop switched on at 1 s, must get the verdict their poles imply - independent of the
noise seed - and malformed input must be refused with a clear message."""

import json
import math

import numpy as np
import pytest

from optiguide.analysis.verdict import (
    RHO_UNSTABLE, RULE, StabilityVerdict, combine_seed_verdicts, judge_stability,
)

CONTROL_PERIOD_S = 0.01
CAMERA_CYCLE_S = 0.1
LOOP_ON_S = 1.0
SEEDS = (0, 1, 2, 3, 4)


def _time(duration_s: float) -> np.ndarray:
    return np.arange(int(round(duration_s / CONTROL_PERIOD_S)) + 1) * CONTROL_PERIOD_S


def _error_in(component_index: int, values: np.ndarray) -> np.ndarray:
    """A (n, 6) error with ``values`` in one component and zeros elsewhere."""
    error = np.zeros((len(values), 6))
    error[:, component_index] = values
    return error


def _per_cycle_record(count: int):
    """(time, cycle): the control periods of a record of ``count`` per-cycle samples that
    starts after the settling window, and the sample each period holds."""
    time = _time(LOOP_ON_S + 0.5 + 0.1 * (count - 1))
    start = LOOP_ON_S + 0.5
    cycle = np.clip(np.floor((time - start) / CAMERA_CYCLE_S + 1e-9).astype(int), 0, count - 1)
    return time, cycle


def _held_per_cycle(time: np.ndarray, per_cycle: np.ndarray) -> np.ndarray:
    """Per-cycle values (cycle k at LOOP_ON_S + k * 0.1 s) held for the 10 ms samples of
    that cycle - the robot follows one correction per camera cycle; before loop-on the
    first value."""
    cycle = np.floor((time - LOOP_ON_S) / CAMERA_CYCLE_S + 1e-9).astype(int)
    held = per_cycle[np.clip(cycle, 0, len(per_cycle) - 1)]
    held[time < LOOP_ON_S] = per_cycle[0]
    return held


def _cycle_count(time: np.ndarray) -> int:
    return int((time[-1] - LOOP_ON_S) / CAMERA_CYCLE_S) + 2


def _ar2_noise(cycles: int, rng, pole: complex, drive_sigma: float, warmup: int = 100) -> np.ndarray:
    """x(n) = 2 Re(p) x(n-1) - |p|^2 x(n-2) + w(n): a loop with the pole pair p, p*
    driven by white noise (the camera noise entering through the corrections)."""
    a1, a2 = 2 * pole.real, -abs(pole) ** 2
    drive = rng.normal(0.0, drive_sigma, cycles + warmup)
    x = np.zeros(cycles + warmup)
    for n in range(2, cycles + warmup):
        x[n] = a1 * x[n - 1] + a2 * x[n - 2] + drive[n]
    return x[warmup:]


def _noisy_limit_cycle(cycles: int, rng, angle_rad: float, amplitude_mm: float,
                       drive_sigma: float) -> np.ndarray:
    """The same pole pair's angle but radius 1 at the oscillation amplitude: a state
    rotated by the pole angle each cycle and scaled by 1 + 0.05 (1 - (|s| / A)^2)
    (|z| > 1 when small, < 1 when large, = 1.0 on the limit cycle), driven by noise."""
    rotation = np.array([[math.cos(angle_rad), -math.sin(angle_rad)],
                         [math.sin(angle_rad), math.cos(angle_rad)]])
    state = np.array([amplitude_mm, 0.0])
    out = np.zeros(cycles)
    for n in range(cycles):
        radius_gain = 1.0 + 0.05 * (1.0 - (np.linalg.norm(state) / amplitude_mm) ** 2)
        state = radius_gain * (rotation @ state) + rng.normal(0.0, drive_sigma, 2)
        out[n] = state[0]
    return out


STABLE_POLE = complex(0.6, 0.3)  # |z| = 0.671, period 13.5 cycles


def test_decaying_oscillation_is_stable_with_its_pole():
    time = _time(30.0)
    since_on = np.maximum(time - LOOP_ON_S, 0.0)
    decay_per_s = math.log(0.8) / CAMERA_CYCLE_S           # |z| = 0.8 per cycle
    omega = 2 * math.pi / (6 * CAMERA_CYCLE_S)              # period 6 cycles
    rng = np.random.default_rng(11)
    x = 5.0 * np.exp(decay_per_s * since_on) * np.cos(omega * since_on) + rng.normal(0, 0.02, len(time))
    verdict = judge_stability(time, _error_in(0, x), LOOP_ON_S)
    assert verdict.stable and verdict.verdict == "stable", verdict.reason
    assert verdict.decided_by == "dominant pole"
    assert verdict.component == "x"
    assert abs(verdict.pole_radius - 0.8) < 0.05, verdict.reason
    assert abs(verdict.pole_period_cycles - 6.0) < 0.5, verdict.reason
    assert not verdict.diverged


def test_constant_amplitude_limit_cycle_is_unstable():
    time = _time(30.0)
    rng = np.random.default_rng(12)
    y = 1.5 * np.sin(2 * math.pi * time / 0.6) + rng.normal(0, 0.01, len(time))
    verdict = judge_stability(time, _error_in(1, y), LOOP_ON_S)
    assert not verdict.stable and verdict.verdict == "unstable", verdict.reason
    assert verdict.decided_by == "dominant pole"
    assert verdict.component == "y"
    assert verdict.pole_radius >= RHO_UNSTABLE
    assert abs(verdict.pole_period_cycles - 6.0) < 0.3, verdict.reason
    # The envelope alone cannot see it: a constant amplitude neither grows nor decays.
    assert 0.7 < verdict.envelope_ratio < 1.4
    assert "unstable: dominant pole |z| =" in verdict.reason and "in y" in verdict.reason


def test_clean_sinusoid_is_unstable_although_higher_orders_are_collinear():
    """A noise-free sinusoid spans only two lags: AR(3), AR(4) are singular, AR(2) is exact."""
    time = _time(20.0)
    gamma = 0.5 * np.sin(2 * math.pi * time / 0.8)
    verdict = judge_stability(time, _error_in(5, gamma), LOOP_ON_S)
    assert not verdict.stable and verdict.component == "gamma", verdict.reason
    assert abs(verdict.pole_radius - 1.0) < 0.01 and abs(verdict.pole_period_cycles - 8.0) < 0.2


def test_growing_oscillation_is_unstable_before_it_diverges():
    time = _time(25.0)
    since_on = np.maximum(time - LOOP_ON_S, 0.0)
    rng = np.random.default_rng(13)
    z = 0.3 * np.exp(0.1 * since_on) * np.sin(2 * math.pi * since_on / 0.7) + rng.normal(0, 0.02, len(time))
    verdict = judge_stability(time, _error_in(2, z), LOOP_ON_S)
    assert not verdict.diverged and verdict.max_position_error_mm < 100.0
    assert not verdict.stable, verdict.reason
    assert verdict.pole_radius > 1.0, verdict.reason          # 1.01 per cycle
    assert verdict.growth_rate_per_s > 0.05 and verdict.envelope_ratio > 1.5


def test_divergent_ramp_is_unstable_and_diverged():
    time = _time(20.0)
    x = np.where(time > LOOP_ON_S, 8.0 * (time - LOOP_ON_S), 0.0)  # 152 mm at the end
    verdict = judge_stability(time, _error_in(0, x), LOOP_ON_S)
    assert verdict.diverged and not verdict.stable, verdict.reason
    assert verdict.decided_by == "divergence" and verdict.reason.startswith("unstable: diverged")
    # A large angle error diverges too, and an error before loop-on does not count.
    angle = np.where(time > 5.0, 25.0, 0.0)
    assert judge_stability(time, _error_in(3, angle), LOOP_ON_S).diverged
    before = np.where(time < LOOP_ON_S, 150.0, 0.0)
    assert not judge_stability(time, _error_in(0, before), LOOP_ON_S).diverged


@pytest.mark.parametrize("period_s", [0.05, 0.1])
def test_a_record_sampled_at_the_longest_control_periods_is_judged(period_s):
    """controller.period may be 50 or 100 ms (any divisor of the camera cycle), and the
    record is written once per control period. One sample per cycle is what the
    resampling takes (found in review: the bound was half a cycle, so these were never
    judged, a diverging run included; 50 ms by rounding)."""
    time = np.arange(int(round(12.0 / period_s)) + 1) * period_s
    x = np.where(time > LOOP_ON_S, 12.0 * (time - LOOP_ON_S), 0.0)  # 132 mm at the end
    diverging = judge_stability(time, _error_in(0, x), LOOP_ON_S)
    assert diverging.diverged and diverging.decided_by == "divergence", diverging.reason
    cycles = np.floor((time - LOOP_ON_S) / CAMERA_CYCLE_S + 1e-9)
    ringing = np.where(time > LOOP_ON_S, 2.0 * 0.8 ** cycles * np.cos(np.pi / 3 * cycles), 0.0)
    decaying = judge_stability(time, _error_in(0, ringing), LOOP_ON_S)
    assert decaying.stable and decaying.decided_by != "divergence", decaying.reason
    with pytest.raises(ValueError, match="too coarse"):
        judge_stability(time[::3], _error_in(0, x[::3]), LOOP_ON_S)


def test_divergence_is_judged_even_when_the_run_is_too_short_for_dynamics():
    time = _time(2.0)
    x = np.where(time > LOOP_ON_S, 200.0 * (time - LOOP_ON_S), 0.0)
    verdict = judge_stability(time, _error_in(0, x), LOOP_ON_S)
    assert verdict.diverged and not verdict.stable
    assert math.isnan(verdict.pole_radius)


@pytest.mark.parametrize("seed", SEEDS)
def test_noise_driven_stable_ar2_loop_is_stable_with_its_pole(seed):
    """40 s (390 cycles): the fitted radius then scatters by 0.035 (1 sigma) over seeds,
    about 1 % of seeds fall outside +-0.1 (2 % at 30 s) - estimation error, not a bias
    (the mean over 300 seeds is 0.670); the verdict is stable for every seed."""
    time = _time(40.0)
    rng = np.random.default_rng(seed)
    per_cycle = _ar2_noise(_cycle_count(time), rng, STABLE_POLE, drive_sigma=0.25)
    per_cycle *= 0.5 / per_cycle.std()                    # 0.5 mm level
    verdict = judge_stability(time, _error_in(0, _held_per_cycle(time, per_cycle)), LOOP_ON_S)
    assert verdict.stable, verdict.reason
    assert abs(verdict.pole_radius - abs(STABLE_POLE)) < 0.1, verdict.reason


@pytest.mark.parametrize("seed", SEEDS)
def test_noise_driven_undamped_pole_pair_is_unstable(seed):
    time = _time(30.0)
    rng = np.random.default_rng(100 + seed)
    per_cycle = _noisy_limit_cycle(_cycle_count(time), rng, np.angle(STABLE_POLE),
                                   amplitude_mm=1.0, drive_sigma=0.1)
    verdict = judge_stability(time, _error_in(0, _held_per_cycle(time, per_cycle)), LOOP_ON_S)
    assert not verdict.stable, verdict.reason
    assert verdict.pole_radius >= RHO_UNSTABLE
    assert abs(verdict.pole_period_cycles - 2 * math.pi / np.angle(STABLE_POLE)) < 1.5


def test_seed_verdicts_agree_for_a_clearly_stable_and_a_clearly_unstable_loop():
    time = _time(30.0)
    cycles = _cycle_count(time)
    stable_runs, unstable_runs = [], []
    for seed in SEEDS:
        rng = np.random.default_rng(200 + seed)
        stable_runs.append(judge_stability(
            time, _error_in(0, _held_per_cycle(time, _ar2_noise(cycles, rng, STABLE_POLE, 0.25))), LOOP_ON_S))
        unstable_runs.append(judge_stability(
            time, _error_in(0, _held_per_cycle(time, _noisy_limit_cycle(cycles, rng, 0.5, 1.0, 0.1))),
            LOOP_ON_S))
    assert combine_seed_verdicts(stable_runs)["verdict"] == "stable"
    assert combine_seed_verdicts(unstable_runs)["verdict"] == "unstable"


def test_settled_signal_stuck_in_the_deadband_is_stable():
    """Rings down from loop-on (2 mm, |z| = 0.7), then the deadband freezes it once a
    cycle moves it by less than 0.1 mm, at a non-zero value; in y a
    deadband creep (a 5 um nudge every 3 s), which as a fitted sequence is a random walk
    (|z| = 1) but far below the oscillation floor."""
    time = _time(30.0)
    cycles = _cycle_count(time)
    n = np.arange(cycles)
    ring_down = 2.0 * 0.7**n * np.cos(2 * math.pi * n / 6)   # sticks at cycle 6
    stick = int(np.argmax(np.abs(np.diff(ring_down)) < 0.1)) + 1
    ring_down[stick:] = ring_down[stick]
    creep = 0.2 + 0.005 * (n // 30)
    error = np.zeros((len(time), 6))
    error[:, 0] = _held_per_cycle(time, ring_down)
    error[:, 1] = _held_per_cycle(time, creep)
    tail = time > LOOP_ON_S + 2.0
    assert np.all(error[tail, 0] == error[-1, 0])           # exactly constant
    verdict = judge_stability(time, error, LOOP_ON_S)
    assert verdict.stable, verdict.reason
    assert verdict.decided_by == "no oscillation", verdict.reason
    assert not any(fit.counted for fit in verdict.components)


def _lagging(velocity: np.ndarray, seed: int) -> np.ndarray:
    """A first-order lag (0.2 s) of -200 mm per m/s of the object's velocity, plus
    0.05 mm of noise: a stable loop following the object."""
    lag = np.zeros_like(velocity)
    time_constant_s = 0.2
    for k in range(1, len(velocity)):
        lag[k] = lag[k - 1] + CONTROL_PERIOD_S / time_constant_s * (-200.0 * velocity[k] - lag[k - 1])
    return lag + np.random.default_rng(seed).normal(0, 0.05, len(velocity))


def test_constant_speed_lag_is_not_read_as_oscillation():
    """The error lags the moving object by ~20 mm while it moves at 0.1 m/s (5-20.5 s)
    and returns when it stops; with the speed as the ARX input that trend is explained,
    leaving the lag's real pole (0.61) and the noise."""
    time = _time(30.0)
    speed = 0.1 * np.clip(np.minimum((time - 5.0) / 0.5, (20.5 - time) / 0.5), 0.0, 1.0)
    x = _lagging(speed, 14)
    verdict = judge_stability(time, _error_in(0, x), LOOP_ON_S, speed)
    assert verdict.stable, verdict.reason
    assert verdict.pole_radius < 0.8, verdict.reason
    assert verdict.components[0].input_order > 0


def test_a_lag_that_reverses_with_the_motion_needs_the_signed_velocity():
    """B -> A then A -> B: the lag is -200 mm per m/s of *signed* velocity, so it flips
    sign with the motion. The signed velocity explains it (the lag's real pole, 0.61);
    the speed |v| cannot, and the fit then reads the flip as a slow real root near 1,
    an 'undamped' loop that is not there (the verdict's callers pass the velocity)."""
    time = _time(30.0)
    ramp = 0.5
    out = np.clip(np.minimum((time - 5.0) / ramp, (11.0 - time) / ramp), 0.0, 1.0)
    back = np.clip(np.minimum((time - 14.0) / ramp, (20.0 - time) / ramp), 0.0, 1.0)
    velocity = 0.1 * (out - back)
    x = _lagging(velocity, 15)
    signed = judge_stability(time, _error_in(0, x), LOOP_ON_S, velocity)
    assert signed.stable, signed.reason
    assert signed.pole_radius < 0.8, signed.reason
    unsigned = judge_stability(time, _error_in(0, x), LOOP_ON_S, np.abs(velocity))
    assert unsigned.pole_radius > signed.pole_radius + 0.1, (signed.reason, unsigned.reason)


def test_envelope_decides_when_the_run_is_too_short_for_an_arx_fit():
    time = _time(4.0)                                        # 25 cycles after settling
    since_on = np.maximum(time - LOOP_ON_S, 0.0)
    growing = 0.2 * np.exp(1.0 * since_on) * np.sin(2 * math.pi * since_on / 0.6)
    verdict = judge_stability(time, _error_in(0, growing), LOOP_ON_S)
    assert verdict.decided_by == "envelope" and not verdict.stable, verdict.reason
    assert verdict.envelope_ratio >= 2.0 and verdict.growth_rate_per_s > 0
    steady = 0.5 * np.sin(2 * math.pi * time / 0.6)
    verdict = judge_stability(time, _error_in(0, steady), LOOP_ON_S)
    assert verdict.decided_by == "envelope" and verdict.stable, verdict.reason
    # Growing, but by less than the rule's factor 2 over the windows: not judged
    # unstable by the envelope (a review's mutation to 1.2 passed every test).
    slow = 0.2 * np.exp(0.3 * since_on) * np.sin(2 * math.pi * since_on / 0.6)
    verdict = judge_stability(time, _error_in(0, slow), LOOP_ON_S)
    assert verdict.decided_by == "envelope" and 1.25 < verdict.envelope_ratio < 2.0, verdict.reason
    assert verdict.growth_rate_per_s > 0 and verdict.stable, verdict.reason


def test_combine_seed_verdicts_mixed_is_marginal():
    time = _time(20.0)
    rng = np.random.default_rng(15)
    stable = judge_stability(time, _error_in(0, rng.normal(0, 0.3, len(time))), LOOP_ON_S)
    unstable = judge_stability(time, _error_in(0, 1.5 * np.sin(2 * math.pi * time / 0.6)), LOOP_ON_S)
    assert stable.stable and not unstable.stable
    combined = combine_seed_verdicts([stable, unstable, stable])
    assert combined["verdict"] == "marginal"
    assert combined["stable_count"] == 2 and combined["runs"] == 3
    assert combined["pole_radius_min"] == pytest.approx(stable.pole_radius)
    assert combined["pole_radius_max"] == pytest.approx(unstable.pole_radius)
    assert combine_seed_verdicts([unstable, unstable])["verdict"] == "unstable"
    with pytest.raises(ValueError, match="at least one"):
        combine_seed_verdicts([])


def test_verdict_is_frozen_and_json_ready():
    time = _time(10.0)
    verdict = judge_stability(time, np.zeros((len(time), 6)), LOOP_ON_S)
    assert isinstance(verdict, StabilityVerdict)
    with pytest.raises(AttributeError):
        verdict.stable = False
    as_dict = verdict.to_dict()
    text = json.dumps(as_dict, allow_nan=False)               # NaN -> None, inf -> "inf"
    assert json.loads(text)["verdict"] == "stable"
    assert as_dict["pole_radius"] is None or isinstance(as_dict["pole_radius"], float)
    assert "0.97" in RULE and "100 mm" in RULE


@pytest.mark.parametrize("change, message", [
    (lambda t, e, s: (t, e[:, :5], s), "shape"),
    (lambda t, e, s: (t[:-1], e, s), "samples"),
    (lambda t, e, s: (t, np.where(np.arange(len(t))[:, None] == 50, np.nan, e), s), "non-finite"),
    (lambda t, e, s: (t, e, s[:-1]), "object_velocity"),
    (lambda t, e, s: (t[::-1], e, s), "increasing"),
    (lambda t, e, s: (t[:200], e[:200], s[:200]), "too short"),
])
def test_malformed_input_is_refused_with_a_clear_message(change, message):
    time = _time(10.0)
    error = np.zeros((len(time), 6))
    speed = np.zeros(len(time))
    bad_time, bad_error, bad_speed = change(time, error, speed)
    with pytest.raises(ValueError, match=message):
        judge_stability(bad_time, bad_error, LOOP_ON_S, bad_speed)


def _logistic_chaos(cycles: int, amplitude_mm: float) -> np.ndarray:
    """A deterministic, irregular, non-decaying per-cycle sequence (the logistic map at
    r = 3.9, centred): what an ARX fit reads as a damped noise-driven process."""
    x = np.empty(cycles)
    value = 0.3
    for n in range(cycles):
        value = 3.9 * value * (1.0 - value)
        x[n] = value
    return amplitude_mm * (x - x.mean()) / x.std()


def test_a_noise_free_irregular_oscillation_that_does_not_decay_is_unstable():
    """Rule 4: without excitation a stable loop's error decays to nothing; an irregular
    oscillation that keeps its amplitude is self-sustained, whatever the ARX pole says."""
    time = _time(16.0)
    error = _error_in(0, _held_per_cycle(time, _logistic_chaos(_cycle_count(time), 0.5)))
    with_noise = judge_stability(time, error, LOOP_ON_S)
    assert with_noise.stable, "with excitation it may be noise: the ARX pole decides " + with_noise.reason
    assert with_noise.pole_radius < RHO_UNSTABLE
    verdict = judge_stability(time, error, LOOP_ON_S, noise_free=True)
    assert not verdict.stable and verdict.decided_by == "sustained oscillation", verdict.reason
    assert "self-sustained" in verdict.reason and "x" in verdict.reason


def test_a_noise_free_decaying_oscillation_is_stable():
    time = _time(16.0)
    cycles = np.arange(_cycle_count(time))
    decaying = 2.0 * 0.85 ** cycles * np.cos(2 * math.pi * cycles / 6.0)
    verdict = judge_stability(time, _error_in(1, _held_per_cycle(time, decaying)), LOOP_ON_S, noise_free=True)
    assert verdict.stable, verdict.reason
    # The same amplitude sustained is not:
    sustained = 2.0 * np.cos(2 * math.pi * cycles / 6.0 + 0.3 * np.sin(0.37 * cycles))
    verdict = judge_stability(time, _error_in(1, _held_per_cycle(time, sustained)), LOOP_ON_S, noise_free=True)
    assert not verdict.stable, verdict.reason


# Per camera cycle after the settling window: the x error [mm] and the slide's velocity
# [mm/s] of fast_short with the feed-forward controller and the colour camera at
# 100 mm/s, noise-free (recorded 2026-12-16): a steady 1.2 mm lag, an overshoot of
# 4-6 mm at each stop, then rest; no oscillation.
_COLOUR_STOPS_X_MM = [
    0.672, 1.23, 1.264, 1.221, 1.212, 1.212, 1.211, 1.208, 1.206, 1.205, 1.202, 1.201, 1.198,
    1.195, 1.193, 1.189, 1.186, 1.182, 1.177, 4.222, 5.695, 3.36, 1.615, 0.551, 0.013, -0.032,
    -0.005, 0.001, -0.001, -0.002, -0.003, -0.001, -0.0, -0.001, -0.002, -0.002, -0.002, -0.001,
    -0.002, -0.001, 1.948, 5.058, 2.814, 0.77, -0.49, -1.118, -1.239, -1.196, -1.182, -1.182,
    -1.182, -1.179, -1.178, -1.176, -1.175, -1.175, -1.174, -1.174, -1.173, -1.173, -1.173,
    -1.175, -1.176, -3.169, -6.341, -3.94, -1.984, -0.738, -0.099, 0.037, 0.007, -0.002, -0.001,
    0.0, -0.001, -0.002, -0.002, -0.002, -0.002, -0.002, -0.002, -0.002, -0.002, -0.002]
_COLOUR_STOPS_V_MM_S = [100] * 18 + [99, 21] + [0] * 20 + [-59] + [-100] * 22 + [-41] + [0] * 20


def test_a_root_outside_the_circle_is_not_taken_from_a_decaying_record():
    """Least squares put a root at -1.22 (period 2) into the record above to absorb the
    stops' overshoots; the record has no alternating mode that grows (its period-2
    content is the stops' and ends at 0.002 mm), so that fit is not admitted and the
    next-best one (the lag's real pole) decides: stable. An alternating mode growing
    2 % or 5 % per cycle added to the record, whose own amplitude does grow, still reads
    as unstable, with or without noise (the record ends at rest, so the component's
    envelope alone would have hidden it: found in review). (1 % per cycle from 0.01 mm,
    0.023 mm at the end, is not told from the stops' own period-2 content.)"""
    from optiguide.analysis.arx_pole import component_pole

    x = np.array(_COLOUR_STOPS_X_MM)
    v = np.array(_COLOUR_STOPS_V_MM_S) * 1e-3
    assert len(x) == len(v)
    status, radius, period, _, _ = component_pole(x, v)
    assert status == "fitted" and radius > 1.2 and period == 2.0      # the artefact
    time, cycle = _per_cycle_record(len(x))
    verdict = judge_stability(time, _error_in(0, x[cycle]), LOOP_ON_S, v[cycle], noise_free=True)
    assert verdict.stable, verdict.reason
    assert verdict.pole_radius < 0.8, verdict.reason
    # The same stops with an alternating mode growing on top of them.
    n = np.arange(len(x))
    noise = np.random.default_rng(19).normal(0.0, 0.02, len(time))
    for growth in (1.02, 1.05):
        growing = x + 0.01 * growth**n * (-1.0) ** n
        for noise_free in (True, False):
            error = growing[cycle] + (0.0 if noise_free else noise)
            verdict = judge_stability(time, _error_in(0, error), LOOP_ON_S, v[cycle],
                                      noise_free=noise_free)
            assert not verdict.stable, (growth, noise_free, verdict.reason)
            assert verdict.pole_period_cycles == 2.0 and verdict.pole_radius > 1.0, verdict.reason


# Per camera cycle after the settling window: the x error [mm] and the slide's velocity
# [0.1 mm/s] of Exp. 1 with the feed-forward controller, the colour camera, Vel/Acc 100 %
# and TG2's limits along the path, noise-free (recorded 2026-12-17; the noise-free twin
# of the runs in docs/tracking.md): the moves' starts and stops leave 1.9-3.4 mm for a
# few cycles, the error is 0.05-0.09 mm or 0.001 mm in between; no oscillation.
_COLOUR_EXP1_X_MM = [
    0.0644, 0.0501, 0.0548, 0.0566, 0.056, 0.0565, 0.056, 0.0559, 0.0548, 0.0544, 0.0541, 0.0541,
    0.0536, 0.0533, 0.0536, 0.0533, 0.0535, 0.0536, 0.0533, 0.0538, 0.0531, 0.0529, 0.0524, 0.0521,
    0.0519, 0.052, 0.0516, 0.0512, 0.0513, 0.0516, 0.0515, 0.051, 0.0509, 0.0513, 0.0513, 0.0515,
    0.0515, 0.0514, 0.0521, 0.0517, 0.0511, 0.0521, 0.0523, 0.0526, 0.0527, 0.0528, 0.0528, 0.0529,
    0.0531, 0.0559, 1.8588, 1.2735, -0.0443, -0.0816, -0.0039, 0.0037, -0.0007, -0.0012, -0.0011, -0.0011,
    -0.0013, -0.0014, -0.0007, -0.0012, -0.0009, -0.0011, -0.0008, -0.001, -0.0009, -0.001, -0.0011, -0.0009,
    -0.0011, -0.0008, -0.0011, -0.0007, -0.0009, -0.0008, -0.0007, -0.0008, -0.0006, -2.0638, -2.9126, -0.3296,
    0.2597, 0.124, 0.0696, 0.0759, 0.0782, 0.0776, 0.0768, 0.0766, 0.0767, 0.0768, 0.076, 0.0758,
    0.0754, 0.0755, 0.0751, 0.0746, 0.0729, 0.0727, 0.0721, 0.0713, 0.071, 0.0696, 0.0689, 0.0673,
    0.0665, 0.0661, 0.0647, 0.398, 2.765, 1.78, -0.0237, -0.1316, -0.0068, 0.0045, -0.0005, -0.0015,
    -0.0013, -0.0013, -0.0013, -0.0013, -0.0012, -0.0012, -0.0012, -0.0014, -0.0013, -0.0014, -0.0012, -0.0013,
    -0.0011, -0.0012, -0.0011, -0.0013, -0.0012, -0.0011, -0.0012, -0.001, -0.0011, -0.001, -0.001, 1.5948,
    3.3549, 2.0818, -0.1937, -0.2274, -0.0924, -0.0813, -0.0858, -0.0898, -0.0882, -0.0854, -0.0839, -0.0805,
    -0.0788, -0.0779, -0.077, -0.0764, -0.0752, -0.0745, -0.0742, -0.075, -0.0769, -0.0773, -1.7271, -3.3702,
    -1.823, 0.081, 0.1376, 0.0026, -0.0055, -0.0017, -0.0017, -0.0008, -0.0007, -0.0006, -0.0005, -0.0002,
    0.0004, -0.0005, 0.0005, -0.0008, -0.0002, -0.0005, -0.0004, 0.0001, -0.0001, -0.0004, 0.0011, -0.0002,
    -0.0004, -0.0002, -0.002, -0.0001, 0.0004, 0.0008,
]
_COLOUR_EXP1_V_TENTH_MM_S = [500] * 49 + [479] + [31] + [0] * 29 + [1] + [520] + [751] + [750] * 28 + [565] + [63] + [0] * 30 + [-437] + [-937] + [-1000] * 21 + [-563] + [-63] + [0] * 30


def test_a_root_outside_the_circle_is_not_taken_from_a_mode_seen_only_at_starts_and_stops():
    """Least squares put a root at -1.21 (period 2) into the record above; its period-2
    content is up to 0.14 mm in the windows of the moves' starts and stops, where the
    slide's velocity changes, and 1e-4 mm wherever it had stood still for a window, below
    the oscillation floor: a growing mode of the loop would show there. With the floor the
    fit is not admitted and the next-best one decides: stable. The same record with an
    alternating mode growing 1 % or 2 % per cycle from 0.01 mm added is still read as
    unstable by its pole (it passes the floor where the velocity stands still; 5 % would
    diverge), and so is a sustained one just above the floor."""
    from optiguide.analysis.arx_pole import component_pole

    x = np.array(_COLOUR_EXP1_X_MM)
    v = np.array(_COLOUR_EXP1_V_TENTH_MM_S) * 1e-4
    assert len(x) == len(v)
    status, radius, period, _, _ = component_pole(x, v, 10)
    assert status == "fitted" and radius > 1.2 and period == 2.0      # without the floor
    status, radius, _, _, _ = component_pole(x, v, 10, 0.02)
    assert status == "fitted" and radius < 0.8, (status, radius)
    time, cycle = _per_cycle_record(len(x))
    verdict = judge_stability(time, _error_in(0, x[cycle]), LOOP_ON_S, v[cycle], noise_free=True)
    assert verdict.stable, verdict.reason
    n = np.arange(len(x))
    for growth in (1.01, 1.02):
        growing = x + 0.01 * growth**n * (-1.0) ** n
        verdict = judge_stability(time, _error_in(0, growing[cycle]), LOOP_ON_S, v[cycle], noise_free=True)
        assert not verdict.stable and verdict.pole_radius > 1.0, (growth, verdict.reason)
    # A sustained alternation just above the floor (0.02 mm of per-cycle change is an
    # amplitude of 0.01 mm at period 2) is not hidden; one below it is not a mode.
    sustained = x + 0.012 * (-1.0) ** n
    verdict = judge_stability(time, _error_in(0, sustained[cycle]), LOOP_ON_S, v[cycle], noise_free=True)
    assert not verdict.stable and verdict.pole_radius > 1.0, verdict.reason
    assert component_pole(x + 0.008 * (-1.0) ** n, v, 10, 0.02)[1] < 0.8


def test_a_growing_mode_is_not_hidden_by_a_quiet_rest_before_the_first_move():
    """Found in review: before the object first moves a noise-free loop is quiet whether
    it is stable or not, so those windows do not count against a growing mode. An
    alternation growing 4 % per cycle, excited by each start and stop of a program with
    a 3 s initial rest, 1.2 s rests and a 1.2 s final rest."""
    from optiguide.analysis.arx_pole import free_mode_peak

    v = [0.0] * 30
    sign = 1.0
    while len(v) < 188:
        v += [0.2 * sign] + [0.4 * sign] * 5 + [0.2 * sign] + [0.0] * 12
        sign = -sign
    v = np.array(v[:188] + [0.0] * 12)
    lag, mode = np.zeros(len(v)), np.zeros(len(v))
    for k in range(2, len(v)):
        lag[k] = 0.5 * lag[k - 1] + 0.5 * v[k - 1]
        mode[k] = -1.04 * mode[k - 1] + 0.2 * (v[k - 1] - v[k - 2])
    # Before the first start the loop settles from an earlier offset (not held still).
    x = lag + mode + np.where(np.arange(len(v)) < 30, 0.001 * 0.9 ** np.arange(len(v)), 0.0)
    assert np.isnan(free_mode_peak(x, v, math.pi, 10))   # no window counts as free
    time, cycle = _per_cycle_record(len(x))
    verdict = judge_stability(time, _error_in(0, x[cycle]), LOOP_ON_S, v[cycle], noise_free=True)
    assert not verdict.stable and verdict.pole_radius > 1.0, verdict.reason


# Per camera cycle after the settling window: beta [deg] and the slide's velocity
# [0.1 mm/s] of fast_long with the seed's controller at 148 mm/s, noise-free (recorded
# 2026-12-16): beta lags +-5 deg while the object moves and is held at -1.38 deg at A
# and +1.09 deg at C, inside the 1.5 deg deadband.
_HELD_BETA_DEG = [
    -4.7334, -4.3407, -4.0983, -4.06, -4.1286, -4.3359, -4.446, -4.5639, -4.6754, -4.7715,
    -4.8493, -4.9101, -4.9568, -4.9917, -5.0175, -5.0359, -5.0486, -5.0578, -5.0635,
    -5.0684, -5.0693, -5.0679, -5.0694, -5.0733, -5.0797, -5.0837, -5.0876, -5.0898,
    -5.0822, -5.0922, -5.0936, -4.8272, -2.9663, -1.428, -1.3985, -1.3841, -1.3827, -1.3828,
    -1.3828, -1.3828, -1.3828, -1.3828, -1.3828, -1.3828, -1.3828, -1.3828, -1.3828,
    -1.3828, -1.3828, -1.3828, -1.3828, -1.3828, -1.3828, -1.1749, 0.4515, 2.0991, 3.8118,
    5.1365, 5.2501, 5.2652, 5.2628, 5.2556, 5.2456, 5.2349, 5.2239, 5.2148, 5.2058, 5.1985,
    5.1934, 5.1899, 5.1901, 5.1921, 5.1897, 5.1793, 5.1754, 5.1645, 5.1517, 5.1347, 5.1121,
    5.0831, 5.0336, 4.9363, 4.9233, 4.8711, 4.7946, 4.7005, 4.5859, 4.4463, 4.1622, 2.0737,
    0.0838, 0.84, 1.5399, 1.1685, 1.0934, 1.0934, 1.0934, 1.0934, 1.0934, 1.0934, 1.0934,
    1.0934, 1.0934, 1.0934, 1.0934, 1.0934, 1.0934, 1.0934, 1.0934]
_HELD_BETA_V_TENTH_MM_S = [
    1481, 1481, 1481, 1481, 1481, 1481, 1481, 1481, 1481, 1481, 1481, 1481, 1481, 1481,
    1481, 1481, 1481, 1481, 1481, 1481, 1481, 1481, 1481, 1481, 1481, 1481, 1481, 1481,
    1481, 1382, 879, 379, -3, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, -118,
    -621, -1121, -1483, -1481, -1481, -1481, -1481, -1481, -1481, -1481, -1481, -1481,
    -1481, -1481, -1481, -1481, -1481, -1481, -1481, -1481, -1481, -1481, -1481, -1481,
    -1481, -1481, -1481, -1481, -1481, -1481, -1481, -1481, -1481, -1241, -740, -240, 1, 0,
    0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]


def test_an_error_held_inside_its_deadband_is_not_read_as_a_mode(monkeypatch):
    """The held stretches say only e(n) = e(n-1); fitted, they made a real root of 0.971
    ("unstable"). Left out (HELD_TOLERANCE), the moves decide: 0.935, stable."""
    from optiguide.analysis import arx_pole, verdict

    x = np.array(_HELD_BETA_DEG)
    v = np.array(_HELD_BETA_V_TENTH_MM_S) * 1e-4
    assert len(x) == len(v)
    status, radius, period, _, _ = arx_pole.component_pole(x, v, 10)
    assert status == "fitted" and radius < 0.95 and math.isinf(period), (status, radius, period)
    with monkeypatch.context() as patched:  # every row fitted: the root the rule removes
        patched.setattr(arx_pole, "HELD_TOLERANCE", -1.0)
        assert arx_pole.component_pole(x, v, 10)[1] >= verdict.RHO_UNSTABLE
    time, cycle = _per_cycle_record(len(x))
    judged = judge_stability(time, _error_in(4, x[cycle]), LOOP_ON_S, v[cycle], noise_free=True)
    assert judged.stable, judged.reason
    # A loop that keeps moving (the same record, with a small oscillation where it was
    # held) is fitted on every row, as before.
    n = np.arange(len(x))
    moving = x + np.where(v == 0.0, 0.02 * np.sin(2 * math.pi * n / 6), 0.0)
    assert arx_pole.held_rows(x, v, 4).sum() >= 20          # the record's rests are held
    assert not arx_pole.held_rows(moving, v, 4).any()


@pytest.mark.parametrize("period", [2.0, 2.05, 3.0, 6.0, 15.0, 18.0])
def test_the_mode_amplitude_does_not_depend_on_the_modes_phase(period):
    """The growth check's per-window amplitude of r^n cos(theta n + phi) over phases:
    sustained reads ~1, 2 %/cycle growth reads its true ratio (found in review:
    demodulation read 0.07 and 0.21 at a period of 2.05 cycles)."""
    from optiguide.analysis.arx_pole import mode_amplitude_ratio

    n = np.arange(80)
    theta = 2 * math.pi / period
    for phase in np.linspace(0.0, math.pi, 7):
        if period == 2.0 and abs(math.cos(phase)) < 0.3:
            continue  # at theta = pi the mode is cos(phase) (-1)^n: near pi/2 there is none
        sustained = np.cos(theta * n + phase)
        assert mode_amplitude_ratio(sustained, theta, 10) == pytest.approx(1.0, abs=0.05), phase
        growing = 1.02**n * np.cos(theta * n + phase)
        # last window (n 70..79) against the median of the earlier seven (n 30..39)
        assert mode_amplitude_ratio(growing, theta, 10) == pytest.approx(1.02**40, rel=0.1), phase


def test_a_slow_growing_oscillation_is_not_hidden_by_the_growth_check():
    """Period 18 cycles, 1 %/cycle, 0.3 -> 2.2 mm over 20 s with 0.02 mm of noise (the
    review's case, which the demodulating check called stable, |z| 0.959)."""
    time = _time(LOOP_ON_S + 0.5 + 20.0)
    since = np.maximum(time - LOOP_ON_S, 0.0) / CAMERA_CYCLE_S
    x = 0.3 * 1.01**since * np.cos(2 * math.pi * since / 18.0 + 0.7)
    x = x + np.random.default_rng(18).normal(0.0, 0.02, len(time))
    verdict = judge_stability(time, _error_in(0, x), LOOP_ON_S)
    assert not verdict.stable, verdict.reason


@pytest.mark.parametrize("period", [2.0, 6.0, 12.0])
def test_a_mode_that_decays_slowly_is_still_read_as_undamped(period):
    """A mode decaying at 0.98 per cycle (excited once, with 0.5 % noise): the growth
    check (roots outside the circle only) leaves it alone and the fit reads it undamped."""
    from optiguide.analysis import arx_pole, verdict

    rng = np.random.default_rng(int(period))
    n = np.arange(90)
    x = 2.0 * 0.98**n * np.cos(2 * math.pi * n / period + 0.4) + rng.normal(0.0, 0.01, len(n))
    status, radius, _, _, _ = arx_pole.component_pole(x, None, 10)
    assert status == "fitted" and radius >= verdict.RHO_UNSTABLE, (status, radius)


def test_a_run_whose_error_is_not_finite_is_unstable_not_unjudged():
    """(found in review: the verdict's refusal of NaN data made a blown-up run "not
    judged", and a sweep then filed it as too short)"""
    from types import SimpleNamespace

    from optiguide.experiments.closed_loop import _stability
    from optiguide.experiments.camera_stationary import reference_camera

    config, _, _ = reference_camera()
    control = SimpleNamespace(enable_time=0.5, systems={"stereo_camera": SimpleNamespace(config=config)})
    times = np.arange(1, 601) * 0.01
    error = np.zeros((600, 6))
    error[400:] = np.inf
    verdict = _stability({"time": times, "error": error, "slide": np.zeros(600)}, control)
    assert verdict["verdict"] == "unstable" and not verdict["stable"], verdict
    assert "not finite" in verdict["reason"]


@pytest.mark.parametrize("component", [0, 4])
def test_the_floor_amplitude_is_the_smallest_period_6_limit_cycle_the_verdict_counts(component):
    """gain_search.FLOOR_AMPLITUDE (the model's step size where docs/loop_stability.md
    §4.1 puts the boundary of a judged noise-free run): a constant period-6 oscillation
    per camera cycle 10 % above it (x in mm; beta at the model's 0.5 deg per mm) is
    judged unstable by its pole, 10 % below it the verdict does not count it."""
    from optiguide.analysis.gain_search import FLOOR_AMPLITUDE, FLOOR_PERIOD_CYCLES

    assert FLOOR_PERIOD_CYCLES == 6.0
    time = _time(20.0)
    unit = 1e3 if component < 3 else 0.5e3  # mm, or deg at 0.5 deg per mm, per m of step
    cycles = np.arange(_cycle_count(time))
    for scale, unstable in ((1.1, True), (0.9, False)):
        per_cycle = scale * FLOOR_AMPLITUDE * unit * np.sin(2 * math.pi * cycles / 6.0 + 0.3)
        verdict = judge_stability(time, _error_in(component, _held_per_cycle(time, per_cycle)), LOOP_ON_S)
        assert verdict.stable is not unstable, (scale, verdict.reason)
        if unstable:
            assert verdict.decided_by == "dominant pole" and verdict.pole_radius >= RHO_UNSTABLE, verdict.reason
        else:
            assert "no component oscillates above the floor" in verdict.reason, verdict.reason


def _moving_then_resting(time, stop_s):
    """The object's signed velocity: 0.1 m/s until ``stop_s``, then at rest."""
    return np.where(time < stop_s, 0.1, 0.0)


@pytest.mark.parametrize("decay, unstable", [(0.985, True), (0.95, False)])
def test_rule_4_judges_the_final_rest_only_by_its_decay_per_cycle(decay, unstable):
    """Rule 4 (found untested by a review's mutations): a noise-free record whose object
    moves until 8 s (an irregular 40 mm RMS oscillation meanwhile) and then rests, its
    oscillation at rest decaying by ``decay`` per cycle from 1 mm. 0.985 per cycle decays
    by less than the threshold's 0.97 and still ends above the floor: self-sustained. 0.95
    comes to rest. A rule that read the rest from the first motion on, or ignored the rest
    stretch, would take the moving part's large windows into the fit and read decay; a
    threshold of 1.0 instead of 0.97 would pass 0.985."""
    stop = 8.0
    time = _time(16.0)
    cycles = _cycle_count(time)
    per_cycle = _logistic_chaos(cycles, 40.0)  # large enough to outweigh the rest in a fit
    rest_cycle = np.arange(cycles) - int(round((stop - LOOP_ON_S) / CAMERA_CYCLE_S))
    at_rest = rest_cycle >= 0
    per_cycle[at_rest] = decay ** rest_cycle[at_rest] * np.cos(np.pi / 3 * rest_cycle[at_rest])
    error = _error_in(0, _held_per_cycle(time, per_cycle))
    verdict = judge_stability(time, error, LOOP_ON_S, _moving_then_resting(time, stop), noise_free=True)
    if unstable:
        assert not verdict.stable and verdict.decided_by == "sustained oscillation", verdict.reason
    else:
        assert verdict.decided_by != "sustained oscillation", verdict.reason


def test_divergence_is_judged_on_the_position_norm():
    """Rule 1 bounds |(x, y, z)|, not each component (a review's mutation passed every
    test): 60 mm on each axis is 104 mm."""
    time = _time(12.0)
    ramp = np.clip(60.0 * (time - LOOP_ON_S) / 5.0, 0.0, 60.0)
    error = np.zeros((len(time), 6))
    error[:, :3] = ramp[:, None]
    verdict = judge_stability(time, error, LOOP_ON_S)
    assert verdict.diverged and "103.9 mm" in verdict.reason, verdict.reason
    error[:, 1:3] = 0.0
    assert not judge_stability(time, error, LOOP_ON_S).diverged
