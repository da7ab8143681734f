"""Camera calibration (seed §6.3, SPEC §5.5): the IKP and OKP recover the parameters the
camera model was given, through the same camera model the closed loop uses.

Targets: noise off, every parameter to 0.1 % (poses to 0.05 mm / 0.01 deg); default
light model, the seed's 1.2 % and its 3-D reconstruction errors (0.11 / 0.13 / 0.21 mm).
Where the default light model does not allow 1.2 %, the test asserts what was measured
over 20 noise seeds and says why (see the module docstring of
``optiguide.camera.calibration`` and the calibration report):

* k2's whole effect at the trajectory's largest radius is 0.4-0.7 µm, under the chip
  noise (~13 µm per cycle): it is not determinable and is fixed at 0;
* k1's whole effect there is 53-77 µm: over 20 seeds k1 came out +6.0 ± 5.8 % (camera
  1) and +3.8 ± 3.1 % (camera 2), max 14.4 %; the bias is what the light model's
  systematic errors leave (~1-3 µm at the chip's corners);
* c_y of camera 1 is only 100 µm, so 1.2 % of it is 1.2 µm, under the noise of the
  principal point (over 20 seeds std 1.6 µm, max 4.0 µm; camera 2: max 5.5 µm, which is
  0.7 % of its 800 µm). The test bounds the absolute error instead.

Measured over seeds 0-19 (one run each) besides: f <= 0.53 %, c_x <= 0.50 %, t <= 0.81 %,
X_OK <= 0.60 mm and <= 0.15 deg, 3-D check max 0.079 / 0.103 / 0.118 mm.
"""

import dataclasses
import json

import numpy as np
import pytest
from numpy.testing import assert_array_less

from optiguide.camera.calibration import (
    CALIBRATION_DIODE,
    CameraCycles,
    IntrinsicDesign,
    aimed_rotation,
    diode_poses,
    focal_length_and_depth_offset,
    ikp_jacobian,
    ikp_residuals,
    ikp_rig_pose,
    numeric_jacobian,
    principal_point_and_offset,
    solve_camera_pose,
)
from optiguide.camera.optics import TABLE_6_1, project
from optiguide.camera.psd import PsdConfig
from optiguide.camera.stereo_camera import Disturbances, StereoCameraConfig
from optiguide.experiments.calibration_run import (
    IKP_RIG_OFFSETS,
    SEED_RECONSTRUCTION_MM,
    camera_model,
    run_calibration,
)
from optiguide.kinematics import rotation_from_euler

INTRINSICS = ("focal_length", "c_x", "c_y", "k1", "k2", "t_x", "t_y", "t_z")


@pytest.fixture(scope="module")
def noise_off(tmp_path_factory):
    return run_calibration(None, tmp_path_factory.mktemp("calibration_off"), noise="off",
                           repeats=1, progress=False)


@pytest.fixture(scope="module")
def default_noise(tmp_path_factory):
    out = tmp_path_factory.mktemp("calibration_default")
    return out, run_calibration(None, out, noise="default", seed=0, repeats=2, progress=False)


def test_noise_off_recovers_every_parameter(noise_off):
    for camera in noise_off["cameras"]:
        for name in INTRINSICS:
            p = camera["intrinsics"][name]
            assert abs(p["relative_error_percent"]) < 0.1, (
                f"camera {camera['camera']} {name}: recovered {p['recovered']}, true {p['true']}: "
                "an ideal camera must give the parameters back")
        assert camera["k2_fitted"], "without noise k2 is significant and must be fitted"
        e = camera["extrinsics"]
        assert_array_less(np.abs(e["position_error_mm"]), 0.05,
                          err_msg=f"camera {camera['camera']}: X_OK position off by more than 0.05 mm")
        assert e["rotation_error_deg"] < 0.01, f"camera {camera['camera']}: X_OK rotation off"
    for name, errors in noise_off["reconstruction"]["calibration_protocol"].items():
        assert_array_less(errors["max_abs_mm"], 1e-6, err_msg=f"3-D check with {name} parameters")


