"""scripts/trace_feedforward.py: its columns are the closed loop's own (the slide and the
EE error against the run's logged signals, the estimate against the slide), so that the
stage-by-stage diagnosis in docs/tracking.md reads the same run the summary does."""

import numpy as np
import pytest

from script_module import load_script


@pytest.fixture(scope="module")
def tracer():
    return load_script("trace_feedforward")


def test_the_trace_is_the_closed_loop_run(tracer):
    from optiguide.experiments.closed_loop import run_closed_loop_with_signals
    from optiguide.resources import resolve_scenario
    from optiguide.scenario import load_scenario

    scenario = load_scenario(resolve_scenario("fast_short"))
    start, end = 0.9, 1.5  # the slide starts at 1.0 s and reaches 400 mm/s at 1.5 s
    rows = tracer.trace(scenario, start, end)
    _, signals = run_closed_loop_with_signals(scenario, progress=False, twin=False, end_time=end)
    t = np.array([row["t_s"] for row in rows])
    assert t[0] == pytest.approx(start) and t[-1] == pytest.approx(end) and len(rows) == 61
    logged = {round(time, 6): k for k, time in enumerate(signals["time"])}
    index = [logged[round(time, 6)] for time in t]
    slide = np.array([row["slide_mm"] for row in rows])
    np.testing.assert_allclose(slide, (signals["slide"][index] - signals["slide"][index[0]]) * 1e3, atol=1e-9)
    error = np.linalg.norm(signals["error"][index, :3], axis=1)
    np.testing.assert_allclose([row["ee_error_mm"] for row in rows], error, atol=1e-6)
    assert slide[-1] > 90.0, "the slide has moved ~100 mm"
    # Each stage follows the slide: the estimate (at its own time, <= 20 ms old at
    # 400 mm/s, plus its lag) and TG2 (behind, the arm's acceleration limit) within
    # their documented lags, and TG2 never back once the object moves (at rest before
    # it, TG2 follows the estimate's noise).
    estimate = np.array([row["estimate_mm"] for row in rows])
    tg2 = np.array([row["tg2_mm"] for row in rows])
    assert abs(estimate[-1] - slide[-1]) < 25.0 and abs(tg2[-1] - slide[-1]) < 40.0
    assert estimate[-1] > 50.0 and tg2[-1] > 50.0 and np.all(np.diff(tg2[t >= 1.1]) > -1e-6)
