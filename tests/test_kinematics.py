"""Forward kinematics, Euler angles and Jacobians of the amtec r7 (seed ch. 5.1)."""

import dataclasses
import math

import numpy as np
import pytest

from optiguide.benchmarking import rtb_amtec_r7
from optiguide.kinematics import (
    AMTEC_R7,
    DHParameters,
    euler_from_rotation,
    euler_jacobian,
    euler_rate_matrix,
    euler_rate_matrix_inverse,
    forward_kinematics,
    geometric_jacobian,
    joint_frames,
    orientation_distance,
    pose_difference,
    pose_from_vector,
    pose_vector,
    rotation_from_euler,
    rotation_vector,
    wrap_angle,
)

# Table 5.2: joint angles [deg] -> EE position [mm] and (alpha, beta, gamma) [deg].
TABLE_5_2 = [
    ((0, 0, 0, 0, 0, 0, 0), (0, 0, 1140), (0, 0, 0)),
    ((90, 0, 0, 0, 0, 0, 0), (0, 0, 1140), (0, 0, -90)),
    ((90, 90, 0, 0, 0, 0, 0), (0, -805, 335), (90, 90, 0)),
    ((90, 90, 90, 0, 0, 0, 0), (0, -805, 335), (-90, 0, 180)),
    ((90, 90, 90, 90, 0, 0, 0), (505, -300, 335), (-90, 0, -90)),
    ((90, 90, 90, 90, 90, 0, 0), (505, -300, 335), (0, 90, 0)),
    ((90, 90, 90, 90, 90, 90, 0), (305, -100, 335), (-90, 90, 0)),
    ((90, 90, 90, 90, 90, 90, 90), (305, -100, 335), (-90, 0, 0)),
]


@pytest.mark.parametrize("q_deg, p_mm, euler_deg", TABLE_5_2)
def test_table_5_2(q_deg, p_mm, euler_deg):
    P = pose_vector(forward_kinematics(np.radians(q_deg)))
    np.testing.assert_allclose(
        P[:3] * 1000.0, p_mm, atol=1e-9, err_msg=f"EE position of Table 5.2 for q = {q_deg}"
    )
    np.testing.assert_allclose(
        np.degrees(P[3:]), euler_deg, atol=1e-9, err_msg=f"Euler angles of Table 5.2 for q = {q_deg}"
    )


def _random_configurations(rng, count):
    limits = AMTEC_R7.joint_limits_array
    return rng.uniform(-limits, limits, size=(count, 7))


def test_forward_kinematics_matches_robotics_toolbox():
    """Our FK against the Toolbox's DH model (the [test] extra: a missing one fails),
    both its Python ``fkine`` and the ETS its compiled ``ik_LM`` solves on: the model
    scripts/benchmark_ik.py compares our solver with must be ours."""
    robot = rtb_amtec_r7()
    ets = robot.ets()
    rng = np.random.default_rng(1)
    worst_position = worst_rotation = 0.0
    for q in _random_configurations(rng, 1000):
        X_ours = forward_kinematics(q)
        for X_theirs in (robot.fkine(q).A, ets.fkine(q).A):
            worst_position = max(worst_position, np.abs(X_ours[:3, 3] - X_theirs[:3, 3]).max())
            worst_rotation = max(worst_rotation, np.abs(X_ours[:3, :3] - X_theirs[:3, :3]).max())
    assert worst_position <= 1e-12, f"FK position differs from the Toolbox by {worst_position} m"
    assert worst_rotation <= 1e-12, f"FK rotation differs from the Toolbox by {worst_rotation}"


def test_joint_frames_chain_and_home_height():
    frames = joint_frames(np.zeros(7))
    np.testing.assert_array_equal(frames[0], np.eye(4), err_msg="frame 0 is the base")
    np.testing.assert_allclose(
        frames[-1][:3, 3], [0, 0, 1.140], atol=1e-15, err_msg="stretched-up arm is 1140 mm tall"
    )
    for frame in frames:
        np.testing.assert_allclose(
            frame[:3, :3] @ frame[:3, :3].T, np.eye(3), atol=1e-14, err_msg="frames are rigid"
        )