def test_default_noise_intrinsics_within_the_seeds_repeatability_where_observable(default_noise):
    _, summary = default_noise
    # Per camera: the parameters that meet 1.2 % (measured over 20 seeds: f <= 0.53 %,
    # c_x <= 0.50 %, t <= 0.81 %; camera 2's c_y <= 0.69 %).
    observable = {1: ("focal_length", "c_x", "t_x", "t_y", "t_z"),
                  2: ("focal_length", "c_x", "c_y", "t_x", "t_y", "t_z")}
    for camera in summary["cameras"]:
        k = camera["camera"]
        for name in observable[k]:
            p = camera["intrinsics"][name]
            assert p["max_relative_error_over_repeats_percent"] <= 1.2, (
                f"camera {k} {name}: {p['repeats_recovered']} vs true {p['true']}")
            assert p["repeatability_percent"] <= 1.2, f"camera {k} {name}: repeatability"
        # Not observable to 1.2 % with this noise (module docstring): what was measured.
        k1 = camera["intrinsics"]["k1"]
        assert k1["max_relative_error_over_repeats_percent"] <= 25.0, (
            f"camera {k} k1 {k1['repeats_recovered']} vs {k1['true']}: beyond the measured "
            "scatter (max 14 % over 20 seeds)")
        assert not any(camera["k2_fitted_in_repeats"]), (
            f"camera {k}: k2 (effect < 1 µm on the chip) must not pass the significance test")
        assert camera["distortion_at_largest_radius_um"]["k2_term"] < 1.0
        c_y = camera["intrinsics"]["c_y"]
        assert abs(c_y["error"]) < 6e-6, (
            f"camera {k} c_y off by {c_y['error'] * 1e6:.2f} µm (measured: within 5.5 µm)")


def test_default_noise_3d_reconstruction_within_the_seeds_errors(default_noise):
    _, summary = default_noise
    errors = summary["reconstruction"]["calibration_protocol"]["recovered"]["max_abs_mm"]
    assert_array_less(errors, SEED_RECONSTRUCTION_MM,
                      err_msg="max |error| X/Y/Z with the recovered parameters vs the seed's")
    for camera in summary["cameras"]:
        e = camera["extrinsics"]
        # Measured over 20 seeds: <= 0.60 mm, <= 0.15 deg. The OKP pose absorbs the
        # intrinsics' errors (an error of f and t_z moves the camera along its axis).
        assert e["position_error_norm_mm"] < 1.0, f"camera {camera['camera']} X_OK position"
        assert e["rotation_error_deg"] < 0.3, f"camera {camera['camera']} X_OK rotation"


def test_report_and_json_are_written(default_noise):
    out, summary = default_noise
    assert json.loads((out / "calibration.json").read_text())["cameras"][0]["camera"] == 1
    report = (out / "calibration_report.md").read_text()
    for heading in ("layout of Table 6.1", "layout of Table 6.2", "3-D reconstruction", "Verdict"):
        assert heading in report, f"report lacks '{heading}'"
    assert "not determinable" in report, "the report must say that k2 was not determined"
    # Table 6.1's units: f in cm.
    assert "| Brennweite f | cm | 0.98000 |" in report


def test_degenerate_design_is_refused():
    with pytest.raises(ValueError, match="one depth|distinct depth"):
        IntrinsicDesign(displacement_depths=(0.12, 0.12, 0.12), axis_depths=(0.12,) * 5,
                        trajectory_depth=0.12)
    with pytest.raises(ValueError, match="offset c_x and the term f t_x"):
        IntrinsicDesign(axis_depths=(0.13,) * 5)
    # The solvers refuse one-depth data too, whoever built it.
    with pytest.raises(ValueError, match="f / \\(z \\+ t_z\\)"):
        focal_length_and_depth_offset([0.05, 0.05], [0.02, 0.02], [0.002, 0.002])
    with pytest.raises(ValueError, match="same constant"):
        principal_point_and_offset(np.array([[0.0, 0.0, 0.05]] * 5), np.zeros((5, 2)), 0.0098, 0.07)


def test_ikp_jacobian_matches_finite_differences():
    rng = np.random.default_rng(1)
    p_W = rng.uniform(-0.05, 0.05, (10, 3)) + [-0.4, -0.04, 0.03]
    chip = rng.uniform(-0.009, 0.009, (10, 2))
    theta = np.array([0.0098, -0.0013, 0.0001, 24.0, 1000.0, 0.405, 0.0445, 0.0702])
    # eq. 6.44 is linear in k1, k2: large steps there are exact and avoid round-off.
    steps = np.array([1e-8, 1e-8, 1e-8, 1.0, 1e4, 1e-7, 1e-7, 1e-7])
    J = ikp_jacobian(theta, p_W, chip)
    J_numeric = numeric_jacobian(lambda t: ikp_residuals(t, p_W, chip), theta, steps)
    # Column by column, relative to the column's size (their scales differ by 1e10).
    for i, name in enumerate(("f", "c_x", "c_y", "k1", "k2", "t_x", "t_y", "t_z")):
        scale = np.abs(J[:, i]).max()
        np.testing.assert_allclose(J[:, i] / scale, J_numeric[:, i] / scale, atol=1e-6,
                                   err_msg=f"analytic IKP Jacobian vs central differences, d/d{name}")


