"""Issue 14 in the closed loop: on fast_short (B -> A -> B at 400 mm/s, the modules at
full speed, default camera noise) the seed's controller is judged unstable (its lag
passes the verdict's divergence bound) and the feed-forward one stable; with the
colour camera the feed-forward controller stays within its error bounds."""

import dataclasses

import pytest

from optiguide.experiments.closed_loop import run_closed_loop
from optiguide.resources import resolve_scenario
from optiguide.scenario import load_scenario


def _run(controller: str, multiplexing: str = "time") -> dict:
    scenario = load_scenario(resolve_scenario("fast_short"))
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
