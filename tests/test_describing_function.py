"""The robot chain's describing function and the loop's harmonic balance
(optiguide/analysis/describing_function.py, docs/loop_stability.md §4.2): the balance
against the linear model's own k_crit, the harmonic fit and the camera's view per cycle
against closed forms and the step model, and the drive at a small amplitude against the
step model's B(z) on the unit circle."""

import math

import numpy as np
import pytest

from optiguide.analysis.describing_function import (
    camera_measurement_per_cycle,
    first_harmonic,
    harmonic_balance,
    interpolate_response,
    sine_describing_function,
)
from optiguide.analysis.gain_search import comparison_scenario, identification_steps
from optiguide.analysis.loop_model import (
    LoopModel,
    cycle_coefficients,
    loop_model,
    measurement_sensitivities,
    robot_chain,
    robot_step_response,
)
from optiguide.camera.multiplexing import Multiplexing
from optiguide.cell import scenario_cell
from optiguide.control_diagram import make_camera_config
from optiguide.scenario import load_scenario


def _on_circle(model: LoopModel, omegas: np.ndarray) -> np.ndarray:
    """The model's B(z) = sum_m B_m z^-m at z = e^{j omega}."""
    return np.array([sum(B * np.exp(-1j * omega * (m + 1)) for m, B in enumerate(model.B)) for omega in omegas])


def test_the_balance_of_the_scalar_loop_is_its_closed_form():
    # B(z) = beta z^-1: k_crit = 1 / beta, at the period 2 pi / arccos((1 - k + k beta) / 2).
    beta = 0.8
    model = LoopModel("seed", "set_pose", beta * np.eye(1)[None], np.eye(1), 0.1)
    omegas = np.linspace(0.05, math.pi, 2000)
    k, period = harmonic_balance(omegas, _on_circle(model, omegas), np.eye(1))[0]
    expected_k = 1.0 / beta
    expected_period = 2.0 * math.pi / math.acos((1.0 - expected_k + expected_k * beta) / 2.0)
    assert k == pytest.approx(expected_k, rel=1e-4), "the balance must put the margin at k = 1/beta"
    assert period == pytest.approx(expected_period, rel=1e-3), "and at the margin's period"


def test_the_balance_of_a_coupled_model_is_its_critical_gain():
    # A coupled six-axis model (three cycles of memory): the smallest k of the balance is
    # the gain at which the model's transition matrix first has a pole on the circle.
    rng = np.random.default_rng(3)
    B = np.stack([0.55 * np.eye(6), 0.25 * np.eye(6), 0.05 * np.eye(6)]) + 0.04 * rng.standard_normal((3, 6, 6))
    model = LoopModel("seed", "set_pose", B, np.eye(6), 0.1)
    k_crit = model.critical_gain(tolerance=1e-6)
    omegas = np.linspace(0.05, math.pi, 4000)
    k, period = harmonic_balance(omegas, _on_circle(model, omegas), model.L)[0]
    assert k == pytest.approx(k_crit, rel=2e-3)
    assert period == pytest.approx(model.period_cycles(k_crit), rel=2e-2)
    # Interpolated from a coarse grid (the describing function is measured at few periods).
    coarse = 2.0 * math.pi / np.array([10, 8, 7, 6, 5.5, 5, 4.5, 4, 3.5, 3, 2.5, 2])
    fine = np.linspace(coarse[0], coarse[-1], 600)
    k_coarse, _ = harmonic_balance(fine, interpolate_response(coarse, _on_circle(model, coarse), fine), model.L)[0]
    assert k_coarse == pytest.approx(k_crit, rel=0.03)


def test_the_balance_finds_a_period_2_solution_at_the_grids_end():
    # B = 0, L = I: the per-diode loop, z = 1 - k on every axis: k = 2 at z = -1 (period
    # 2), where nothing changes sign; the grid ends at pi exactly.
    omegas = np.linspace(0.5, math.pi, 601)
    solutions = harmonic_balance(omegas, np.zeros((len(omegas), 6, 6), complex), np.eye(6))
    assert solutions, "the period-2 solution must be found"
    assert solutions[0][0] == pytest.approx(2.0) and solutions[0][1] == pytest.approx(2.0)


def test_the_balance_refuses_a_grid_that_is_not_ascending():
    with pytest.raises(ValueError, match="ascending"):
        harmonic_balance(np.array([1.0, 0.5]), np.zeros((2, 1, 1), complex), np.eye(1))


def test_the_first_harmonic_of_a_sinusoid_is_its_complex_amplitude():
    n = np.arange(40)
    for period in (2.0, 3.0, 6.0, 7.5):
        omega = 2.0 * math.pi / period
        X = 0.7 * np.exp(0.4j) if period != 2.0 else -0.7  # at period 2 only the cosine exists
        x = 0.3 + np.real(X * np.exp(1j * omega * n))
        assert first_harmonic(x, omega, n) == pytest.approx(X, abs=1e-12), f"period {period}"
    with pytest.raises(ValueError, match="omega"):
        first_harmonic(np.zeros(4), 0.0, np.arange(4))