def test_euler_convention_is_drakes_roll_pitch_yaw():
    from pydrake.math import RollPitchYaw

    rng = np.random.default_rng(2)
    for _ in range(200):
        alpha, gamma = rng.uniform(-math.pi, math.pi, 2)
        beta = rng.uniform(-math.pi / 2 + 1e-3, math.pi / 2 - 1e-3)
        R = rotation_from_euler(alpha, beta, gamma)
        np.testing.assert_allclose(
            R, RollPitchYaw(alpha, beta, gamma).ToRotationMatrix().matrix(), atol=1e-14,
            err_msg="R = Rz(gamma) Ry(beta) Rx(alpha) is Drake's RollPitchYaw(alpha, beta, gamma)",
        )
        np.testing.assert_allclose(
            euler_from_rotation(R), [alpha, beta, gamma], atol=1e-12,
            err_msg="eq. 5.21-5.25 recover the angles away from beta = +-90 deg",
        )


def test_pose_vector_round_trip():
    rng = np.random.default_rng(3)
    for q in _random_configurations(rng, 200):
        X = forward_kinematics(q)
        np.testing.assert_allclose(
            pose_from_vector(pose_vector(X)), X, atol=1e-12,
            err_msg="pose_from_vector inverts pose_vector",
        )


def test_gimbal_lock_sets_gamma_to_zero():
    R = rotation_from_euler(0.3, math.pi / 2, 0.0)
    euler = euler_from_rotation(R)
    assert euler[2] == 0.0, "gamma := 0 when n_x = n_y = 0 (seed after eq. 5.21)"
    np.testing.assert_allclose(rotation_from_euler(*euler), R, atol=1e-12)


def test_pose_difference_works_on_stacks_and_refuses_other_shapes():
    a = np.array([[10.0, 0, 0, math.radians(179.0), 0, 0], [0, 0, 0, 0, 0, 0]])
    b = np.array([[0.0, 0, 0, math.radians(-179.0), 0, 0], [0, 0, 0, 0, 0, 0]])
    difference = pose_difference(a, b)
    assert difference[0, 0] == 10.0, "positions are never wrapped"
    assert math.degrees(difference[0, 3]) == pytest.approx(-2.0)
    with pytest.raises(ValueError, match="6-vectors"):
        pose_difference(np.zeros(3), np.zeros(3))


def test_q_ref_reproduces_table_7_1():
    """SPEC §9: q_ref (rounded to 0.1 deg) is consistent with the Table 7.1 home pose."""
    from optiguide.reference import P_HOME_TABLE_7_1, Q_REF

    P = pose_vector(forward_kinematics(Q_REF))
    assert np.linalg.norm(P[:3] - P_HOME_TABLE_7_1[:3]) < 0.5e-3, "within 0.5 mm"
    assert np.abs(np.degrees(pose_difference(P, P_HOME_TABLE_7_1)[3:])).max() < 0.1


def test_pose_difference_wraps_angles():
    a = np.array([0.1, 0.2, 0.3, math.radians(179.4), 0.0, math.radians(-179.0)])
    b = np.array([0.0, 0.0, 0.0, math.radians(-179.6), 0.0, math.radians(179.0)])
    difference = pose_difference(a, b)
    np.testing.assert_allclose(difference[:3], [0.1, 0.2, 0.3], atol=1e-15)
    np.testing.assert_allclose(
        np.degrees(difference[3:]), [-1.0, 0.0, 2.0], atol=1e-9,
        err_msg="179.4 deg - (-179.6 deg) is -1 deg, not 359 deg",
    )
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi), "(-pi, pi]: -pi maps to pi"
    just_above_pi = np.nextafter(math.pi, 4.0)  # np.mod rounds this to exactly -pi
    assert -math.pi < wrap_angle(just_above_pi) <= math.pi


def test_geometric_jacobian_matches_finite_differences():
    rng = np.random.default_rng(4)
    h = 1e-6
    for q in _random_configurations(rng, 50):
        J = geometric_jacobian(q)
        X = forward_kinematics(q)
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = h
            X_plus, X_minus = forward_kinematics(q + dq), forward_kinematics(q - dq)
            v = (X_plus[:3, 3] - X_minus[:3, 3]) / (2 * h)
            omega = (rotation_vector(X_plus[:3, :3] @ X[:3, :3].T)
                     - rotation_vector(X_minus[:3, :3] @ X[:3, :3].T)) / (2 * h)
            np.testing.assert_allclose(J[:3, i], v, atol=1e-8, err_msg=f"linear column {i}")
            np.testing.assert_allclose(J[3:, i], omega, atol=1e-8, err_msg=f"angular column {i}")


