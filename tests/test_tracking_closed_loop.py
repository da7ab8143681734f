"""Issue 14 in the closed loop: on fast_short (B -> A -> B at 400 mm/s, the modules at
full speed, default camera noise) the seed's controller is judged unstable (its lag
passes the verdict's divergence bound) and the feed-forward one stable; with the
colour camera the feed-forward controller stays within its error bounds."""

import dataclasses

import numpy as np
import pytest

from optiguide.experiments.closed_loop import run_closed_loop
from optiguide.resources import resolve_scenario
from optiguide.scenario import load_scenario


def _run(controller: str, multiplexing: str = "time") -> dict:
    # The seed's controller with the seed's IK (fast_short's feed-forward controller
    # spends the redundancy on speed: controller.inverse_kinematics.redundancy).
    overrides = ["controller.inverse_kinematics.redundancy=least_squares"] if controller == "seed" else []
    scenario = load_scenario(resolve_scenario("fast_short"), overrides)
    scenario = dataclasses.replace(
        scenario, visual=dataclasses.replace(scenario.visual, controller=controller),
        camera=dataclasses.replace(scenario.camera, multiplexing=multiplexing)).validate()
    return run_closed_loop(scenario, progress=False)


@pytest.fixture(scope="module")
def seed_controller():
    return _run("seed")


@pytest.fixture(scope="module")
def feedforward():
    return _run("feedforward")


def test_the_summaries_match_their_schema(seed_controller, feedforward):
    from optiguide.experiments.run_summary import schema_errors

    assert schema_errors(seed_controller) == []
    assert schema_errors(feedforward) == []


def test_fast_short_seed_controller_is_judged_unstable(seed_controller):
    assert seed_controller["stable"] is False
    assert "diverged" in seed_controller["stability"]["reason"]


def test_fast_short_feedforward_controller_is_judged_stable_and_lags_less(seed_controller, feedforward):
    assert feedforward["stable"] is True, feedforward["stability"]["reason"]
    assert feedforward["stability"]["noise_free_twin"]["stable"] is True
    ours, seeds = feedforward["tracking_error"], seed_controller["tracking_error"]
    assert ours["accelerating"]["max_position_mm"] < 0.8 * seeds["accelerating"]["max_position_mm"]
    # TG2 closing in at the arm's acceleration, its limits where the set pose is
    # (visual.feedforward.object_max_acceleration 0, limits_along_path; camera seed 0
    # 9.77 mm, seeds 0-4 9.8-11.6); closing at a tenth of it with the limits' minimum
    # over the path, as before 2026-12-17: 22.3 mm.
    assert ours["constant_speed"]["max_position_mm"] <= 14.0, ours["constant_speed"]


def test_fast_short_feedforward_with_the_colour_camera_meets_the_acceleration_bound():
    summary = _run("feedforward", "colour")
    assert summary["stable"] is True, summary["stability"]["reason"]
    assert summary["tracking_error"]["accelerating"]["max_position_mm"] <= 25.0
    assert summary["tracking_error"]["final_second"]["rms_position_mm"] <= 0.5


def test_fast_short_with_the_objects_acceleration_fed_forward_lags_less_at_constant_speed():
    """The constant-acceleration model's purpose, with the estimate out of the way (the
    oracle: the slide's true pose and velocity, and with that model its programmed
    acceleration): fed the acceleration, TG2 no longer lags the slide's ramps, and the
    error on the constant-speed stretches falls (measured 9.65 -> 3.34 mm; default
    noise, camera seed 0, noise-free twin not run)."""
    from optiguide.experiments.closed_loop import run_closed_loop_with_signals

    maxima = {}
    for model in ("constant_velocity", "constant_acceleration"):
        scenario = load_scenario(resolve_scenario("fast_short"), [
            "visual.feedforward.object_motion=oracle", f"visual.feedforward.motion_model={model}"])
        summary, _ = run_closed_loop_with_signals(scenario, progress=False, twin=False)
        assert summary["stable"] is True, summary["stability"]["reason"]
        maxima[model] = summary["tracking_error"]["constant_speed"]["max_position_mm"]
    assert maxima["constant_acceleration"] < 0.5 * maxima["constant_velocity"], maxima


