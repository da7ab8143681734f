"""The object-motion filter (optiguide/estimation.py) on synthetic motion of known
velocity and acceleration, against the truth that generated it."""

import numpy as np

from optiguide.estimation import (
    ObjectMotionFilterConfig,
    ObjectMotionState,
    predict,
    so3_exp,
    update_measurements,
)

# Four non-coplanar diodes near the cameras' sweet spot in O [m].
P_OL = np.array([[-0.01, 0.0, 0.155], [0.01, -0.017, 0.12], [0.01, 0.017, 0.12], [-0.03, 0.0, 0.12]])
# Per-diode measurement noise in O (a cycle's slot mean): 0.15 mm across, 0.4 mm in depth.
SIGMA_O = np.diag([0.15e-3, 0.15e-3, 0.4e-3])
COVARIANCE_O = SIGMA_O @ SIGMA_O
R0 = so3_exp([0.02, -0.01, 1.55])
P0 = np.array([0.48, -0.27, 0.12])
CENTROID_O = P_OL.mean(axis=0)


def centroid_error(state, p_true):
    """The estimate's error at the diodes' centroid (near the EE, where the error
    matters; O's origin is 13 cm away, where every angle error is levered up)."""
    return state.R @ CENTROID_O + state.p - (R0 @ CENTROID_O + p_true)


def synthetic_cycles(position, duration=8.0, seed=0, cycle=0.1, slot=0.02):
    """Slot times, measured p_OL, true p_BL and the true pose per slot: diode i seen in
    slot i of each 100 ms cycle (the pause slot unused)."""
    rng = np.random.default_rng(seed)
    rows = []
    for n in range(int(duration / cycle)):
        for i in range(4):
            t = n * cycle + i * slot + 0.0115  # the mean of samples 4..19 of the slot
            p = position(t)
            p_BL = R0 @ P_OL[i] + p
            p_OL = P_OL[i] + SIGMA_O @ rng.standard_normal(3)
            rows.append((n, i, t, p_OL, p_BL, p))
    return rows


def run_filter(rows, config=ObjectMotionFilterConfig(), drop=()):
    state = ObjectMotionState.initial(np.r_[np.c_[R0, P0 + 0.005], [[0, 0, 0, 1]]], 0.0, config)
    history = []
    for n in sorted({r[0] for r in rows}):
        cycle = [r for r in rows if r[0] == n]
        p_OL = np.array([r[3] for r in cycle])
        for i in drop:
            if n % 3 == 0:
                p_OL[i] = np.nan
        state, counts = update_measurements(state, [r[2] for r in cycle], p_OL, [r[4] for r in cycle],
                                            np.repeat(COVARIANCE_O[None], len(cycle), 0), config)
        history.append((cycle[-1][2], state, counts, cycle))
    return history


def test_bias_free_at_constant_velocity_and_noise_reduced():
    velocity = np.array([0.0, 0.2, 0.0])
    rows = synthetic_cycles(lambda t: P0 + velocity * t)
    history = run_filter(rows)
    settled = [h for h in history if h[0] > 2.0]
    position_errors = np.array([centroid_error(h[1], P0 + velocity * h[0]) for h in settled])
    velocity_errors = np.array([h[1].v - velocity for h in settled])
    # Bias: the mean error is within 3 standard errors of zero (and below 0.05 mm).
    standard_error = position_errors.std(axis=0) / np.sqrt(len(settled) / 5.0)  # ~5-cycle correlation
    assert np.all(np.abs(position_errors.mean(axis=0)) < np.maximum(3 * standard_error, 1e-6)), \
        f"position bias {position_errors.mean(axis=0) * 1e3} mm at constant speed"
    assert np.all(np.abs(position_errors.mean(axis=0)) < 0.05e-3)
    assert np.all(np.abs(velocity_errors.mean(axis=0)) < 2e-3), "velocity bias at constant speed"
    # Noise: the estimate's error at the centroid (norm) against one diode measurement's
    # error (norm; what each update brings): reduced by 1.43x measured with the default
    # tuning (0.20 mm RMS per component); at least 1.25x. The velocity's noise stays below 8 mm/s RMS
    # (measured 5.1 mm/s). The price of following the slide's 0.5 m/s^2 (next test): the
    # full-cycle rigid fit, referred to its slots' mean time, is *less* noisy (0.13 mm),
    # but it is ~60 ms old when it arrives.
    single_diode = np.sqrt(np.trace(COVARIANCE_O))
    estimate = np.sqrt(np.mean(np.sum(position_errors**2, axis=1)))
    print(f"noise reduction against one diode measurement: {single_diode / estimate:.2f}x")
    assert single_diode / estimate > 1.25, f"the filter reduces the noise only {single_diode / estimate:.2f}x"
    velocity_rms = np.sqrt(np.mean(velocity_errors**2))
    assert velocity_rms < 8e-3, f"velocity noise {velocity_rms * 1e3:.1f} mm/s RMS"


