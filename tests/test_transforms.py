"""Tests for perception/transforms.py (references: scipy's Rotation and MuJoCo's quaternion)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from perception.transforms import (
    R_to_quat_wxyz,
    R_to_rotvec,
    inv_T,
    make_T,
    pose_error,
    quat_wxyz_to_R,
    random_rotation,
    rotation_angle_deg,
    rotvec_to_R,
    skew,
    transform_points,
)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def _random_T(rng: np.random.Generator) -> np.ndarray:
    return make_T(random_rotation(rng), rng.uniform(-1.0, 1.0, 3))


# ------------------------------------------------------------------ make_T, inv_T, points


def test_make_T_places_rotation_and_translation():
    R = rotvec_to_R([0.1, -0.2, 0.3])
    T = make_T(R, [1.0, 2.0, 3.0])
    assert np.array_equal(T[:3, :3], R)
    assert np.array_equal(T[:3, 3], [1.0, 2.0, 3.0])
    assert np.array_equal(T[3], [0.0, 0.0, 0.0, 1.0])


def test_inv_T_matches_matrix_inverse_and_composes_to_identity():
    rng = np.random.default_rng(1)
    for _ in range(20):
        T = _random_T(rng)
        Ti = inv_T(T)
        assert np.allclose(Ti, np.linalg.inv(T), atol=1e-14)
        assert np.allclose(Ti @ T, np.eye(4), atol=1e-14)
        assert np.allclose(T @ Ti, np.eye(4), atol=1e-14)


def test_transform_points_single_and_batch_match_homogeneous_product():
    rng = np.random.default_rng(2)
    T = _random_T(rng)
    P = rng.normal(size=(5, 3))
    expected = (T @ np.c_[P, np.ones(5)].T).T[:, :3]
    assert np.allclose(transform_points(T, P), expected, atol=1e-14)
    assert transform_points(T, P[2]).shape == (3,)
    assert np.allclose(transform_points(T, P[2]), expected[2], atol=1e-14)
    # T_a_c = T_a_b @ T_b_c maps c-points into a.
    T2 = _random_T(rng)
    assert np.allclose(
        transform_points(T @ T2, P), transform_points(T, transform_points(T2, P)), atol=1e-14
    )


def test_skew_is_cross_product():
    v, w = np.array([0.3, -1.2, 2.0]), np.array([-0.7, 0.4, 1.1])
    assert np.allclose(skew(v) @ w, np.cross(v, w), atol=1e-15)
    assert np.array_equal(skew(v), -skew(v).T)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: inv_T(np.eye(3)), "expected a 4x4 transform, got shape (3, 3)"),
        (lambda: make_T(np.eye(4), np.zeros(3)),
         "expected a 3x3 rotation matrix, got shape (4, 4)"),
        (lambda: make_T(np.eye(3), np.zeros(2)), "expected a 3-vector translation, got shape (2,)"),
        (lambda: transform_points(np.eye(4), np.zeros((5, 2))),
         "expected points of shape (N, 3) or (3,), got shape (5, 2)"),
        (lambda: transform_points(np.eye(3), np.zeros(3)),
         "expected a 4x4 transform, got shape (3, 3)"),
        (lambda: rotvec_to_R(np.zeros(4)), "expected a 3-vector rotation vector, got shape (4,)"),
        (lambda: R_to_rotvec(np.eye(4)), "expected a 3x3 rotation matrix, got shape (4, 4)"),
        (lambda: rotation_angle_deg(np.zeros(3)), "expected a 3x3 rotation matrix, got shape (3,)"),
        (lambda: quat_wxyz_to_R(np.zeros(3)),
         "expected a quaternion (w, x, y, z) of shape (4,), got shape (3,)"),
        (lambda: quat_wxyz_to_R(np.zeros(4)),
         "quaternion must be finite and non-zero, got [0.0, 0.0, 0.0, 0.0]"),
        (lambda: R_to_quat_wxyz(np.eye(4)), "expected a 3x3 rotation matrix, got shape (4, 4)"),
        (lambda: pose_error(np.eye(4), np.eye(3)), "expected a 4x4 transform, got shape (3, 3)"),
        (lambda: skew([1.0, 2.0]), "expected a 3-vector, got shape (2,)"),
        (lambda: random_rotation(42), "expected a numpy.random.Generator, got int"),
    ],
)
def test_bad_input_messages(call, message):
    with pytest.raises(ValueError) as info:
        call()
    assert str(info.value) == message


# ------------------------------------------------------------------ exp / log maps


def test_exp_log_round_trip_random_and_matches_scipy():
    rng = np.random.default_rng(3)
    for _ in range(500):
        R = random_rotation(rng)
        w = R_to_rotvec(R)
        assert np.linalg.norm(w) <= math.pi + 1e-15
        assert np.allclose(rotvec_to_R(w), R, atol=1e-14)
        assert np.allclose(w, Rotation.from_matrix(R).as_rotvec(), atol=1e-12)


@pytest.mark.parametrize("angle_rad", [0.0, 1e-12, 1e-8, 1e-5, 9.9e-5, 1e-4, 1.01e-4, 1e-3, 0.5])
def test_exp_log_near_zero(angle_rad):
    w = angle_rad * _unit([0.2, -0.5, 0.8])
    R = rotvec_to_R(w)
    assert np.allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-16)
    # Relative accuracy of the recovered vector, not just absolute: the small-angle branch must
    # not lose digits (arccos of the trace would return 0 for 1e-8).
    assert np.linalg.norm(R_to_rotvec(R) - w) <= 1e-15 * max(angle_rad, 1e-300) + 1e-300
    assert rotation_angle_deg(R) == pytest.approx(math.degrees(angle_rad), rel=1e-12, abs=1e-300)


@pytest.mark.parametrize("gap_rad", [1e-3, 1e-5, 1e-8, 1e-12, 0.64, 0.65])
def test_exp_log_near_pi(gap_rad):
    # 0.64 / 0.65 bracket the switch between the antisymmetric and symmetric branches (2.5 rad).
    n = _unit([0.3, 0.9, -0.4])
    w = (math.pi - gap_rad) * n
    R = rotvec_to_R(w)
    assert np.allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-15)
    w_back = R_to_rotvec(R)
    assert np.linalg.norm(w_back - w) <= 1e-14
    assert rotation_angle_deg(R) == pytest.approx(180.0 - math.degrees(gap_rad), abs=1e-12)


@pytest.mark.parametrize("axis", [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.3, 0.9, -0.4], [-1, -1, 1]])
def test_log_at_exactly_pi_returns_a_valid_half_turn(axis):
    n = _unit(axis)
    R = 2.0 * np.outer(n, n) - np.eye(3)  # exact 180 deg rotation about n
    w = R_to_rotvec(R)
    assert np.linalg.norm(w) == pytest.approx(math.pi, abs=1e-15)
    assert abs(abs(float(_unit(w) @ n)) - 1.0) < 1e-15  # +n or -n, both valid
    assert np.allclose(rotvec_to_R(w), R, atol=1e-15)


def test_rotation_angle_deg_known_values():
    assert rotation_angle_deg(np.eye(3)) == 0.0
    assert rotation_angle_deg(rotvec_to_R([0.0, 0.0, math.radians(30.0)])) == pytest.approx(30.0)
    assert rotation_angle_deg(rotvec_to_R([math.pi, 0.0, 0.0])) == pytest.approx(180.0)


# ------------------------------------------------------------------ quaternions


def test_quaternion_known_values_wxyz_order():
    c = math.cos(math.radians(45.0))
    q = R_to_quat_wxyz(rotvec_to_R([0.0, 0.0, math.pi / 2]))  # 90 deg about +z
    assert np.allclose(q, [c, 0.0, 0.0, c], atol=1e-15)
    assert np.allclose(quat_wxyz_to_R([c, 0.0, 0.0, c]), rotvec_to_R([0.0, 0.0, math.pi / 2]),
                       atol=1e-15)
    assert np.array_equal(R_to_quat_wxyz(np.eye(3)), [1.0, 0.0, 0.0, 0.0])


def test_quaternion_sign_convention_w_nonnegative():
    rng = np.random.default_rng(4)
    for _ in range(500):
        q = R_to_quat_wxyz(random_rotation(rng))
        assert q[0] >= 0.0
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-15)
    # q and -q are the same rotation; both map to the canonical w >= 0 quaternion.
    q = _unit([-0.5, 0.1, 0.7, -0.2])
    assert np.allclose(R_to_quat_wxyz(quat_wxyz_to_R(q)), -q, atol=1e-15)
    assert np.allclose(R_to_quat_wxyz(quat_wxyz_to_R(-q)), -q, atol=1e-15)


@pytest.mark.parametrize("axis", [[1, 0, 0], [-1, 0, 0], [0, -1, 0], [0, 0, -1], [0, -0.6, 0.8]])
def test_quaternion_half_turn_is_unique(axis):
    # w == 0: the first non-zero of x, y, z is made positive, so +n and -n give one quaternion.
    n = _unit(axis)
    q = R_to_quat_wxyz(2.0 * np.outer(n, n) - np.eye(3))
    expected = n if n[np.flatnonzero(n)[0]] > 0 else -n
    assert q[0] == 0.0
    assert np.allclose(q[1:], expected, atol=1e-15)


def test_quaternion_round_trip_matches_scipy_and_mujoco():
    rng = np.random.default_rng(5)
    for _ in range(300):
        R = random_rotation(rng)
        q = R_to_quat_wxyz(R)
        assert np.allclose(quat_wxyz_to_R(q), R, atol=1e-14)
        q_scipy = Rotation.from_matrix(R).as_quat(scalar_first=True)
        assert np.allclose(q, q_scipy if q_scipy[0] >= 0 else -q_scipy, atol=1e-14)
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, q)  # MuJoCo's quaternions are (w, x, y, z) too
        assert np.allclose(mat.reshape(3, 3), R, atol=1e-14)


def test_quat_wxyz_to_R_normalises():
    q = np.array([2.0, 0.0, 0.0, 2.0])
    assert np.allclose(quat_wxyz_to_R(q), rotvec_to_R([0.0, 0.0, math.pi / 2]), atol=1e-15)


# ------------------------------------------------------------------ pose_error, random_rotation


def test_pose_error_known_offsets():
    T_true = make_T(rotvec_to_R([0.1, 0.2, -0.3]), [0.5, -0.2, 1.0])
    offset = make_T(rotvec_to_R([0.0, math.radians(3.0), 0.0]), [0.0, 0.0, 0.0])
    T_est = T_true @ offset
    T_est[:3, 3] += [0.003, -0.004, 0.0]
    trans_m, rot_deg = pose_error(T_est, T_true)
    assert trans_m == pytest.approx(0.005, abs=1e-15)
    assert rot_deg == pytest.approx(3.0, abs=1e-12)
    assert pose_error(T_true, T_true) == (0.0, 0.0)


def test_random_rotation_is_proper_reproducible_and_unbiased():
    Rs = np.array([random_rotation(np.random.default_rng(6)) for _ in range(2)])
    assert np.array_equal(Rs[0], Rs[1])
    rng = np.random.default_rng(7)
    Rs = np.array([random_rotation(rng) for _ in range(2000)])
    assert np.allclose(np.transpose(Rs, (0, 2, 1)) @ Rs, np.eye(3), atol=1e-14)
    assert np.allclose(np.linalg.det(Rs), 1.0, atol=1e-14)
    # Uniform (Haar) rotations have E[R] = 0; each entry of the mean of 2000 draws has a standard
    # deviation of 1/sqrt(3 * 2000) = 0.013, so 0.06 is a > 4-sigma bound.
    assert np.max(np.abs(Rs.mean(axis=0))) < 0.06
