"""The seed's camera calibration (§6.3, SPEC §5.5) in the simulated cell: the IKP of both
cameras, the OKP, the 3-D reconstruction check, and the repeatability over seeds.
Writes ``calibration.json`` and ``report.md`` (tables in the layout of Tables 6.1 and
6.2, in the seed's units; rendered by
:func:`~optiguide.experiments.calibration_report.render_calibration_report`, which the
console's IKP/OKP modes can show). Used by ``optiguide calibrate``.

The truth the calibration is compared with: Table 6.1's intrinsics (the camera model
projects with them), Table 6.2's camera poses (the reference cell, ``cell.X_OK``), and
for the IKP rig the offset t between the rig frame and the camera, taken from Table
6.1's t rows (**decision**: the seed's rig numbers serve as the simulated rig's truth;
the procedure aims with a drawing that is off by up to 2.3 mm).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np

from optiguide.camera.calibration.extrinsic import (
    ExtrinsicDesign,
    ExtrinsicResult,
    run_extrinsic_calibration,
)
from optiguide.camera.calibration.intrinsic import (
    IntrinsicDesign,
    IntrinsicResult,
    run_intrinsic_calibration,
)
from optiguide.camera.calibration.intrinsic_fit import IKP_PARAMETERS
from optiguide.camera.calibration.measurement import (
    CALIBRATION_SETTLING_TIME,
    CameraCycles,
    calibration_camera,
)
from optiguide.camera.calibration.plan import plan_intrinsic_calibration
from optiguide.camera.calibration.reconstruction import (
    CHECK_CYCLES_PER_POINT,
    CHECK_HALF_EXTENT,
    CHECK_POINTS,
    CHECK_POSITIONS_SEED,
    SEED_RECONSTRUCTION_MM,
    reconstruction_errors,
    reconstruction_positions,
)
from optiguide.camera.optics import TABLE_6_1
from optiguide.camera.parameters import LIGHT_MODELS, StereoCameraParameters, stereo_camera_parameters
from optiguide.cell import reference_cell
from optiguide.errors import ConfigurationError
from optiguide.experiments.calibration_report import render_calibration_report
from optiguide.kinematics import euler_from_rotation, forward_kinematics, orientation_distance
from optiguide.reference import Q_REF

# The camera's light model in a calibration (``--noise``): the camera's own vocabulary
# (optiguide.camera.parameters.LIGHT_MODELS, as the scenario's camera.disturbances), and
# the command line's spellings from before it was shared.
NOISE_MODES = LIGHT_MODELS
NOISE_OLD_SPELLINGS = {"off": "ideal", "quantised": "none"}
NOISE_DESCRIPTIONS = {
    "default": "the default light model (SPEC §5.3: noise, background, reflection, afterglow, "
               "16-bit A/D)",
    "noise_free": "the default light model without its Gaussian A/D noise (background, reflection, "
                  "afterglow, 16-bit A/D)",
    "none": "an ideal camera but for the 16-bit A/D (0.3 µm steps on the chip)",
    "ideal": "an ideal camera (no disturbances, no A/D quantisation)",
}
# Table 6.1's t rows [m]: the true offset between each camera's IKP rig and the camera.
IKP_RIG_OFFSETS = ((0.405, 0.0445, 0.0702), (0.405, 0.0467, 0.0697))
# The seed's repeatability of the intrinsics [%] (§6.3.1).
SEED_REPEATABILITY_PERCENT = 1.2


def calibration_noise(noise: str) -> str:
    """``noise`` in the camera's vocabulary (:data:`NOISE_MODES`); the old spellings "off"
    (now "ideal") and "quantised" (now "none") are accepted."""
    noise = NOISE_OLD_SPELLINGS.get(noise, noise)
    if noise not in NOISE_MODES:
        raise ConfigurationError(f"--noise must be one of {NOISE_MODES} (or the old spellings "
                                 f"{tuple(NOISE_OLD_SPELLINGS)}), got {noise!r}")
    return noise


def camera_model(scenario=None, noise: str = "default") -> tuple[StereoCameraParameters, np.ndarray]:
    """The camera of the cell and the EE's set pose X_OE (4x4).

    ``scenario``: None for the reference cell (q_ref, slide along base y), a Scenario,
    or the path of a scenario file; the cell follows its start joints and slide axis.
    ``noise``: the light model (:func:`calibration_noise`): "default" (SPEC §5.3),
    "none" (no disturbances; the 16-bit A/D still quantises), "ideal" (no disturbances,
    no A/D quantisation).
    """
    noise = calibration_noise(noise)
    if scenario is None:
        q_start, direction = Q_REF, (0.0, 1.0, 0.0)
    else:
        if not hasattr(scenario, "q_start"):
            from optiguide.scenario import load_scenario

            scenario = load_scenario(scenario)
        q_start, direction = scenario.q_start, scenario.slide.direction
    cell = reference_cell(forward_kinematics(q_start), direction)
    return stereo_camera_parameters(cell, noise), cell.X_OE_desired


def default_designs(noise: str, fit_k2: bool = False, cycles_per_point: int | None = None,
                    trajectory_cycles_per_point: int | None = None
                    ) -> tuple[IntrinsicDesign, ExtrinsicDesign, int]:
    """The IKP and OKP designs and the cycles per point of the 3-D check. Without noise
    one cycle per orientation says all there is to say. ``fit_k2``: fit k2 (otherwise
    held at 0); the cycles per point of the IKP's steps a-b and of its trajectory, None
    for the design's."""
    fit = "always" if fit_k2 else "never"
    if calibration_noise(noise) == "default":
        ikp, okp, check = IntrinsicDesign(fit_k2=fit), ExtrinsicDesign(), CHECK_CYCLES_PER_POINT
    else:
        ikp = IntrinsicDesign(cycles_per_point=1, trajectory_cycles_per_point=1, pilot_cycles=1,
                              coarse_cycles_per_point=1, fit_k2=fit)
        okp, check = ExtrinsicDesign(cycles_per_point=1, coarse_cycles_per_point=1), 1
    changes = {name: value for name, value in (("cycles_per_point", cycles_per_point),
               ("trajectory_cycles_per_point", trajectory_cycles_per_point)) if value is not None}
    return dataclasses.replace(ikp, **changes), okp, check