def test_follows_an_accelerating_object_with_a_small_lag():
    acceleration = np.array([0.0, 0.5, 0.0])  # the slide's limit

    def position(t):
        return P0 + 0.5 * acceleration * np.clip(t - 2.0, 0.0, None) ** 2

    history = run_filter(synthetic_cycles(position, duration=4.0))
    during = [h for h in history if 2.5 < h[0] < 4.0]
    lag = max(np.linalg.norm(centroid_error(h[1], position(h[0]))) for h in during)
    velocity_lag = max(np.linalg.norm(h[1].v - acceleration * (h[0] - 2.0)) for h in during)
    assert lag < 1e-3, f"position lag {lag * 1e3:.2f} mm at 0.5 m/s^2"
    assert velocity_lag < 0.03, f"velocity lag {velocity_lag * 1e3:.1f} mm/s at 0.5 m/s^2"


def test_invalid_slots_are_skipped_and_counted():
    velocity = np.array([0.0, -0.1, 0.0])
    rows = synthetic_cycles(lambda t: P0 + velocity * t, duration=2.0)
    with_gaps = run_filter(rows, drop=(1, 3))
    # The same filter on the rows without the dropped diodes: identical estimates.
    kept = [r for r in rows if not (r[0] % 3 == 0 and r[1] in (1, 3))]
    without = run_filter(kept)
    for (_, a, counts, _), (_, b, _, _) in zip(with_gaps, without):
        np.testing.assert_allclose(a.p, b.p, atol=1e-12, err_msg="a skipped slot changed the estimate")
    assert sum(h[2].invalid for h in with_gaps) == 2 * len([h for h in with_gaps if round(h[0] / 0.1 - 0.7) % 3 == 0])


def test_an_outlier_is_gated():
    velocity = np.array([0.0, 0.1, 0.0])
    rows = synthetic_cycles(lambda t: P0 + velocity * t, duration=3.0)
    clean = run_filter(rows)
    corrupted = [list(r) for r in rows]
    corrupted[80][3] = corrupted[80][3] + np.array([0.0, 0.03, 0.0])  # a reflection 30 mm off
    history = run_filter([tuple(r) for r in corrupted])
    assert sum(h[2].gated for h in history) >= 1
    np.testing.assert_allclose(history[-1][1].p, clean[-1][1].p, atol=2e-4)


def test_prediction_extrapolates_the_twist():
    config = ObjectMotionFilterConfig()
    X = np.eye(4)
    state = ObjectMotionState.initial(X, 1.0, config, velocity=(0.1, 0.0, 0.0))
    state.w[:] = (0.0, 0.0, 0.2)
    later = predict(state, 1.5, config)
    np.testing.assert_allclose(later.p, [0.05, 0.0, 0.0])
    np.testing.assert_allclose(later.R, so3_exp([0, 0, 0.1]))
    np.testing.assert_allclose(state.pose_at(1.5)[:3, :3], later.R)
    assert np.all(np.linalg.eigvalsh(later.P) > np.linalg.eigvalsh(state.P).min())


def test_a_confidently_wrong_estimate_is_reacquired_not_locked_out():
    """Gating protects a right estimate; a wrong one that rejects every diode of a cycle
    resets its covariance and converges (seen in the closed loop: biased during TG1's
    approach, then locked out by the gate; on fast_short, a prediction that ran past a
    braking object)."""
    from optiguide.estimation import REACQUIRE_AFTER_GATED_CYCLES, update_cycle, update_measurements

    config = ObjectMotionFilterConfig()
    rows = synthetic_cycles(lambda t: P0, duration=2.0)
    state = ObjectMotionState.initial(np.r_[np.c_[R0, P0 + [0.0, 0.015, 0.0]], [[0, 0, 0, 1]]], 0.0, config)
    state.P[:] = np.diag(np.repeat([1e-4, 1e-3, 1e-3, 1e-3], 3)) ** 2  # sure of a 15 mm error

    def measurements(n):
        cycle = [r for r in rows if r[0] == n]
        return ([r[2] for r in cycle], np.array([r[3] for r in cycle]), np.array([r[4] for r in cycle]),
                np.repeat(COVARIANCE_O[None], 4, 0))

    # The gate alone locks the wrong estimate out: every diode of the first cycle rejected.
    _, alone = update_measurements(state, *measurements(0), config)
    assert alone.accepted == 0 and alone.gated == 4, "the wrong estimate was never gated: no re-acquisition to test"
    gated_in_a_row = 0
    for n in range(REACQUIRE_AFTER_GATED_CYCLES):
        state, counts, gated_in_a_row = update_cycle(state, *measurements(n), config, gated_in_a_row)
    # Re-acquired after REACQUIRE_AFTER_GATED_CYCLES fully rejected cycles, at once.
    assert counts.accepted > 0
    for n in range(REACQUIRE_AFTER_GATED_CYCLES, 20):
        state, counts, gated_in_a_row = update_cycle(state, *measurements(n), config, gated_in_a_row)
    assert np.linalg.norm(centroid_error(state, P0)) < 1e-3


CA = ObjectMotionFilterConfig(motion_model="constant_acceleration", jerk_noise=1.0)


