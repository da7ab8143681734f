#!/usr/bin/env python
"""Real-time factors, measured in one run: the simulated cell alone (a 20 s Experiment-1
slide program with the robot holding its start pose), and the whole closed-loop diagram
(Exp. 1 for the same 20 s), both without Meshcat. Writes JSON (default
results/benchmark_sim.json) and prints a summary."""

import argparse
import importlib.metadata
import json
import os
import platform
from pathlib import Path

import numpy as np

from optiguide.experiments.station_run import run_station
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
    parser.add_argument("--repeats", type=int, default=3, help="runs; all are reported")
    parser.add_argument("--out", default="results/benchmark_sim.json")
    arguments = parser.parse_args()
    if arguments.duration <= 0 or arguments.repeats < 1:
        raise SystemExit("benchmark_sim: --duration must be > 0 and --repeats >= 1")
    scenario = load_scenario(arguments.scenario, ["slide.dwell=1.0"])
    run_station(scenario, 0.2)  # untimed: compiles or loads the numba kernels
    factors = []
    for repeat in range(arguments.repeats):
        run = run_station(scenario, arguments.duration)
        factors.append(run.real_time_factor)
        print(f"run {repeat + 1}: {run.simulated_time:.1f} s simulated in {run.wall_time:.2f} s "
              f"-> real-time factor {run.real_time_factor:.2f}")
    from optiguide.experiments.closed_loop import run_closed_loop

    closed = []
    for repeat in range(arguments.repeats):
        summary = run_closed_loop(scenario, progress=False,
                                  end_time=arguments.duration)
        closed.append(summary["real_time_factor"])
        print(f"closed loop run {repeat + 1}: real-time factor {closed[-1]:.2f}")
    steps = arguments.duration / 0.001
    bare = bare_plant_step_us()
    print(f"bare plant (arm + slide, SAP with PD, fixed inputs): {bare:.0f} us per 1 ms step")
    result = {
        "what": "station alone: MultibodyPlant (1 ms, SAP, joint PD + gravity compensation), "
                "PowerCube ramp (1 ms, Python LeafSystem over a numba kernel), slide program; "
                "robot holding q_start, slide running Exp. 1 (dwell 1 s); no Meshcat",
        "scenario": scenario.name,
        "simulated_time_s": arguments.duration,
        "real_time_factors": factors,
        "real_time_factor_median": float(np.median(factors)),
        "microseconds_per_1ms_step_median": float(1e6 * arguments.duration / np.median(factors) / steps),
        "bare_plant_microseconds_per_step": bare,
        "closed_loop_real_time_factors": closed,
        "closed_loop_real_time_factor_median": float(np.median(closed)),
        "closed_loop_over_cell_alone": float(np.median(closed) / np.median(factors)),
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
    print(f"cell alone: median real-time factor {result['real_time_factor_median']:.2f} "
          f"({result['microseconds_per_1ms_step_median']:.0f} us per 1 ms step); closed loop: "
          f"{result['closed_loop_real_time_factor_median']:.2f} "
          f"(ratio {result['closed_loop_over_cell_alone']:.2f}); wrote {out}")


if __name__ == "__main__":
    main()
