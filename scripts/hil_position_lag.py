#!/usr/bin/env python
"""How late the CAN robot block's ``robot.position_measured`` is, in a real-time
hardware-in-the-loop run (the driver in its own process, the module emulator on
python-can's ``virtual`` bus), for each ``robot.can.position_alignment``.

The truth is the bus itself: every FRAMP_EXT reply carries the module's position when
the request reached it, and the frame log (CSV: absolute stamps on the run's clock)
holds the request's send time. Interpolated per module between replies, that is q(t);
the run's 10 ms log of ``robot.position_measured`` is compared with it at the log's
times, and the lag is (q(t) - measured(t)) / v(t) where the module moves (|v| > 0.02
rad/s). The module reads its position ~0.1 ms after the send time (the request's time
on the bus), which this truth does not see either.

Writes JSON (default results/hil_position_lag.json) and prints a summary. One run per
alignment, of Exp. 1's first seconds (TG1's approach and the loop's start).
"""

import optiguide  # noqa: F401  (first: one BLAS thread, see optiguide/__init__.py)
import argparse
import dataclasses
import tempfile
from pathlib import Path

import can
import numpy as np

from optiguide.benchmarking import machine_info, write_json
from optiguide.powercube.config import POSITION_ALIGNMENTS
from optiguide.powercube.protocol import Frame, MalformedFrame, MotionReply, SetMotion, decode

REPOSITORY = Path(__file__).resolve().parents[1]
MOVING = 0.02  # [rad/s]: where a module moves fast enough for its lag to be read


def reply_truth(frame_log: Path, module_ids) -> list[np.ndarray]:
    """Per module, (send time of a FRAMP_EXT request [s], the position its reply
    carried [rad]) rows, from a CSV frame log."""
    sent: dict[int, float] = {}
    rows: list[list] = [[] for _ in module_ids]
    for message in can.LogReader(str(frame_log)):
        try:
            module_id, content = decode(Frame(message.arbitration_id, bytes(message.data)))
        except MalformedFrame:
            continue
        if module_id not in module_ids:
            continue
        k = module_ids.index(module_id)
        if isinstance(content, SetMotion):
            sent[k] = message.timestamp
        elif isinstance(content, MotionReply) and k in sent:
            rows[k].append((sent.pop(k), content.position))
    return [np.array(r, dtype=float).reshape(-1, 2) for r in rows]


def lags(time, measured, truth) -> list[np.ndarray]:
    """Per module, the lag [s] of ``measured`` (log times x modules) behind the truth
    where the module moves."""
    result = []
    for k, rows in enumerate(truth):
        if len(rows) < 3:
            result.append(np.array([]))
            continue
        q = np.interp(time, rows[:, 0], rows[:, 1])
        v = np.gradient(q, time)
        inside = (time > rows[0, 0] + 0.1) & (time < rows[-1, 0] - 0.1) & (np.abs(v) > MOVING)
        result.append((q - measured[:, k])[inside] / v[inside])
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default=str(REPOSITORY / "diagrams" / "experiment1.yaml"))
    parser.add_argument("--duration", type=float, default=8.0, help="simulated (= real) seconds per run")
    parser.add_argument("--out", default="results/hil_position_lag.json")
    arguments = parser.parse_args()
    if not arguments.duration > 0:
        raise SystemExit("hil_position_lag: --duration must be > 0")
    from optiguide.experiments.hil_run import _with_can_block, run_hil
    from optiguide.scenario import load_scenario

    base = _with_can_block(load_scenario(arguments.scenario))
    module_ids = list(base.robot.can.module_ids)
    result = {"what": "lag of robot.position_measured behind the modules' replies, real-time HIL on the "
                      "emulator", "scenario": base.name, "duration_s": arguments.duration, "alignments": {}}
    for alignment in POSITION_ALIGNMENTS:
        can_config = dataclasses.replace(base.robot.can, position_alignment=alignment)
        scenario = dataclasses.replace(base, robot=dataclasses.replace(base.robot, can=can_config))
        with tempfile.TemporaryDirectory() as directory:
            directory = Path(directory)
            report = run_hil(scenario, directory, realtime=True, progress=False, end_time=arguments.duration,
                             log_frames=directory / "frames.csv")
            if report["outcome"] != "completed":
                raise SystemExit(f"hil_position_lag: the {alignment} run ended {report['outcome']}: "
                                 f"{report.get('message')}")
            signals = np.load(directory / "signals.npz")
            per_module = lags(signals["time"], signals["joints"], reply_truth(directory / "frames.csv", module_ids))
        every = np.concatenate(per_module)
        entry = {
            "mean_lag_ms_per_module": [round(float(l.mean()) * 1e3, 3) if l.size else None for l in per_module],
            "samples_per_module": [int(l.size) for l in per_module],
            "lag_ms_p5_p50_p95": [round(float(x) * 1e3, 3) for x in np.percentile(every, [5, 50, 95])],
            "tick_lateness_max_ms": round(report["timing"]["tick_lateness_ms"]["max"], 3),
        }
        result["alignments"][alignment] = entry
        print(f"{alignment}: lag per module (mean, ms) {entry['mean_lag_ms_per_module']}, "
              f"p5 / p50 / p95 {entry['lag_ms_p5_p50_p95']} ms over {every.size} samples", flush=True)
    result["machine"] = machine_info()
    print(f"wrote {write_json(arguments.out, result)}")


if __name__ == "__main__":
    main()
