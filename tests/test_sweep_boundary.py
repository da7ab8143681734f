"""The sweep map's analytic line (docs/loop_stability.md §8): the deadband's describing
function against the deadband the controller runs, and the loop model with a describing
function per component of Delta P_o."""

from __future__ import annotations

import math

import numpy as np
import pytest

from optiguide.analysis.loop_model import LoopModel, deadband_describing_function
from optiguide.control_law import deadband
from optiguide.experiments.sweep_map import deadband_boundary, deadband_channel_gains


@pytest.mark.parametrize("ratio", [1.01, 1.1, 1.2, 1.5, 2.0, 3.0, 10.0])
def test_the_describing_function_is_the_first_harmonic_of_the_controllers_deadband(ratio):
    # The controller's own deadband (a gate per component: |x| < s -> 0, else x whole)
    # applied to A sin(theta); its first harmonic over A is N(A). A dead zone that
    # subtracts s would give far less (at A = 1.5 s: 0.22 against 0.85).
    s = 1.0e-3
    amplitude = ratio * s
    theta = np.linspace(0.0, 2.0 * math.pi, 20000, endpoint=False)
    x = amplitude * np.sin(theta)
    y = np.array([deadband(np.r_[value, 0.0, 0.0, value * 1e-3, 0.0, 0.0], s, s * 1e-3) for value in x])
    for component in (0, 3):  # a position and an angle component, each against its own band
        b1 = 2.0 * np.mean(y[:, component] * np.sin(theta)) / (1.0 if component == 0 else 1e-3)
        a1 = 2.0 * np.mean(y[:, component] * np.cos(theta)) / (1.0 if component == 0 else 1e-3)
        assert b1 / amplitude == pytest.approx(deadband_describing_function(s, amplitude), abs=2e-3)
        assert abs(a1) / amplitude < 1e-9  # memoryless: no phase
    assert deadband_describing_function(s, 0.9 * s) == 0.0
    assert deadband_describing_function(0.0, 1e-6) == 1.0


def test_an_amplitude_a_rounding_unit_above_the_band_is_inside_it():
    """The sweep line is evaluated at the camera's 1.5 deg against the angle deadband; a
    deadband of 1.5 deg parsed one unit in the last place low ('0:4.5deg:4') gave N = 2e-8
    and the line dropped to k = 0 (found in review). Within 1e-9 relative it is inside."""
    amplitude = math.radians(1.5)
    assert deadband_describing_function(np.nextafter(amplitude, 0.0), amplitude) == 0.0
    assert deadband_describing_function(amplitude, amplitude) == 0.0
    assert 0.0 < deadband_describing_function(amplitude * (1.0 - 1e-6), amplitude) < 0.01


def _coupled_model(beta_position: float, beta_angle: float, cross: float) -> LoopModel:
    """B(z) = B_1 z^-1 with a translation block, an angle block and a coupling from the
    translation corrections into the angle rows (the seed timing's false rotation)."""
    B1 = np.zeros((6, 6))
    B1[:3, :3] = beta_position * np.eye(3)
    B1[3:, 3:] = beta_angle * np.eye(3)
    B1[3:, :3] = cross * np.eye(3)
    return LoopModel("seed", "set_pose", B1[None], np.eye(6), 0.1)


