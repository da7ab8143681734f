"""Camera optics (eq. 6.19-6.23) and pose estimation (eq. 6.59-6.74), checked against
closed forms, against OpenCV's pinhole/radial-distortion model, and by noise-free round
trips through the reference cell.

OpenCV (opencv-python-headless) is a test-only dependency and is imported directly: if
it is missing, this module fails to import rather than silently skipping.
"""

import itertools
import math

import cv2
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from optiguide.camera.optics import (
    TABLE_6_1,
    Intrinsics,
    distort,
    field_of_view_half_angle,
    project,
    ray_direction,
    undistort,
)
from optiguide.camera.pose_estimation import (
    check_diode_layout,
    pose_linear,
    pose_svd,
    triangulate,
)
from optiguide.cell import inverse, reference_cell
from optiguide.kinematics import forward_kinematics, rotation_vector
from optiguide.reference import Q_REF

CAMERAS = pytest.mark.parametrize("camera", [0, 1], ids=["camera1", "camera2"])

# Table 6.1's focal length and chip, with a distortion ~80x stronger than camera 1's
# (k1 r^2 = 0.4 and k2 r^4 = 0.04 at the chip corner).
EXAGGERATED = Intrinsics(focal_length=0.0098, c_x=0.0, c_y=0.0, k1=2000.0, k2=1.0e6)

ALL_INTRINSICS = pytest.mark.parametrize(
    "intrinsics", [TABLE_6_1[0], TABLE_6_1[1], EXAGGERATED],
    ids=["camera1", "camera2", "exaggerated"],
)


def _no_distortion(intrinsics: Intrinsics) -> Intrinsics:
    return Intrinsics(focal_length=intrinsics.focal_length, c_x=intrinsics.c_x,
                      c_y=intrinsics.c_y, k1=0.0, k2=0.0, half_size=intrinsics.half_size)


def _chip_grid(intrinsics: Intrinsics, n: int = 81):
    """Distorted points (x_d, y_d) of an n x n grid of sensor points covering the whole
    active area |x_s|, |y_s| <= half_size (corners included)."""
    h = intrinsics.half_size
    x_s, y_s = np.meshgrid(np.linspace(-h, h, n), np.linspace(-h, h, n))
    return x_s - intrinsics.c_x, y_s - intrinsics.c_y


def _points_in_view(rng: np.random.Generator, intrinsics: Intrinsics, n: int = 200):
    """Random points p_K (n x 3) in front of the camera whose images land on the chip."""
    h = intrinsics.half_size
    x_s = rng.uniform(-h, h, n)
    y_s = rng.uniform(-h, h, n)
    rays = ray_direction(x_s, y_s, intrinsics)
    depth = rng.uniform(0.05, 0.5, n)
    return rays * depth[:, None]


def _cv2_project(points, camera_matrix, dist_coeffs) -> np.ndarray:
    image, _ = cv2.projectPoints(
        np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 1, 3),
        np.zeros(3), np.zeros(3),
        np.asarray(camera_matrix, dtype=np.float64),
        np.asarray(dist_coeffs, dtype=np.float64),
    )
    return image.reshape(-1, 2)


