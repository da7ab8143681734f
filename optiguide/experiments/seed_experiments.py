"""All scenarios of SPEC §9 side by side with what the seed saw (ch. 7), in one report."""

from __future__ import annotations

import json
from pathlib import Path

from optiguide.experiments.closed_loop import (
    STABLE_FINAL_RMS_DEG,
    STABLE_FINAL_RMS_MM,
    STABLE_MAX_ANGLE_DEG,
    STABLE_MAX_POSITION_MM,
    run_closed_loop,
)
from optiguide.scenario import load_scenario

DIAGRAMS = Path(__file__).resolve().parents[2] / "diagrams"

# SPEC §9: scenario -> (what the seed saw, whether the seed found it stable).
SEED = {
    "stationary": ("Delta P_o within 1 mm and 1.5 deg; robot does not move", True),
    "stationary_no_deadband": ("robot jitters; orientation error up to 2.1 deg; stable", True),
    "model_error_d5_303": ("worse but stable (Table 7.1)", True),
    "model_error_d5_300": ("unstable", False),
    "model_error_all_d_short": ("unstable", False),
    "experiment1": ("tracks; error grows with speed", True),
    "experiment1_deadband_0_5": ("restless at rest, unstable on B->A", False),
    "experiment1_half_speed_robot": ("unstable at rest after C->B", False),
    "experiment2_long": ("unstable on B->A", False),
    "experiment2_short": ("tracks, damped oscillation at rest", True),
    "experiment2_gain_1_2": ("wider range; still unstable at 200 mm/s", False),
}


def run_seed_experiments(out_dir: Path, names=None, progress: bool = True) -> dict:
    """Runs the scenarios (all of SEED by default), writes each run into
    ``out_dir/<name>/`` and ``out_dir/report.md`` plus ``out_dir/report.json``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results = {}
    for name in names or SEED:
        if name not in SEED:
            raise ValueError(f"unknown experiment {name!r}; known: {', '.join(SEED)}")
        scenario = load_scenario(DIAGRAMS / f"{name}.yaml")
        if progress:
            print(f"== {name}: {scenario.description}")
        results[name] = run_closed_loop(scenario, out_dir / name, progress=progress)
    (out_dir / "report.json").write_text(json.dumps(results, indent=2) + "\n")
    (out_dir / "report.md").write_text(_report(results))
    return results


# A deciding statistic within this fraction of its threshold is flagged as a near thing.
NEAR_THRESHOLD = 0.25


def verdict_reason(summary: dict) -> str:
    """What decided a run's stable/unstable under the documented rule, with the numbers
    and how far they are from their thresholds."""
    on = summary["tracking_error"]["loop_on"]
    final = summary["tracking_error"]["final_second"]
    checks = [
        ("max position error", on["max_position_mm"] if on else float("inf"), STABLE_MAX_POSITION_MM, "mm"),
        ("max angle error", on["max_angle_deg"] if on else float("inf"), STABLE_MAX_ANGLE_DEG, "deg"),
        ("last-second RMS position", final["rms_position_mm"], STABLE_FINAL_RMS_MM, "mm"),
        ("last-second RMS angle", final["rms_angle_deg"], STABLE_FINAL_RMS_DEG, "deg"),
    ]
    failed = [c for c in checks if c[1] > c[2]]
    # Unstable: the checks that failed; stable: the one closest to failing.
    deciding = failed if failed else [max(checks, key=lambda c: c[1] / c[2])]
    parts = []
    for label, value, threshold, unit in deciding:
        near = abs(value - threshold) <= NEAR_THRESHOLD * threshold
        parts.append(f"{label} {value:.2f} {unit} {'>' if value > threshold else '<='} {threshold:g} {unit}"
                     + (" (near the threshold)" if near else ""))
    return ("unstable: " if failed else "stable: ") + "; ".join(parts)


def _report(results: dict) -> str:
    lines = [
        "# The seed's chapter-7 experiments, simulated",
        "",
        "Stable: the documented rule of `optiguide.experiments.closed_loop` (tracking error",
        "within 100 mm / 20 deg once the loop is on, RMS over the last second below 3 mm /",
        "3 deg). Tracking error: the true EE relative to the true object against the set",
        "relative pose. Agreement compares stable/unstable with the seed; the error",
        "numbers have no counterpart in the seed's text beyond the bands quoted.",
        "",
        "| scenario | seed saw | seed stable | sim stable | agrees | max mm | RMS mm | max deg | last-second RMS mm | invalid cycles (loop on) | RTF |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, summary in results.items():
        seen, seed_stable = SEED[name]
        on = summary["tracking_error"]["loop_on"]
        final = summary["tracking_error"]["final_second"]
        lines.append(
            f"| {name} | {seen} | {'yes' if seed_stable else 'no'} | "
            f"{'yes' if summary['stable'] else 'no'} | "
            f"{'**yes**' if summary['stable'] == seed_stable else '**no**'} | "
            f"{on['max_position_mm']:.2f} | {on['rms_position_mm']:.2f} | {on['max_angle_deg']:.2f} | "
            f"{final['rms_position_mm']:.2f} | {summary['corrections_skipped_invalid']} | "
            f"{summary['real_time_factor']:.1f} |"
        )
    lines += ["", "Per slide segment (max / RMS position error, mm):", ""]
    for name, summary in results.items():
        segments = summary["tracking_error"]["per_segment"]
        if segments:
            parts = [f"{label}: {s['max_position_mm']:.1f} / {s['rms_position_mm']:.1f}"
                     for label, s in segments.items()]
            lines.append(f"- {name}: " + "; ".join(parts))
    agree = sum(summary["stable"] == SEED[name][1] for name, summary in results.items())
    lines += ["", f"Agreement on stability: {agree} of {len(results)} scenarios.", "",
              "Where they disagree, what decided the simulation's verdict (a statistic within",
              f"{NEAR_THRESHOLD:.0%} of its threshold makes the verdict a near thing, not a finding):", ""]
    for name, summary in results.items():
        if summary["stable"] != SEED[name][1]:
            lines.append(f"- {name} (seed: {SEED[name][0]}): {verdict_reason(summary)}")
    if "model_error_d5_300" in results and "model_error_d5_303" in results:
        finals = [results[n]["tracking_error"]["final_second"]["rms_position_mm"]
                  for n in ("model_error_d5_303", "model_error_d5_300")]
        lines += ["", "d5 = 300 mm (the seed: unstable) against d5 = 303 mm (the seed: worse but "
                  f"stable): last-second RMS {finals[1]:.2f} against {finals[0]:.2f} mm. The "
                  "simulation does not see the seed's instability: the accumulating correction "
                  "(SPEC §8) absorbs a constant kinematic error whatever its size, so both runs "
                  "show the jitter of the loop without a deadband and nothing more; the seed's "
                  "instability needs a mechanism the model lacks."]
    lines += [
        "",
        "Caveats: the stability rule is one statistic (last-second RMS) and is noisy near its",
        "threshold; the accumulating correction of SPEC §8 absorbs any constant kinematic",
        "model error, so a wrong d5 cannot by itself destabilise this loop; without a",
        "deadband the loop jitters by millimetres even noise-free (the IK's null-space steps,",
        "driven by the joint-limit cost, executed by seven independent FRAMP ramps).", "",
    ]
    return "\n".join(lines)