def test_channel_gains_scale_open_and_reduce_the_loop_as_derived():
    # Scalar case per block: z^2 - (1 - k N + k N beta) z + k N beta = 0, at the margin
    # k N beta = 1; at |z| = 0.97 (complex roots: |z|^2 = k N beta): k N beta = 0.9409.
    model = _coupled_model(beta_position=0.8, beta_angle=1.25, cross=0.5)
    # Both channels passed whole: the angle block (beta 1.25) decides: k = 0.9409 / 1.25.
    assert model.critical_gain(radius=0.97) == pytest.approx(0.9409 / 1.25, abs=1e-3)
    assert model.critical_gain(radius=0.97, channel_gain=np.ones(6)) == pytest.approx(0.9409 / 1.25, abs=1e-3)
    # The angle channel open (its amplitude inside its band): the translation block alone,
    # k = 0.9409 / 0.8; the open channel's frozen integrators (z = 1) must not count.
    gated = [1.0] * 3 + [0.0] * 3
    assert model.critical_gain(radius=0.97, channel_gain=gated) == pytest.approx(0.9409 / 0.8, abs=1e-3)
    assert model.transition_matrix(1.0, gated).shape == (6, 6)
    # A common N on every component is the scalar describing-function rule k_crit / N.
    for N in (0.5, 0.85):
        assert model.critical_gain(radius=0.97, channel_gain=[N] * 6) == pytest.approx(
            model.critical_gain(radius=0.97) / N, abs=2e-3)
    # Everything inside the band: nothing is fed back, no boundary.
    assert model.critical_gain(radius=0.97, channel_gain=np.zeros(6)) == math.inf
    with pytest.raises(ValueError):
        model.transition_matrix(1.0, [1.5] * 6)


def test_the_sweep_line_uses_both_channels_describing_functions():
    model = _coupled_model(beta_position=0.8, beta_angle=1.25, cross=0.5)
    # Angle deadband 1.5 deg at the 1.5 deg amplitude: the angle channel passes nothing,
    # so the line is the translation block's (the former rule, min over k_crit / N of
    # each channel alone, gave the six-component k_crit / N_position: 0.753 here).
    angle = math.radians(1.5)
    assert np.allclose(deadband_channel_gains(0.0, angle, 0.01, angle), [1, 1, 1, 0, 0, 0])
    assert deadband_boundary(model, 0.0, angle, 0.01, angle) == pytest.approx(0.9409 / 0.8, abs=1e-3)
    # No deadband at all: the model's own k_crit.
    assert deadband_boundary(model, 0.0, 0.0, 0.01, angle) == pytest.approx(0.9409 / 1.25, abs=1e-3)
    # A position deadband at 2 s of the amplitude (N = 0.9423) raises the translation line.
    assert deadband_boundary(model, 0.005, angle, 0.01, angle) == pytest.approx(0.9409 / 0.8 / 0.94232, abs=2e-3)


def test_exp1_line_is_the_translation_only_loop_at_the_sweeps_angle_deadband():
    # docs/loop_stability.md §8.2: with the 1.5 deg angle deadband (the camera's 1.5 deg
    # band: N = 0) the angle channel is open and the line is the translation-only loop's
    # 1.036; without any deadband it is the six-component model's 1.140 (with the IK's
    # null-space budget scaled with the target's motion, the default since 2026-12-17;
    # with the per-call budget 1.076 and 0.813). The former rule (min of k_crit / N per
    # channel alone) gave the six-component value for both.
    from optiguide.experiments.sweep_map import analytic_boundary
    from optiguide.scenario import load_scenario

    scenario = load_scenario("experiment1")
    angle = math.radians(1.5)
    boundary = analytic_boundary(scenario, [0.0, 0.0025], [0.0, angle])
    assert boundary["k_crit"] == pytest.approx(1.140, abs=0.03)
    line_open, line_closed = dict(boundary["boundary"][angle]), dict(boundary["boundary"][0.0])
    assert line_closed[0.0] == pytest.approx(boundary["k_crit"], abs=1e-3)
    assert line_open[0.0] == pytest.approx(1.036, abs=0.03)
    assert abs(line_open[0.0] - line_closed[0.0]) > 0.05  # the angle channel's state moves the line
    # The position deadband at 2.5 mm barely moves it (N = 0.993 at 10 mm).
    assert line_open[0.0025] == pytest.approx(line_open[0.0] / 0.9932, abs=2e-3)
    # The band over the step sizes (docs/loop_stability.md §8: 1.021-1.434). (Its former
    # check, low <= line <= high, could not fail: the line's model is one of the band's.)
    low, high = dict((p, (lo, hi)) for p, lo, hi in boundary["band"][angle])[0.0]
    assert (low, high) == (pytest.approx(1.021, abs=0.03), pytest.approx(1.434, abs=0.05))