class NegatedNormals:
    """A noise generator whose standard normals are those of ``rng`` negated: the
    antithetic twin of a seed (the same noise with the opposite sign, equally likely).
    Only ``standard_normal`` is offered (all CameraCycles draws); the mean of a run and
    its twin cancels whatever depends linearly on the noise, so the pairs' means measure
    the part that does not (a bias of the noise's own) with a far smaller spread
    (scripts/calibration_seeds.py --antithetic)."""

    def __init__(self, rng: np.random.Generator):
        self._rng = rng

    def standard_normal(self, *args, **kwargs):
        return -self._rng.standard_normal(*args, **kwargs)


def noise_generator(seed, noise_sign: int = 1):
    """The generator seeded with ``seed``, its normals negated for ``noise_sign`` -1."""
    if noise_sign not in (1, -1):
        raise ValueError(f"noise_sign must be +1 or -1, got {noise_sign!r}")
    rng = np.random.default_rng(seed)
    return rng if noise_sign == 1 else NegatedNormals(rng)


def calibrate(config: StereoCameraParameters, X_OE_set: np.ndarray, seed: int,
              intrinsic_design: IntrinsicDesign, extrinsic_design: ExtrinsicDesign,
              say=None, noise_sign: int = 1
              ) -> tuple[list[IntrinsicResult], ExtrinsicResult, CameraCycles]:
    """IKP of both cameras, then the OKP with the recovered intrinsics, all from one
    noise generator seeded with ``seed`` (its normals negated for ``noise_sign`` -1)."""
    cycles = CameraCycles(config, noise_generator(seed, noise_sign))
    intrinsic = [run_intrinsic_calibration(cycles, k, IKP_RIG_OFFSETS[k], intrinsic_design, say)
                 for k in range(2)]
    extrinsic = run_extrinsic_calibration(
        cycles, X_OE_set, tuple(r.intrinsics for r in intrinsic), extrinsic_design, say)
    return intrinsic, extrinsic, cycles


def _true_ikp_vector(camera: int) -> np.ndarray:
    i = TABLE_6_1[camera]
    return np.array([i.focal_length, i.c_x, i.c_y, i.k1, i.k2, *IKP_RIG_OFFSETS[camera]])


