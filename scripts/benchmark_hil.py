#!/usr/bin/env python
"""The real-time hardware-in-the-loop run measured: a 60 s Exp. 1 run on the virtual bus
(driver and module emulator in their own process, spinning between 1 ms ticks) with the
default settings (deadlines by hazard: a stale command or a missed reply HALTs, late
ticks are measured), beside the floor of this machine in the same invocation: a bare loop
that does nothing but wait for each 1 ms tick the same way (pinned, spinning; SCHED_FIFO
where the kernel allows it).

Reports tick jitter p99, the lateness histogram (ticks later than 0.1/0.5/1/5 ms), the
command's age (max against robot.can.stale_command_limit), the time the host was held up,
replies missed, and the load average before and after. ``--busy N`` starts N busy
processes (``python -c 'while True: pass'``) beside it for the whole measurement;
``--strict`` measures the PREEMPT_RT setting (any tick later than 0.5 ms HALTs).
``--runs N`` first runs the command line ``optiguide hil --duration 10`` N times
(``--run-duration``), each a process of its own as a user would, and counts how many
complete; ``--no-measurement`` then skips the 60 s measurement. Writes JSON (default
results/benchmark_hil.json).

    python scripts/benchmark_hil.py                 # idle machine, 60 s
    python scripts/benchmark_hil.py --busy 1        # beside one busy process
    python scripts/benchmark_hil.py --runs 10 --no-measurement   # completion count, 10 x 10 s
"""

import optiguide  # noqa: F401  (first: one BLAS thread, see optiguide/__init__.py)
import argparse
import gc
import json
import os
import subprocess
import sys
from pathlib import Path

from optiguide.benchmarking import machine_info, write_json
from optiguide.powercube.realtime import RT_RUNTIME

REPOSITORY = Path(__file__).resolve().parents[1]


def bare_loop(duration: float, fifo: bool) -> dict:
    """In a child process: a pinned loop spinning to each 1 ms tick, recording lateness."""
    code = f"""
import gc, json, os, time
import numpy as np
gc.disable()
cores = sorted(os.sched_getaffinity(0))
os.sched_setaffinity(0, {{cores[-1]}})
scheduling = "normal"
if {fifo!r}:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(20)); scheduling = "SCHED_FIFO"
    except OSError as error:
        scheduling = f"normal (SCHED_FIFO refused: {{error}})"
n = int({duration!r} / 0.001); late = np.zeros(n); t0 = time.perf_counter() + 0.01
for k in range(n):
    t = t0 + k * 0.001
    while time.perf_counter() < t:
        pass
    late[k] = time.perf_counter() - t
late *= 1e3
print(json.dumps({{"scheduling": scheduling, "ticks": n,
    "lateness_ms": {{"p50": float(np.percentile(late, 50)), "p99": float(np.percentile(late, 99)),
                    "p99.9": float(np.percentile(late, 99.9)), "max": float(late.max())}},
    "ticks_later_than": {{f"{{x:g}} ms": int((late > x).sum()) for x in (0.1, 0.5, 1.0, 5.0)}}}}))
"""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(result.stdout)


