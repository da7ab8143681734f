"""The report that puts the simulated chapter-7 experiments beside the seed's."""

from optiguide.experiments.seed_experiments import verdict_reason


def test_report_names_what_decided_each_verdict():
    def summary(max_mm, final_mm, stable):
        on = {"max_position_mm": max_mm, "max_angle_deg": 1.0}
        return {"stable": stable, "tracking_error": {"loop_on": on, "final_second": {
            "rms_position_mm": final_mm, "rms_angle_deg": 0.5}}}

    assert verdict_reason(summary(9.7, 2.58, True)) == (
        "stable: last-second RMS position 2.58 mm <= 3 mm (near the threshold)")
    assert verdict_reason(summary(150.0, 12.0, False)) == (
        "unstable: max position error 150.00 mm > 100 mm; last-second RMS position 12.00 mm > 3 mm")
    assert verdict_reason(summary(5.0, 0.2, True)) == "stable: last-second RMS angle 0.50 deg <= 3 deg"