def _pose_summary(X: np.ndarray) -> dict:
    return {"position_mm": (X[:3, 3] * 1e3).tolist(),
            "euler_deg": np.degrees(euler_from_rotation(X[:3, :3])).tolist()}


def _wrap_degrees(angles):
    return (np.asarray(angles) + 180.0) % 360.0 - 180.0


def _max_relative_spread(values: np.ndarray) -> list:
    """Per column: max |value - mean| / |mean| over the rows [%]; None where the mean is 0
    (k2 fixed at 0 in every repeat)."""
    mean = values.mean(axis=0)
    spread = np.max(np.abs(values - mean), axis=0)
    return [float(d / abs(m) * 100) if m != 0.0 else None for d, m in zip(spread, mean)]


def _reconstruction_summary(errors: np.ndarray) -> dict:
    return {"max_abs_mm": (np.abs(errors).max(axis=0) * 1e3).tolist(),
            "rms_mm": (np.sqrt(np.mean(errors**2, axis=0)) * 1e3).tolist()}


def run_calibration(scenario=None, out_dir="calibration", noise: str = "default", seed: int = 0,
                    repeats: int = 5, *, intrinsic_design: IntrinsicDesign | None = None,
                    extrinsic_design: ExtrinsicDesign | None = None,
                    check_cycles_per_point: int | None = None, fit_k2: bool = False,
                    settling_time: float | None = None, plan: bool = True,
                    progress: bool = True, noise_sign: int = 1) -> dict:
    """Plans the IKP (the expected standard errors), runs IKP + OKP (seed ``seed``), the
    3-D reconstruction check, and IKP + OKP again for seeds seed+1 .. seed+repeats-1 (the
    repeatability); writes ``out_dir/calibration.json`` and ``out_dir/report.md`` and
    returns the JSON's content. ``scenario``: see :func:`camera_model` (None: the
    reference cell). ``settling_time``: the calibration camera's
    (measurement.CALIBRATION_SETTLING_TIME); the 3-D check with the flange held
    as the loop holds it reads the loop's camera. ``noise_sign`` -1: every noise draw of
    the run negated (the seed's antithetic twin, :class:`NegatedNormals`).
    """
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    noise = calibration_noise(noise)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    say = print if progress else (lambda message: None)
    loop_config, X_OE_set = camera_model(scenario, noise)
    config = calibration_camera(loop_config, CALIBRATION_SETTLING_TIME if settling_time is None
                                else settling_time)
    designs = default_designs(noise, fit_k2)
    intrinsic_design = intrinsic_design or designs[0]
    extrinsic_design = extrinsic_design or designs[1]
    check_cycles = designs[2] if check_cycles_per_point is None else check_cycles_per_point
    wall_start = time.perf_counter()

    plans = None
    if plan and noise != "ideal":
        plans = [plan_intrinsic_calibration(config, k, IKP_RIG_OFFSETS[k], intrinsic_design)
                 for k in range(2)]
        for k, p in enumerate(plans):
            truth = TABLE_6_1[k].k1
            say(f"plan, camera {k + 1}: expected sigma(k1) = "
                f"{p.expected.standard_errors[3] / truth * 100:.2f} % at "
                f"{intrinsic_design.trajectory_cycles_per_point} cycles per trajectory point ("
                + ", ".join(f"{n}: {v / truth * 100:.1f} %"
                            for n, v in p.k1_standard_error_by_trajectory_cycles.items())
                + f"); holding k2 at 0 biases k1 by {p.expected.k2_fixed_bias[3] / truth * 100:+.2f} % "
                f"if k2 = {intrinsic_design.k2_assumed:.0f} m^-4")

    runs = []
    for r in range(repeats):
        say(f"calibration run {r + 1}/{repeats} (noise {noise!r}, seed {seed + r})")
        run_start = time.perf_counter()
        intrinsic, extrinsic, cycles = calibrate(config, X_OE_set, seed + r, intrinsic_design,
                                                 extrinsic_design, say if r == 0 else None,
                                                 noise_sign)
        runs.append((intrinsic, extrinsic, cycles, time.perf_counter() - run_start))
        for k in range(2):
            truth = _true_ikp_vector(k)
            errors = (intrinsic[k].parameter_vector() - truth) / np.abs(truth) * 100
            sigma_k1 = intrinsic[k].standard_errors[3] / abs(truth[3]) * 100
            X_true, X_rec = config.X_OK[k], extrinsic.X_OK[k]
            rotation = math.degrees(orientation_distance(X_rec[:3, :3], X_true[:3, :3]))
            say(f"  camera {k + 1}: f {errors[0]:+.3f} %, c_x {errors[1]:+.3f} %, "
                f"c_y {errors[2]:+.3f} %, k1 {errors[3]:+.2f} ± {sigma_k1:.2f} %, "
                f"k2 {'fitted' if intrinsic[k].k2_fitted else 'held at 0'}, t_z {errors[7]:+.3f} %; "
                f"X_OK {np.linalg.norm(X_rec[:3, 3] - X_true[:3, 3]) * 1e3:.3f} mm, {rotation:.4f} deg")

    intrinsic, extrinsic, cycles, _ = runs[0]
    recovered = tuple(r.intrinsics for r in intrinsic)
    say(f"3-D reconstruction check: {CHECK_POINTS} diode positions, {check_cycles} cycles each")
    p_centre = X_OE_set[:3, :3] @ config.p_EL[intrinsic_design.diode] + X_OE_set[:3, 3]
    points = reconstruction_positions(
        p_centre, CHECK_POINTS, np.asarray(CHECK_HALF_EXTENT),
        np.random.default_rng(CHECK_POSITIONS_SEED), [X[:3, 3] for X in extrinsic.X_OK])
    parameter_sets = {"recovered": (recovered, extrinsic.X_OK),
                      "true": (config.intrinsics, config.X_OK)}
    check_start = cycles.cycles_run
    aimed = reconstruction_errors(cycles, points, X_OE_set[:3, :3], parameter_sets, check_cycles,
                                  True, [X[:3, 3] for X in extrinsic.X_OK],
                                  intrinsic_design.diode)
    check_cycles_run = cycles.cycles_run - check_start
    # As the loop sees the diode: its camera (settling time), the flange at its set
    # orientation, not flipped; noise from the run's seed, apart from the calibration's.
    loop_cycles = CameraCycles(loop_config, noise_generator([seed, 1], noise_sign))
    held = reconstruction_errors(loop_cycles, points, X_OE_set[:3, :3], parameter_sets,
                                 check_cycles, False, None, intrinsic_design.diode)
    check_cycles_run += loop_cycles.cycles_run
    for label, errors in (("calibration protocol", aimed), ("loop's camera, flange as set", held)):
        for name in parameter_sets:
            say(f"  {label}, {name} parameters: max |error| X/Y/Z = "
                + " / ".join(f"{v:.3f}" for v in np.abs(errors[name]).max(axis=0) * 1e3) + " mm")

    wall_time = time.perf_counter() - wall_start
    total_cycles = sum(run[2].cycles_run for run in runs) + loop_cycles.cycles_run
    summary = _summary(config, runs, aimed, held, noise, seed, repeats, intrinsic_design,
                       extrinsic_design, check_cycles, check_cycles_run, wall_time, total_cycles,
                       plans, loop_config.multiplexing.settling_time)
    text = render_calibration_report(summary)
    (out_dir / "calibration.json").write_text(json.dumps(summary, indent=2, allow_nan=False))
    (out_dir / "report.md").write_text(text)
    say(f"wrote calibration.json and report.md to {out_dir} "
        f"({wall_time:.1f} s, {total_cycles} camera cycles)")
    return summary


