"""How soon the camera's data can show the slide's start (optiguide/analysis/
start_detection.py): the compiled statistic against a direct evaluation, its value on a
noise-free start, the threshold, the detection delay on a noise-free start, and the
camera noise it is run on."""

import math

import numpy as np
import pytest

from optiguide.analysis.start_detection import (
    START_GRID,
    colour_noise,
    colour_schedule,
    combine_diodes,
    detection_delays,
    likelihood_ratio,
    measurement_times,
    slot_noise,
    slot_schedule,
    start_signal,
    threshold_for,
)
from optiguide.camera.multiplexing import Multiplexing
from optiguide.cell import scenario_cell
from optiguide.control_diagram import make_camera_config
from optiguide.scenario import load_scenario

SIGMA_TIME = np.array([1.0e-4, 1.2e-4, 1.5e-4, 0.9e-4])
SIGMA_COLOUR = np.array([2.0e-4])


def _direct(y, schedule, sigma, acceleration, window):
    """Lambda_n by its definition: every candidate start on the grid before each result,
    every measurement summed."""
    samples, results = measurement_times(schedule, len(y) // len(schedule.result_times))
    weights = 1.0 / np.tile(sigma[schedule.channel], len(y) // len(schedule.result_times)) ** 2
    out = []
    for n, t_result in enumerate(results):
        best = -math.inf
        for j in range(1, int(round(window / START_GRID)) + 1):
            s = start_signal(samples[:n + 1], t_result - j * START_GRID, acceleration)[0]
            best = max(best, float(np.sum((y[:n + 1] * s - 0.5 * s ** 2) * weights[:n + 1])))
        out.append(best)
    return np.array(out)


@pytest.mark.parametrize("mode", ["time", "colour"])
def test_the_compiled_statistic_is_its_definition(mode):
    multiplexing = Multiplexing(mode=mode)
    schedule = slot_schedule(multiplexing) if mode == "time" else colour_schedule(multiplexing)
    sigma = SIGMA_TIME if mode == "time" else SIGMA_COLOUR
    cycles = 6 if mode == "time" else 2
    rng = np.random.default_rng(4)
    samples, _ = measurement_times(schedule, cycles)
    y = start_signal(samples, 0.1234 if mode == "time" else 0.1537, 0.6)[0] + 1.3e-4 * rng.standard_normal(
        len(samples))
    window = 0.3 if mode == "time" else 0.05
    np.testing.assert_allclose(likelihood_ratio(y, schedule, sigma, 0.6, window),
                               _direct(y, schedule, sigma, 0.6, window), rtol=1e-9, atol=1e-9)


def test_the_start_signal_is_the_slots_mean_of_the_parabola():
    schedule = slot_schedule(Multiplexing())
    samples, results = measurement_times(schedule, 2)
    assert samples.shape == (8, 16) and np.all(np.diff(results) > 0)
    s = start_signal(samples, 0.03, 0.5)[0]
    expected = [0.25 * np.mean(np.clip(row - 0.03, 0.0, None) ** 2) for row in samples]
    np.testing.assert_allclose(s, expected, rtol=1e-12)
    assert s[0] == 0.0 and s[1] > 0.0, "slot 0 ends before the start; slot 1 sees its first 9 ms"


def test_a_noise_free_start_is_found_when_its_evidence_passes_the_threshold():
    # On y = s(t0*) the statistic at a candidate t0 is sum (s* s - s^2 / 2) w
    # = sum (s*^2 - (s - s*)^2) w / 2: at most sum s*^2 w / 2 (reached at t0 = t0*), and at
    # least its value at the grid point nearest t0*. So the alarm comes between the first
    # result at which the upper evidence passes h and the first at which the lower does.
    schedule = slot_schedule(Multiplexing())
    rest = np.zeros((10, 4))
    h = 3.0
    delays = detection_delays(rest, schedule, SIGMA_TIME, 0.5, h, starts=6, seed=2)
    rng = np.random.default_rng(2)  # the draws detection_delays makes, in its order
    samples, results = measurement_times(schedule, 8)
    weights = np.tile(1.0 / SIGMA_TIME ** 2, 8)
    for delay in delays:
        t0 = (4 + rng.uniform()) * schedule.cycle_duration
        rng.integers(0, 3)
        true = start_signal(samples, t0, 0.5)[0]
        upper = np.cumsum(0.5 * true ** 2 * weights)
        nearest = start_signal(samples, results[0] - START_GRID * round((results[0] - t0) / START_GRID), 0.5)[0]
        lower = np.cumsum((true * nearest - 0.5 * nearest ** 2) * weights)
        earliest, latest = results[np.argmax(upper > h)], results[np.argmax(lower > h)]
        assert earliest - 1e-9 <= t0 + delay <= latest + 1e-9, (t0, delay, earliest, latest)


def test_alarms_before_the_start_do_not_count_and_each_start_has_its_own_noise():
    schedule = slot_schedule(Multiplexing())
    quiet = detection_delays(np.zeros((14, 4)), schedule, SIGMA_TIME, 0.5, 3.0, starts=40, seed=5)
    # A false alarm in every stretch's rest (a spike in each of the lead cycles) is not a
    # detection of the start: the delays stay those of the quiet camera.
    spiky = np.zeros((14, 4))
    spiky[:, 0] = 0.01  # 10 mm on diode 1 of every cycle: an alarm wherever it is seen
    with_rest_alarms = detection_delays(spiky * (np.arange(14) < 4)[:, None], schedule, SIGMA_TIME, 0.5, 3.0,
                                        starts=40, seed=5)
    assert np.all(with_rest_alarms > 0.0), "an alarm before the start must not count as its detection"
    # One spike late in the record: only the stretches drawn over it (after their start)
    # see it, and find the start sooner there; none later.
    late = np.zeros((14, 4))
    late[10, 2] = 0.005
    spiked = detection_delays(late, schedule, SIGMA_TIME, 0.5, 3.0, starts=40, seed=5)
    assert np.all(spiked <= quiet + 1e-12), "a spike along the slide's motion cannot delay the detection"
    assert np.any(spiked < quiet - 1e-3), "the starts must be drawn over different stretches of the noise"
    # A threshold nothing passes: undetected, NaN.
    assert np.all(np.isnan(detection_delays(np.zeros((14, 4)), schedule, SIGMA_TIME, 0.5, np.inf, starts=3)))


def test_the_threshold_is_the_rest_statistics_quantile():
    statistic = np.linspace(0.0, 1.0, 100001)
    assert threshold_for(10.0, statistic, 10.0) == pytest.approx(0.99, abs=1e-6)
    with pytest.raises(ValueError, match="cannot resolve"):
        threshold_for(1e4, statistic, 10.0)
    with pytest.raises(ValueError, match="not below"):
        threshold_for(0.05, statistic, 10.0)


def test_the_statistic_refuses_what_it_cannot_weigh():
    schedule = slot_schedule(Multiplexing())
    with pytest.raises(ValueError, match="whole cycles"):
        likelihood_ratio(np.zeros(5), schedule, SIGMA_TIME, 0.5)
    with pytest.raises(ValueError, match="sigma"):
        likelihood_ratio(np.zeros(8), schedule, np.array([1e-4, 0.0, 1e-4, 1e-4]), 0.5)
    with pytest.raises(ValueError, match="colour_schedule"):
        slot_schedule(Multiplexing(mode="colour"))
    with pytest.raises(ValueError, match="slot_schedule"):
        colour_schedule(Multiplexing())


def _camera(mode: str, overrides=()):
    scenario = load_scenario("fast_long", [f"camera.multiplexing={mode}", *overrides])
    cell = scenario_cell(scenario)
    direction_O = cell.X_BO(0.0)[:3, :3].T @ np.array(scenario.slide.direction)
    return make_camera_config(scenario, cell), cell.X_OE_desired, direction_O


def test_the_slot_noise_is_the_cameras_and_vanishes_without_it():
    config, X_OE, direction = _camera("time")
    noise = slot_noise(config, X_OE, -direction, 400, seed=3)
    sigma = noise.std(axis=0)
    assert np.all((sigma > 0.03e-3) & (sigma < 0.5e-3)), f"per-slot noise along the slide {sigma * 1e3} mm"
    assert np.all(np.abs(noise.mean(axis=0)) < 4.0 * sigma / math.sqrt(400)), "the noise must be centred"
    quiet = slot_noise(*_camera("time", ["camera.disturbances=none"]), 5, seed=3)
    np.testing.assert_allclose(quiet, 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="unit"):
        slot_noise(config, X_OE, 2.0 * direction, 5)


def test_the_colour_noise_is_the_cameras_and_its_combination_weighs_each_diode():
    config, X_OE, direction = _camera("colour")
    noise = colour_noise(config, X_OE, -direction, 20, seed=3)
    assert noise.shape == (20, 94, 4)
    weights, combined = combine_diodes(noise)
    assert weights.sum() == pytest.approx(1.0) and np.all(weights > 0)
    variances = noise.reshape(-1, 4).var(axis=0)
    np.testing.assert_allclose(weights, (1 / variances) / np.sum(1 / variances), rtol=1e-12)
    assert combined.shape == (20, 94) and combined.std() < np.sqrt(variances.max())
    np.testing.assert_allclose(combined, noise @ weights, rtol=1e-12)
    quiet = colour_noise(*_camera("colour", ["camera.disturbances=none"]), 2, seed=3)
    np.testing.assert_allclose(quiet, 0.0, atol=1e-12)
