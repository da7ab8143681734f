"""scripts/benchmark_tracking.py: the speed bisection and the table, on made-up verdicts
(the runs themselves are the benchmark's, not the suite's)."""

import pytest

from script_module import load_script


@pytest.fixture(scope="module")
def bench():
    return load_script("benchmark_tracking")


class _Done:
    def __init__(self, value):
        self._value = value

    def result(self):
        return self._value


class _FakePool:
    """Runs nothing: a run is stable below ``limit`` [m/s]."""

    def __init__(self, limit):
        self.limit, self.speeds = limit, []

    def submit(self, function, path, controller, speed):
        self.speeds.append(speed)
        return _Done({"path": path, "controller": controller, "speed_mm_s": speed * 1e3, "available": True,
                      "stable": speed < self.limit, "constant_speed_max_mm": 1.0, "accelerating_max_mm": 2.0})


def test_bisection_brackets_the_highest_stable_speed(bench):
    pool = _FakePool(0.2)
    result = bench._bisect(pool, "fast_long", "seed", 0.025, 0.4, 5, lambda r: None)
    low, high = result["bracket_mm_s"]
    assert low < 200.0 <= high and high - low <= (400 - 25) / 2**5 + 0.1
    assert result["highest_stable_mm_s"] == low
    assert len(pool.speeds) == 7  # both ends and five halvings


def test_bisection_ends(bench):
    assert bench._bisect(_FakePool(1.0), "p", "c", 0.025, 0.4, 5, lambda r: None)["highest_stable_mm_s"] == 400.0
    never = bench._bisect(_FakePool(0.0), "p", "c", 0.025, 0.4, 5, lambda r: None)
    assert never["highest_stable_mm_s"] is None and "unstable already" in never["note"]


def test_unavailable_controller_is_reported_not_run(bench):
    class Refusing(_FakePool):
        def submit(self, function, path, controller, speed):
            return _Done({"path": path, "controller": controller, "speed_mm_s": speed * 1e3, "available": False,
                          "reason": "camera.multiplexing: not implemented"})

    result = bench._bisect(Refusing(1.0), "p", "feedforward_colour", 0.025, 0.4, 5, lambda r: None)
    assert result["available"] is False and "not implemented" in result["reason"]


def test_table_has_one_row_per_path_and_controller(bench):
    run = {"stable": True, "constant_speed_max_mm": 3.5, "accelerating_max_mm": 9.0}
    report = {"speeds_mm_s": [100.0, 400.0], "paths": {"fast_short": {
        "kinematic_limit": {"speed_mm_s": 457.3},
        "controllers": {
            "seed": {"bisection": {"available": True, "highest_stable_mm_s": 120.0, "bracket_mm_s": [120.0, 130.0],
                                   "note": ""}, "at_speeds": {"100": run}},
            "feedforward_colour": {"bisection": {"available": False, "reason": "refused"}, "at_speeds": {}}}}}}
    table = bench._markdown(report).splitlines()
    assert len(table) == 4
    assert "| fast_short | 457.3 | seed | 120.0 (120.0-130.0) | stable, 3.5 / 9.0 | above the arm's limit |" == table[2]
    assert "not available: refused" in table[3]
