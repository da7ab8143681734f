"""The slide's motion program (Fig. 7.5, Table 7.2)."""

import numpy as np
import pytest

from optiguide.slide import SlideTrajectory


def _program(**overrides):
    settings = dict(
        waypoints=[-0.270, 0.0, 0.230, 0.0],
        speeds=[0.050, 0.075, 0.100],
        labels=["C->B", "B->A", "A->B"],
        acceleration=0.5,
        dwell=2.0,
        start_time=1.0,
    )
    settings.update(overrides)
    return SlideTrajectory(**settings)


def test_program_speeds_dwells_and_end_positions():
    slide = _program()
    dt = 1e-3
    times = np.arange(0.0, slide.end_time + 1.0, dt)
    positions = np.array([slide.position(t) for t in times])
    velocities = np.gradient(positions, dt)
    assert slide.position(0.5) == pytest.approx(-0.270), "rests at C before the start"
    for move, speed in zip(slide.moves, [0.050, 0.075, 0.100]):
        cruise = (times > move.t_begin + move.ramp_time + 0.01) & (times < move.t_end - move.ramp_time - 0.01)
        np.testing.assert_allclose(
            np.abs(velocities[cruise]), speed, rtol=0.01, err_msg=f"{move.label} cruise speed"
        )
        assert slide.position(move.t_end) == pytest.approx(move.end, abs=1e-12)
        dwell = (times > move.t_end + 1e-3) & (times < move.t_end + 2.0 - 1e-3)
        np.testing.assert_allclose(positions[dwell], move.end, atol=1e-12, err_msg="dwell")
    assert np.abs(np.diff(velocities)).max() / dt <= 0.5 * 1.05, "acceleration limit"
    assert slide.segment_label(slide.moves[1].t_begin + 0.5) == "B->A"
    assert slide.segment_label(0.0) == "rest"


def test_short_move_never_reaches_cruise():
    slide = _program(waypoints=[0.0, 0.001], speeds=[1.0], labels=["short"])
    move = slide.moves[0]
    assert move.peak_speed < 1.0
    assert slide.position(move.t_end) == pytest.approx(0.001)


@pytest.mark.parametrize(
    "overrides, message",
    [
        (dict(acceleration=0.0), "acceleration"),
        (dict(speeds=[0.05, -0.1, 0.1]), "speed"),
        (dict(dwell=-1.0), "dwell"),
        (dict(speeds=[0.05]), "n - 1 speeds"),
        (dict(waypoints=[0.0, float("nan"), 0.1, 0.0]), "finite"),
    ],
)
def test_bad_programs_are_refused(overrides, message):
    with pytest.raises(ValueError, match=message):
        _program(**overrides)


def test_the_programs_acceleration_is_the_derivative_of_its_velocity():
    program = SlideTrajectory([-0.1, 0.1, 0.0], [0.1, 0.05], ["C->A", "A->B"], acceleration=0.4, dwell=0.5,
                              start_time=0.3)
    times = np.arange(0.0, program.end_time + 0.5, 0.001)
    velocity = np.array([program.state(t)[1] for t in times])
    acceleration = np.array([program.acceleration(t) for t in times])
    numeric = np.gradient(velocity, times)
    smooth = np.abs(np.gradient(acceleration)) < 1e-12  # away from the profile's corners
    np.testing.assert_allclose(acceleration[smooth], numeric[smooth], atol=1e-9)
    assert set(np.round(np.unique(acceleration), 9)) == {-0.4, 0.0, 0.4}