def test_at_rest_the_two_model_estimator_meets_the_rest_bound_with_the_100_ms_camera():
    """Issue 14's at-rest bound (last-second RMS <= 0.5 mm / 0.3 deg) with the 100 ms
    camera: the single filter's q, sized for the slide's accelerations, lets the
    camera's noise through (measured with per-cycle updates, camera seeds 0-4:
    0.79-1.19 mm, 0.15-0.33 deg; with the per-slot updates, the default, seeds 0-2:
    0.51 / 0.49 / 0.46 mm); the two-model estimator (``noise_adaptation: imm``) holds
    the object still at rest (per-cycle updates, seeds 0-4: 0.37-0.48 mm, 0.08-0.18
    deg; per slot, seeds 0-2: 0.46 / 0.48 / 0.34 mm). Seed 0 (0.513 against 0.458 mm),
    per-slot updates, noise-free twin not run."""
    from optiguide.experiments.closed_loop import run_closed_loop_with_signals

    results = {}
    for adaptation in ("none", "imm"):
        scenario = load_scenario(resolve_scenario("stationary_no_deadband"), [
            "visual.controller=feedforward", "visual.timing=per_diode", "robot.velocity_percent=100",
            "robot.acceleration_percent=100", f"visual.feedforward.noise_adaptation={adaptation}"])
        summary, _ = run_closed_loop_with_signals(scenario, progress=False, twin=False)
        assert summary["stable"] is True, summary["stability"]["reason"]
        results[adaptation] = summary["tracking_error"]["final_second"]
    assert results["imm"]["rms_position_mm"] <= 0.5 and results["imm"]["rms_angle_deg"] <= 0.3, results
    assert results["imm"]["rms_position_mm"] < results["none"]["rms_position_mm"], results


def test_the_two_model_estimator_is_refused_where_it_does_not_apply():
    from optiguide.scenario import ScenarioError

    with pytest.raises(ScenarioError, match="colour camera's per-sample updates are not covered"):
        load_scenario(resolve_scenario("fast_short"), ["visual.feedforward.noise_adaptation=imm",
                                                       "camera.multiplexing=colour"])
    with pytest.raises(ScenarioError, match="mixes two constant-velocity models"):
        load_scenario(resolve_scenario("fast_short"), ["visual.feedforward.noise_adaptation=imm",
                                                       "visual.feedforward.motion_model=constant_acceleration"])
    with pytest.raises(ScenarioError, match="'imm' is the feed-forward controller's estimator"):
        load_scenario(resolve_scenario("fast_short"), ["visual.feedforward.noise_adaptation=imm",
                                                       "visual.controller=seed"])
    with pytest.raises(ScenarioError, match="noise_adaptation' must be one of"):
        load_scenario(resolve_scenario("fast_short"), ["visual.feedforward.noise_adaptation=adaptive"])


@pytest.mark.parametrize("override", ["visual.feedforward.object_max_acceleration=-0.5",
                                      "visual.feedforward.object_max_angular_acceleration=inf"])
def test_a_negative_or_infinite_object_acceleration_is_refused(override):
    """Negative, it would give TG2 more than the arm's acceleration to close in with."""
    from optiguide.scenario import ScenarioError

    with pytest.raises(ScenarioError, match="must be finite and >= 0"):
        load_scenario(resolve_scenario("fast_short"), [override])


@pytest.mark.parametrize("value, match", [("0", "must lie in \\(0, 1\\] s"), ("nan", "must lie in \\(0, 1\\] s"),
                                          ("0.015", "at least two control periods")])
