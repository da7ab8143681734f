"""The two-model (IMM) object-motion estimator (optiguide/estimation_imm.py) on synthetic
motion, against the single filter and the truth that generated it."""

import dataclasses

import numpy as np
import pytest

from optiguide.estimation import ObjectMotionFilterConfig, ObjectMotionState, so3_exp, update_cycle
from optiguide.estimation_imm import ImmConfig, ImmState, difference, imm_cycle, mixture, model_configs
# (tests/ is on sys.path: pytest's rootdir-less test modules are imported by their names.)
from test_tracking_estimator import COVARIANCE_O, P0, R0, centroid_error, synthetic_cycles

CONFIG = ObjectMotionFilterConfig()
IMM = ImmConfig()


def _initial():
    return ObjectMotionState.initial(np.r_[np.c_[R0, P0 + 0.005], [[0, 0, 0, 1]]], 0.0, CONFIG)


def _cycles(rows):
    for n in sorted({r[0] for r in rows}):
        cycle = [r for r in rows if r[0] == n]
        yield (cycle[-1][2], [r[2] for r in cycle], np.array([r[3] for r in cycle]), np.array([r[4] for r in cycle]),
               np.repeat(COVARIANCE_O[None], len(cycle), 0))


def run_both(rows):
    """Per cycle: (time, the single filter's estimate, the IMM's output, its probabilities)."""
    single, gated_single = _initial(), 0
    imm, gated = ImmState.initial(_initial()), [0, 0]
    configs = model_configs(CONFIG, IMM)
    history = []
    for t, times, p_OL, p_BL, covariances in _cycles(rows):
        single, _, gated_single = update_cycle(single, times, p_OL, p_BL, covariances, CONFIG, gated_single)
        imm, _, gated = imm_cycle(imm, gated, times, p_OL, p_BL, covariances, configs, IMM)
        history.append((t, single, imm.combined(), imm.probabilities.copy()))
    return history


def _random_state(rng, covariance_scale=1e-6):
    A = rng.standard_normal((12, 12))
    return ObjectMotionState(1.0, rng.standard_normal(3), so3_exp(rng.standard_normal(3)), rng.standard_normal(3),
                             rng.standard_normal(3), covariance_scale * (A @ A.T + np.eye(12)))


def test_the_mixture_of_one_estimate_is_that_estimate_and_the_difference_inverts_the_step():
    rng = np.random.default_rng(3)
    a, b = _random_state(rng), _random_state(rng)
    b.time = a.time
    for weights in ((1.0, 0.0), (0.0, 1.0)):
        mixed = mixture([a, b], weights, a)
        chosen = a if weights[0] == 1.0 else b
        np.testing.assert_allclose(difference(mixed, chosen), 0.0, atol=1e-9)
        np.testing.assert_allclose(mixed.P, chosen.P, atol=1e-15)
    # Close estimates: the mixture lies between them, its covariance holds their spread.
    near = dataclasses.replace(a, p=a.p + [1e-3, 0, 0], R=so3_exp([0, 0, 2e-3]) @ a.R, P=a.P.copy())
    half = mixture([a, near], (0.5, 0.5), a)
    np.testing.assert_allclose(half.p, a.p + [0.5e-3, 0, 0], atol=1e-12)
    np.testing.assert_allclose(difference(half, a)[3:6], [0, 0, 1e-3], atol=1e-9)
    spread = np.zeros(12)
    spread[[0, 5]] = (0.5e-3, 1e-3)
    np.testing.assert_allclose(half.P, a.P + np.outer(spread, spread), atol=1e-12)
    with pytest.raises(ValueError, match="different times"):
        mixture([a, dataclasses.replace(near, time=a.time + 0.1)], (0.5, 0.5), a)


def test_at_rest_the_steady_model_wins_and_the_noise_falls():
    """An object at rest: the steady model's probability goes to ~1 and the estimate's
    error at the diodes' centroid falls against the single filter's (measured 1.62x on
    this noise: 0.351 -> 0.217 mm RMS); no bias."""
    history = run_both(synthetic_cycles(lambda t: P0, duration=12.0))
    settled = [h for h in history if h[0] > 4.0]
    single = np.array([centroid_error(h[1], P0) for h in settled])
    imm = np.array([centroid_error(h[2], P0) for h in settled])
    rms = lambda e: float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
    print(f"at rest: single {rms(single) * 1e3:.3f} mm, IMM {rms(imm) * 1e3:.3f} mm RMS")
    assert min(h[3][0] for h in settled) > 0.9, "the steady model holds at rest"
    assert rms(single) / rms(imm) > 1.4
    assert np.all(np.abs(imm.mean(axis=0)) < 0.05e-3)


