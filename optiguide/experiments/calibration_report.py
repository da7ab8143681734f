"""The calibration report (seed §6.3): the markdown of ``report.md`` from the content of
``calibration.json`` (what :func:`~optiguide.experiments.calibration_run.run_calibration`
writes and returns), in the layout and units of Tables 6.1 and 6.2. Pure: the console's
IKP/OKP modes show the same text.
"""

from __future__ import annotations

from optiguide.camera.calibration.reconstruction import CHECK_HALF_EXTENT, SEED_RECONSTRUCTION_MM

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
    lines.append("| verdict (recovered, calibration protocol) | | "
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
