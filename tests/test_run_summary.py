"""The run summary's schema check (optiguide/experiments/run_summary.py) on made-up
summaries: it finds what is missing, what is extra and what has the wrong type, and
passes what matches (the tests of real runs check real summaries against it)."""

import copy

from optiguide.experiments.run_summary import RunSummary, Stability, schema_errors

STATS = {"max_position_mm": 1.0, "rms_position_mm": 0.5, "max_angle_deg": 0.1, "rms_angle_deg": 0.05,
         "max_abs_component": {"x_mm": 1.0, "y_mm": 0.2, "z_mm": 0.1, "alpha_deg": 0.0, "beta_deg": 0.1,
                               "gamma_deg": 0.0}}
VERDICT = {"stable": True, "verdict": "stable", "reason": "stable: ...", "decided_by": "dominant pole",
           "pole_radius": 0.9, "pole_period_cycles": "inf", "component": "x", "unit": "mm", "amplitude": 0.1,
           "envelope_ratio": None, "growth_rate_per_s": 0.1, "diverged": False, "max_position_error_mm": 1.0,
           "max_angle_error_deg": 0.1, "analysis_cycles": 12,
           "components": [{"component": "x", "unit": "mm", "first_difference_rms": 0.1, "counted": True,
                           "fit_status": "fitted", "pole_radius": 0.9, "pole_period_cycles": 6.0, "ar_order": 2,
                           "input_order": 1, "amplitude": 0.1, "envelope_ratio": 0.5, "growth_rate_per_s": 0.1}]}
SUMMARY = {
    "scenario": "s", "description": "d", "closed_loop": True, "stable": True,
    "stability": {**VERDICT, "own": VERDICT, "noise_free_twin": {"stable": False, "verdict": "not judged",
                                                                 "reason": "not judged: short"}},
    "stability_rule": "r", "visual_timing": "seed", "visual_controller": "seed", "camera_multiplexing": "time",
    "tracking_error": {"loop_on": copy.deepcopy(STATS), "final_second": copy.deepcopy(STATS),
                       "per_segment": {"C->B": copy.deepcopy(STATS)}, "constant_speed": None,
                       "accelerating": copy.deepcopy(STATS), "at_rest": copy.deepcopy(STATS)},
    "camera_cycles": 3, "invalid_camera_cycles": 0, "corrections_applied": 2, "corrections_skipped_invalid": 0,
    "ik_max_iterations": 3, "ik_max_residual": 1e-6, "ik_not_converged_cycles": 0, "ik_step_limited_cycles": 0,
    "tg1_duration_s": 1.0,
    "visual_loop_on_at_s": 2.0, "simulated_time_s": 4, "wall_time_s": 0.5, "real_time_factor": 8.0,
    "stopped_early_at_s": None, "camera_noisy": True, "files": ["summary.json"],
}


def test_a_matching_summary_passes():
    assert schema_errors(SUMMARY) == []
    assert schema_errors(VERDICT, Stability, "stability") == []


def test_missing_extra_and_mistyped_keys_are_each_named():
    broken = copy.deepcopy(SUMMARY)
    del broken["camera_cycles"]
    broken["camera_cycle"] = 3  # a typo a reader would make
    broken["stable"] = 1  # an int is not a bool
    broken["ik_max_iterations"] = True  # nor a bool an int
    broken["tracking_error"]["per_segment"]["C->B"]["rms_angle_deg"] = "0.05"
    broken["tracking_error"]["final_second"] = None  # not optional
    broken["stability"]["noise_free_twin"]["components"] = [{"component": "x"}]
    errors = schema_errors(broken)
    expected = ["summary.camera_cycles: missing", "summary.camera_cycle: not in RunSummary",
                "summary.stable: expected bool", "summary.ik_max_iterations: expected int",
                "summary.tracking_error.per_segment['C->B'].rms_angle_deg: expected float",
                "summary.tracking_error.final_second: expected an object",
                "summary.stability.noise_free_twin.components[0].unit: missing"]
    for text in expected:
        assert any(error.startswith(text) for error in errors), (text, errors)
    assert len(errors) == len(expected) + 10, errors  # the component's ten other missing keys


def test_optional_keys_may_be_absent_but_not_of_another_type():
    lean = {key: value for key, value in SUMMARY.items() if key in RunSummary.__required_keys__}
    assert schema_errors(lean) == []
    assert schema_errors({**lean, "camera_seed": "3"}) == ["summary.camera_seed: expected int, got str '3'"]
    assert schema_errors({**lean, "stopped_early_at_s": 12}) == []  # JSON's numbers: an int is a float
