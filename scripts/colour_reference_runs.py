#!/usr/bin/env python
"""Runs a scenario closed-loop (noise-free twin off) once per camera mode and writes
summary.json and signals.npz per mode under --out: the numbers a speed change must leave
unchanged (``--compare DIR`` checks another such directory: the signals bit for bit, the
summary's tracking errors and counts exactly)."""

import optiguide  # noqa: F401  (first: one BLAS thread)
import argparse
import json
import sys
from pathlib import Path

import numpy as np

from optiguide.experiments.closed_loop import run_closed_loop
from optiguide.scenario import load_scenario

REPOSITORY = Path(__file__).resolve().parents[1]
# Summary entries that depend on the machine's speed, not on the simulation.
WALL_CLOCK = {"wall_time_s", "real_time_factor", "noise_free_twin_wall_time_s", "files"}


def _strip(summary):
    return {k: v for k, v in summary.items() if k not in WALL_CLOCK}


def compare(a: Path, b: Path) -> bool:
    same = True
    for mode in sorted(p.name for p in a.iterdir() if p.is_dir()):
        sa = _strip(json.loads((a / mode / "summary.json").read_text()))
        sb = _strip(json.loads((b / mode / "summary.json").read_text()))
        if sa != sb:
            same = False
            print(f"{mode}: summaries differ in {sorted(k for k in sa.keys() | sb.keys() if sa.get(k) != sb.get(k))}")
        else:
            print(f"{mode}: summary identical (all {len(sa)} entries but wall-clock ones)")
        na, nb = np.load(a / mode / "signals.npz"), np.load(b / mode / "signals.npz")
        if set(na.files) != set(nb.files):
            same = False
            print(f"{mode}: signal names differ")
            continue
        for name in na.files:
            x, y = na[name], nb[name]
            equal = x.shape == y.shape and (x.tobytes() == y.tobytes())
            if not equal:
                same = False
                print(f"{mode}: signal {name} differs")
        print(f"{mode}: {len(na.files)} signals compared byte for byte")
    return same


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scenario", default=str(REPOSITORY / "diagrams" / "fast_long.yaml"))
    parser.add_argument("--out", required=True)
    parser.add_argument("--modes", nargs="+", default=["colour", "time"])
    parser.add_argument("--duration", type=float, default=None)
    parser.add_argument("--compare", default=None, help="a directory written before, to compare with")
    arguments = parser.parse_args()
    out = Path(arguments.out)
    for mode in arguments.modes:
        scenario = load_scenario(arguments.scenario, [f"camera.multiplexing={mode}"])
        summary = run_closed_loop(scenario, out / mode, progress=False, end_time=arguments.duration, twin=False)
        print(f"{mode}: simulated {summary['simulated_time_s']:.2f} s, real-time factor "
              f"{summary['real_time_factor']:.2f}, loop-on max error "
              f"{summary['tracking_error']['loop_on']['max_position_mm']:.4f} mm")
    if arguments.compare:
        return 0 if compare(Path(arguments.compare), out) else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
