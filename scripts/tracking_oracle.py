"""What the feed-forward controller's tracking errors would be with perfect knowledge
of the object (issue 14, docs/tracking.md): each scenario run twice, once with the
object-motion estimator on the camera (the default) and once with
``visual.feedforward.object_motion: oracle`` (TG2 fed the slide's true pose and
velocity, no delay, no noise). What the oracle run leaves is TG2's, the IK's and the
modules' share; the difference is the estimator's (and the camera's).

For the oracle runs it also splits the EE's lag along the slide at the moment of the
constant-speed maximum into the IK's output (FK of the commanded joints: TG2 one
control period late) and the modules' share (FK of the measured joints minus that).

A second part runs the online TG2 alone (``trajectory.online_step``, no IK, no
modules) against a target that accelerates at the slide's acceleration to its cruise
speed, given the target's exact position and velocity, for TG2's acceleration limit at
the arm's value and above it, with the loop's ``object_max_acceleration`` (0 since
2026-12-17: the braking curves of A) and with its value before (1.0 m/s^2: of A - 1.0,
at least A / 10): TG2's own lag behind an accelerating target.

    .venv/bin/python scripts/tracking_oracle.py [--out results/tracking_oracle.json] [--workers 2]

Max EE position errors in mm (constant-speed stretches / accelerations), camera seed 0.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import platform
import time
from pathlib import Path

import optiguide  # noqa: F401  (thread settings before numpy)

FULL_SPEED = ["visual.controller=feedforward", "visual.timing=per_diode",
              "robot.velocity_percent=100", "robot.acceleration_percent=100"]
# (label, scenario, overrides): the three tracking scenarios.
SCENARIOS = (
    ("fast_long", "diagrams/fast_long.yaml", []),
    ("fast_short", "diagrams/fast_short.yaml", []),
    ("experiment1, Vel/Acc 100 %", "diagrams/experiment1.yaml", FULL_SPEED),
)
CONSTANT_ACCELERATION = ["visual.feedforward.motion_model=constant_acceleration"]
SOURCES = {
    "estimator, 100 ms camera": [],
    "estimator, 100 ms camera, per-cycle updates": ["visual.feedforward.updates=cycle"],
    "estimator, colour camera": ["camera.multiplexing=colour"],
    "oracle": ["visual.feedforward.object_motion=oracle"],
    # The constant-acceleration model, its acceleration fed forward to TG2 (type 3); the
    # oracle then also gives the slide program's acceleration.
    "estimator, colour camera, constant acceleration": ["camera.multiplexing=colour"] + CONSTANT_ACCELERATION,
    "oracle, constant acceleration": ["visual.feedforward.object_motion=oracle"] + CONSTANT_ACCELERATION,
}


def _run(label: str, path: str, overrides: list[str], source: str) -> dict:
    from optiguide.experiments.closed_loop import run_closed_loop_with_signals
    from optiguide.resources import resolve_scenario
    from optiguide.scenario import load_scenario

    import numpy as np

    from optiguide.kinematics import AMTEC_R7, forward_kinematics

    scenario = load_scenario(resolve_scenario(path), overrides + SOURCES[source])
    start = time.perf_counter()
    summary, signals = run_closed_loop_with_signals(scenario, progress=False, twin=False)
    errors = summary["tracking_error"]
    split = None
    if source.startswith("oracle"):
        # Along the slide, relative to the object, against the same at loop-on (the set
        # pose): the EE (measured joints) and the IK's output (commanded joints).
        direction = np.asarray(scenario.slide.direction, dtype=float)
        along = lambda q: np.array([forward_kinematics(x, AMTEC_R7)[:3, 3] @ direction for x in q])  # noqa: E731
        on = int(np.searchsorted(signals["time"], summary["visual_loop_on_at_s"]))
        ee = along(signals["joints"]) - signals["slide"]
        ik = along(signals["position_commanded"]) - signals["slide"]
        ee, ik = ee - ee[on], ik - ik[on]
        constant = signals["motion_phase"] == "constant_speed"
        worst = int(np.argmax(np.where(constant, np.linalg.norm(signals["error"][:, :3], axis=1), -1.0)))
        split = {"time_s": round(float(signals["time"][worst]), 2),
                 "ee_lag_along_slide_mm": round(float(ee[worst]) * 1e3, 2),
                 "ik_output_lag_along_slide_mm": round(float(ik[worst]) * 1e3, 2),
                 "modules_share_mm": round(float(ee[worst] - ik[worst]) * 1e3, 2)}

    def phase(name):
        stats = errors.get(name)
        return None if not stats else round(stats["max_position_mm"], 2)

    return {"scenario": label, "source": source, "constant_speed_max_mm": phase("constant_speed"),
            "accelerating_max_mm": phase("accelerating"),
            "loop_on_max_mm": round(errors["loop_on"]["max_position_mm"], 2),
            "lag_split_at_constant_speed_max": split,
            "wall_time_s": round(time.perf_counter() - start, 1)}


def tg2_alone(acceleration: float = 0.5, cruise: float = 0.219,
              tg2_accelerations=(0.49, 0.6, 1.0, 2.0), jerk: float = 50.0, dt: float = 0.01,
              object_max_accelerations=(0.0, 1.0)) -> list[dict]:
    """TG2 (one coordinate) following a target that accelerates from rest at
    ``acceleration`` to ``cruise`` [m/s], given its exact position and velocity every
    step: the max lag [mm] and the lag 0.15 s and 0.5 s after the target's ramp ends."""
    import numpy as np

    from optiguide.trajectory import OnlineLimits, online_step

    ramp = cruise / acceleration
    rows = []
    for object_max_acceleration, tg2_acceleration in (
            (o, a) for o in object_max_accelerations for a in tg2_accelerations):
        target_max = None if object_max_acceleration is None else np.array([object_max_acceleration])
        limits = OnlineLimits(np.array([0.6]), np.array([tg2_acceleration]), np.array([jerk]), np.array([0.02]))
        p = v = a = np.zeros(1)
        lags = []
        def target_at(t):
            return (0.5 * acceleration * t * t if t < ramp
                    else 0.5 * acceleration * ramp**2 + cruise * (t - ramp)), min(acceleration * t, cruise)

        for k in range(int(round((ramp + 1.0) / dt))):
            # TG2 is given the target at the step's start and predicts it over the step
            # (at constant speed its fixed point lands on it); the lag is measured
            # against where the target is at the step's end.
            target, target_velocity = target_at(k * dt)
            p, v, a = online_step(p, v, a, np.array([target]), np.array([target_velocity]), limits, dt,
                                  target_max_acceleration=target_max)
            lags.append(target_at((k + 1) * dt)[0] - p[0])
        lags = np.array(lags) * 1e3
        after = lambda s: float(lags[min(len(lags) - 1, int(round((ramp + s) / dt)) - 1)])  # noqa: E731
        rows.append({"object_max_acceleration": object_max_acceleration,
                     "tg2_max_acceleration": tg2_acceleration, "max_lag_mm": round(float(lags.max()), 2),
                     "lag_0_15_s_after_ramp_mm": round(after(0.15), 2),
                     "lag_0_5_s_after_ramp_mm": round(after(0.5), 2)})
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("results/tracking_oracle.json"))
    parser.add_argument("--workers", type=int, default=2)
    arguments = parser.parse_args()
    start = time.perf_counter()
    jobs = [(label, path, overrides, source) for label, path, overrides in SCENARIOS for source in SOURCES]
    rows = []
    with concurrent.futures.ProcessPoolExecutor(max_workers=arguments.workers) as pool:
        futures = [pool.submit(_run, *job) for job in jobs]
        for future in concurrent.futures.as_completed(futures):
            row = future.result()
            rows.append(row)
            print(f"[{len(rows):2d}/{len(jobs)}] {row['scenario']}, {row['source']}: "
                  f"{row['constant_speed_max_mm']} / {row['accelerating_max_mm']} mm", flush=True)
    order = {job[:1] + job[3:]: i for i, job in enumerate(jobs)}
    rows.sort(key=lambda row: order[(row["scenario"], row["source"])])
    alone = tg2_alone()
    result = {"machine": platform.node(), "python": platform.python_version(),
              "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"),
              "wall_time_s": round(time.perf_counter() - start, 1), "runs": rows, "tg2_alone": alone}
    arguments.out.parent.mkdir(parents=True, exist_ok=True)
    arguments.out.write_text(json.dumps(result, indent=2) + "\n")
    print("\n| scenario | " + " | ".join(SOURCES) + " |")
    print("|---|" + "---|" * len(SOURCES))
    for label, _, _ in SCENARIOS:
        cells = []
        for source in SOURCES:
            row = next(r for r in rows if r["scenario"] == label and r["source"] == source)
            cells.append(f"{row['constant_speed_max_mm']} / {row['accelerating_max_mm']}")
        print(f"| {label} | " + " | ".join(cells) + " |")
    for row in rows:
        if row["lag_split_at_constant_speed_max"]:
            split = row["lag_split_at_constant_speed_max"]
            print(f"{row['scenario']}, oracle, at {split['time_s']} s: EE lag along the slide "
                  f"{split['ee_lag_along_slide_mm']} mm, IK output {split['ik_output_lag_along_slide_mm']} mm, "
                  f"modules {split['modules_share_mm']} mm")
    print("\nTG2 alone (target at 0.5 m/s^2 to 219 mm/s, fast_long's, exact position and velocity):")
    for row in alone:
        print(f"  object_max_acceleration {row['object_max_acceleration']}, "
              f"A = {row['tg2_max_acceleration']:.2f} m/s^2: max lag {row['max_lag_mm']} mm, "
              f"{row['lag_0_15_s_after_ramp_mm']} mm 0.15 s and {row['lag_0_5_s_after_ramp_mm']} mm "
              f"0.5 s after the ramp")
    print(f"\nwrote {arguments.out} in {result['wall_time_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
