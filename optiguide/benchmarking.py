"""What the benchmark scripts (``scripts/benchmark_*.py``) share: the machine they ran
on, how their result JSON is written, the timing of simulators advanced in turns, the
median over repeats, and the Robotics Toolbox's model of the arm (the independent
implementation that ``tests/test_kinematics.py`` checks our forward kinematics against
and ``scripts/benchmark_ik.py`` times its solvers on).

Light on purpose: the standard library only at import; Drake, numpy's kinematics and
the Toolbox are imported by the functions that need them.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import platform
import statistics
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path


def package_version(distribution: str) -> str | None:
    """The installed version of ``distribution`` (its pip name), None if not installed."""
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        return None


def _cpu_model() -> str | None:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def machine_info(**extra) -> dict:
    """The machine and the software a benchmark ran on, for its JSON's ``machine``:
    platform, CPU (model, count, the CPUs this process may use), the load average at
    the call, Python, the versions of numpy, numba and Drake, the resolution of
    ``time.perf_counter``; ``extra`` adds a script's own entries (e.g. the Toolbox's
    version)."""
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        usable = None
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor() or None,
        "node": platform.node(),
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpus_usable": usable,
        "load_average": list(os.getloadavg()),
        "python": platform.python_version(),
        "python_implementation": platform.python_implementation(),
        "numpy": package_version("numpy"),
        "numba": package_version("numba"),
        "drake": package_version("drake"),
        "perf_counter_resolution_s": time.get_clock_info("perf_counter").resolution,
        **extra,
    }


def write_json(path, data) -> Path:
    """Writes ``data`` to ``path`` as indented JSON with a trailing newline, creating
    the folders above it; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    return path


def median_of(rows: Iterable[Mapping], key: str) -> float:
    """The median of ``row[key]`` over the rows (one row per repeat)."""
    return float(statistics.median(row[key] for row in rows))


def mean_call_microseconds(call: Callable[[], object], count: int) -> float:
    """Mean wall time [us] of ``call()`` over ``count`` calls in a row."""
    start = time.perf_counter()
    for _ in range(count):
        call()
    return (time.perf_counter() - start) / count * 1e6


@dataclass(frozen=True)
class TurnTimes:
    """What :func:`advance_in_turns` measured: the simulated time each simulator
    covered, and per simulator the wall and process CPU seconds its turns took."""

    simulated_s: float
    wall_s: dict[str, float]
    cpu_s: dict[str, float]

    def real_time_factors(self) -> dict[str, float]:
        return {name: self.simulated_s / wall for name, wall in self.wall_s.items()}


def advance_in_turns(simulators: Mapping[str, object], duration: float, turn: float) -> TurnTimes:
    """Advances every simulator to ``turn``, ``2 turn``, ... up to ``duration`` (rounded
    to whole turns), one after another in the mapping's order at each step, and times
    each ``AdvanceTo`` on its own.

    Short turns expose all the simulators to the same drift of the machine's speed, so
    the ratios of their times are stable where those of separate runs are not."""
    turns = int(round(duration / turn))
    wall, cpu = dict.fromkeys(simulators, 0.0), dict.fromkeys(simulators, 0.0)
    for step in range(1, turns + 1):
        t = step * turn
        for name, simulator in simulators.items():
            wall_start, cpu_start = time.perf_counter(), time.process_time()
            simulator.AdvanceTo(t)
            wall[name] += time.perf_counter() - wall_start
            cpu[name] += time.process_time() - cpu_start
    return TurnTimes(turns * turn, wall, cpu)