def completion_runs(arguments, out: Path) -> dict:
    """``optiguide hil`` on the virtual bus, ``arguments.runs`` times, each in a process of
    its own; per run the outcome, the HALT message and the timing that matters."""
    runs = []
    for i in range(arguments.runs):
        directory = out / f"run{i + 1}"
        command = [sys.executable, "-m", "optiguide", "hil", "--scenario", arguments.scenario, "--interface",
                   "virtual", "--duration", f"{arguments.run_duration:g}", "--out", str(directory), "--quiet"]
        if arguments.strict:
            command.append("--strict")
        load = os.getloadavg()[0]
        completed = subprocess.run(command, capture_output=True, text=True)
        report = json.loads((directory / "hil_report.json").read_text())
        timing = report.get("timing", {})
        row = {"exit_code": completed.returncode, "outcome": report["outcome"], "message": report.get("message"),
               "load_average_1min_before": load,
               "ticks_later_than": timing.get("ticks_later_than"),
               "tick_lateness_max_ms": timing.get("tick_lateness_ms", {}).get("max"),
               "stale_command_max_ms": timing.get("stale_command_ms", {}).get("max"),
               "host_held_up_max_ms": timing.get("host_held_up_ms", {}).get("max"),
               "diagram_lateness_max_ms": timing.get("diagram_lateness_ms", {}).get("max"),
               "replies_missed": report.get("counters", {}).get("replies_missed")}
        runs.append(row)
        print(f"run {i + 1}: {row['outcome']} {row['message'] or ''} (stale max {row['stale_command_max_ms']} ms)",
              flush=True)
    return {"command": "optiguide hil --scenario ... --interface virtual --duration "
                       f"{arguments.run_duration:g}" + (" --strict" if arguments.strict else ""),
            "completed": sum(row["outcome"] == "completed" for row in runs), "of": len(runs), "runs": runs}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default=str(REPOSITORY / "diagrams" / "experiment1.yaml"))
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--busy", type=int, default=0, help="busy processes beside the measurement")
    parser.add_argument("--strict", action="store_true", help="robot.can.strict_deadlines (PREEMPT_RT setting)")
    parser.add_argument("--runs", type=int, default=0, help="optiguide hil runs to count completions of")
    parser.add_argument("--run-duration", type=float, default=10.0, help="duration of each of those runs [s]")
    parser.add_argument("--no-measurement", action="store_true", help="only the completion count")
    parser.add_argument("--out", default=str(REPOSITORY / "results" / "benchmark_hil"))
    parser.add_argument("--json", default=str(REPOSITORY / "results" / "benchmark_hil.json"))
    arguments = parser.parse_args()

    from optiguide.experiments.hil_run import run_hil
    from optiguide.robot_blocks import PowerCubeCan
    from optiguide.scenario import load_scenario

    try:
        rt_runtime = Path(RT_RUNTIME).read_text().strip()
    except OSError:
        rt_runtime = "unknown"
    result = {"machine": machine_info(sched_rt_runtime_us=rt_runtime),
              "busy_processes": arguments.busy, "strict": arguments.strict,
              "load_average_before": os.getloadavg()}
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(arguments.busy)]
    try:
        if arguments.runs:
            result["completion"] = completion_runs(arguments, Path(arguments.out) / "runs")
            print(json.dumps({k: v for k, v in result["completion"].items() if k != "runs"}), flush=True)
        if arguments.no_measurement:
            result["load_average_after"] = os.getloadavg()
            write_json(arguments.json, result)
            print(f"wrote {arguments.json}")
            return 0
        print(f"bare 1 ms loop, {arguments.duration:g} s, normal priority ...", flush=True)
        result["bare_loop_normal"] = bare_loop(arguments.duration, fifo=False)
        print(f"bare 1 ms loop, {arguments.duration:g} s, SCHED_FIFO where allowed ...", flush=True)
        result["bare_loop_fifo"] = bare_loop(arguments.duration, fifo=rt_runtime == "-1")
        overrides = [f"duration={arguments.duration}"]
        if arguments.strict:
            overrides.append("robot.can.strict_deadlines=true")
        scenario = load_scenario(arguments.scenario, overrides, robot_block=PowerCubeCan)
        print(f"HIL run, {arguments.duration:g} s of Exp. 1 in real time on the virtual bus ...", flush=True)
        gc.collect()
        report = run_hil(scenario, Path(arguments.out), realtime=True, progress=True)
    finally:
        for process in busy:  # only the processes started here
            process.kill()
            process.wait()
    result["load_average_after"] = os.getloadavg()
    result["hil"] = {key: report.get(key) for key in (
        "outcome", "message", "halt_time_s", "bus_load_computed", "bus_load_measured", "modules_per_tick",
        "ticks_per_round", "counters", "timing", "driver_process_scheduling")}
    result["hil"]["closed_loop"] = report.get("closed_loop")
    write_json(arguments.json, result)
    timing = report.get("timing", {})
    print(json.dumps({"outcome": report.get("outcome"), "message": report.get("message"),
                      "load_average_before_after": [result["load_average_before"], result["load_average_after"]],
                      "bare_normal": result["bare_loop_normal"], "bare_fifo": result["bare_loop_fifo"],
                      "hil_tick_jitter_ms": timing.get("tick_jitter_ms"),
                      "hil_tick_lateness_ms": timing.get("tick_lateness_ms"),
                      "hil_ticks_later_than": timing.get("ticks_later_than"),
                      "hil_stale_command_ms": timing.get("stale_command_ms"),
                      "stale_command_limit_ms": timing.get("stale_command_limit_ms"),
                      "hil_host_held_up_ms": timing.get("host_held_up_ms"),
                      "hil_diagram_lateness_ms": timing.get("diagram_lateness_ms"),
                      "replies_missed": report.get("counters", {}).get("replies_missed"),
                      "bus_load_computed": report.get("bus_load_computed")}, indent=2))
    print(f"wrote {arguments.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
