#!/usr/bin/env python
"""Real-time factors, measured in one run, without Meshcat:

* ``closed``: the closed-loop diagram (Exp. 1, its whole slide program by default: TG1's
  approach, the visual loop switched on, C -> B -> A -> B);
* ``replay``: the simulated cell alone making the *same motions*: the station replaying
  the IK output of an earlier run of the same (deterministic) scenario from a compiled
  trajectory source, the slide on the same program, with the camera's 1 ms sample
  record as the station builds it;
* ``replay_without_record``: the same without that record, which exists only to feed
  the camera: the cell as it would be without a camera;
* ``stand_ins``: ``replay`` with do-nothing stand-ins of the seed controller's Python
  LeafSystems beside it (:mod:`optiguide.experiments.controller_floor`: each block's
  ports, period and offset, an update that copies its input into its state): what the
  closed loop's block structure costs in Python LeafSystems before any block computes
  anything, the floor under ``closed``;
* ``rest``: the cell (with the record) with the robot holding its start pose (less work
  for the plant than a moving arm);
* ``bare``: the cell's plant alone (:func:`optiguide.robot_blocks.add_cell_plant`, fixed PD
  set points at the start pose, no other block; its actuation unconnected, so gravity is
  not compensated and the arm sags ~0.7 mrad at joint 2 and holds): the floor under the
  cell's cost.

Issue 17's goals, as ratios of real-time factors: closed / rest >= 0.8 and rest / bare
>= 0.6. closed / replay counts the moving arm's own plant cost as the cell's;
closed / replay_without_record also charges the record to the camera; stand_ins / rest is
the best closed / rest any Python implementation of the seed's blocks can reach.

The simulators advance in turns, ``--chunk`` simulated seconds at a time, each turn
timed on its own. This VM's speed drifts by +-15 % from one 10 s run to the next; turns
of 0.1 s expose all of them to the same drift, so their ratios are stable where ratios
of separate runs are not. Each repeat builds all of them afresh.

Then one more closed-loop run, untimed as a whole, with every Python callback of the
controller's and the cell's LeafSystems timed from the loop's switch-on
(``optiguide.benchmarking.CallbackTimes``): ``closed_loop_python_callbacks``, per 1 ms
step, where the closed loop's Python time goes.

Writes JSON (default results/benchmark_sim.json) and prints a summary."""

import optiguide  # noqa: F401  (first: one BLAS thread, see optiguide/__init__.py)
from pathlib import Path

import numpy as np

from optiguide.benchmarking import (advance_in_turns, closed_loop_simulator, machine_info, median_of,
                                    turn_benchmark_arguments, write_json)
from optiguide.experiments.station_run import replay_simulator, rest_simulator, run_station
from optiguide.scenario import load_scenario

REPOSITORY = Path(__file__).resolve().parents[1]


