#!/usr/bin/env python
"""Real-time factors of the operator console's simulation, measured in one run:

* ``closed``: the closed-loop diagram without Meshcat and without the signal logger (as
  the console builds it);
* ``closed_meshcat``: the same diagram drawing into a Meshcat (loopback, no browser; one
  server for all its repeats);
* ``console``: ``optiguide console``'s diagram (:class:`~optiguide.experiments.console_run.Console`:
  the closed loop, its Meshcat drawing, the supervisor, the panel, the diode screens and
  the console's TG1), as fast as it goes (``realtime_rate`` 0), no button pressed: the
  scenario's approach, then the visual loop on the slide's program.

The console runs paced at real time; its real-time factor unpaced is its margin: below 1
it cannot keep up with the wall clock (the arm on the screen lags the buttons). The
simulators advance in turns (``--chunk`` simulated seconds each, ``advance_in_turns``),
so that their ratios are measured under the same drift of the machine's speed.

Then one more console run with the Python callbacks of its LeafSystems timed
(``CallbackTimes``): where the console's Python time goes, per 1 ms step.

Writes JSON (default results/benchmark_console.json) and prints a summary."""

import optiguide  # noqa: F401  (first: one BLAS thread, see optiguide/__init__.py)
import tempfile
from pathlib import Path

from optiguide.benchmarking import advance_in_turns, machine_info, median_of, turn_benchmark_arguments, write_json
from optiguide.scenario import load_scenario

REPOSITORY = Path(__file__).resolve().parents[1]
NAMES = ("closed", "closed_meshcat", "console")


def console(scenario, out_dir):
    """The console's diagram with a Meshcat of its own (its panel's buttons and sliders
    are one set per server), as ``optiguide console`` makes it."""
    from optiguide.experiments.console_run import Console

    return Console(scenario, out_dir, realtime_rate=0.0, say=lambda message: None)


def closed(scenario, meshcat=None):
    """The closed-loop diagram as the console builds it (no signal logger), drawing into
    ``meshcat`` or not at all."""
    from optiguide.control_diagram import build_control_diagram
    from optiguide.experiments.closed_loop import start_simulator

    return start_simulator(build_control_diagram(scenario, meshcat=meshcat, logging=False))


def callback_costs(scenario, out_dir, duration: float) -> dict:
    """One more console run with its LeafSystems' Python callbacks timed, per 1 ms step."""
    import optiguide.station
    import optiguide.systems.console
    import optiguide.systems.control
    import optiguide.systems.powercube_model
    import optiguide.systems.stereo_camera
    import optiguide.systems.visualization
    from optiguide.benchmarking import CallbackTimes

    modules = (optiguide.systems.control, optiguide.systems.stereo_camera, optiguide.systems.powercube_model,
               optiguide.station, optiguide.systems.console, optiguide.systems.visualization)
    with CallbackTimes(modules) as times:
        running = console(scenario, out_dir)
        running.simulator.AdvanceTo(duration)
    rows = times.per_step(round(duration / 0.001))
    return {key: {k: round(v, 2) if isinstance(v, float) else v for k, v in row.items()} for key, row in rows.items()}


def main() -> None:
    arguments = turn_benchmark_arguments(__doc__, "benchmark_console", REPOSITORY / "diagrams" / "experiment1.yaml",
                                         "results/benchmark_console.json")
    from optiguide.servers import make_meshcat

    scenario = load_scenario(arguments.scenario)
    meshcat = make_meshcat(None)  # closed_meshcat's, on loopback, no browser
    with tempfile.TemporaryDirectory() as out_dir:
        first = console(scenario, out_dir)  # untimed: compiles or loads the numba kernels
        program_end = first.control.station.slide_trajectory.end_time
        duration = arguments.duration or (scenario.duration if scenario.duration > 0.0 else program_end)
        first.simulator.AdvanceTo(min(duration, 1.0))
        del first
        repeats = []
        for repeat in range(arguments.repeats):
            simulators = {"closed": closed(scenario), "closed_meshcat": closed(scenario, meshcat),
                          "console": console(scenario, out_dir).simulator}
            times = advance_in_turns(simulators, duration, arguments.chunk)
            simulated, factors = times.simulated_s, times.real_time_factors()
            repeats.append({**{f"{name}_real_time_factor": f for name, f in factors.items()},
                            "console_over_closed": factors["console"] / factors["closed"],
                            "closed_meshcat_over_closed": factors["closed_meshcat"] / factors["closed"]})
            print(f"repeat {repeat + 1}: real-time factors closed loop {factors['closed']:.2f}, with Meshcat "
                  f"{factors['closed_meshcat']:.2f}, console {factors['console']:.2f}; console/closed "
                  f"{repeats[-1]['console_over_closed']:.3f}", flush=True)
            del simulators
        callbacks = callback_costs(scenario, out_dir, simulated)
    result = {
        "what": "real-time factors of the operator console's simulation (unpaced) against the closed loop "
                "without and with Meshcat, advancing in turns",
        "scenario": scenario.name,
        "simulated_time_s": simulated,
        "turn_s": arguments.chunk,
        "repeats": repeats,
        "median_real_time_factors": {name: median_of(repeats, f"{name}_real_time_factor") for name in NAMES},
        "console_over_closed": median_of(repeats, "console_over_closed"),
        "closed_meshcat_over_closed": median_of(repeats, "closed_meshcat_over_closed"),
        "console_python_callbacks_us_per_step": callbacks,
        "machine": machine_info(),
    }
    out = write_json(arguments.out, result)
    factor = result["median_real_time_factors"]
    print(f"medians: closed loop {factor['closed']:.2f}, with Meshcat {factor['closed_meshcat']:.2f}, console "
          f"{factor['console']:.2f} (console/closed {result['console_over_closed']:.3f}); wrote {out}")
    print("the console's Python callbacks, us per 1 ms step (nested ones counted in their callers too): "
          + ", ".join(f"{key} {row['us_per_step']:.2f}" for key, row in list(callbacks.items())[:10]))


if __name__ == "__main__":
    main()
