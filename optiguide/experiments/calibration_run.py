"""The seed's camera calibration (§6.3, SPEC §5.5) in the simulated cell: the IKP of both
cameras, the OKP, the 3-D reconstruction check, and the repeatability over seeds.
Writes ``calibration.json`` and ``report.md`` (tables in the layout of Tables 6.1 and
6.2, in the seed's units; rendered by :func:`render_calibration_report`, which the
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
    reconstruction_errors,
    reconstruction_positions,
)
from optiguide.camera.optics import TABLE_6_1
from optiguide.camera.psd import PsdConfig
from optiguide.camera.stereo_camera import Disturbances, StereoCameraConfig
from optiguide.cell import reference_cell
from optiguide.kinematics import euler_from_rotation, forward_kinematics, orientation_distance
from optiguide.reference import Q_REF

NOISE_MODES = ("default", "off", "quantised")
NOISE_DESCRIPTIONS = {
    "default": "the default light model (SPEC §5.3: noise, background, reflection, afterglow, "
               "16-bit A/D)",
    "off": "an ideal camera (no disturbances, no A/D quantisation)",
    "quantised": "an ideal camera but for the 16-bit A/D (0.3 µm steps on the chip)",
}
# Table 6.1's t rows [m]: the true offset between each camera's IKP rig and the camera.
IKP_RIG_OFFSETS = ((0.405, 0.0445, 0.0702), (0.405, 0.0467, 0.0697))
# The seed's 3-D reconstruction errors, max |error| in X, Y, Z [mm] (end of §6.3.1).
SEED_RECONSTRUCTION_MM = (0.11, 0.13, 0.21)
# The seed's repeatability of the intrinsics [%] (§6.3.1).
SEED_REPEATABILITY_PERCENT = 1.2
# The 3-D check: points, half edges of the test box around the diode's set position
# (x, y, z in O) [m], and its seed (fixed, so all noise seeds test the same points).
CHECK_POINTS = 20
# Cycles per position of the 3-D check (at the default noise). **Decision** (issue 18):
# 40; the calibration camera's 10 ms settling leaves 1.26x the noise per cycle of the
# loop's, and with 20 the check's own noise (true parameters) reached 0.071 mm in X.
CHECK_CYCLES_PER_POINT = 40
CHECK_HALF_EXTENT = (0.020, 0.020, 0.015)
CHECK_POSITIONS_SEED = 12345
# Display units of Table 6.1 (cm for chip quantities, mm for the offsets).
_TABLE_6_1_UNITS = {
    "focal_length": ("Brennweite f", "cm", 1e2),
    "c_x": ("Hauptpunkt c_x", "cm", 1e2),
    "c_y": ("Hauptpunkt c_y", "cm", 1e2),
    "k1": ("Linsenverzerrung k1", "cm^-2", 1e-4),
    "k2": ("Linsenverzerrung k2", "cm^-4", 1e-8),
    "t_x": ("Verschiebung t_x", "mm", 1e3),
    "t_y": ("Verschiebung t_y", "mm", 1e3),
    "t_z": ("Verschiebung t_z", "mm", 1e3),
}


def camera_model(scenario=None, noise: str = "default") -> tuple[StereoCameraConfig, np.ndarray]:
    """The camera of the cell and the EE's set pose X_OE (4x4).

    ``scenario``: None for the reference cell (q_ref, slide along base y), a Scenario,
    or the path of a scenario file; the cell follows its start joints and slide axis.
    ``noise``: "default" (the light model of SPEC §5.3), "off" (ideal: no disturbances,
    no A/D quantisation), "quantised" (ideal but for the 16-bit A/D).
    """
    if noise not in NOISE_MODES:
        raise ValueError(f"noise must be one of {NOISE_MODES}, got {noise!r}")
    if scenario is None:
        q_start, direction = Q_REF, (0.0, 1.0, 0.0)
    else:
        if not hasattr(scenario, "q_start"):
            from optiguide.scenario import load_scenario

            scenario = load_scenario(scenario)
        q_start, direction = scenario.q_start, scenario.slide.direction
    cell = reference_cell(forward_kinematics(q_start), direction)
    disturbances = Disturbances() if noise == "default" else Disturbances.none()
    psd = PsdConfig(adc_bits=0) if noise == "off" else PsdConfig()
    config = StereoCameraConfig(TABLE_6_1, cell.X_OK, cell.p_EL, psd=psd,
                                disturbances=disturbances)
    return config, cell.X_OE_desired


def default_designs(noise: str, fit_k2: bool = False, cycles_per_point: int | None = None,
                    trajectory_cycles_per_point: int | None = None
                    ) -> tuple[IntrinsicDesign, ExtrinsicDesign, int]:
    """The IKP and OKP designs and the cycles per point of the 3-D check. Without noise
    one cycle per orientation says all there is to say. ``fit_k2``: fit k2 (otherwise
    held at 0); the cycles per point of the IKP's steps a-b and of its trajectory, None
    for the design's."""
    fit = "always" if fit_k2 else "never"
    if noise == "default":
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


