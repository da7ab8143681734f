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