def bare_plant_simulator(scenario):
    """The cell's plant alone (arm + slide as the station builds them, with fixed PD set
    points at the start pose and no other block), initialised."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    from optiguide.cell import scenario_cell
    from optiguide.robot_blocks import add_cell_plant

    builder = DiagramBuilder()
    cell = scenario_cell(scenario)
    plant, _, robot, slide = add_cell_plant(builder, cell.X_BO_at_origin)
    simulator = Simulator(builder.Build())
    plant_context = plant.GetMyContextFromRoot(simulator.get_mutable_context())
    plant.SetPositions(plant_context, robot, scenario.q_start)
    plant.get_desired_state_input_port(robot).FixValue(plant_context, np.concatenate([scenario.q_start, np.zeros(7)]))
    plant.get_desired_state_input_port(slide).FixValue(plant_context, np.zeros(2))
    simulator.Initialize()
    return simulator


NAMES = ("closed", "stand_ins", "replay", "replay_without_record", "rest", "bare")


def main() -> None:
    arguments = turn_benchmark_arguments(__doc__, "benchmark_sim", REPOSITORY / "diagrams" / "experiment1.yaml",
                                         "results/benchmark_sim.json")
    from optiguide.experiments.closed_loop import run_closed_loop_with_signals
    from optiguide.experiments.controller_floor import block_timings

    scenario = load_scenario(arguments.scenario)
    period = scenario.controller.period
    run_station(scenario, 0.2)  # untimed: compiles or loads the numba kernels
    # The motion to replay: an untimed closed-loop run of the same scenario.
    summary, signals = run_closed_loop_with_signals(scenario, progress=False, end_time=arguments.duration)
    duration = summary["simulated_time_s"]
    slide_start = summary["visual_loop_on_at_s"]
    repeats = []
    for repeat in range(arguments.repeats):
        closed, control = closed_loop_simulator(scenario)
        stand_ins, _, _ = replay_simulator(scenario, signals["time"], signals["position_commanded"], slide_start,
                                       period, stand_in_timings=block_timings(control.systems))
        replay, _, replay_joints = replay_simulator(scenario, signals["time"], signals["position_commanded"],
                                                    slide_start, period)
        bare_replay, _, _ = replay_simulator(scenario, signals["time"], signals["position_commanded"],
                                             slide_start, period, camera_record=False)
        simulators = dict(zip(NAMES, (closed, stand_ins, replay, bare_replay, rest_simulator(scenario, slide_start)[0],
                                       bare_plant_simulator(scenario))))
        times = advance_in_turns(simulators, duration, arguments.chunk)
        simulated, factors = times.simulated_s, times.real_time_factors()
        log = replay_joints.FindLog(replay.get_context())
        deviation = _replay_deviation(log.sample_times(), log.data().T, signals)
        repeats.append({**{f"{name}_real_time_factor": f for name, f in factors.items()},
                        "closed_over_replay": factors["closed"] / factors["replay"],
                        "closed_over_replay_without_record": factors["closed"] / factors["replay_without_record"],
                        "closed_over_rest": factors["closed"] / factors["rest"],
                        "stand_ins_over_rest": factors["stand_ins"] / factors["rest"],
                        "rest_over_bare": factors["rest"] / factors["bare"],
                        "replay_max_joint_deviation_deg": deviation})
        r = repeats[-1]
        print(f"repeat {repeat + 1}: real-time factors closed loop {factors['closed']:.2f}, cell replaying "
              f"its motion {factors['replay']:.2f} (without the camera's record "
              f"{factors['replay_without_record']:.2f}), cell at rest {factors['rest']:.2f}, plant alone "
              f"{factors['bare']:.2f}; stand-in controller {factors['stand_ins']:.2f}; closed/rest "
              f"{r['closed_over_rest']:.3f}, stand-ins/rest {r['stand_ins_over_rest']:.3f}, rest/bare {r['rest_over_bare']:.3f}; closed/replay "
              f"{r['closed_over_replay']:.3f}, without the record {r['closed_over_replay_without_record']:.3f} "
              f"(replay within {deviation:.2g} deg of the closed loop)")
        del simulators, closed, control, stand_ins, replay, bare_replay

    callbacks = _callback_costs(scenario, slide_start, duration)
    steps = simulated / 0.001
    result = {
        "what": "real-time factors of the closed-loop diagram and of the simulated cell alone "
                "(MultibodyPlant 1 ms SAP with joint PD, live output ports and gravity compensation, PowerCube ramp "
                "as a 1 ms Python LeafSystem over a numba kernel, slide program; with and without "
                "the camera's compiled 1 ms sample record), advancing in turns; no Meshcat",
        "scenario": scenario.name,
        "simulated_time_s": simulated,
        "turn_s": arguments.chunk,
        "repeats": repeats,
        "median_real_time_factors": {name: median_of(repeats, f"{name}_real_time_factor") for name in NAMES},
        "closed_loop_over_cell_replaying": median_of(repeats, "closed_over_replay"),
        "closed_loop_over_cell_replaying_without_record": median_of(repeats, "closed_over_replay_without_record"),
        "closed_loop_over_cell_at_rest": median_of(repeats, "closed_over_rest"),
        "stand_in_controller_over_cell_at_rest": median_of(repeats, "stand_ins_over_rest"),
        "cell_at_rest_over_bare_plant": median_of(repeats, "rest_over_bare"),
        "goals": {"closed_loop_over_cell_at_rest": 0.8, "cell_at_rest_over_bare_plant": 0.6},
        "microseconds_per_1ms_step_median": {
            name: 1e6 * simulated / median_of(repeats, f"{name}_real_time_factor") / steps for name in NAMES},
        "closed_loop_python_callbacks": callbacks,
        "machine": machine_info(),
    }
    out = write_json(arguments.out, result)
    us = result["microseconds_per_1ms_step_median"]
    factor = result["median_real_time_factors"]
    print(f"medians: closed loop {factor['closed']:.2f} ({us['closed']:.0f} us per 1 ms step); cell replaying "
          f"the same motion {factor['replay']:.2f} ({us['replay']:.0f} us), closed/replay "
          f"{result['closed_loop_over_cell_replaying']:.3f}; without the camera's record "
          f"{factor['replay_without_record']:.2f} ({us['replay_without_record']:.0f} us), closed/that "
          f"{result['closed_loop_over_cell_replaying_without_record']:.3f}; cell at rest {factor['rest']:.2f} "
          f"({us['rest']:.0f} us), plant alone {factor['bare']:.2f} ({us['bare']:.0f} us); closed/rest "
          f"{result['closed_loop_over_cell_at_rest']:.3f} (goal 0.8; the stand-in controller "
          f"{factor['stand_ins']:.2f}, {us['stand_ins']:.0f} us: stand-ins/rest "
          f"{result['stand_in_controller_over_cell_at_rest']:.3f}), rest/bare "
          f"{result['cell_at_rest_over_bare_plant']:.3f} (goal 0.6); wrote {out}")
    print("the closed loop's Python callbacks, us per 1 ms step (nested ones counted in their callers too): "
          + ", ".join(f"{key} {row['us_per_step']:.2f}" for key, row in list(callbacks["callbacks"].items())[:8]))


def _callback_costs(scenario, loop_on: float, duration: float) -> dict:
    """One more closed-loop run, untimed as a whole, with the Python callbacks of the
    controller's and the cell's LeafSystems timed (CallbackTimes) from the loop's
    switch-on to ``duration``: where the closed loop's Python time goes, per 1 ms step.
    The wrappers add ~0.3 us per call."""
    import optiguide.station
    import optiguide.systems.control
    import optiguide.systems.feedforward
    import optiguide.systems.object_motion
    import optiguide.systems.powercube_model
    import optiguide.systems.stereo_camera
    from optiguide.benchmarking import CallbackTimes

    modules = (optiguide.systems.control, optiguide.systems.stereo_camera, optiguide.systems.powercube_model,
               optiguide.station, optiguide.systems.feedforward, optiguide.systems.object_motion)
    with CallbackTimes(modules) as times:
        simulator, _ = closed_loop_simulator(scenario)
        simulator.AdvanceTo(loop_on)
        times.reset()
        simulator.AdvanceTo(duration)
    rows = times.per_step(round((duration - loop_on) / 0.001))
    return {"from_s": loop_on, "to_s": duration,
            "note": "nested: a callback that evaluates another block's output counts its time too",
            "callbacks": {key: {k: round(v, 2) if isinstance(v, float) else v for k, v in row.items()}
                          for key, row in rows.items()}}


def _replay_deviation(times, joints, signals) -> float:
    """Largest joint difference [deg] between the replay and the closed loop at the
    closed loop's logged times: how closely the cell alone made the same motion."""
    replayed = np.array([np.interp(signals["time"], times, joints[:, i]) for i in range(7)]).T
    return float(np.degrees(np.abs(replayed - signals["joints"]).max()))


if __name__ == "__main__":
    main()