def test_euler_jacobian_matches_finite_differences():
    rng = np.random.default_rng(5)
    h = 1e-6
    checked = 0
    for q in _random_configurations(rng, 100):
        P = pose_vector(forward_kinematics(q))
        if abs(math.cos(P[4])) < 0.2:
            continue  # eq. 5.66 is ill-conditioned near beta = +-90 deg
        checked += 1
        J = euler_jacobian(q)
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = h
            numeric = pose_difference(
                pose_vector(forward_kinematics(q + dq)), pose_vector(forward_kinematics(q - dq))
            ) / (2 * h)
            np.testing.assert_allclose(J[:, i], numeric, atol=1e-7, err_msg=f"column {i}, q={q}")
    assert checked > 50


def test_euler_rate_matrices_are_inverse_and_singular_at_beta_90():
    euler = (0.4, 0.3, -1.2)
    np.testing.assert_allclose(
        euler_rate_matrix(euler) @ euler_rate_matrix_inverse(euler), np.eye(3), atol=1e-14
    )
    with pytest.raises(ValueError, match="singular at beta"):
        euler_rate_matrix_inverse((0.0, math.pi / 2, 0.0))
    bounded = euler_rate_matrix_inverse((0.0, math.pi / 2, 0.0), min_cos_beta=1e-6)
    assert np.all(np.isfinite(bounded)), "bounded form stays finite"


def test_rotation_vector_at_zero_and_pi():
    np.testing.assert_allclose(rotation_vector(np.eye(3)), 0.0, atol=1e-15)
    R_pi = rotation_from_euler(math.pi, 0.0, 0.0)
    assert np.linalg.norm(rotation_vector(R_pi)) == pytest.approx(math.pi)
    tiny = rotation_from_euler(1e-9, 0.0, 0.0)
    assert orientation_distance(tiny, np.eye(3)) == pytest.approx(1e-9, rel=1e-6)


def test_wrong_d5_moves_the_end_effector():
    params_303 = AMTEC_R7.with_d(4, 0.303)
    assert AMTEC_R7.d[4] == 0.305 and params_303.d[4] == 0.303, "with_d copies, never mutates"
    from optiguide.reference import Q_REF

    shift = forward_kinematics(Q_REF)[:3, 3] - forward_kinematics(Q_REF, params_303)[:3, 3]
    assert 1.9e-3 < np.linalg.norm(shift) < 2.0001e-3, "2 mm shorter forearm moves the EE by <= 2 mm"


@pytest.mark.parametrize(
    "q, message",
    [
        (np.zeros(6), r"shape \(7,\)"),
        (np.zeros((7, 1)), r"shape \(7,\)"),
        (np.array([0, 0, np.nan, 0, 0, 0, 0]), "finite"),
        (np.array([0, 0, 0, np.inf, 0, 0, 0]), "finite"),
    ],
)
def test_forward_kinematics_rejects_bad_input(q, message):
    with pytest.raises(ValueError, match=message):
        forward_kinematics(q)


def test_dh_parameters_are_validated():
    with pytest.raises(ValueError, match="d must have 7 entries"):
        DHParameters(d=(0.3,) * 6)
    with pytest.raises(ValueError, match="finite"):
        DHParameters(a=(0.0,) * 6 + (math.nan,))
    with pytest.raises(ValueError, match="joint_sign"):
        DHParameters(joint_sign=(1.0,) * 6 + (0.5,))
    with pytest.raises(ValueError, match="joint_limit"):
        dataclasses.replace(AMTEC_R7, joint_limit=(1.0,) * 6 + (0.0,))
    with pytest.raises(ValueError, match="4x4"):
        pose_vector(np.eye(3))
    with pytest.raises(ValueError, match="DHParameters"):
        forward_kinematics(np.zeros(7), params="amtec")