def test_the_cameras_view_per_cycle_is_the_step_models_cycle_coefficients():
    # A record that is a step response H (column 0) started at the cycle end t_c = 0 must
    # give m(n) = B_n's column 0, as cycle_coefficients computes it from H itself.
    scenario = load_scenario("stationary_no_deadband")
    camera_config = make_camera_config(scenario, scenario_cell(scenario))
    multiplexing = camera_config.multiplexing
    G = measurement_sensitivities(camera_config, scenario_cell(scenario).X_BO(scenario.slide.position_c),
                                  scenario_cell(scenario).X_OE_desired)
    dt = multiplexing.sample_period
    tau = np.arange(0, 801) * dt
    rng = np.random.default_rng(0)
    H = np.cumsum(rng.standard_normal((len(tau), 6, 6)), axis=0) * 1e-3
    B = cycle_coefficients(tau, H, G, camera_config, cycles=7)
    m = camera_measurement_per_cycle(H[:, :, 0], dt, G, multiplexing, cycles=8)
    np.testing.assert_allclose(m[1:], B[:, :, 0], rtol=0, atol=1e-15)
    assert np.all(m[0] == 0.0)
    # A constant pose change is no motion within the cycle: the fit's weights sum to I.
    still = camera_measurement_per_cycle(np.tile(np.arange(1.0, 7.0), (801, 1)), dt, G, multiplexing, cycles=8)
    np.testing.assert_allclose(still, 0.0, atol=1e-6)  # sum_i G_i = I to the differences' precision
    with pytest.raises(ValueError, match="ends before"):
        camera_measurement_per_cycle(H[:100, :, 0], dt, G, multiplexing, cycles=8)
    assert isinstance(multiplexing, Multiplexing)


def test_a_small_drive_gives_the_step_models_response_on_the_circle():
    # With per-cycle steps of 0.1 mm (the small-signal step: an amplitude of 0.1 mm at
    # period 6, 0.05 mm at period 2, where C alternates) the chain is near linear: its
    # describing function must be the step model's B(e^{j pi/3}) and B(-1) (measured: 3.4
    # and 2.2 % off; a sine drive, sin(pi n) = 0, does not move the chain at period 2).
    scenario = comparison_scenario(load_scenario("stationary_no_deadband"), 1.0)
    model = loop_model(scenario, robot_step_response(scenario))
    cell = scenario_cell(scenario)
    G = measurement_sensitivities(make_camera_config(scenario, cell), cell.X_BO(scenario.slide.position_c),
                                  cell.X_OE_desired)
    chain = robot_chain(scenario)
    driven = [0, 4]  # x and beta: a translation and an angle (the other columns cost time)
    B6, baseline = sine_describing_function(chain, G, identification_steps(1e-4), [6.0], components=driven)
    B2, _ = sine_describing_function(chain, G, identification_steps(5e-5), [2.0], baseline=baseline,
                                     components=driven)
    assert np.all(np.isnan(B6[0][:, [1, 2, 3, 5]])), "the columns not driven must be NaN"
    for response, omega in zip((B6[0][:, driven], B2[0][:, driven]), (math.pi / 3.0, math.pi)):
        expected = _on_circle(model, [omega])[0][:, driven]
        assert np.linalg.norm(response - expected) / np.linalg.norm(expected) < 0.1, (
            f"the describing function at a small amplitude must be the linear model's response (omega {omega:.3f})")


def test_the_drive_refuses_a_control_period_it_cannot_time_its_corrections_in():
    import dataclasses

    scenario = comparison_scenario(load_scenario("stationary_no_deadband"), 1.0)
    chain = robot_chain(scenario)
    fast = dataclasses.replace(chain, scenario=dataclasses.replace(
        scenario, controller=dataclasses.replace(scenario.controller, period=0.001)))
    with pytest.raises(ValueError, match="control period"):
        sine_describing_function(fast, np.zeros((4, 6, 6)), np.ones(6), [6.0])


def test_the_drive_refuses_what_it_cannot_divide_by_or_sample():
    chain = None  # never reached: the checks come first
    with pytest.raises(ValueError, match="amplitudes"):
        sine_describing_function(chain, np.zeros((4, 6, 6)), np.zeros(6), [6.0])
    with pytest.raises(ValueError, match="periods"):
        sine_describing_function(chain, np.zeros((4, 6, 6)), np.ones(6), [1.5])
    with pytest.raises(ValueError, match="components"):
        sine_describing_function(chain, np.zeros((4, 6, 6)), np.ones(6), [6.0], components=[6])
