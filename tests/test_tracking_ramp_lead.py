"""The ramp lead of the feed-forward controller against the PowerCube FRAMP model
(optiguide.powercube.ramp, the modules' own motion): a module streamed a target moving
at constant speed lags it by about v^2 / (2 a); with the lead it runs on the target."""

import numpy as np

from optiguide.powercube.ramp import ramp_step
from optiguide.systems.feedforward import ramp_lead

PERIOD = 0.01  # the IK's period: a new target every 10 ms
TICK = 0.001  # the module's ramp tick


def follow(speed, acceleration, lead: bool, duration=3.0):
    """The module's lag behind the IK's joint (rad) at the end of a constant-speed run."""
    q, v = np.zeros(1), np.zeros(1)
    previous = 0.0
    for k in range(int(duration / PERIOD)):
        q_ik = speed * (k + 1) * PERIOD
        target = ramp_lead(np.array([q_ik]), np.array([previous]), PERIOD, [acceleration], [10.0]) if lead \
            else np.array([q_ik])
        previous = q_ik
        for _ in range(int(round(PERIOD / TICK))):
            q, v = ramp_step(q, v, target, 5.0, acceleration, TICK)
    return q_ik - q[0]


def test_without_the_lead_the_module_lags_by_its_braking_distance():
    speed, acceleration = 0.5, 2.0
    lag = follow(speed, acceleration, lead=False)
    braking = speed**2 / (2 * acceleration)
    assert 0.8 * braking < lag < 1.5 * braking + speed * PERIOD, f"lag {lag:.4f} rad, v^2/2a = {braking:.4f}"


def test_with_the_lead_the_module_runs_on_the_commanded_joint():
    for speed, acceleration in ((0.5, 2.0), (0.2, 0.5), (1.0, 4.0)):
        lag = follow(speed, acceleration, lead=True)
        without = follow(speed, acceleration, lead=False)
        # What remains is the 10 ms hold of the IK's target (up to one period's motion).
        assert abs(lag) < speed * PERIOD + 1e-4, f"lag {lag:.5f} rad with the lead at {speed} rad/s"
        assert abs(lag) < 0.2 * without


def test_the_lead_vanishes_at_rest_and_respects_the_joint_limits():
    q = np.array([0.1, -0.2])
    np.testing.assert_array_equal(ramp_lead(q, q, PERIOD, [2.0, 2.0], [1.0, 1.0]), q)
    led = ramp_lead(np.array([0.99]), np.array([0.98]), PERIOD, [0.5], [1.0])
    assert led[0] == 1.0