# Criteria (issue 18): relative error of f, c and t [%], k1 within this many of its
# standard errors of the truth, and without noise every parameter to NOISE_OFF_PERCENT.
K1_WITHIN_SIGMAS = 2.0
NOISE_OFF_PERCENT = 0.1


def parameter_criterion(name: str, noise: str, fitted: bool = True) -> tuple[str, float] | None:
    """(kind, bound) a recovered IKP parameter is judged by: ("percent", bound) on its
    relative error, ("sigmas", bound) on its error over its standard error; None when it
    is not judged (k2 held at 0)."""
    if name == "k2" and not fitted:
        return None
    if calibration_noise(noise) == "ideal":
        return ("percent", NOISE_OFF_PERCENT)
    if name in ("k1", "k2"):
        return ("sigmas", K1_WITHIN_SIGMAS)
    return ("percent", SEED_REPEATABILITY_PERCENT)


def judge(value: float, truth: float, standard_error: float, criterion) -> bool | None:
    if criterion is None:
        return None
    kind, bound = criterion
    if kind == "percent":
        return bool(abs(value - truth) <= bound / 100.0 * abs(truth))
    return bool(abs(value - truth) <= bound * standard_error)


def _summary(config, runs, aimed, held, noise, seed, repeats, intrinsic_design,
             extrinsic_design, check_cycles, check_cycles_run, wall_time, total_cycles,
             plans, loop_settling_time) -> dict:
    intrinsic, extrinsic, _, _ = runs[0]
    cameras = []
    for k in range(2):
        truth = _true_ikp_vector(k)
        result = intrinsic[k]
        values = result.parameter_vector()
        repeated = np.array([run[0][k].parameter_vector() for run in runs])
        repeated_errors = np.array([run[0][k].standard_errors for run in runs])
        spread = _max_relative_spread(repeated)
        expected = None if plans is None else plans[k].expected
        parameters = {}
        for i, name in enumerate(IKP_PARAMETERS):
            fitted = name != "k2" or result.k2_fitted
            criterion = parameter_criterion(name, noise, fitted)
            standard_error = float(result.standard_errors[i])
            parameters[name] = {
                "true": float(truth[i]), "recovered": float(values[i]),
                "error": float(values[i] - truth[i]),
                "relative_error_percent": float((values[i] - truth[i]) / abs(truth[i]) * 100),
                "standard_error": standard_error,
                "relative_standard_error_percent": standard_error / abs(truth[i]) * 100,
                "expected_standard_error": None if expected is None or not fitted
                else float(expected.standard_errors[i]),
                "expected_k2_held_bias": None if expected is None or result.k2_fitted
                else float(expected.k2_fixed_bias[i]),
                "fitted": bool(fitted),
                "criterion": None if criterion is None else {"kind": criterion[0], "bound": criterion[1]},
                "pass": judge(values[i], truth[i], standard_error, criterion),
                "repeats_recovered": repeated[:, i].tolist(),
                "repeats_standard_error": repeated_errors[:, i].tolist(),
                "repeats_pass": [judge(v, truth[i], e, criterion)
                                 for v, e in zip(repeated[:, i], repeated_errors[:, i])],
                "repeatability_percent": spread[i],
                "max_relative_error_over_repeats_percent": float(
                    np.max(np.abs(repeated[:, i] - truth[i])) / abs(truth[i]) * 100),
                "unit": {"k1": "m^-2", "k2": "m^-4"}.get(name, "m"),
            }
        if result.k2_fitted:
            k2 = parameters["k2"]
            k2["distinguishable_from_zero"] = bool(abs(k2["recovered"]) > 2.0 * k2["standard_error"])
        X_true, X_rec = config.X_OK[k], extrinsic.X_OK[k]
        positions = np.array([run[1].X_OK[k][:3, 3] for run in runs])
        rotations = [run[1].X_OK[k][:3, :3] for run in runs]
        mean_position = positions.mean(axis=0)
        extrinsics = {
            "true": _pose_summary(X_true), "recovered": _pose_summary(X_rec),
            "position_error_mm": ((X_rec[:3, 3] - X_true[:3, 3]) * 1e3).tolist(),
            "position_error_norm_mm": float(np.linalg.norm(X_rec[:3, 3] - X_true[:3, 3]) * 1e3),
            "rotation_error_deg": math.degrees(orientation_distance(X_rec[:3, :3], X_true[:3, :3])),
            "euler_error_deg": _wrap_degrees(
                np.degrees(euler_from_rotation(X_rec[:3, :3]) - euler_from_rotation(X_true[:3, :3]))
            ).tolist(),
            "okp_chip_rms_um": extrinsic.chip_rms(k) * 1e6,
            "standard_errors": {"rotation_deg": np.degrees(extrinsic.standard_errors[k][:3]).tolist(),
                                "position_mm": (extrinsic.standard_errors[k][3:] * 1e3).tolist()},
            "repeats_position_error_mm": [float(np.linalg.norm(p - X_true[:3, 3]) * 1e3) for p in positions],
            "repeats_rotation_error_deg": [math.degrees(orientation_distance(R, X_true[:3, :3]))
                                           for R in rotations],
            "repeatability_position_mm": float(np.max(np.linalg.norm(positions - mean_position, axis=1)) * 1e3),
            "repeatability_rotation_deg": float(max(
                math.degrees(orientation_distance(R, rotations[0])) for R in rotations)),
        }
        radius = _largest_trajectory_radius(result, intrinsic_design)
        camera = {
            "camera": k + 1,
            "intrinsics": parameters,
            "k2_fitted": bool(result.k2_fitted),
            "k2_fitted_in_repeats": [bool(run[0][k].k2_fitted) for run in runs],
            "k2_all_eight": result.steps["k2_all_eight"],
            "k2_all_eight_standard_error": result.steps["k2_all_eight_standard_error"],
            "distortion_at_largest_radius_um": {
                "radius_mm": radius * 1e3,
                "k1_term": abs(TABLE_6_1[k].k1) * radius**3 * 1e6,
                "k2_term": abs(TABLE_6_1[k].k2) * radius**5 * 1e6,
            },
            "ikp_steps": result.steps,
            "ikp_points": result.points, "ikp_cycles": result.cycles,
            "ikp_chip_rms_um": result.chip_rms * 1e6,
            "ikp_chip_max_um": float(np.abs(result.chip_residuals).max() * 1e6),
            "ikp_reduced_chi_square": float(result.fit.cost / max(result.fit.jacobian.shape[0]
                                                                  - np.count_nonzero(result.standard_errors), 1)),
            "ikp_trajectory_distance_mm": [float(v) for v in np.linalg.norm(
                result.p_W[np.array(result.point_steps) == "c"] + result.offset, axis=1) * 1e3],
            "extrinsics": extrinsics,
        }
        if plans is not None:
            camera["plan"] = {
                "k1_standard_error_by_trajectory_cycles": {
                    str(n): v for n, v in plans[k].k1_standard_error_by_trajectory_cycles.items()},
                "k2_assumed": plans[k].expected.k2_assumed,
            }
        cameras.append(camera)
    reconstruction = {
        "points": int(len(aimed["recovered"])),
        "cycles_per_point": check_cycles,
        "seed_max_abs_mm": list(SEED_RECONSTRUCTION_MM),
        "calibration_protocol": {name: _reconstruction_summary(e) for name, e in aimed.items()},
        "flange_at_set_orientation": {name: _reconstruction_summary(e) for name, e in held.items()},
    }
    recovered_check = reconstruction["calibration_protocol"]["recovered"]["max_abs_mm"]
    reconstruction["pass"] = [bool(v <= s) for v, s in zip(recovered_check, SEED_RECONSTRUCTION_MM)]
    judged = {f"camera{cam['camera']}.{name}": p["pass"]
              for cam in cameras for name, p in cam["intrinsics"].items() if p["pass"] is not None}
    return {
        "noise": noise, "noise_description": NOISE_DESCRIPTIONS[noise],
        "seed": seed, "repeats": repeats,
        "wall_time_s": wall_time, "camera_cycles": total_cycles,
        "camera_cycles_3d_check": check_cycles_run,
        "run_times_s": [run[3] for run in runs],
        "settling_time_s": {"calibration": config.multiplexing.settling_time, "loop": loop_settling_time},
        "design": {
            "intrinsic": _design_dict(intrinsic_design),
            "extrinsic": _design_dict(extrinsic_design),
        },
        "cameras": cameras,
        "reconstruction": reconstruction,
        "targets": {
            "parameters_pass": judged,
            "reconstruction_within_seed": reconstruction["pass"],
            "all_pass": bool(all(judged.values()) and all(reconstruction["pass"])),
        },
    }


def _design_dict(design) -> dict:
    return {f.name: getattr(design, f.name) for f in dataclasses.fields(design)}


def _largest_trajectory_radius(result, design: IntrinsicDesign) -> float:
    """Largest distance from the principal point of a trajectory target on the chip [m]."""
    half = result.intrinsics.half_size
    i = result.intrinsics
    return max(math.hypot(u * half - i.c_x, v * half - i.c_y) for u, v in design.trajectory_chip_points)