def test_the_constant_acceleration_model_is_bias_free_where_the_constant_velocity_one_lags():
    """At constant acceleration the constant-acceleration model is exact: its position,
    velocity and acceleration errors average to zero, while the constant-velocity
    model's lag is a bias of the same sign all along (the reason for the model: issue
    14's type-3 follower)."""
    acceleration = np.array([0.0, 0.5, 0.0])

    def position(t):
        return P0 + 0.5 * acceleration * t * t

    rows = synthetic_cycles(position, duration=6.0)
    results = {}
    for name, config in (("cv", ObjectMotionFilterConfig()), ("ca", CA)):
        settled = [h for h in run_filter(rows, config) if h[0] > 2.0]
        errors = np.array([centroid_error(h[1], position(h[0])) for h in settled])
        velocity = np.array([h[1].v - acceleration * h[0] for h in settled])
        results[name] = errors, velocity, settled
    cv_errors, cv_velocity, _ = results["cv"]
    ca_errors, ca_velocity, settled = results["ca"]
    # Along the motion (base y), after 2 s, one noise seed; measured over seeds 0-2: the
    # constant-velocity model lags by 0.09-0.11 mm and 10.1-11.1 mm/s, the constant-
    # acceleration one by at most 0.012 mm and 0.7 mm/s, its acceleration 0.484-0.503.
    assert cv_errors[:, 1].mean() < -0.05e-3 and cv_velocity[:, 1].mean() < -5e-3, \
        "the constant-velocity model does not lag: no bias to remove"
    standard_error = ca_errors.std(axis=0) / np.sqrt(len(ca_errors) / 10.0)  # ~10-cycle correlation
    assert abs(ca_errors[:, 1].mean()) < max(3 * standard_error[1], 1e-6), \
        f"position bias {ca_errors[:, 1].mean() * 1e3:.3f} mm at constant acceleration"
    assert abs(ca_errors[:, 1].mean()) < 0.03e-3
    assert abs(ca_velocity[:, 1].mean()) < 1e-3, f"velocity bias {ca_velocity[:, 1].mean() * 1e3:.2f} mm/s"
    accelerations = np.array([h[1].a for h in settled])
    np.testing.assert_allclose(accelerations.mean(axis=0), acceleration, atol=0.03)


def test_the_constant_acceleration_model_predicts_with_its_acceleration():
    state = ObjectMotionState.initial(np.eye(4), 1.0, CA, velocity=(0.1, 0.0, 0.0), acceleration=(0.0, 0.4, 0.0))
    assert state.P.shape == (15, 15)
    later = predict(state, 1.5, CA)
    np.testing.assert_allclose(later.p, [0.05, 0.5 * 0.4 * 0.25, 0.0])
    np.testing.assert_allclose(later.v, [0.1, 0.2, 0.0])
    np.testing.assert_allclose(later.a, state.a)
    np.testing.assert_allclose(state.pose_at(1.5)[:3, 3], later.p)
    # The jerk noise opens the acceleration's variance by q_j dt.
    np.testing.assert_allclose(np.diag(later.P)[12:15] - np.diag(state.P)[12:15], CA.jerk_noise * 0.5)
    # A state of one model is refused by the other, with the reason.
    import pytest
    with pytest.raises(ValueError, match="constant_velocity"):
        predict(state, 1.5, ObjectMotionFilterConfig())
    with pytest.raises(ValueError, match="motion_model"):
        ObjectMotionFilterConfig(motion_model="constant_jerk")
    # Packing keeps the model: the sizes differ.
    again = ObjectMotionState.unpack(state.pack())
    assert again.P.shape == (15, 15) and np.array_equal(again.a, state.a)
    cv = ObjectMotionState.initial(np.eye(4), 1.0, ObjectMotionFilterConfig())
    assert ObjectMotionState.unpack(cv.pack()).P.shape == (12, 12) and not np.any(cv.a)


def test_the_constant_acceleration_process_noise_is_the_integrated_white_jerk():
    """predict's Q for the constant-acceleration model against the integral that defines
    it, Q(dt) = int_0^dt F(s) G q_j G^T F(s)^T ds with F(s) = [[1, s, s^2/2], [0, 1, s],
    [0, 0, 1]] and G = (0, 0, 1) per axis, by Simpson's rule on 2001 points (exact to
    rounding for this polynomial integrand), on the (p, v, a) blocks of one axis."""
    dt = 0.037
    state = ObjectMotionState.initial(np.eye(4), 0.0, CA)
    state.P[:] = 0.0
    Q = predict(state, dt, CA).P
    s = np.linspace(0.0, dt, 2001)
    column = np.stack([s**2 / 2.0, s, np.ones_like(s)])  # F(s) G
    integrand = CA.jerk_noise * column[:, None, :] * column[None, :, :]
    weights = np.ones_like(s)
    weights[1:-1:2], weights[2:-1:2] = 4.0, 2.0
    exact = (integrand * weights).sum(axis=-1) * (s[1] - s[0]) / 3.0
    for axis in range(3):
        indices = [axis, 6 + axis, 12 + axis]
        np.testing.assert_allclose(Q[np.ix_(indices, indices)], exact, rtol=1e-9, atol=1e-22)
