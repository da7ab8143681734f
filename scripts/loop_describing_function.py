"""The seed timing's loop by harmonic balance with the robot chain's describing function
(docs/loop_stability.md §4.2), beside the step model's k_crit at the same amplitudes.

For each Vel/Acc and amplitude A (per translation axis; angles 0.5 deg per mm): the
chain is driven one component at a time with a sinusoidal correction target of
amplitude A at periods of 2-10 camera cycles, the describing function B(e^{j omega}; A)
read from the seed timing's measurement, and the smallest gain of the harmonic balance
reported with its period; the step model's k_crit (|z| = 1, identified at step size A)
beside it. Also, at period 6, how far the response to all six components driven at once
(in phase, in the start offset's proportions) is from the sum of the single-axis
responses: the single-axis describing function, like the step model, superposes the
axes. The boundaries of §4.1's
rule (the smallest k over the amplitudes from the verdict's floor to a start's per-axis
size) for the two starts of §4.

    .venv/bin/python scripts/loop_describing_function.py [--velocity-percent 25 50 100]
        [--amplitudes-mm 0.0283 0.1 0.1155 0.3 0.6 1 1.155 1.5 2] [--workers 2] [--set KEY=VALUE]
        [--out results/loop_describing_function]

About 55-90 s per speed and amplitude on one core (27 of them by default: 15 min on two).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import math
import multiprocessing
import time
from pathlib import Path

import optiguide  # noqa: F401  (thread settings before numpy)

PERIODS = (2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0, 5.5, 6.0, 7.0, 8.0, 10.0)
# The starts of docs/loop_stability.md §4, per axis [mm]: 0.2 mm and 2 mm along (1, 1, 1)/sqrt(3).
STARTS_MM = {"0.2 mm / 0.1 deg": 0.2 / math.sqrt(3.0), "2 mm / 1 deg": 2.0 / math.sqrt(3.0)}


def _one(scenario_name: str, overrides: tuple, percent: float, amplitude_mm: float) -> dict:
    import numpy as np

    from optiguide.analysis.describing_function import harmonic_balance, interpolate_response, sine_describing_function
    from optiguide.analysis.gain_search import comparison_scenario, identification_steps, model_critical_gain
    from optiguide.analysis.loop_model import estimate_update_jacobian, measurement_sensitivities, robot_chain
    from optiguide.cell import scenario_cell
    from optiguide.control_diagram import make_camera_config
    from optiguide.kinematics import pose_vector
    from optiguide.scenario import load_scenario

    started = time.perf_counter()
    base = load_scenario(scenario_name, [*overrides, f"robot.velocity_percent={percent}",
                                         f"robot.acceleration_percent={percent}"])
    scenario = comparison_scenario(base, 1.0)
    cell = scenario_cell(scenario)
    X_BO = cell.X_BO(scenario.slide.position_c)
    G = measurement_sensitivities(make_camera_config(scenario, cell), X_BO, cell.X_OE_desired)
    L = estimate_update_jacobian(pose_vector(X_BO), cell.X_OE_desired, scenario.visual.estimate_update)
    chain = robot_chain(scenario)
    amplitudes = identification_steps(amplitude_mm * 1e-3)
    B, baseline = sine_describing_function(chain, G, amplitudes, PERIODS)
    omegas = 2.0 * math.pi / np.array(PERIODS)
    fine = np.linspace(omegas.min(), omegas.max(), 600)
    solutions = harmonic_balance(fine, interpolate_response(omegas, B, fine), L)
    k, period = solutions[0] if solutions else (math.inf, math.nan)
    at_6 = PERIODS.index(6.0)
    B_co, _ = sine_describing_function(chain, G, amplitudes, [6.0], baseline=baseline, co_excited=True)
    # Superposed, the single-axis drives predict component j's share B_jk u_k summed
    # over k: with the drives in phase, u_k / u_j = amplitudes_k / amplitudes_j.
    superposed = (B[at_6] @ amplitudes) / amplitudes
    co_excitation_change = float(np.linalg.norm(np.diag(B_co[0]) - superposed) / np.linalg.norm(superposed))
    step = model_critical_gain(base, amplitudes=(amplitude_mm * 1e-3,))["per_amplitude"][0]
    return {"velocity_percent": percent, "amplitude_mm": amplitude_mm, "balance_gain": k,
            "balance_period_cycles": period, "next_solutions": [list(s) for s in solutions[1:4]],
            "step_model_critical_gain": step["critical_gain"], "step_model_period_cycles": step["period_cycles"],
            "co_excitation_change_at_period_6": co_excitation_change,
            "seconds": time.perf_counter() - started}


def main() -> int:
    from optiguide.analysis.gain_search import FLOOR_AMPLITUDE

    floor_mm = FLOOR_AMPLITUDE * 1e3
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="stationary_no_deadband")
    parser.add_argument("--velocity-percent", type=float, nargs="+", default=[25.0, 50.0, 100.0])
    parser.add_argument("--amplitudes-mm", type=float, nargs="+",
                        default=[floor_mm, 0.1, 0.2 / math.sqrt(3.0), 0.3, 0.6, 1.0, 2.0 / math.sqrt(3.0), 1.5, 2.0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a scenario override (repeatable), as for optiguide simulate")
    parser.add_argument("--out", default="results/loop_describing_function")
    arguments = parser.parse_args()
    if arguments.workers < 1:
        parser.error("--workers must be at least 1")
    if any(not (a >= floor_mm * (1.0 - 1e-9) and math.isfinite(a)) for a in arguments.amplitudes_mm):
        parser.error(f"--amplitudes-mm must be at least the verdict's floor, {floor_mm:.4g} mm")

    out = Path(arguments.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(arguments.scenario, tuple(arguments.set), p, a)
            for p in arguments.velocity_percent for a in sorted(arguments.amplitudes_mm)]
    print(f"{len(jobs)} drives (speed x amplitude), {arguments.workers} workers", flush=True)
    results = []
    started = time.perf_counter()
    with concurrent.futures.ProcessPoolExecutor(arguments.workers, mp_context=multiprocessing.get_context("spawn")) \
            as executor:
        for i, result in enumerate(executor.map(_one, *zip(*jobs)), 1):
            results.append(result)
            print(f"[{i}/{len(jobs)}, {time.perf_counter() - started:.0f} s] "
                  f"Vel/Acc {result['velocity_percent']:g} %, A {result['amplitude_mm']:.4g} mm: "
                  f"balance k {result['balance_gain']:.3f} (period {result['balance_period_cycles']:.2f}), "
                  f"step model {result['step_model_critical_gain']:.3f}; "
                  f"all six at once: {result['co_excitation_change_at_period_6']:.0%} off their sum",
                  flush=True)
    boundaries = []
    for percent in arguments.velocity_percent:
        rows = [r for r in results if r["velocity_percent"] == percent]
        for start, start_mm in STARTS_MM.items():
            within = [r for r in rows if floor_mm * (1 - 1e-6) <= r["amplitude_mm"] <= start_mm * (1 + 1e-6)]
            if not within:
                continue
            balance = min(within, key=lambda r: r["balance_gain"])
            step = min(within, key=lambda r: r["step_model_critical_gain"])
            boundaries.append({"velocity_percent": percent, "start": start,
                               "balance_boundary": balance["balance_gain"], "at_mm": balance["amplitude_mm"],
                               "step_model_boundary": step["step_model_critical_gain"],
                               "step_model_at_mm": step["amplitude_mm"]})
            print(f"Vel/Acc {percent:g} %, start {start}: balance boundary {balance['balance_gain']:.3f} "
                  f"(at {balance['amplitude_mm']:.3g} mm), step model {step['step_model_critical_gain']:.3f} "
                  f"(at {step['amplitude_mm']:.3g} mm)")
    (out / "describing_function.json").write_text(json.dumps(
        {"scenario": arguments.scenario, "overrides": arguments.set, "periods_cycles": PERIODS, "drives": results,
         "boundaries": boundaries}, indent=2) + "\n")
    _figure(results, arguments.velocity_percent, out / "describing_function.png")
    print(f"wrote {out / 'describing_function.json'} and describing_function.png")
    return 0


def _figure(results, speeds, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(8, 4.5))
    for index, percent in enumerate(speeds):
        rows = sorted((r for r in results if r["velocity_percent"] == percent), key=lambda r: r["amplitude_mm"])
        colour = f"C{index}"
        amplitude = [r["amplitude_mm"] for r in rows]
        axes.plot(amplitude, [min(r["balance_gain"], 4.0) for r in rows], "o-", color=colour,
                  label=f"{percent:g} %: harmonic balance (sinusoidal drive)")
        axes.plot(amplitude, [min(r["step_model_critical_gain"], 4.0) for r in rows], "s--", color=colour,
                  alpha=0.6, label=f"{percent:g} %: step model")
    for start_mm in STARTS_MM.values():
        axes.axvline(start_mm, color="0.6", lw=0.8)
    axes.set_xscale("log")
    axes.set_xlabel("amplitude per translation axis [mm] (angles 0.5 deg per mm); grey: the two starts")
    axes.set_ylabel("k at which the loop sustains it")
    axes.set_title("Seed timing: the loop's critical gain by amplitude, two robot models", fontsize=10)
    axes.grid(True, which="both", alpha=0.3)
    axes.legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


if __name__ == "__main__":
    raise SystemExit(main())
