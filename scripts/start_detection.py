#!/usr/bin/env python
"""What the camera tells a follower, and when (issue 14, docs/tracking.md "What the
camera tells a follower, and when"): how long after the slide starts a detector that
knows everything but the start time (the move's direction and acceleration, the object's
position at rest; optiguide/analysis/start_detection.py) can know of it, from each
camera's own noise: the 100 ms camera's diode slots and the colour camera's samples. For
each camera, a false-alarm interval at rest and each slide acceleration of the tracking
scenarios (0.5 and 0.8 m/s^2), the distribution of that delay over starts at random
instants within a camera cycle.

With ``--bounds results/tracking_bound.json`` (written by scripts/tracking_bound.py) it
also prints, for every move there and the issue's bound for each camera (10 mm, Exp. 1
5 mm, for the 100 ms camera; 3 mm for the colour camera), the share of starts on
which this detector, plus the IK's period before the modules can move, leaves the
modules within the bound's latest start (for the scenario's resolution of the redundancy
and for the elbow alone, every resolution).

    .venv/bin/python scripts/start_detection.py [--bounds results/tracking_bound.json]
        [--starts 400] [--intervals 10 60 600] [--out results/start_detection.json]

Writes the JSON and a figure beside it (``.png``). About 2 min on one core with the
defaults (most of it the colour camera's noise at rest for the 600 s interval).
"""

from __future__ import annotations

import optiguide  # noqa: F401  (thread settings before numpy)
import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from optiguide.benchmarking import machine_info

ACCELERATIONS = (0.5, 0.8)  # the slides of fast_long / Exp. 1 and of fast_short [m/s^2]
# The colour camera's detector looks back less far: it decides within tens of ms.
SEARCH_WINDOW = {"time": 0.3, "colour": 0.15}


def camera(mode: str):
    """(config, X_OE, the slide's direction in O, schedule) of the ``mode`` camera on the
    tracking scenarios' cell (the EE at its set pose: the same in O at every slide position)."""
    from optiguide.analysis.start_detection import colour_schedule, slot_schedule
    from optiguide.cell import scenario_cell
    from optiguide.control_diagram import make_camera_config
    from optiguide.scenario import load_scenario

    scenario = load_scenario("fast_long", [f"camera.multiplexing={mode}"])
    cell = scenario_cell(scenario)
    config = make_camera_config(scenario, cell)
    direction_O = cell.X_BO(0.0)[:3, :3].T @ np.asarray(scenario.slide.direction, dtype=float)
    schedule = slot_schedule(config.multiplexing) if mode == "time" else colour_schedule(config.multiplexing)
    return config, cell.X_OE_desired, direction_O, schedule