def test_a_move_hands_over_to_the_manoeuvre_model_and_back():
    """At rest until 4 s, then 0.5 m/s^2 (the slide's) to 0.1 m/s, then constant speed:
    the manoeuvre model takes over within two camera cycles of the start (measured: in
    the first, 0.998 at the cycle ending 71 ms after it) and the lag during the
    acceleration stays within 1.5x the single filter's (measured 0.43 against 0.45 mm);
    at constant speed the steady model returns (measured >= 0.92 from 8 s) and the
    estimate is free of bias and less noisy (0.224 against 0.369 mm RMS)."""
    acceleration, speed = 0.5, 0.1
    ramp = speed / acceleration

    def position(t):
        s = np.clip(t - 4.0, 0.0, ramp)
        along = 0.5 * acceleration * s**2 + speed * np.clip(t - 4.0 - ramp, 0.0, None)
        return P0 + np.array([0.0, along, 0.0])

    history = run_both(synthetic_cycles(position, duration=12.0))
    onset = [h for h in history if 4.0 < h[0] <= 4.0 + ramp + 0.1]
    assert max(h[3][1] for h in onset[:2]) > 0.5, [h[3] for h in onset]
    lag = lambda k: max(np.linalg.norm(centroid_error(h[k], position(h[0]))) for h in onset)
    print(f"lag during the acceleration: single {lag(1) * 1e3:.2f} mm, IMM {lag(2) * 1e3:.2f} mm")
    assert lag(2) < 1.5 * lag(1)
    steady = [h for h in history if h[0] > 8.0]
    assert min(h[3][0] for h in steady) > 0.9, "the steady model is back at constant speed"
    errors = np.array([centroid_error(h[2], position(h[0])) for h in steady])
    single = np.array([centroid_error(h[1], position(h[0])) for h in steady])
    standard_error = errors.std(axis=0) / np.sqrt(len(steady) / 5.0)  # ~5-cycle correlation
    assert np.all(np.abs(errors.mean(axis=0)) < 3 * standard_error), errors.mean(axis=0) * 1e3
    rms = lambda e: float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
    assert rms(errors) < 0.8 * rms(single)


def test_the_imm_state_packs_and_refuses_other_models():
    state = ImmState.initial(_initial(), (0.3, 0.7))
    back = ImmState.unpack(state.pack())
    np.testing.assert_array_equal(back.probabilities, [0.3, 0.7])
    np.testing.assert_array_equal(back.models[1].P, state.models[1].P)
    with pytest.raises(ValueError, match="constant-velocity"):
        model_configs(dataclasses.replace(CONFIG, motion_model="constant_acceleration"), IMM)
    with pytest.raises(ValueError, match="switch_probability"):
        ImmConfig(switch_probability=0.5)


