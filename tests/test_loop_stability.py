"""The visual loop as a sampled-data system (docs/loop_stability.md): the linear model's
pieces against closed forms, the per-diode timing's time-consistent object pose, every
scenario file building its diagram, and a coarse k_crit comparison of model and
simulation for both timings."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from optiguide.analysis.gain_search import comparison_scenario, judge_gain
from optiguide.analysis.verdict import RHO_UNSTABLE
from optiguide.analysis.loop_model import (
    LoopModel,
    critical_gain_with_deadband,
    estimate_update_jacobian,
    loop_model,
    measurement_sensitivities,
    robot_step_response,
)
from optiguide.cell import scenario_cell
from optiguide.control_diagram import build_control_diagram, make_camera_config
from optiguide.control_law import diode_positions_in_base, end_effector_poses, object_pose_from_diodes
from optiguide.kinematics import AMTEC_R7, forward_kinematics, pose_vector
from optiguide.reference import Q_REF
from optiguide.scenario import load_scenario

DIAGRAMS = Path(__file__).resolve().parents[1] / "diagrams"
STATIONARY = DIAGRAMS / "stationary_no_deadband.yaml"


def _scalar_model(beta: float) -> LoopModel:
    """B(z) = beta z^-1 on every axis, L = I: z^2 - (1 - k + k beta) z + k beta = 0."""
    return LoopModel("seed", "set_pose", beta * np.eye(6)[None], np.eye(6), 0.1)


def test_the_model_reproduces_the_scalar_characteristic_polynomial():
    # beta = 1: z^2 - z + k, the margin k = 1 with the roots exp(+-i pi/3): period 6.
    model = _scalar_model(1.0)
    assert model.critical_gain() == pytest.approx(1.0, abs=1e-3)
    assert model.period_cycles(1.0) == pytest.approx(6.0, abs=1e-6)
    for k in (0.3, 0.8, 1.3):
        np.testing.assert_allclose(sorted(np.abs(np.unique(np.round(model.poles(k), 9)))),
                                   sorted(np.abs(np.roots([1.0, -1.0, k]))), atol=1e-9)
    # beta = 0.5: k beta < 1 and 2 - k + 2 k beta > 0 give k_crit = 2, roots +-i there.
    half = _scalar_model(0.5)
    assert half.critical_gain() == pytest.approx(2.0, abs=1e-3)
    assert half.period_cycles(2.0) == pytest.approx(4.0, abs=1e-6)
    # No measurement leak (per-diode timing): z = 1 - k, k_crit = 2, period 2.
    clean = LoopModel("per_diode", "set_pose", np.zeros((0, 6, 6)), np.eye(6), 0.1)
    assert clean.critical_gain() == pytest.approx(2.0, abs=1e-3)
    np.testing.assert_allclose(clean.poles(0.7), 0.3, atol=1e-12)
    # Where the verdict's |z| = 0.97 is reached: z = 1 - k at k = 1.97 (not at the tiny
    # gains where the integrator's pole is still near 1); complex roots of z^2 - z + k
    # have |z| = sqrt(k): 0.97^2 = 0.9409.
    assert clean.critical_gain(radius=0.97) == pytest.approx(1.97, abs=1e-3)
    assert model.critical_gain(radius=0.97) == pytest.approx(0.9409, abs=1e-3)


def test_the_deadband_describing_function_only_raises_the_boundary():
    assert critical_gain_with_deadband(0.9, 0.0, 0.01) == 0.9
    assert critical_gain_with_deadband(0.9, 0.002, 0.001) == math.inf, "nothing passes below the deadband"
    raised = [critical_gain_with_deadband(0.9, s, 0.01) for s in (0.001, 0.003, 0.006, 0.009)]
    assert all(k > 0.9 for k in raised) and raised == sorted(raised)
    # N(A) at A = 2 s: theta_0 = 30 deg, N = 1 - (2/pi)(pi/6 - sin 30 cos 30) = 0.94232.
    assert critical_gain_with_deadband(1.0, 0.005, 0.010) == pytest.approx(1.0 / 0.94232, rel=1e-4)


def test_camera_fit_sensitivities_and_estimate_update_jacobian():
    scenario = load_scenario(STATIONARY)
    cell = scenario_cell(scenario)
    X_BO = cell.X_BO(0.0)
    for estimator in ("linear", "svd"):
        import dataclasses

        config = make_camera_config(dataclasses.replace(
            scenario, camera=dataclasses.replace(scenario.camera, estimator=estimator)), cell)
        G = measurement_sensitivities(config, X_BO, cell.X_OE_desired)
        np.testing.assert_allclose(G.sum(axis=0), np.eye(6), atol=1e-6,
                                   err_msg="all four diodes displaced alike: the fit sees the displacement")
        assert np.abs(G[:, 3:, :3]).max() > 1.0, "a diode seen alone turns the fitted pose (rad per m)"
    P_BO = pose_vector(X_BO)
    np.testing.assert_allclose(estimate_update_jacobian(P_BO, cell.X_OE_desired, "set_pose"), np.eye(6), atol=1e-7)
    L_old = estimate_update_jacobian(P_BO, cell.X_OE_desired, "object_vector")
    assert np.abs(L_old[:3, 3:]).max() > 0.1, "the old rule moves the set pose's position with an angle step"


def test_the_per_diode_fit_is_blind_to_the_robots_own_motion():
    """The robot moves during the cycle, the object rests: the object pose fitted to the
    diodes in O and where FK put them while they were sampled is the true one, while the
    one-pose fit of the seed timing is off by the motion."""
    scenario = load_scenario(STATIONARY)
    cell = scenario_cell(scenario)
    config = make_camera_config(scenario, cell)
    X_BO = cell.X_BO(0.0)
    W = config.multiplexing.samples_per_cycle
    # Joints moving linearly by 0.3 deg each over the cycle's 100 samples.
    Q = Q_REF + np.linspace(0.0, 1.0, W)[:, None] * np.radians(0.3) * np.array([1, -1, 1, 1, -1, 1, 1])
    X_BE = end_effector_poses(Q, AMTEC_R7)
    np.testing.assert_allclose(X_BE[37], forward_kinematics(Q[37], AMTEC_R7), atol=1e-12)
    X_OB = np.linalg.inv(X_BO)
    p_OL = np.empty((4, 3))
    per_slot, first = config.multiplexing.samples_per_slot, config.multiplexing.first_settled_sample
    for i, p_E in enumerate(config.p_EL):
        settled = X_BE[i * per_slot + first:(i + 1) * per_slot]
        p_OL[i] = np.mean([(X_OB @ X @ np.r_[p_E, 1.0])[:3] for X in settled], axis=0)
    p_BL = diode_positions_in_base(Q, config.p_EL, AMTEC_R7, config.multiplexing)
    X_BO_fit = object_pose_from_diodes(p_OL, p_BL)
    np.testing.assert_allclose(X_BO_fit, X_BO, atol=1e-9)
    # Three diodes are enough; two are not.
    missing = p_OL.copy()
    missing[2] = np.nan
    np.testing.assert_allclose(object_pose_from_diodes(missing, p_BL), X_BO, atol=1e-9)
    missing[0] = np.nan
    assert object_pose_from_diodes(missing, p_BL) is None
    from optiguide.camera.pose_estimation import pose_linear

    X_OE_seed = pose_linear(config.p_EL, p_OL)
    seed_view = X_BO @ X_OE_seed  # what the seed timing compares with FK at the cycle's end
    assert np.linalg.norm(seed_view[:3, 3] - X_BE[-1][:3, 3]) > 0.5e-3, "the robot's motion leaks into it"


@pytest.mark.parametrize("path", sorted(DIAGRAMS.glob("*.yaml")), ids=lambda p: p.stem)
def test_every_scenario_file_builds_its_diagram(path):
    scenario = load_scenario(path)
    control = build_control_diagram(scenario, logging=False)
    assert control.diagram.GetSystems(), path.name
    for timing in ("seed", "per_diode"):
        other = load_scenario(path, [f"visual.timing={timing}"])
        build_control_diagram(other, logging=False)


def test_per_diode_k_crit_coarse_comparison():
    """Model k_crit = 2 (z = 1 - k); simulated: stable at 0.9 k_crit, unstable at 1.1."""
    scenario = load_scenario(STATIONARY, ["visual.timing=per_diode"])
    model = loop_model(comparison_scenario(scenario, 1.0))
    k_crit = model.critical_gain()
    assert k_crit == pytest.approx(2.0, abs=1e-3)
    near = judge_gain(scenario, 0.9 * k_crit, duration=8.0)
    assert near["stable"], near["reason"]
    above = judge_gain(scenario, 1.1 * k_crit, duration=8.0)
    assert not above["stable"], above["reason"]


def test_seed_timing_k_crit_coarse_comparison():
    """The seed timing's model k_crit (robot at 100 %, linearised at 0.1 mm steps; the
    simulated k_crit from 2 mm lies 4.8 % below it, docs/loop_stability.md §4): simulated
    stable at 0.88 k_crit (near the boundary), unstable at 1.12 k_crit."""
    scenario = load_scenario(STATIONARY, ["robot.velocity_percent=100", "robot.acceleration_percent=100"])
    configured = comparison_scenario(scenario, 1.0)
    steps = np.r_[np.full(3, 1e-4), np.full(3, math.radians(0.05))]
    model = loop_model(configured, robot_step_response(configured, amplitudes=steps))
    k_crit = model.critical_gain()
    assert 0.8 < k_crit < 1.2, f"model k_crit {k_crit:.3f}: expected near 1 (z^2 - z + k at its margin)"
    assert 5.0 < model.period_cycles(k_crit) < 7.0, "the margin's oscillation: about 6 camera cycles"
    near = judge_gain(scenario, 0.88 * k_crit, duration=12.0)
    assert near["stable"], near["reason"]
    above = judge_gain(scenario, 1.12 * k_crit, duration=12.0)
    assert not above["stable"], above["reason"]


def test_seed_timing_at_half_speed_from_a_small_offset():
    """Vel/Acc 50 % (the case where the 2 mm start makes the loop nonlinear, §4): from a
    0.2 mm / 0.1 deg start the simulated boundary is the model's for that start, its
    smallest k_crit between the verdict's floor and the start's size (§4.1; the simulated
    one lies 4.7 % below it, docs/loop_stability.md §4): stable at 0.88 of it, unstable
    at 1.12."""
    from optiguide.analysis.gain_search import AMPLITUDES, FLOOR_AMPLITUDE, START_OFFSET, model_critical_gain

    scenario = load_scenario(STATIONARY, ["robot.velocity_percent=50", "robot.acceleration_percent=50"])
    start = 0.1 * START_OFFSET[0]
    amplitudes = [a for a in AMPLITUDES if a <= start]
    assert amplitudes[0] == FLOOR_AMPLITUDE and len(amplitudes) == 2, amplitudes
    model = model_critical_gain(scenario, amplitudes=amplitudes, start_amplitude=start)
    k_model = model["critical_gain"]
    # Decided at the floor (the small-signal 0.1 mm value, 1.127, lies 16 % higher).
    assert model["amplitude_m"] == FLOOR_AMPLITUDE, model["amplitude_m"]
    assert 0.85 < k_model < 1.15, k_model
    near = judge_gain(scenario, 0.88 * k_model, duration=12.0, offset_scale=0.1)
    assert near["stable"], near["reason"]
    above = judge_gain(scenario, 1.12 * k_model, duration=12.0, offset_scale=0.1)
    assert not above["stable"], above["reason"]


def test_a_noisy_run_is_unstable_when_its_noise_free_twin_sustains_an_oscillation():
    from optiguide.experiments.closed_loop import combine_with_twin, noise_free_twin

    own = {"stable": True, "verdict": "stable", "reason": "stable: dominant pole |z| = 0.877", "pole_radius": 0.877}
    sustained = {"stable": False, "verdict": "unstable", "reason": "unstable: self-sustained oscillation"}
    resting = {"stable": True, "verdict": "stable", "reason": "stable: loop at rest"}
    combined = combine_with_twin(own, sustained)
    assert not combined["stable"] and combined["verdict"] == "unstable"
    assert combined["reason"].startswith("unstable (noise-free twin)") and "0.877" in combined["reason"]
    assert combined["pole_radius"] == 0.877 and combined["noise_free_twin"] is sustained
    assert combine_with_twin(own, resting)["stable"]
    diverged = {"stable": False, "verdict": "unstable", "reason": "unstable: diverged"}
    assert not combine_with_twin(diverged, resting)["stable"]
    # Either side judged unstable decides, also when the other is not judged (found in
    # review: a diverged run with an unjudged twin read "not judged"); an unjudged twin
    # leaves a stable run not judged, and is not called unstable in the reason.
    unjudged = {"stable": False, "verdict": "not judged", "reason": "not judged: too short"}
    assert combine_with_twin(diverged, unjudged)["verdict"] == "unstable"
    from_twin = combine_with_twin(unjudged, sustained)
    assert from_twin["verdict"] == "unstable" and from_twin["reason"].startswith("unstable (noise-free twin)")
    open_twin = combine_with_twin(own, unjudged)
    assert open_twin["verdict"] == "not judged" and not open_twin["stable"]
    assert not open_twin["reason"].startswith("unstable"), open_twin["reason"]
    assert combine_with_twin(own, resting)["verdict"] == "stable"


def test_the_noise_free_twin_keeps_the_light_model_and_drops_only_the_noise():
    """The twin is the same loop without its random excitation: the camera's background,
    reflection, afterglow and A/D stay (until 2026-12-18 the twin had the light model
    "none", which moves the camera's pose at rest by 0.34 mm / 0.10 deg: another loop),
    and so does the feed-forward filter's noise model."""
    from optiguide.cell import reference_cell
    from optiguide.control_diagram import diode_noise_covariances, make_camera_config
    from optiguide.experiments.closed_loop import camera_noise_on, noise_free_twin
    from optiguide.kinematics import forward_kinematics
    from optiguide.reference import Q_REF

    scenario = load_scenario(STATIONARY, ["visual.controller=feedforward", "visual.timing=per_diode"])
    twin = noise_free_twin(scenario)
    assert twin.camera.disturbances == "noise_free" and twin.visual == scenario.visual
    assert twin.camera.seed == scenario.camera.seed and not camera_noise_on(twin)
    cell = reference_cell(forward_kinematics(Q_REF), [0.0, 1.0, 0.0])
    noisy, quiet = make_camera_config(scenario, cell).disturbances, make_camera_config(twin, cell).disturbances
    assert (quiet.noise_xy, quiet.noise_sum) == (0.0, 0.0) and noisy.noise_xy > 0.0
    assert dataclasses.replace(quiet, noise_xy=noisy.noise_xy, noise_sum=noisy.noise_sum) == noisy
    assert quiet.background_power > 0.0 and quiet.reflection_power > 0.0 and quiet.afterglow_power > 0.0
    np.testing.assert_array_equal(diode_noise_covariances(twin, cell), diode_noise_covariances(scenario, cell))
    # A scenario without noise is its own twin.
    for light in ("noise_free", "none", "ideal"):
        still = load_scenario(STATIONARY, [f"camera.disturbances={light}"])
        assert noise_free_twin(still) == still


def test_the_ik_s_null_space_walk_keeps_the_seed_timing_loop_oscillating_at_rest():
    """docs/loop_stability.md §6.1, the null-space walk: the seed's scenario at rest without
    a deadband, camera noise off, k = 1, Vel/Acc 25 %. With the joint-limit cost's
    null-space budget spent in every call that iterates (``per_call``, the default until
    2026-12-17) the joints walk from q_ref (several degrees in 10 s) and the verdict
    reads an undamped oscillation; with the budget scaled with the target's motion (the
    default) the same loop holds its posture and comes to rest."""
    from optiguide.experiments.closed_loop import run_closed_loop_with_signals

    runs = {}
    for budget in ("per_call", None):
        overrides = ["camera.disturbances=none", "duration=10"]
        if budget is not None:
            overrides.append(f"controller.inverse_kinematics.null_space_budget={budget}")
        summary, signals = run_closed_loop_with_signals(load_scenario(STATIONARY, overrides), progress=False,
                                                        twin=False)
        joints = np.degrees(signals["joints"])
        runs[budget] = (summary["stability"], np.max(np.abs(joints[-1] - joints[0])))
    (walking, walk), (holding, held) = runs["per_call"], runs[None]
    assert walk > 3.0, f"the per-call walk moved the joints by only {walk:.2f} deg"
    assert not walking["stable"] and walking["pole_radius"] >= RHO_UNSTABLE, walking["reason"]
    assert held < 0.1, f"with the scaled budget the joints still moved {held:.3f} deg"
    assert holding["stable"] and "at rest" in holding["reason"], holding["reason"]


def test_the_model_boundary_refuses_a_start_below_the_verdicts_floor():
    """A run started below FLOOR_AMPLITUDE is never judged, so it has no boundary; nor has a
    start below every identification amplitude. Both are refused before any step
    response is identified."""
    from optiguide.analysis.gain_search import FLOOR_AMPLITUDE, model_critical_gain

    with pytest.raises(ValueError, match="below the verdict's floor"):
        model_critical_gain(load_scenario(STATIONARY), start_amplitude=0.5 * FLOOR_AMPLITUDE)
    with pytest.raises(ValueError, match="no identification amplitude"):
        model_critical_gain(load_scenario(STATIONARY), amplitudes=(1e-3,), start_amplitude=1e-4)


def test_a_step_response_refuses_a_step_it_cannot_divide_by():
    """Each step size divides the response (H per unit step): a zero, a non-finite value or
    a wrong length is refused before any simulation, naming the bad set."""
    from optiguide.analysis.loop_model import robot_step_responses

    scenario = comparison_scenario(load_scenario(STATIONARY), 1.0)
    good = np.r_[np.full(3, 1e-4), np.full(3, 1e-3)]
    for bad in (np.r_[0.0, good[1:]], np.r_[np.nan, good[1:]], good[:5]):
        with pytest.raises(ValueError, match="6 finite, non-zero values"):
            robot_step_responses(scenario, [good, bad])


def test_the_seed_timings_cycle_coefficients_are_the_documented_formula():
    """B_m = H(mT) - sum_i G_i mean_{s in slot i} H((m - 1) T + t_s), diode i's settled
    samples at 20 i + 4 ... 20 i + 19 ms of the cycle (docs/loop_stability.md §1-§2),
    written out here independently of the code, on a made-up response and made-up
    sensitivities (a review found that the slot order reversed or the unsettled samples
    included passed every test)."""
    from optiguide.analysis.loop_model import cycle_coefficients

    rng = np.random.default_rng(4)
    tau = np.arange(0.0, 0.5, 0.001)
    shape = rng.normal(size=(6, 6))
    H = np.clip((tau - 0.023) / 0.12, 0.0, 1.0)[:, None, None] ** 2 * shape  # starts at 23 ms
    G = rng.normal(size=(4, 6, 6))
    camera = make_camera_config(load_scenario(STATIONARY), scenario_cell(load_scenario(STATIONARY)))

    def H_at(t):
        index = int(round(t / 0.001))
        return H[min(index, len(H) - 1)] if index >= 0 else np.zeros((6, 6))

    expected = np.zeros((5, 6, 6))
    for m in range(1, 6):
        seen = sum(G[i] @ np.mean([H_at((m - 1) * 0.1 + s * 0.001) for s in range(20 * i + 4, 20 * i + 20)], axis=0)
                   for i in range(4))
        expected[m - 1] = H_at(m * 0.1) - seen
    np.testing.assert_allclose(cycle_coefficients(tau, H, G, camera, cycles=5), expected, atol=1e-12)


def test_the_critical_gain_is_the_first_crossing_and_zero_where_no_gain_damps_the_loop():
    """Found in review: the first crossing after the best-damped gain skipped an earlier
    one where the radius dips twice. A loop no gain damps to the radius has its boundary
    at k = 0 (unstable at every gain; minima over models stay right, which NaN would not
    keep). A model whose radius over k is made up: near 1 at
    small k (the integrator), inside 0.9 on 0.5 < k < 1.5, outside again, then deeper
    inside on 2 < k < 3."""

    class TwoDips(LoopModel):
        def spectral_radius(self, gain, channel_gain=None):
            if 0.5 < gain < 1.5:
                return 0.8
            if 2.0 < gain < 3.0:
                return 0.5
            return 0.95

    model = TwoDips("seed", "set_pose", np.zeros((0, 6, 6)), np.eye(6), 0.1)
    assert model.critical_gain(radius=0.9) == pytest.approx(1.5, abs=1e-3)
    assert model.critical_gain(radius=0.4) == 0.0


def test_the_loop_model_is_the_seed_controllers_only():
    from optiguide.analysis.loop_model import loop_model as build

    with pytest.raises(ValueError, match="seed's controller"):
        build(load_scenario(STATIONARY, ["visual.controller=feedforward"]))
    # The seed's controller on the colour camera is refused by the scenario's validation;
    # built around it, the model refuses it too.
    seed_on_colour = load_scenario(STATIONARY)
    seed_on_colour = dataclasses.replace(seed_on_colour,
                                         camera=dataclasses.replace(seed_on_colour.camera, multiplexing="colour"))
    with pytest.raises(ValueError, match="time-multiplexed camera"):
        build(seed_on_colour)
