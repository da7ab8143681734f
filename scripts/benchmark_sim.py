#!/usr/bin/env python
"""Real-time factors, measured in one run, without Meshcat, repeats interleaved:

* the closed-loop diagram (Exp. 1 for 20 s);
* the simulated cell alone making the *same motions*: the station replaying that run's
  IK output (a compiled trajectory source instead of the controller), the slide on the
  same program. The closed loop over this is what the controller's blocks cost, the
  issue's measure (all Python blocks at most a quarter of the plant: ratio >= 0.8);
* the simulated cell alone with the robot holding its start pose (less work for the
  plant than a moving arm: the lower bound of the cell's cost).

Writes JSON (default results/benchmark_sim.json) and prints a summary."""

import argparse
import importlib.metadata
import json
import os
import platform
import tempfile
from pathlib import Path

import numpy as np

from optiguide.experiments.station_run import run_station, run_station_replay
from optiguide.scenario import load_scenario

REPOSITORY = Path(__file__).resolve().parents[1]


def bare_plant_step_us(duration: float = 2.0) -> float:
    """Microseconds per step of the plant alone (arm + slide, SAP, PD, fixed inputs):
    the floor under the station's cost."""
    import time

    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
    from pydrake.multibody.tree import PdControllerGains
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=0.001, discrete_contact_approximation="sap"), builder
    )
    parser = Parser(plant)
    robot = parser.AddModels(str(REPOSITORY / "models" / "amtec_r7.urdf"))[0]
    slide = parser.AddModels(str(REPOSITORY / "models" / "slide.urdf"))[0]
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base", robot))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("slide_base", slide))
    for actuator_index in plant.GetJointActuatorIndices():
        plant.get_joint_actuator(actuator_index).set_controller_gains(PdControllerGains(p=1e4, d=1e2))
    plant.Finalize()
    diagram = builder.Build()
    simulator = Simulator(diagram)
    plant_context = plant.GetMyContextFromRoot(simulator.get_mutable_context())
    for instance, n in ((robot, 7), (slide, 1)):
        plant.get_desired_state_input_port(instance).FixValue(plant_context, np.zeros(2 * n))
        plant.get_actuation_input_port(instance).FixValue(plant_context, np.zeros(n))
    simulator.AdvanceTo(0.1)
    start = time.perf_counter()
    simulator.AdvanceTo(0.1 + duration)
    return 1e6 * (time.perf_counter() - start) / (duration / 0.001)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scenario", default=str(REPOSITORY / "diagrams" / "experiment1.yaml"))
    parser.add_argument("--duration", type=float, default=20.0, help="simulated time [s]")
    parser.add_argument("--repeats", type=int, default=3, help="runs of each; all are reported")
    parser.add_argument("--out", default="results/benchmark_sim.json")
    arguments = parser.parse_args()
    if arguments.duration <= 0 or arguments.repeats < 1:
        raise SystemExit("benchmark_sim: --duration must be > 0 and --repeats >= 1")
    from optiguide.experiments.closed_loop import run_closed_loop

    scenario = load_scenario(arguments.scenario, ["slide.dwell=1.0"])
    period = scenario.controller.period
    run_station(scenario, 0.2)  # untimed: compiles or loads the numba kernels
    run_closed_loop(scenario, progress=False, end_time=0.2)
    closed, replay, rest, replay_deviation = [], [], [], []
    with tempfile.TemporaryDirectory() as scratch:
        for repeat in range(arguments.repeats):
            summary = run_closed_loop(scenario, out_dir=Path(scratch), progress=False,
                                      end_time=arguments.duration)
            closed.append(summary["real_time_factor"])
            signals = np.load(Path(scratch) / "signals.npz")
            # The IK output logged at t_k was commanded from t_k - period on.
            run = run_station_replay(scenario, signals["time"] - period, signals["position_commanded"],
                                     summary["visual_loop_on_at_s"], arguments.duration)
            replay.append(run.real_time_factor)
            replay_deviation.append(_replay_deviation(run, signals))
            rest.append(run_station(scenario, arguments.duration).real_time_factor)
            print(f"repeat {repeat + 1}: closed loop {closed[-1]:.2f}, cell replaying its motion "
                  f"{replay[-1]:.2f}, cell at rest {rest[-1]:.2f} (real-time factors)")
    bare = bare_plant_step_us()
    print(f"bare plant (arm + slide, SAP with PD, fixed inputs): {bare:.0f} us per 1 ms step")
    median = {name: float(np.median(values)) for name, values in
              (("closed", closed), ("replay", replay), ("rest", rest))}
    steps = arguments.duration / 0.001
    result = {
        "what": "real-time factors of the closed-loop diagram and of the simulated cell alone "
                "(MultibodyPlant 1 ms SAP with joint PD and gravity compensation, PowerCube ramp "
                "as a 1 ms Python LeafSystem over a numba kernel, slide program, the camera's "
                "compiled sample record), repeats interleaved; no Meshcat",
        "scenario": scenario.name,
        "simulated_time_s": arguments.duration,
        "closed_loop_real_time_factors": closed,
        "cell_replaying_closed_loop_real_time_factors": replay,
        "cell_replay_max_joint_deviation_deg": max(replay_deviation),
        "cell_at_rest_real_time_factors": rest,
        "closed_loop_real_time_factor_median": median["closed"],
        "cell_replaying_real_time_factor_median": median["replay"],
        "cell_at_rest_real_time_factor_median": median["rest"],
        "closed_loop_over_cell_replaying": median["closed"] / median["replay"],
        "closed_loop_over_cell_at_rest": median["closed"] / median["rest"],
        "microseconds_per_1ms_step_median": {
            name: 1e6 * arguments.duration / value / steps for name, value in median.items()},
        "bare_plant_microseconds_per_step": bare,
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpu_count": os.cpu_count(),
            "drake": importlib.metadata.version("drake"),
        },
    }
    out = Path(arguments.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    us = result["microseconds_per_1ms_step_median"]
    print(f"medians: closed loop {median['closed']:.2f} ({us['closed']:.0f} us per 1 ms step); cell "
          f"replaying the same motion {median['replay']:.2f} ({us['replay']:.0f} us), ratio "
          f"{result['closed_loop_over_cell_replaying']:.2f}; cell at rest {median['rest']:.2f} "
          f"({us['rest']:.0f} us), ratio {result['closed_loop_over_cell_at_rest']:.2f}; wrote {out}")


def _replay_deviation(run, signals) -> float:
    """Largest joint difference [deg] between the replay and the closed loop at the
    closed loop's logged times: how closely the cell alone made the same motion."""
    replayed = np.array([np.interp(signals["time"], run.times, run.joints[:, i]) for i in range(7)]).T
    return float(np.degrees(np.abs(replayed - signals["joints"]).max()))


if __name__ == "__main__":
    main()