def calibrate(config: StereoCameraConfig, X_OE_set: np.ndarray, seed: int,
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
    if plan and noise != "off":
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
                       plans, loop_config.settling_time)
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
    if noise == "off":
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
        "settling_time_s": {"calibration": config.settling_time, "loop": loop_settling_time},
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


# --- the report ---------------------------------------------------------------------

def _percent(value: float, sign: bool = True) -> str:
    """Percentages: 3 decimals, or 2 significant digits when that would print 0.000."""
    if value != 0.0 and abs(value) < 5e-4:
        return f"{value:+.1e}" if sign else f"{value:.1e}"
    return f"{value:+.3f}" if sign else f"{value:.3f}"


def _fmt(value: float, unit_scale: float, name: str) -> str:
    v = value * unit_scale
    if name in ("k1", "k2"):
        return f"{v:.3e}"
    if abs(v) < 1e-3 and v != 0.0:
        return f"{v:.2e}"
    if name in ("t_x", "t_y", "t_z"):
        return f"{v:.3f}"
    return f"{v:.5f}"


def _verdict_cell(value) -> str:
    return "-" if value is None else ("pass" if value else "**fail**")


def _criterion_text(criterion) -> str:
    if criterion is None:
        return "held at 0, not judged"
    if criterion["kind"] == "percent":
        return f"|rel. error| <= {criterion['bound']:g} %"
    return f"|error| <= {criterion['bound']:g} σ"