@pytest.mark.parametrize("coplanar", [True, False], ids=["octagon", "three_heights"])
def test_camera_pose_round_trip(coplanar):
    """solve_camera_pose from exact projections gives X_OK back (homography and DLT
    starts)."""
    X_OK = np.eye(4)
    X_OK[:3, :3] = rotation_from_euler(*np.radians([36.0, 5.0, -179.0]))
    X_OK[:3, 3] = [0.001, -0.068, 0.038]
    centre = X_OK[:3, 3] + 0.11 * X_OK[:3, 2]
    angles = np.arange(8) * np.pi / 4
    ring = np.column_stack([0.018 * np.cos(angles), 0.018 * np.sin(angles), np.zeros(8)])
    heights = [0.0] if coplanar else [-0.01, 0.0, 0.01]
    p_O = np.vstack([centre + ring + [0.0, 0.0, h] for h in heights])
    p_K = (p_O - X_OK[:3, 3]) @ X_OK[:3, :3]
    x_s, y_s, on_chip = project(p_K, TABLE_6_1[0])
    assert on_chip.all()
    X_est, fit = solve_camera_pose(p_O, np.column_stack([x_s, y_s]), TABLE_6_1[0])
    np.testing.assert_allclose(X_est[:3, 3], X_OK[:3, 3], atol=1e-9, err_msg="position")
    np.testing.assert_allclose(X_est[:3, :3], X_OK[:3, :3], atol=1e-9, err_msg="rotation")
    assert fit.converged


def test_aiming_and_flipping_cancel_reflection_and_afterglow():
    """The measurement protocol's reason (calibration module docstring): L4's reflection
    and L3's afterglow pull L4's chip point by tens of µm at the chip's corner when the
    flange looks along the optical axis; aimed at the lens and flipped, by < 3 µm."""
    disturbances = Disturbances(noise_xy=0.0, noise_sum=0.0, background_power=0.0)
    config, _ = camera_model(None, "off")
    config = StereoCameraConfig(config.intrinsics, config.X_OK, config.p_EL,
                                psd=PsdConfig(adc_bits=0), disturbances=disturbances)
    cycles = CameraCycles(config, np.random.default_rng(0))
    offset = np.asarray(IKP_RIG_OFFSETS[0])
    nominal = np.asarray(IntrinsicDesign().nominal_offset)
    p_E = config.p_EL[CALIBRATION_DIODE]
    p_W = np.array([0.07, 0.08, 0.095]) - nominal  # towards the chip's corner
    x_s, y_s, on_chip = project(p_W + offset, config.intrinsics[0])
    assert on_chip
    errors = {}
    for label, aim, flip in (("along the axis", None, False), ("aimed and flipped", -nominal, True)):
        X_OE = ikp_rig_pose(config.X_OK[0], offset, p_W, p_E, aim)
        m = cycles.measure(diode_poses(X_OE, p_E, flip), 1)
        errors[label] = np.linalg.norm(m.chip[0, CALIBRATION_DIODE] - [x_s, y_s]) * 1e6
    assert errors["along the axis"] > 20.0, errors
    assert errors["aimed and flipped"] < 3.0, errors
    # Near the chip's centre L3's afterglow alone is a near-constant pull of ~2.5 µm (it
    # would go into c), which the flip cancels.
    glow_only = dataclasses.replace(Disturbances.none(), afterglow_power=0.3)
    cycles = CameraCycles(StereoCameraConfig(config.intrinsics, config.X_OK, config.p_EL,
                                             psd=PsdConfig(adc_bits=0), disturbances=glow_only),
                          np.random.default_rng(0))
    p_W = np.array([0.0, 0.0, 0.095]) - nominal
    x_s, y_s, _ = project(p_W + offset, config.intrinsics[0])
    X_OE = ikp_rig_pose(config.X_OK[0], offset, p_W, p_E, -nominal)
    pull = {flip: np.linalg.norm(cycles.measure(diode_poses(X_OE, p_E, flip), 1)
                                 .chip[0, CALIBRATION_DIODE] - [x_s, y_s]) * 1e6
            for flip in (False, True)}
    assert pull[False] > 1.5 and pull[True] < 0.3, f"afterglow pull [µm] without/with flip: {pull}"
    # aimed_rotation puts E's z along the requested direction.
    np.testing.assert_allclose(aimed_rotation([0.0, 0.0, -2.0])[:, 2], [0.0, 0.0, -1.0], atol=1e-15)