def rest_noise(mode: str, config, X_OE, direction_O, cycles: int, seed: int):
    """(sigma per noise channel, noise (cycles, M)) at rest; a diode's point in O moves
    against the slide's direction, so the noise is taken along -direction_O."""
    from optiguide.analysis.start_detection import colour_noise, combine_diodes, slot_noise

    if mode == "time":
        noise = slot_noise(config, X_OE, -direction_O, cycles, seed=seed)
        return noise.std(axis=0), noise
    _, noise = combine_diodes(colour_noise(config, X_OE, -direction_O, cycles, seed=seed))
    return np.array([noise.std()]), noise


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bounds", help="results/tracking_bound.json of scripts/tracking_bound.py")
    parser.add_argument("--starts", type=int, default=400, help="starts per camera, interval and acceleration")
    parser.add_argument("--intervals", type=float, nargs="+", default=[10.0, 60.0, 600.0],
                        help="the mean interval between false alarms at rest [s]")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", default="results/start_detection.json")
    arguments = parser.parse_args()
    if arguments.starts < 10:
        parser.error("--starts must be at least 10")
    if any(not (i > 0.0 and math.isfinite(i)) for i in arguments.intervals):
        parser.error("--intervals must be positive")
    bounds = json.loads(Path(arguments.bounds).read_text()) if arguments.bounds else None

    from optiguide.analysis.start_detection import detection_delays, likelihood_ratio, threshold_for
    from optiguide.powercube.limits import CONTROL_PERIOD

    started = time.perf_counter()
    cameras = []
    for mode in ("time", "colour"):
        window = SEARCH_WINDOW[mode]
        config, X_OE, direction_O, schedule = camera(mode)
        per_cycle = len(schedule.result_times)
        rate = per_cycle / schedule.cycle_duration
        # Enough rest to see the rarest alarm 5 times over, then stretches for the starts.
        rest_cycles = int(math.ceil(5.0 * max(arguments.intervals) * rate / per_cycle)) + 1
        sigma, noise = rest_noise(mode, config, X_OE, direction_O, rest_cycles + 2000, arguments.seed)
        print(f"[{time.perf_counter() - started:.0f} s] {mode} camera: {rate:g} measurements/s, noise along the "
              f"slide {', '.join(f'{s * 1e3:.3f}' for s in sigma)} mm; statistic at rest over "
              f"{rest_cycles * per_cycle} measurements", flush=True)
        statistics = {a: likelihood_ratio(noise[:rest_cycles].ravel(), schedule, sigma, a, window)
                      for a in ACCELERATIONS}
        entry = {"camera": mode, "measurements_per_s": rate, "noise_mm": (sigma * 1e3).tolist(),
                 "search_window_s": window, "rows": []}
        for interval in arguments.intervals:
            for a in ACCELERATIONS:
                h = threshold_for(interval, statistics[a], rate)
                D = detection_delays(noise[rest_cycles:], schedule, sigma, a, h, arguments.starts,
                                     seed=arguments.seed, search_window=window)
                row = {"false_alarm_interval_s": interval, "acceleration_m_s2": a, "threshold": h,
                       "delays_ms": np.round(D * 1e3, 2).tolist(),
                       "median_ms": float(np.nanmedian(D) * 1e3), "p10_ms": float(np.nanpercentile(D, 10) * 1e3),
                       "p90_ms": float(np.nanpercentile(D, 90) * 1e3), "undetected": int(np.isnan(D).sum())}
                entry["rows"].append(row)
                print(f"[{time.perf_counter() - started:.0f} s] {mode}, a false alarm every {interval:g} s, "
                      f"a = {a:g} m/s^2: h = {h:.2f}, delay median {row['median_ms']:.1f} ms "
                      f"(10-90 % {row['p10_ms']:.1f}-{row['p90_ms']:.1f}), undetected {row['undetected']}",
                      flush=True)
        cameras.append(entry)

    comparison = []
    if bounds is not None:
        print("\n| move | bound | latest start, arm / elbow [ms] | camera | false alarm every | "
              "share of starts in time (arm / elbow) |\n|---|---|---|---|---|---|")
        for scenario in bounds["scenarios"]:
            for move in scenario["moves"]:
                for entry in cameras:
                    # Each camera against the issue's own bound for it: 100 ms camera, colour.
                    bound = f"{scenario['issue_bounds_mm'][0 if entry['camera'] == 'time' else 1]:g} mm"
                    latest = move["latest_start_ms"][bound]
                    for row in entry["rows"]:
                        if row["acceleration_m_s2"] != move["acceleration_m_s2"]:
                            continue
                        moving = np.array(row["delays_ms"]) + CONTROL_PERIOD * 1e3
                        share = {which: float(np.mean(moving <= latest[which])) for which in ("arm", "elbow")}
                        comparison.append({"scenario": scenario["scenario"], "move": move["move"],
                                           "bound": bound, "latest_start_ms": latest, "camera": entry["camera"],
                                           "false_alarm_interval_s": row["false_alarm_interval_s"],
                                           "share_in_time": share})
                        print(f"| {scenario['scenario']} {move['move']} | {bound} | {latest['arm']} / "
                              f"{latest['elbow']} | {entry['camera']} | {row['false_alarm_interval_s']:g} s | "
                              f"{share['arm']:.0%} / {share['elbow']:.0%} |")
    out = Path(arguments.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": machine_info(), "wall_time_s": round(time.perf_counter() - started, 1),
                               "ik_period_ms": CONTROL_PERIOD * 1e3, "cameras": cameras,
                               "comparison": comparison}, indent=1) + "\n")
    _figure(cameras, bounds, CONTROL_PERIOD, out.with_suffix(".png"))
    print(f"wrote {out} and {out.with_suffix('.png')}")
    return 0


def _figure(cameras, bounds, ik_period: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, len(ACCELERATIONS), figsize=(11, 4.2), sharey=True)
    for axis, a in zip(np.atleast_1d(axes), ACCELERATIONS):
        for c, entry in enumerate(cameras):
            for r, row in enumerate(row for row in entry["rows"] if row["acceleration_m_s2"] == a):
                moving = np.sort(np.array(row["delays_ms"]) + ik_period * 1e3)
                axis.step(moving, np.arange(1, len(moving) + 1) / len(moving), where="post", color=f"C{c}",
                          alpha=0.4 + 0.6 * r / max(1, len(entry["rows"]) // len(ACCELERATIONS) - 1),
                          label=f"{entry['camera']}, false alarm every {row['false_alarm_interval_s']:g} s")
        if bounds is not None:
            placed = 0
            for scenario in bounds["scenarios"]:
                for move in scenario["moves"]:
                    if move["acceleration_m_s2"] != a:
                        continue
                    for c, mm in enumerate(scenario["issue_bounds_mm"]):  # the 100 ms camera's, colour's
                        latest = move["latest_start_ms"][f"{mm:g} mm"]["arm"]
                        if latest > 200.0:
                            continue
                        axis.axvline(latest, color=f"C{c}", lw=0.8, ls="--")
                        axis.text(latest, 0.05 + 0.12 * (placed % 7), f" {scenario['scenario'].split(',')[0]} "
                                  f"{move['move']} {mm:g} mm", fontsize=6, color=f"C{c}")
                        placed += 1
        axis.set_xlim(0, 200)
        axis.set_xlabel("detection + one IK period after the start [ms]")
        axis.set_title(f"slide at {a:g} m/s^2; dashed: a bound's latest start (arm), in its camera's colour",
                       fontsize=9)
        axis.grid(True, alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("share of starts")
    np.atleast_1d(axes)[1].legend(*np.atleast_1d(axes)[0].get_legend_handles_labels(), fontsize=6, loc="center right")
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


if __name__ == "__main__":
    raise SystemExit(main())
