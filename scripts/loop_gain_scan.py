"""The stability verdict over a grid of gains, for the k_crit comparison's runs (object
at rest, noise off, deadband 0), at several robot speeds and start offsets.

Where the loop is linear the stable gains form one interval below k_crit and a bisection
finds its end (scripts/loop_stability.py). Where the ramps' limits make it nonlinear the
verdict can alternate along k (a transient that settles at one gain falls into a limit
cycle at the next); this scan shows where, so a bisected k_crit is not read beyond what
it is.

    .venv/bin/python scripts/loop_gain_scan.py [--gain 0.70:1.10:17]
        [--velocity-percent 25 50 100] [--offset-scales 1 0.1] [--timing seed]
        [--workers 2] [--out results/loop_gain_scan.json]
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import multiprocessing
from pathlib import Path

import optiguide  # noqa: F401  (thread settings before numpy)


def _judge(name: str, timing: str, percent: float, scale: float, gain: float, duration: float) -> dict:
    import dataclasses

    from optiguide.analysis.gain_search import judge_gain
    from optiguide.scenario import load_scenario

    scenario = load_scenario(name, [f"robot.velocity_percent={percent}", f"robot.acceleration_percent={percent}"])
    scenario = dataclasses.replace(scenario, visual=dataclasses.replace(scenario.visual, timing=timing))
    result = judge_gain(scenario, gain, duration, offset_scale=scale)
    return {"velocity_percent": percent, "offset_scale": scale, **result}


def summarise(runs: list[dict]) -> dict:
    """Per (speed, offset): the gains in order with their verdicts, the highest gain
    below which every gain is stable, the lowest unstable one, and whether the verdict
    alternates (a stable gain above an unstable one)."""
    groups: dict = {}
    for run in runs:
        groups.setdefault((run["velocity_percent"], run["offset_scale"]), []).append(run)
    summary = []
    for (percent, scale), items in sorted(groups.items()):
        items.sort(key=lambda item: item["gain"])
        unstable = [item["gain"] for item in items if not item["stable"]]
        first_unstable = unstable[0] if unstable else None
        stable_above = [item["gain"] for item in items
                        if item["stable"] and first_unstable is not None and item["gain"] > first_unstable]
        summary.append({"velocity_percent": percent, "offset_scale": scale, "first_unstable_gain": first_unstable,
                        "last_stable_gain_before": max((item["gain"] for item in items if item["stable"] and (
                            first_unstable is None or item["gain"] < first_unstable)), default=None),
                        "stable_gains_above_first_unstable": stable_above,
                        "pattern": "".join("s" if item["stable"] else "U" for item in items),
                        "gains": [item["gain"] for item in items]})
    return summary


def main() -> int:
    from optiguide.experiments.sweep_grid import parse_range

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="stationary_no_deadband")
    parser.add_argument("--gain", default="0.70:1.10:17", help="START:STOP:COUNT")
    parser.add_argument("--velocity-percent", type=float, nargs="+", default=[25.0, 50.0, 100.0])
    parser.add_argument("--offset-scales", type=float, nargs="+", default=[1.0, 0.1])
    parser.add_argument("--timing", default="seed")
    parser.add_argument("--duration", type=float, default=16.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="results/loop_gain_scan.json")
    arguments = parser.parse_args()
    gains = parse_range(arguments.gain, "gain")
    jobs = [(arguments.scenario, arguments.timing, percent, scale, gain, arguments.duration)
            for percent in arguments.velocity_percent for scale in arguments.offset_scales for gain in gains]
    runs = []
    with concurrent.futures.ProcessPoolExecutor(arguments.workers, mp_context=multiprocessing.get_context("spawn")) \
            as executor:
        futures = [executor.submit(_judge, *job) for job in jobs]
        for done, future in enumerate(concurrent.futures.as_completed(futures), 1):
            run = future.result()
            runs.append(run)
            print(f"[{done}/{len(jobs)}] Vel/Acc {run['velocity_percent']:g} %, offset x{run['offset_scale']:g}, "
                  f"k = {run['gain']:.3f}: {run['reason'][:110]}", flush=True)
    summary = summarise(runs)
    for item in summary:
        print(f"Vel/Acc {item['velocity_percent']:5.1f} %, offset x{item['offset_scale']:g}: "
              f"{item['pattern']} over k = {item['gains'][0]:.3f}..{item['gains'][-1]:.3f}; first unstable "
              f"{item['first_unstable_gain']}, stable above it: {item['stable_gains_above_first_unstable']}")
    out = Path(arguments.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"arguments": vars(arguments), "summary": summary, "runs": runs}, indent=2,
                              default=str) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