def test_a_closing_time_constant_tg2_cannot_execute_is_refused(value, match):
    """TG2 closes the velocity gap in half its closing time constant, at least one
    control period; a value below two periods, zero or NaN is refused by name."""
    from optiguide.scenario import ScenarioError

    with pytest.raises(ScenarioError, match=match):
        load_scenario(resolve_scenario("fast_short"), [f"visual.feedforward.closing_time_constant={value}"])


def test_the_closing_time_constant_reaches_tg2():
    """The scenario's value is the one TG2 closes with: from rest 0.1 mm behind its target
    (the linear regime, no limit binding) one control period moves it by a_desired dt^2
    / 6 with a_desired = 2 e / tau^2, so tau = 0.05 s moves it (0.08 / 0.05)^2 = 2.56
    times as far as the default 0.08 s (online_step's 8 control periods before the
    field), and the default moves it as online_step does without a time constant."""
    from optiguide.control_diagram import build_control_diagram
    from optiguide.trajectory import online_step

    def first_step(overrides):
        control = build_control_diagram(load_scenario(resolve_scenario("fast_short"), overrides), logging=False)
        tg2 = control.systems["trajectory_generator_2"]
        context = tg2.CreateDefaultContext()
        target = np.zeros(6)
        target[1] = 1e-4
        tg2.GetInputPort("correction_target").FixValue(context, target)
        tg2.GetInputPort("correction_rate").FixValue(context, np.zeros(6))
        tg2.GetInputPort("command_passed").FixValue(context, np.ones(1))
        updated = tg2.EvalUniquePeriodicDiscreteUpdate(context)
        return np.array(updated.get_vector(0).get_value())[1]

    default, faster = first_step([]), first_step(["visual.feedforward.closing_time_constant=0.05"])
    assert default > 0.0
    assert faster / default == pytest.approx((0.08 / 0.05) ** 2, rel=1e-9)
    # online_step's own default (8 dt) on the same state, the limits far from binding:
    from optiguide.trajectory import OnlineLimits
    limits = OnlineLimits(np.full(1, 0.6), np.full(1, 0.9), np.full(1, 50.0), np.full(1, 0.02))
    p_next, _, _ = online_step(np.zeros(1), np.zeros(1), np.zeros(1), np.full(1, 1e-4), np.zeros(1), limits, 0.01)
    assert default == pytest.approx(float(p_next[0]), rel=1e-12)


def test_the_two_model_estimator_holds_both_models_at_the_initial_estimate_until_the_set_pose():
    """Before TG1 reaches the set pose the estimator holds its initial estimate (the
    diodes are seen off the cameras' axes then); with the IMM both models are held,
    stamped with the latest cycle, and the cycles after it start from them."""
    from optiguide.control_diagram import build_control_diagram
    from optiguide.estimation_imm import ImmState
    from optiguide.experiments.closed_loop import start_simulator

    scenario = load_scenario(resolve_scenario("experiment1"), [
        "visual.controller=feedforward", "visual.feedforward.noise_adaptation=imm"])
    control = build_control_diagram(scenario)
    simulator = start_simulator(control)
    estimator = control.systems["object_motion_estimator"]
    state = lambda: ImmState.unpack(estimator.GetMyContextFromRoot(simulator.get_context()).get_discrete_state(
        estimator._imm_state).get_value())
    held_until = control.tg1_duration
    simulator.AdvanceTo(held_until - 0.05)
    held = state()
    for model in held.models:
        assert held_until - 0.2 < model.time <= held_until, model.time
        np.testing.assert_array_equal(model.P, held.models[0].P)
    np.testing.assert_allclose(held.models[0].p, held.models[1].p)
    simulator.AdvanceTo(held_until + 0.35)
    running = state()
    assert running.models[0].time > held_until and running.models[0].time == running.models[1].time
    assert not np.allclose(running.models[0].P, running.models[1].P), "the models have parted"