def _rotation(axis, angle) -> np.ndarray:
    """Rodrigues' formula."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * K @ K


def _rotation_error(R_est, R_true) -> float:
    return float(np.linalg.norm(rotation_vector(R_est @ R_true.T)))


@pytest.fixture(scope="module")
def cell():
    return reference_cell(forward_kinematics(Q_REF), [0.0, 1.0, 0.0])


def _diodes_in_object(cell, X_OE) -> np.ndarray:
    return cell.p_EL @ X_OE[:3, :3].T + X_OE[:3, 3]


def _observe(cell, p_OL):
    """Sensor points of every diode in both cameras: [camera][diode] -> (x_s, y_s), and
    on-chip flags (2 x n)."""
    sensors, on_chip = [], []
    for k in range(2):
        X_KO = inverse(cell.X_OK[k])
        p_KL = p_OL @ X_KO[:3, :3].T + X_KO[:3, 3]
        x_s, y_s, seen = project(p_KL, TABLE_6_1[k])
        sensors.append(list(zip(x_s, y_s)))
        on_chip.append(seen)
    return sensors, np.array(on_chip)


def _triangulate_all(cell, sensors):
    results = [triangulate(sensors[0][i], sensors[1][i], TABLE_6_1, cell.X_OK)
               for i in range(len(sensors[0]))]
    return np.array([p for p, _ in results]), np.array([miss for _, miss in results])


# ---------------------------------------------------------------------------------------
# 1. distort inverts undistort (eq. 6.22)


@ALL_INTRINSICS
def test_distort_inverts_undistort_on_whole_chip(intrinsics):
    x_d, y_d = _chip_grid(intrinsics)
    x_f, y_f = undistort(x_d, y_d, intrinsics)
    # The grid must actually be distorted, or the test would be vacuous.
    assert np.max(np.hypot(x_f - x_d, y_f - y_d)) > 1e-6, "distortion has no effect"
    x_back, y_back = distort(x_f, y_f, intrinsics)
    assert_allclose(x_back, x_d, rtol=0, atol=1e-15,
                    err_msg="distort(undistort(x_d, y_d)) does not return x_d (eq. 6.22 "
                            "inverse inaccurate on the chip)")
    assert_allclose(y_back, y_d, rtol=0, atol=1e-15,
                    err_msg="distort(undistort(x_d, y_d)) does not return y_d (eq. 6.22 "
                            "inverse inaccurate on the chip)")
    # And the other way round: undistort(distort(ideal)) is the ideal point.
    x_again, y_again = undistort(x_back, y_back, intrinsics)
    assert_allclose(np.stack([x_again, y_again]), np.stack([x_f, y_f]), rtol=0, atol=1e-15,
                    err_msg="undistort(distort(x_f, y_f)) does not return the ideal point")


def test_distort_keeps_the_principal_point():
    x, y = distort(0.0, 0.0, TABLE_6_1[0])
    assert_array_equal([x, y], [0.0, 0.0],
                       err_msg="the distortion centre must map to itself (and not be NaN)")


# ---------------------------------------------------------------------------------------
# 2. OpenCV cross-checks


@CAMERAS
def test_project_without_distortion_matches_opencv(camera):
    intrinsics = _no_distortion(TABLE_6_1[camera])
    rng = np.random.default_rng(100 + camera)
    n = 300
    # Random points in front of the camera, on and off the chip (up to ~60 deg off axis).
    z = rng.uniform(0.02, 1.0, n)
    p_K = np.column_stack([rng.uniform(-1.7, 1.7, n) * z, rng.uniform(-1.7, 1.7, n) * z, z])
    f = intrinsics.focal_length
    camera_matrix = [[f, 0.0, intrinsics.c_x], [0.0, f, intrinsics.c_y], [0.0, 0.0, 1.0]]
    expected = _cv2_project(p_K, camera_matrix, np.zeros(5))
    x_s, y_s, _ = project(p_K, intrinsics)
    assert_allclose(np.column_stack([x_s, y_s]), expected, rtol=0, atol=1e-12,
                    err_msg="with k1 = k2 = 0, project() differs from OpenCV's pinhole "
                            "projection (eq. 6.21 + 6.23)")


@ALL_INTRINSICS
def test_undistort_is_opencvs_radial_polynomial(intrinsics):
    """Eq. 6.22 maps the distorted point to the ideal one with (1 + k1 r^2 + k2 r^4); OpenCV
    applies that polynomial to normalized coordinates, so with an identity camera matrix
    and points (x_d, y_d, 1) it must return undistort(x_d, y_d)."""
    x_d, y_d = _chip_grid(intrinsics, n=41)
    x_d, y_d = x_d.ravel(), y_d.ravel()
    points = np.column_stack([x_d, y_d, np.ones_like(x_d)])
    opencv = _cv2_project(points, np.eye(3), [intrinsics.k1, intrinsics.k2, 0.0, 0.0])
    x_f, y_f = undistort(x_d, y_d, intrinsics)
    assert_allclose(np.column_stack([x_f, y_f]), opencv, rtol=0, atol=1e-15,
                    err_msg="undistort() (eq. 6.22) is not OpenCV's radial polynomial "
                            "1 + k1 r^2 + k2 r^4")


@ALL_INTRINSICS
def test_project_is_the_exact_inverse_of_opencvs_polynomial(intrinsics):
    """project() gives the chip point x_s = x_d + c; OpenCV's polynomial applied to that
    x_d must give back the ideal point f x / z of eq. 6.21."""
    rng = np.random.default_rng(7)
    p_K = _points_in_view(rng, intrinsics)
    x_s, y_s, on_chip = project(p_K, intrinsics)
    assert np.all(on_chip), "test points were meant to land on the chip"
    x_d, y_d = x_s - intrinsics.c_x, y_s - intrinsics.c_y
    opencv = _cv2_project(np.column_stack([x_d, y_d, np.ones_like(x_d)]), np.eye(3),
                          [intrinsics.k1, intrinsics.k2, 0.0, 0.0])
    f = intrinsics.focal_length
    ideal = f * p_K[:, :2] / p_K[:, 2:3]
    assert_allclose(opencv, ideal, rtol=0, atol=1e-13,
                    err_msg="OpenCV's distortion polynomial applied to project()'s chip "
                            "point does not reproduce the ideal image point: project() is "
                            "not the inverse of eq. 6.22")


# ---------------------------------------------------------------------------------------
# 3. ray_direction inverts project


@ALL_INTRINSICS
def test_ray_direction_is_parallel_to_the_point(intrinsics):
    rng = np.random.default_rng(3)
    n = 300
    z = rng.uniform(0.05, 0.5, n)
    # Up to ~40 deg off axis in each chip direction: images on or near the chip.
    p_K = np.column_stack([rng.uniform(-0.8, 0.8, n) * z, rng.uniform(-0.8, 0.8, n) * z, z])
    x_s, y_s, _ = project(p_K, intrinsics)
    d = ray_direction(x_s, y_s, intrinsics)
    assert d.shape == (n, 3)
    assert_allclose(d[:, 2], 1.0, rtol=0, atol=0, err_msg="ray direction must have z = 1")
    sin_angle = np.linalg.norm(np.cross(d, p_K), axis=1) / (
        np.linalg.norm(d, axis=1) * np.linalg.norm(p_K, axis=1))
    assert_allclose(sin_angle, 0.0, rtol=0, atol=1e-13,
                    err_msg="ray_direction(project(p_K)) is not parallel to p_K")
    assert np.all(np.einsum("ij,ij->i", d, p_K) > 0), "ray points away from the point"


# ---------------------------------------------------------------------------------------
# 4. Noise-free round trip through the reference cell


def _assert_pose(X_est, X_true, what, atol_m=1e-9, atol_rad=1e-9):
    assert_allclose(X_est[3], [0.0, 0.0, 0.0, 1.0], rtol=0, atol=0,
                    err_msg=f"{what}: not a homogeneous transform")
    assert_allclose(X_est[:3, 3], X_true[:3, 3], rtol=0, atol=atol_m,
                    err_msg=f"{what}: EE position wrong")
    assert_allclose(_rotation_error(X_est[:3, :3], X_true[:3, :3]), 0.0, rtol=0, atol=atol_rad,
                    err_msg=f"{what}: EE orientation wrong (|rotation_vector(R_est R_true^T)|)")


def test_reference_cell_round_trip(cell):
    X_true = cell.X_OE_desired
    p_OL = _diodes_in_object(cell, X_true)
    sensors, on_chip = _observe(cell, p_OL)
    assert np.all(on_chip), f"both cameras must see all diodes at the set pose: {on_chip}"
    p_est, miss = _triangulate_all(cell, sensors)
    assert_allclose(p_est, p_OL, rtol=0, atol=1e-12,
                    err_msg="triangulate() does not recover the diode positions p_OL")
    assert_allclose(miss, 0.0, rtol=0, atol=1e-12,
                    err_msg="noise-free rays must intersect (miss distance ~ 0)")
    _assert_pose(pose_linear(cell.p_EL, p_est), X_true, "pose_linear")
    _assert_pose(pose_svd(cell.p_EL, p_est), X_true, "pose_svd")


def test_random_poses_near_the_set_pose_round_trip(cell):
    rng = np.random.default_rng(20040101)
    X_des = cell.X_OE_desired
    for trial in range(20):
        axis = rng.normal(size=3)
        angle = math.radians(rng.uniform(0.0, 10.0))
        direction = rng.normal(size=3)
        offset = direction / np.linalg.norm(direction) * rng.uniform(0.0, 0.010)
        X_true = X_des.copy()
        X_true[:3, :3] = _rotation(axis, angle) @ X_des[:3, :3]
        X_true[:3, 3] = X_des[:3, 3] + offset
        p_OL = _diodes_in_object(cell, X_true)
        sensors, on_chip = _observe(cell, p_OL)
        assert np.all(on_chip), f"trial {trial}: a diode left the field of view: {on_chip}"
        p_est, miss = _triangulate_all(cell, sensors)
        assert_allclose(p_est, p_OL, rtol=0, atol=1e-12,
                        err_msg=f"trial {trial}: triangulate() wrong")
        assert_allclose(miss, 0.0, rtol=0, atol=1e-12,
                        err_msg=f"trial {trial}: noise-free rays miss each other")
        _assert_pose(pose_linear(cell.p_EL, p_est), X_true, f"trial {trial}: pose_linear")
        _assert_pose(pose_svd(cell.p_EL, p_est), X_true, f"trial {trial}: pose_svd")


def test_pose_svd_with_three_diodes(cell):
    X_true = cell.X_OE_desired
    p_OL = _diodes_in_object(cell, X_true)
    for subset in itertools.combinations(range(4), 3):
        idx = list(subset)
        _assert_pose(pose_svd(cell.p_EL[idx], p_OL[idx]), X_true,
                     f"pose_svd with diodes {subset} only")


# ---------------------------------------------------------------------------------------
# 5. pose_linear projects onto SO(3)


# An irregular (non-isotropic) layout. For the regular tetrahedron the diodes' scatter
# matrix is isotropic, so pose_linear's projected R and the Kabsch fit coincide exactly
# even with noise; this layout makes the two estimators genuinely differ.
IRREGULAR_DIODES = np.array([[0.0, 0.03, 0.01], [-0.02, -0.01, 0.012],
                             [0.025, -0.015, 0.008], [0.003, 0.002, 0.03]])


@pytest.mark.parametrize("layout", ["tetrahedron", "irregular"])
def test_pose_linear_is_a_rotation_under_noise_and_agrees_with_svd(cell, layout):
    p_EL = cell.p_EL if layout == "tetrahedron" else IRREGULAR_DIODES
    rng = np.random.default_rng(5)
    X_true = cell.X_OE_desired
    p_OL = p_EL @ X_true[:3, :3].T + X_true[:3, 3]
    A = np.column_stack([p_EL, np.ones(4)])
    for trial in range(50):
        noisy = p_OL + rng.normal(scale=1e-4, size=p_OL.shape)  # 0.1 mm
        # The raw eq. 6.73 solve is not orthonormal under this noise (so the check below
        # is not vacuous).
        raw_R = np.linalg.solve(A, noisy)[:3].T
        assert np.max(np.abs(raw_R @ raw_R.T - np.eye(3))) > 1e-5
        X_lin = pose_linear(p_EL, noisy)
        R = X_lin[:3, :3]
        assert_allclose(R @ R.T, np.eye(3), rtol=0, atol=1e-12,
                        err_msg=f"trial {trial}: pose_linear's R is not orthonormal")
        assert_allclose(np.linalg.det(R), 1.0, rtol=0, atol=1e-12,
                        err_msg=f"trial {trial}: pose_linear's R is not a proper rotation")
        # SPEC 5.4 decision: the translation is re-fitted for the projected R.
        assert_allclose(X_lin[:3, 3], np.mean(noisy - p_EL @ R.T, axis=0), rtol=0, atol=1e-15,
                        err_msg=f"trial {trial}: pose_linear's t is not re-fitted for the "
                                "projected R")
        X_svd = pose_svd(p_EL, noisy)
        assert_allclose(np.linalg.norm(X_lin[:3, 3] - X_svd[:3, 3]), 0.0, rtol=0, atol=0.5e-3,
                        err_msg=f"trial {trial}: pose_linear and pose_svd positions disagree "
                                "by more than 0.5 mm for 0.1 mm diode noise")
        assert_allclose(_rotation_error(R, X_svd[:3, :3]), 0.0, rtol=0, atol=math.radians(1.0),
                        err_msg=f"trial {trial}: pose_linear and pose_svd orientations "
                                "disagree by more than 1 deg for 0.1 mm diode noise")
        # Both stay near the truth (the noise is 0.1 mm on a 40 mm layout).
        for name, X_est in (("pose_linear", X_lin), ("pose_svd", X_svd)):
            assert_allclose(np.linalg.norm(X_est[:3, 3] - X_true[:3, 3]), 0.0, rtol=0,
                            atol=1e-3, err_msg=f"trial {trial}: {name} position off by > 1 mm")
            assert_allclose(_rotation_error(X_est[:3, :3], X_true[:3, :3]), 0.0, rtol=0,
                            atol=math.radians(2.0),
                            err_msg=f"trial {trial}: {name} orientation off by > 2 deg")


def test_triangulate_returns_midpoint_of_closest_approach(cell):
    """With a perturbed sensor point the rays miss; the estimate (eq. 6.65) is the midpoint
    of their closest approach, miss / 2 from each ray."""
    p_OL = _diodes_in_object(cell, cell.X_OE_desired)
    sensors, _ = _observe(cell, p_OL)
    for i in range(4):
        x_s, y_s = sensors[1][i]
        perturbed = (x_s + 20e-6, y_s - 10e-6)
        p, miss = triangulate(sensors[0][i], perturbed, TABLE_6_1, cell.X_OK)
        assert miss > 1e-6, f"diode {i}: a 20 um sensor error must make the rays miss"
        rays = [(cell.X_OK[0][:3, 3], cell.X_OK[0][:3, :3] @ ray_direction(*sensors[0][i],
                                                                          TABLE_6_1[0])),
                (cell.X_OK[1][:3, 3], cell.X_OK[1][:3, :3] @ ray_direction(*perturbed,
                                                                          TABLE_6_1[1]))]
        for k, (origin, d) in enumerate(rays):
            d = d / np.linalg.norm(d)
            distance = np.linalg.norm(np.cross(p - origin, d))
            assert_allclose(distance, miss / 2, rtol=1e-9, atol=0,
                            err_msg=f"diode {i}: estimate is not the midpoint of the rays' "
                                    f"closest approach (distance to ray {k + 1})")


# ---------------------------------------------------------------------------------------
# 6. Diode layout checks


def test_coplanar_diodes_are_refused(cell):
    coplanar = np.array([[0.02, 0.0, 0.01], [0.0, 0.02, 0.01], [-0.02, 0.0, 0.01],
                         [0.005, -0.015, 0.01]])
    with pytest.raises(ValueError, match="coplanar"):
        check_diode_layout(coplanar)
    # Coplanar in a tilted plane, too.
    R = _rotation([1.0, 2.0, 3.0], 0.7)
    with pytest.raises(ValueError, match="coplanar"):
        check_diode_layout(coplanar @ R.T + [0.01, -0.02, 0.03])
    with pytest.raises(ValueError):
        pose_linear(coplanar, _diodes_in_object(cell, cell.X_OE_desired))
    # The reference tetrahedron passes unchanged.
    assert_array_equal(check_diode_layout(cell.p_EL), cell.p_EL,
                       err_msg="a valid (tetrahedral) layout must be accepted as is")


def test_wrong_diode_array_shape_is_refused(cell):
    with pytest.raises(ValueError):
        check_diode_layout(cell.p_EL[:3])
    with pytest.raises(ValueError):
        check_diode_layout(np.zeros((4, 2)))
    with pytest.raises(ValueError):
        check_diode_layout(np.column_stack([cell.p_EL, [0.01, 0.02, 0.03, 0.04]]))  # (4, 4)
    with pytest.raises(ValueError):
        check_diode_layout(np.where(np.eye(4, 3) == 1, np.nan, cell.p_EL))


# ---------------------------------------------------------------------------------------
# 7. Out of view


@CAMERAS
@pytest.mark.parametrize("direction_deg", [0.0, 45.0, 90.0, 180.0, 270.0])
def test_point_far_off_axis_is_not_on_chip(camera, direction_deg):
    intrinsics = TABLE_6_1[camera]
    off_axis, azimuth = math.radians(60.0), math.radians(direction_deg)
    p = 0.2 * np.array([math.sin(off_axis) * math.cos(azimuth),
                        math.sin(off_axis) * math.sin(azimuth), math.cos(off_axis)])
    x_s, y_s, on_chip = project(p, intrinsics)
    assert not bool(on_chip), f"a point 60 deg off axis is reported on the chip at {x_s, y_s}"
    assert np.isfinite(x_s) and np.isfinite(y_s), "a point in front of the lens has coordinates"
    # The on-axis point, for contrast, is seen.
    assert bool(project([0.0, 0.0, 0.2], intrinsics)[2]), "an on-axis point must be on chip"


@CAMERAS
@pytest.mark.parametrize("p", [[0.0, 0.0, -0.2], [0.01, -0.02, -0.1], [0.05, 0.0, 0.0]],
                         ids=["behind", "behind-off-axis", "in-lens-plane"])
def test_point_behind_the_camera_is_not_seen(camera, p):
    x_s, y_s, on_chip = project(p, TABLE_6_1[camera])
    assert not bool(on_chip), f"a point at z <= 0 ({p}) is reported on the chip"
    assert_array_equal([x_s, y_s], [np.nan, np.nan],
                       err_msg="a point behind the camera must get NaN coordinates")


def test_project_vectorised_mixed_points():
    p = np.array([[0.0, 0.0, 0.2], [0.0, 0.0, -0.2], [0.2 * math.tan(math.radians(60)), 0, 0.2]])
    x_s, y_s, on_chip = project(p, TABLE_6_1[0])
    assert_array_equal(on_chip, [True, False, False], err_msg="wrong on-chip flags")
    assert_array_equal(np.isnan(x_s), [False, True, False], err_msg="NaN only behind the lens")


# ---------------------------------------------------------------------------------------
# 8. Intrinsics validation


@pytest.mark.parametrize("focal_length", [math.nan, math.inf, -math.inf, 0.0, -0.0098],
                         ids=["nan", "inf", "-inf", "zero", "negative"])
def test_intrinsics_refuse_bad_focal_length(focal_length):
    with pytest.raises(ValueError):
        Intrinsics(focal_length=focal_length, c_x=0.0, c_y=0.0, k1=0.0, k2=0.0)


@pytest.mark.parametrize("field", ["c_x", "c_y", "k1", "k2", "half_size"])
def test_intrinsics_refuse_non_finite_parameters(field):
    values = dict(focal_length=0.0098, c_x=0.0, c_y=0.0, k1=0.0, k2=0.0)
    values[field] = math.nan
    with pytest.raises(ValueError):
        Intrinsics(**values)


# ---------------------------------------------------------------------------------------
# 9. Field of view


@CAMERAS
def test_field_of_view_half_angle_matches_spec(camera):
    half_angle = math.degrees(field_of_view_half_angle(TABLE_6_1[camera]))
    assert 38.0 <= half_angle <= 46.0, (
        f"camera {camera + 1}: half field of view {half_angle:.2f} deg, SPEC says about "
        "+-45 deg for f = 9.8 mm and a 20 mm chip")


def test_table_6_1_units_are_metres():
    # Table 6.1 in SI (module docstring): f = 0.98 cm, k1 = 2.4e-3 cm^-2, k2 = 1e-5 cm^-4.
    assert_allclose([TABLE_6_1[0].focal_length, TABLE_6_1[0].k1, TABLE_6_1[0].k2],
                    [0.0098, 2.4e-3 * 1e4, 1.0e-5 * 1e8], rtol=1e-12,
                    err_msg="Table 6.1 camera 1 not converted from cm to m")
