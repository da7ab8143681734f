"""The README's main job, run as the README runs it (``optiguide simulate --scenario
experiment1 --out DIR``): the seed's reference experiment (Exp. 1, the whole slide
program C -> B -> A -> B) is judged stable, and its tracking errors per slide segment lie
in a band around the values this model gives.

The band's rule: every bound is the value measured on commit 3e31271 (camera seed 0,
this machine kind; below) times 0.75 from below and 1.25 from above. Errors a quarter
larger mean the loop got worse; a quarter smaller mean something stopped disturbing it
(e.g. the camera's noise or the object's motion no longer reaching the loop). The band
is a regression check of this deterministic run, not a statement about other noise
seeds: over camera seeds 0-4 the segment maxima span 26.6-39.3 mm (C->B), 23.9-38.8 mm
(B->A) and 31.4-41.6 mm (A->B), all five stable. It is narrow against the effects the
loop's changes have had (the null-space bound moved the loop-on maximum from 34.8 to
38.8 mm). What holds for every seed is asserted as such: the seed's Fig. 7.6 trend, the
error growing with the slide's speed, in the RMS of the moves (A->B at 100 mm/s: 26.0 to
29.6 mm over the five seeds; C->B at 50 mm/s: 16.6 to 20.1 mm).
"""

import pytest

# Measured on commit 3e31271: segment -> (max position error [mm], max angle error [deg]).
MEASURED = {
    "C->B": (26.60, 2.240),
    "B->A": (38.82, 2.997),
    "A->B": (36.05, 3.687),
}
LOW, HIGH = 0.75, 1.25


@pytest.fixture(scope="module")
def summary(experiment1_main_job):
    out, summary = experiment1_main_job
    for name in ("summary.json", "signals.npz", "tracking.png", "replay.html"):
        assert (out / name).is_file(), name
    return summary


def test_the_main_jobs_summary_matches_its_schema(summary):
    from optiguide.experiments.run_summary import schema_errors

    assert schema_errors(summary) == []
    assert {"files", "camera_pose_noise_per_cycle", "noise_free_twin_wall_time_s"} <= summary.keys()


def test_experiment_1_is_stable_and_its_twin_too(summary):
    stability = summary["stability"]
    assert stability["stable"], stability["reason"]
    assert stability["noise_free_twin"]["stable"], stability["noise_free_twin"]["reason"]
    assert summary["camera_cycles"] > 300 and summary["corrections_applied"] > 100


@pytest.mark.parametrize("segment", sorted(MEASURED))
def test_experiment_1_segment_errors_lie_in_their_band(summary, segment):
    stats = summary["tracking_error"]["per_segment"][segment]
    position, angle = MEASURED[segment]
    assert LOW * position <= stats["max_position_mm"] <= HIGH * position, stats["max_position_mm"]
    assert LOW * angle <= stats["max_angle_deg"] <= HIGH * angle, stats["max_angle_deg"]


def test_experiment_1_lags_more_at_higher_speed(summary):
    segments = summary["tracking_error"]["per_segment"]
    assert segments["A->B"]["rms_position_mm"] > 1.2 * segments["C->B"]["rms_position_mm"]