def render_calibration_report(s: dict) -> str:
    """The calibration report (markdown) from the content of calibration.json (what
    :func:`run_calibration` returns): Tables 6.1 and 6.2 in the seed's layout and units,
    each parameter with its true and recovered value, standard error, relative error and
    pass/fail against its criterion; the plan; the 3-D check. Pure: the console's IKP/OKP
    modes show the same text."""
    cams = s["cameras"]
    design = s["design"]["intrinsic"]
    lines = [
        "# Camera calibration (seed §6.3): IKP and OKP in the simulated cell",
        "",
        f"Noise: **{s['noise']}**, {s['noise_description']}; seed {s['seed']}, "
        f"{s['repeats']} repeat(s) (seeds "
        f"{s['seed']}..{s['seed'] + s['repeats'] - 1}); {s['camera_cycles']} camera cycles "
        f"(100 ms each) simulated in {s['wall_time_s']:.1f} s. Relative errors are against "
        "the truth the camera model projects with (Table 6.1, Table 6.2, and the IKP rig's "
        "offset t, taken from Table 6.1's t rows). Cycles per position: IKP "
        f"{design['cycles_per_point']} (steps a, b) and {design['trajectory_cycles_per_point']} "
        f"(trajectory, {len(design['trajectory_chip_points'])} chip targets x "
        f"{len(design['trajectory_distance_factors'])} distances, placement "
        f"'{design['trajectory_placement']}'), OKP "
        f"{s['design']['extrinsic']['cycles_per_point']} per camera; each position measured "
        "with the flange's axis aimed at the lens and in two orientations 180 deg apart; "
        f"settling time {s['settling_time_s']['calibration'] * 1e3:.0f} ms (the loop's: "
        f"{s['settling_time_s']['loop'] * 1e3:.0f} ms). k2: "
        f"{'fitted' if design['fit_k2'] == 'always' else 'held at 0' if design['fit_k2'] == 'never' else 'fitted if significant'}.",
        "",
        "## Inner parameters (layout of Table 6.1)",
        "",
    ]
    for cam in cams:
        lines += [f"Camera {cam['camera']}:", "",
                  "| Parameter | Unit | true | recovered | standard error | expected s.e. "
                  "| rel. error % | criterion | verdict |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for name, (label, unit, scale) in _TABLE_6_1_UNITS.items():
            p = cam["intrinsics"][name]
            held = not p["fitted"]
            expected = p.get("expected_standard_error")
            lines.append("| " + " | ".join([
                label, unit, _fmt(p["true"], scale, name),
                "0 (held)" if held else _fmt(p["recovered"], scale, name),
                "-" if held else _fmt(p["standard_error"], scale, name),
                "-" if expected is None else _fmt(expected, scale, name),
                "-" if held else _percent(p["relative_error_percent"]),
                _criterion_text(p["criterion"]), _verdict_cell(p["pass"])]) + " |")
        lines.append("")
    for cam in cams:
        steps = cam["ikp_steps"]
        k1 = cam["intrinsics"]["k1"]
        distances = cam["ikp_trajectory_distance_mm"]
        lines.append(
            f"Camera {cam['camera']}: {cam['ikp_points']} IKP points, {cam['ikp_cycles']} cycles; "
            f"chip residual rms {cam['ikp_chip_rms_um']:.2f} µm (max {cam['ikp_chip_max_um']:.2f} µm), "
            f"reduced χ² {cam['ikp_reduced_chi_square']:.2f}; trajectory "
            f"{min(distances):.0f}-{max(distances):.0f} mm from the lens. k1 = "
            f"{k1['recovered']:.2f} ± {k1['standard_error']:.2f} m^-2 (truth {k1['true']:.1f}; "
            f"{k1['relative_error_percent']:+.2f} % ± {k1['relative_standard_error_percent']:.2f} %). "
            f"Linear steps before the joint refinement: f = {steps['a_focal_length'] * 1e2:.5f} cm, "
            f"t_z = {steps['a_t_z'] * 1e3:.2f} mm (eq. 6.36); c = ({steps['b_c_x'] * 1e2:.5f}, "
            f"{steps['b_c_y'] * 1e2:.5f}) cm (eq. 6.40-6.41).")
        if cam["k2_fitted"]:
            k2 = cam["intrinsics"]["k2"]
            lines.append(
                f"  k2 = {k2['recovered']:.0f} ± {k2['standard_error']:.0f} m^-4 (truth "
                f"{k2['true']:.0f}): {'distinguishable' if k2['distinguishable_from_zero'] else 'not distinguishable'}"
                " from 0 at 2σ.")
        else:
            d = cam["distortion_at_largest_radius_um"]
            bias = k1.get("expected_k2_held_bias")
            lines.append(
                f"  k2 held at 0: its whole effect at the trajectory's largest radius "
                f"({d['radius_mm']:.1f} mm) is {d['k2_term']:.2f} µm (k1's: {d['k1_term']:.1f} µm); "
                f"fitted freely it came out {cam['k2_all_eight']:.0f} ± "
                f"{cam['k2_all_eight_standard_error']:.0f} m^-4"
                + ("" if bias is None else
                   f"; holding it at 0 biases k1 by {bias / k1['true'] * 100:+.2f} % if k2 = "
                   f"{cam['plan']['k2_assumed']:.0f} m^-4 (plan)") + ".")
    if "plan" in cams[0]:
        cycles = list(cams[0]["plan"]["k1_standard_error_by_trajectory_cycles"])
        lines += ["", "## The plan: expected σ(k1) against cycles per trajectory point", "",
                  "| Camera | " + " | ".join(cycles) + " |",
                  "|---" * (len(cycles) + 1) + "|"]
        for cam in cams:
            truth = cam["intrinsics"]["k1"]["true"]
            lines.append(f"| {cam['camera']} | " + " | ".join(
                f"{v / truth * 100:.2f} %" for v in cam["plan"]["k1_standard_error_by_trajectory_cycles"].values())
                + " |")
    lines += ["", "## Camera poses in the object frame (layout of Table 6.2)", "",
              "| Parameter | Unit | K1 true | K1 recovered | K1 error | K1 s.e. | K2 true | K2 recovered "
              "| K2 error | K2 s.e. |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    labels = [("Verschiebung t_x", "mm"), ("Verschiebung t_y", "mm"), ("Verschiebung t_z", "mm"),
              ("Orientierung α", "deg"), ("Orientierung β", "deg"), ("Orientierung γ", "deg")]
    for i, (label, unit) in enumerate(labels):
        row = [label, unit]
        for cam in cams:
            e = cam["extrinsics"]
            key = "position_mm" if i < 3 else "euler_deg"
            j = i % 3
            error = e["position_error_mm"][j] if i < 3 else e["euler_error_deg"][j]
            # Standard errors: of the position, and of the rotation vector (in K) for the angles.
            se = e["standard_errors"]["position_mm" if i < 3 else "rotation_deg"][j]
            row += [f"{e['true'][key][j]:.3f}", f"{e['recovered'][key][j]:.3f}", f"{error:+.4f}",
                    f"{se:.4f}"]
        lines.append("| " + " | ".join(row) + " |")
    lines += ["", "(Angles' standard errors: of the rotation vector's components in K.)", ""]
    for cam in cams:
        e = cam["extrinsics"]
        lines.append(
            f"Camera {cam['camera']}: position error {e['position_error_norm_mm']:.3f} mm, rotation "
            f"error {e['rotation_error_deg']:.4f} deg; OKP chip residual rms {e['okp_chip_rms_um']:.2f} µm; "
            f"over the repeats the position stays within {e['repeatability_position_mm']:.3f} mm of its "
            f"mean and the rotation within {e['repeatability_rotation_deg']:.4f} deg of the first run's.")
    rec = s["reconstruction"]
    lines += ["", "## 3-D reconstruction check (end of §6.3.1)", "",
              f"The diode at {rec['points']} positions in a box of ±{CHECK_HALF_EXTENT[0] * 1e3:.0f} x "
              f"±{CHECK_HALF_EXTENT[1] * 1e3:.0f} x ±{CHECK_HALF_EXTENT[2] * 1e3:.0f} mm (O's x, y, z) "
              f"around its set position, {rec['cycles_per_point']} cycles each, triangulated "
              "(eq. 6.63-6.65) and compared with the true position.", "",
              "| Measured as | Parameters | max X mm | max Y mm | max Z mm | rms X mm | rms Y mm | rms Z mm |",
              "|---|---|---|---|---|---|---|---|"]
    for key, label in (("calibration_protocol", "calibration protocol (flange aimed at each lens, flipped)"),
                       ("flange_at_set_orientation", "the loop's camera, flange at its set orientation")):
        for name in ("recovered", "true"):
            r = rec[key][name]
            lines.append(f"| {label} | {name} | " + " | ".join(f"{v:.3f}" for v in r["max_abs_mm"])
                         + " | " + " | ".join(f"{v:.3f}" for v in r["rms_mm"]) + " |")
    lines.append(f"| seed | - | {SEED_RECONSTRUCTION_MM[0]} | {SEED_RECONSTRUCTION_MM[1]} | "
                 f"{SEED_RECONSTRUCTION_MM[2]} | | | |")
    lines.append(f"| verdict (recovered, calibration protocol) | | "
                 + " | ".join(_verdict_cell(v) for v in rec["pass"]) + " | | | |")
    lines += ["", "## Verdict", ""]
    lines += _verdict(s)
    return "\n".join(lines) + "\n"


def _verdict(s: dict) -> list[str]:
    out = []
    for cam in s["cameras"]:
        failed = [name for name, p in cam["intrinsics"].items() if p["pass"] is False]
        judged = [name for name, p in cam["intrinsics"].items() if p["pass"] is not None]
        out.append(f"- Camera {cam['camera']}: {len(judged) - len(failed)} of {len(judged)} judged "
                   "parameters pass" + (f"; **failed**: {', '.join(failed)}" if failed else "") + ".")
        if s["repeats"] > 1:
            for name, p in cam["intrinsics"].items():
                passes = [v for v in p["repeats_pass"] if v is not None]
                if passes and not all(passes):
                    out.append(f"  - {name}: passes in {sum(passes)} of {len(passes)} repeats.")
    rec = s["reconstruction"]["calibration_protocol"]["recovered"]["max_abs_mm"]
    ok = all(s["reconstruction"]["pass"])
    out.append(
        f"- 3-D reconstruction with the recovered parameters: max |error| "
        f"{rec[0]:.3f} / {rec[1]:.3f} / {rec[2]:.3f} mm in X / Y / Z, "
        f"{'within' if ok else '**outside**'} the seed's 0.11 / 0.13 / 0.21 mm.")
    held_true = s["reconstruction"]["flange_at_set_orientation"]["true"]["max_abs_mm"]
    aimed_true = s["reconstruction"]["calibration_protocol"]["true"]["max_abs_mm"]
    if max(held_true) > max(aimed_true) + 0.02:
        out.append(
            f"- The loop's camera with the flange at its set orientation adds systematic errors "
            f"(reflection, afterglow at its shorter settling time) that no calibration removes: even "
            f"with the true parameters the max |error| is {held_true[0]:.3f} / {held_true[1]:.3f}"
            f" / {held_true[2]:.3f} mm (calibration protocol: {aimed_true[0]:.3f} / "
            f"{aimed_true[1]:.3f} / {aimed_true[2]:.3f} mm).")
    return out
