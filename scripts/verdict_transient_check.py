#!/usr/bin/env python
"""Where a dominant pole of the stability verdict comes from: one run of the tracking
benchmark (``scripts/benchmark_tracking.py``'s scenario for a path, controller and
speed; ``--twin``: its noise-free twin), its error component resampled per camera cycle
as the verdict does, and the ARX fits of every order (docs/loop_stability.md §5) on all
regression rows and without the rows within ``--after`` cycles of a change of the
object's velocity (the slide's accelerations and stops). A root that is there only with
those rows is read from the transients at the stops, not from a mode of the loop.

    .venv/bin/python scripts/verdict_transient_check.py --path fast_short --controller feedforward_colour \\
        --speed 0.1
"""

import optiguide  # noqa: F401  (first: one BLAS thread, see optiguide/__init__.py)
import argparse
import importlib.util
from pathlib import Path

import numpy as np

REPOSITORY = Path(__file__).resolve().parents[1]
COMPONENTS = ("x", "y", "z", "alpha", "beta", "gamma")


def _benchmark():
    spec = importlib.util.spec_from_file_location("benchmark_tracking", REPOSITORY / "scripts" / "benchmark_tracking.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    benchmark = _benchmark()
    parser.add_argument("--path", choices=benchmark.PATHS, required=True)
    parser.add_argument("--controller", choices=benchmark.CONTROLLERS, required=True)
    parser.add_argument("--speed", type=float, required=True, help="slide speed [m/s]")
    parser.add_argument("--twin", action="store_true", help="the run's noise-free twin")
    parser.add_argument("--component", choices=COMPONENTS, default=None,
                        help="default: the one the verdict reports")
    parser.add_argument("--after", type=int, default=5, help="cycles left out after each change of velocity")
    arguments = parser.parse_args()
    if not arguments.speed > 0 or arguments.after < 0:
        raise SystemExit("verdict_transient_check: --speed must be > 0 and --after >= 0")
    from optiguide.analysis import verdict
    from optiguide.camera.multiplexing import scenario_multiplexing
    from optiguide.analysis.arx_pole import (ARX_AR_ORDER, ARX_INPUT_ORDER, SPEED_VARIATION_FLOOR_M_PER_S,
                                             arx_candidate, dominant_root)
    from optiguide.experiments.closed_loop import noise_free_twin, run_closed_loop_with_signals

    scenario = benchmark._scenario(arguments.path, arguments.controller, arguments.speed)
    if arguments.twin:
        scenario = noise_free_twin(scenario)
    summary, signals = run_closed_loop_with_signals(scenario, progress=False, twin=False)
    stability = summary["stability"]
    print(f"the run's own verdict: {stability['reason']}")
    component = arguments.component or stability.get("component") or "x"
    time, error = signals["time"], signals["error"]
    velocity = np.gradient(signals["slide"], time)
    cycle = scenario_multiplexing(scenario).cycle_duration  # what the verdict resamples at
    indices = verdict._per_cycle_indices(time, summary["visual_loop_on_at_s"] + verdict.SETTLING_SKIP_S, cycle)
    sequence, speed = error[indices, COMPONENTS.index(component)], velocity[indices]
    lags = max(ARX_AR_ORDER, ARX_INPUT_ORDER)
    rows = len(sequence) - lags
    changed = np.flatnonzero(np.abs(np.diff(speed, prepend=speed[0])) > SPEED_VARIATION_FLOOR_M_PER_S)
    near = np.zeros(len(sequence), dtype=bool)
    for k in changed:
        near[k:k + arguments.after + 1] = True
    used = ~np.array([near[r:r + lags + 1].any() for r in range(rows)])
    print(f"{component}: {len(sequence)} cycles of {cycle:g} s, {rows} regression rows, "
          f"{int(used.sum())} of them more than {arguments.after} cycles after a change of velocity")

    def describe(candidate):
        if candidate is None:
            return "collinear (no fit)"
        radius, period = dominant_root(candidate[0])
        return f"|z| = {radius:.3f}, period {'real' if not np.isfinite(period) else f'{period:.1f} cycles'}"

    for ar_order in range(1, ARX_AR_ORDER + 1):
        for input_order in (ARX_INPUT_ORDER, 1, 0):
            print(f"  AR {ar_order}, input lags {input_order}: all rows {describe(arx_candidate(sequence, speed, lags, ar_order, input_order))}; "
                  f"without the transients {describe(arx_candidate(sequence, speed, lags, ar_order, input_order, used))}")


if __name__ == "__main__":
    main()