class CallbackTimes:
    """Wall time spent in the Python callbacks (updates, output calculations) of the
    LeafSystem classes defined in ``modules``, per ``Class.method``: a context manager
    that wraps those methods *before* a diagram is built (a system registers its bound
    methods when constructed) and restores them on exit. A callback that evaluates
    another's output counts that one's time too (the correction's update holds the
    P-controller's, the deadband's and the pose difference's)."""

    def __init__(self, modules):
        self._modules = tuple(dict.fromkeys(modules))  # each once
        self.calls: dict[str, list] = {}
        self._saved: list = []

    def __enter__(self):
        import inspect

        from pydrake.systems.framework import LeafSystem

        try:
            for module in self._modules:
                for _, cls in inspect.getmembers(module, inspect.isclass):
                    if not (issubclass(cls, LeafSystem) and cls.__module__ == module.__name__):
                        continue
                    for name, method in list(vars(cls).items()):
                        if name.startswith("_") and not name.startswith("__") and inspect.isfunction(method):
                            self._saved.append((cls, name, method))
                            setattr(cls, name, self._timed(f"{cls.__name__}.{name}", method))
        except BaseException:
            self.__exit__()
            raise
        return self

    def _timed(self, key, method):
        entry = self.calls.setdefault(key, [0, 0.0])

        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return method(*args, **kwargs)
            finally:
                entry[0] += 1
                entry[1] += time.perf_counter() - start
        return timed

    def __exit__(self, *exc):
        # Last wrapped, first restored: a method wrapped twice ends as it began.
        for cls, name, method in reversed(self._saved):
            setattr(cls, name, method)
        self._saved.clear()

    def reset(self) -> None:
        for entry in self.calls.values():
            entry[0], entry[1] = 0, 0.0

    def per_step(self, steps: int) -> dict:
        """{callback: {calls, us_per_call, us_per_step}}, the dearest first."""
        rows = {key: {"calls": n, "us_per_call": 1e6 * total / n, "us_per_step": 1e6 * total / steps}
                for key, (n, total) in self.calls.items() if n}
        return dict(sorted(rows.items(), key=lambda item: -item[1]["us_per_step"]))


def closed_loop_simulator(scenario):
    """(simulator, control): the scenario's closed-loop diagram built (no Meshcat, no
    noise-free twin) and its simulator initialised at the scenario's start."""
    from optiguide.control_diagram import build_control_diagram
    from optiguide.experiments.closed_loop import start_simulator

    control = build_control_diagram(scenario)
    return start_simulator(control), control


def rtb_amtec_r7():
    """The amtec r7 of :data:`optiguide.kinematics.AMTEC_R7` (Table 5.1) as a Robotics
    Toolbox ``DHRobot`` with the joint limits: the independent DH implementation the
    tests compare our kinematics with and the benchmark times the Toolbox's solvers on
    (``.ets()`` gives the model its compiled ``ik_LM`` uses)."""
    try:
        import roboticstoolbox as rtb
    except ImportError as error:
        raise ImportError(
            f"the Robotics Toolbox is not installed ({error}): pip install -e '.[test]' "
            "(or '.[bench]' for the benchmarks alone)"
        ) from error
    from optiguide.kinematics import AMTEC_R7, NUM_JOINTS

    p = AMTEC_R7
    return rtb.DHRobot(
        [
            rtb.RevoluteDH(
                d=p.d[i],
                a=p.a[i],
                alpha=p.alpha[i],
                offset=p.theta_offset[i],
                flip=p.joint_sign[i] < 0,
                qlim=[-p.joint_limit[i], p.joint_limit[i]],
            )
            for i in range(NUM_JOINTS)
        ],
        name="amtec_r7",
    )


def turn_benchmark_arguments(description: str, name: str, default_scenario, default_out: str):
    """The command line of a benchmark advancing simulators in turns
    (:func:`advance_in_turns`; ``scripts/benchmark_sim.py``, ``scripts/benchmark_console.py``):
    --scenario, --duration (default: the scenario's whole program), --repeats, --chunk,
    --out; parsed and checked (``name`` in the error)."""
    import argparse

    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--scenario", default=str(default_scenario))
    parser.add_argument("--duration", type=float, default=None,
                        help="simulated time [s] (default: the scenario's whole program)")
    parser.add_argument("--repeats", type=int, default=3, help="repeats; all are reported")
    parser.add_argument("--chunk", type=float, default=0.1, help="simulated seconds per turn")
    parser.add_argument("--out", default=default_out)
    arguments = parser.parse_args()
    if (arguments.duration is not None and arguments.duration <= 0) or arguments.repeats < 1 \
            or not arguments.chunk > 0:
        raise SystemExit(f"{name}: --duration must be > 0, --repeats >= 1, --chunk > 0")
    if arguments.duration is not None and arguments.duration < arguments.chunk:
        raise SystemExit(f"{name}: --duration must be at least one --chunk ({arguments.chunk:g} s): "
                         "the simulators advance in whole turns")
    return arguments