def test_the_mixing_weights_and_the_models_starts_are_the_imm_equations(monkeypatch):
    """Step 1 by hand, with an asymmetric switch matrix (the scenario's is symmetric, so
    Pi and its transpose would look alike): c_j = sum_i Pi_ij mu_i, mu_{i|j} =
    Pi_ij mu_i / c_j, and each model starts its cycle from the mixture with those
    weights (found in review: with no mixing, or mu in place of mu_{.|j}, every other
    test passed)."""
    import optiguide.estimation_imm as imm_module
    from optiguide.estimation_imm import mixing_weights

    Pi = np.array([[0.9, 0.1], [0.3, 0.7]])
    mu = np.array([0.8, 0.2])
    predicted, weights = mixing_weights(mu, Pi)
    np.testing.assert_allclose(predicted, [0.9 * 0.8 + 0.3 * 0.2, 0.1 * 0.8 + 0.7 * 0.2])  # 0.78, 0.22
    np.testing.assert_allclose(weights, [[0.72 / 0.78, 0.08 / 0.22], [0.06 / 0.78, 0.14 / 0.22]])

    class Asymmetric(ImmConfig):
        def switch_matrix(self, frames_per_cycle=1):
            return Pi

    rng = np.random.default_rng(5)
    a, b = _random_state(rng), _random_state(rng)
    b = dataclasses.replace(a, p=a.p + [2e-3, -1e-3, 0.5e-3], R=so3_exp([1e-3, 0, -2e-3]) @ a.R,
                            v=a.v + [0.01, 0, 0], P=b.P)
    starts = []

    def capture(state, *args, **kwargs):
        starts.append(state)
        return state, imm_module.UpdateCounts(4, 0, 0, -10.0 * len(starts)), 0

    monkeypatch.setattr(imm_module, "update_cycle", capture)
    new, _, _ = imm_cycle(ImmState([a, b], mu), [0, 0], [a.time] * 4, np.zeros((4, 3)), np.zeros((4, 3)),
                          np.repeat(np.eye(3)[None], 4, 0), model_configs(CONFIG, IMM), Asymmetric())
    for j, reference in enumerate((a, b)):
        expected = mixture([a, b], weights[:, j], reference)
        np.testing.assert_allclose(difference(starts[j], expected), 0.0, atol=1e-12)
        np.testing.assert_allclose(starts[j].P, expected.P, atol=1e-15)
    # Step 3: mu_j proportional to c_j exp(l_j), the likelihoods -10 and -20.
    expected_mu = predicted * np.exp([-10.0, -20.0])
    np.testing.assert_allclose(new.probabilities, expected_mu / expected_mu.sum())


def test_the_output_is_the_probability_weighted_mixture_and_probabilities_survive_bad_likelihoods():
    from optiguide.estimation_imm import model_probabilities

    rng = np.random.default_rng(8)
    a = _random_state(rng)
    b = dataclasses.replace(a, p=a.p + [1e-3, 0, 0], v=a.v + [0, 0.02, 0], P=a.P.copy())
    combined = ImmState([a, b], np.array([0.3, 0.7])).combined()
    np.testing.assert_allclose(combined.p, a.p + [0.7e-3, 0, 0], atol=1e-12)
    np.testing.assert_allclose(combined.v, a.v + [0, 0.014, 0], atol=1e-12)
    np.testing.assert_allclose(model_probabilities([0.6, 0.4], [-np.inf, np.nan]), [0.6, 0.4])
    np.testing.assert_allclose(model_probabilities([0.6, 0.4], [-np.inf, -3.0]), [0.0, 1.0])
    np.testing.assert_allclose(model_probabilities([0.5, 0.5], [-1e4, -1e4 - np.log(3.0)]), [0.75, 0.25])


def test_per_slot_frames_switch_as_one_cycle_does(monkeypatch):
    """With the per-slot updates a frame is a diode slot, four per cycle: the frame's
    switch matrix is the cycle's fourth root (four frames switch as one cycle), and a
    model re-acquires after four single-diode frames gated out in a row (a cycle's
    worth), not after one."""
    import optiguide.estimation_imm as imm_module

    for p in (0.01, 0.05, 0.3):
        config = ImmConfig(switch_probability=p)
        np.testing.assert_allclose(np.linalg.matrix_power(config.switch_matrix(4), 4), config.switch_matrix(),
                                   atol=1e-15)
    seen = []

    def capture(state, *args, reacquire_after=None, **kwargs):
        seen.append(reacquire_after)
        return state, imm_module.UpdateCounts(1, 0, 0, -1.0), 0

    rng = np.random.default_rng(2)
    a = _random_state(rng)
    monkeypatch.setattr(imm_module, "update_cycle", capture)
    imm_cycle(ImmState([a, a], np.array([0.5, 0.5])), [0, 0], [a.time], np.zeros((1, 3)), np.zeros((1, 3)),
              np.eye(3)[None], model_configs(CONFIG, IMM), IMM, frames_per_cycle=4)
    imm_cycle(ImmState([a, a], np.array([0.5, 0.5])), [0, 0], [a.time] * 4, np.zeros((4, 3)), np.zeros((4, 3)),
              np.repeat(np.eye(3)[None], 4, 0), model_configs(CONFIG, IMM), IMM)
    assert seen == [4, 4, 1, 1], "per model: a cycle's worth of frames"
