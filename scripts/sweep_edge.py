"""The sweep map's edge (docs/loop_stability.md §8): noise-free runs of a scenario on a
(k, deadband) grid, each with the verdict the sweep's noise-free twin gets and what the
loop's error and Delta P_o look like in the program's last rest, where that verdict is
decided (rule 4 of §5).

    .venv/bin/python scripts/sweep_edge.py --gain 0.8:1.6:9 --deadband-position 0.5mm,1.0mm,1.5mm \
        --out results/sweep_edge.json

Per run: the verdict (reason, deciding rule); the object's last stop; the tracking error
at that stop (the lag the last rest starts from); in the rest stretch the verdict judges
(from REST_SETTLE_S after the stop), per component the amplitudes of the verdict's
windows (RMS of the linearly detrended per-cycle error, 1 s every 0.5 s) and the peak of
|Delta P_o| (what the deadband gates), and the fraction of rest cycles in which any
component of Delta P_o passed the deadband.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np


def _values(text: str, name: str) -> list[float]:
    from optiguide.experiments.sweep_grid import parse_range

    values = []
    for part in text.split(","):
        values.extend(parse_range(part, name))
    return values


def run_point(scenario, gain: float, deadband_position: float, deadband_angle: float | None) -> dict:
    from optiguide.analysis import verdict as rules
    from optiguide.analysis.envelope import window_amplitudes
    from optiguide.experiments.closed_loop import noise_free_twin, run_closed_loop_with_signals
    from optiguide.scenario import apply_override

    configured = apply_override(scenario, f"visual.gain={gain!r}")
    configured = apply_override(configured, f"visual.deadband_position={deadband_position!r}")
    if deadband_angle is not None:
        configured = apply_override(configured, f"visual.deadband_angle={deadband_angle!r}")
    configured = noise_free_twin(configured).validate()
    start = time.perf_counter()
    signals = {}

    summary, run_signals = run_closed_loop_with_signals(configured, progress=False)
    for name in ("time", "slide", "error", "cycle_time", "delta_pose"):
        signals[name] = run_signals[name]
    t, error = signals["time"], signals["error"]
    speed = np.abs(np.gradient(signals["slide"], t))
    moving = np.flatnonzero(speed > rules.SPEED_VARIATION_FLOOR_M_PER_S)
    stop = float(t[moving[-1]]) if len(moving) else float(t[0])
    at_stop = error[np.argmin(np.abs(t - stop))]
    cycle = 0.1  # the camera cycle T [s] (the verdict resamples the error at it)
    indices = [int(np.argmin(np.abs(t - s))) for s in np.arange(stop + rules.REST_SETTLE_S, t[-1] + 1e-9, cycle)]
    rest_error = error[indices]
    per_window = max(1, int(round(rules.ENVELOPE_WINDOW_S / cycle)))
    hop = max(1, int(round(rules.SUSTAINED_WINDOW_HOP_S / cycle)))
    windows = {name: window_amplitudes(rest_error[:, i], per_window, hop).round(4).tolist()
               for i, name in enumerate(rules.COMPONENT_NAMES)}
    # Delta P_o (SI, before the deadband) in the rest stretch, in mm / deg.
    used = np.isfinite(signals["delta_pose"]).all(axis=1) & (signals["cycle_time"] >= stop + rules.REST_SETTLE_S)
    delta = signals["delta_pose"][used]
    delta_report = np.concatenate([delta[:, :3] * 1e3, np.degrees(delta[:, 3:])], axis=1)
    thresholds = np.array([configured.visual.deadband_position * 1e3] * 3
                          + [math.degrees(configured.visual.deadband_angle)] * 3)
    passed = np.abs(delta_report) >= thresholds
    # The deadband's equivalent gain on the signal it actually saw at rest, per component:
    # the least-squares gain of the gate's output on its input, sum(g(x) x) / sum(x^2)
    # (for a sinusoid this is the describing function N(A)).
    gated = np.where(passed, delta_report, 0.0)
    power = np.sum(delta_report**2, axis=0)
    equivalent = np.where(power > 0.0, np.sum(gated * delta_report, axis=0) / np.where(power > 0.0, power, 1.0), 0.0)
    # The verdict's last window (the last second): what passes the deadband there.
    last_window = signals["cycle_time"][used] >= t[-1] - 1.0
    # The first rest second's tracking error (the stop's transient) and the last one's.
    first = (t >= stop) & (t < stop + 1.0)
    last = t >= t[-1] - 1.0
    stability = summary["stability"]
    return {
        "gain": gain, "deadband_position_mm": deadband_position * 1e3,
        "deadband_angle_deg": math.degrees(configured.visual.deadband_angle),
        "stable": bool(summary["stable"]), "decided_by": stability.get("decided_by"),
        "reason": stability.get("reason"), "pole_radius": stability.get("pole_radius"),
        "max_position_mm": summary["tracking_error"]["loop_on"]["max_position_mm"],
        "last_stop_s": stop, "end_s": float(t[-1]),
        "error_at_stop": dict(zip(rules.COMPONENT_NAMES, at_stop.round(3).tolist())),
        "error_at_stop_position_norm_mm": float(np.linalg.norm(at_stop[:3])),
        "first_rest_second_max_abs": dict(zip(rules.COMPONENT_NAMES, np.abs(error[first]).max(axis=0).round(3).tolist())),
        "last_second_max_abs": dict(zip(rules.COMPONENT_NAMES, np.abs(error[last]).max(axis=0).round(4).tolist())),
        "rest_window_amplitudes": windows,
        "rest_delta_pose_peak": dict(zip(rules.COMPONENT_NAMES,
                                         (np.abs(delta_report).max(axis=0) if len(delta) else np.zeros(6)).round(4).tolist())),
        "rest_cycles": int(len(delta)),
        "rest_cycles_passing_deadband": int(passed.any(axis=1).sum()),
        "rest_cycles_passing_per_component": dict(zip(rules.COMPONENT_NAMES, passed.sum(axis=0).tolist())),
        "last_second_delta_pose_peak": dict(zip(rules.COMPONENT_NAMES, (np.abs(delta_report[last_window]).max(axis=0)
                                                                      if last_window.any() else np.zeros(6)).round(4).tolist())),
        "last_second_cycles_passing_per_component": dict(zip(rules.COMPONENT_NAMES,
                                                             passed[last_window].sum(axis=0).tolist())),
        "rest_delta_pose_mm_deg": delta_report.round(4).tolist(),
        "rest_equivalent_gain": dict(zip(rules.COMPONENT_NAMES, equivalent.round(4).tolist())),
        "rest_delta_pose_rms": dict(zip(rules.COMPONENT_NAMES,
                                        (np.sqrt(np.mean(delta_report**2, axis=0)) if len(delta) else np.zeros(6)).round(4).tolist())),
        "wall_time_s": time.perf_counter() - start,
    }


def main(argv=None) -> int:
    from optiguide.scenario import load_scenario

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="diagrams/experiment1.yaml")
    parser.add_argument("--gain", required=True, help="START:STOP:N or values, comma-separated")
    parser.add_argument("--deadband-position", required=True, help="values with units, comma-separated")
    parser.add_argument("--deadband-angle", default=None, help="one value (default: the scenario's)")
    parser.add_argument("--set", action="append", default=[], help="scenario override, as optiguide's --set")
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    from optiguide.scenario import apply_override

    scenario = load_scenario(args.scenario)
    for override in args.set:
        scenario = apply_override(scenario, override)
    gains = _values(args.gain, "gain")
    positions = _values(args.deadband_position, "deadband-position")
    angle = _values(args.deadband_angle, "deadband-angle")[0] if args.deadband_angle else None
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    # The file resumes only the same scenario with the same overrides and code (found in
    # review: keyed by the grid point alone, a run with --set duration=39.34 reused the
    # plain runs and simulated nothing).
    from optiguide.resources import code_fingerprint

    import hashlib

    # The package's code and this script's own (found in review: a changed script resumed).
    script = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]
    fingerprint = {"scenario_fingerprint": scenario.fingerprint(), "code_fingerprint": f"{code_fingerprint()}+{script}"}
    earlier = json.loads(out.read_text()) if out.exists() else {}
    if earlier and {key: earlier.get(key) for key in fingerprint} != fingerprint:
        print(f"{out} holds runs of another scenario, other overrides or other code "
              f"({earlier.get('scenario')!r}, {earlier.get('overrides')!r}): use another --out", file=sys.stderr)
        return 2
    runs = earlier.get("runs", [])
    done = {(round(r["gain"], 9), round(r["deadband_position_mm"], 9), round(r["deadband_angle_deg"], 6)) for r in runs}
    for position in positions:
        for gain in gains:
            angle_deg = math.degrees(angle if angle is not None else scenario.visual.deadband_angle)
            if (round(gain, 9), round(position * 1e3, 9), round(angle_deg, 6)) in done:
                continue
            result = run_point(scenario, gain, position, angle)
            runs.append(result)
            windows = result["rest_window_amplitudes"]
            worst = max(windows, key=lambda name: windows[name][-1] if windows[name] else 0.0)
            print(f"k = {gain:.3f}, deadband {position * 1e3:.2f} mm: {'stable' if result['stable'] else 'UNSTABLE'}"
                  f" ({result['decided_by']}); lag at stop {result['error_at_stop_position_norm_mm']:.1f} mm;"
                  f" rest windows {worst}: {windows[worst]}; |dP_o| peak at rest {result['rest_delta_pose_peak']};"
                  f" passing cycles {result['rest_cycles_passing_deadband']}/{result['rest_cycles']}"
                  f" [{result['wall_time_s']:.0f} s]", flush=True)
            out.write_text(json.dumps({"scenario": args.scenario, "overrides": args.set, **fingerprint, "runs": runs},
                                      indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
