"""Frame-F Jacobian (eq. 3-4), damped pseudoinverse and null-space IK (eq. 5), without MuJoCo."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from controllers.frame_f import frame_f_jacobian, skew, twist_transfer
from controllers.ik import (
    Damping,
    FrameFIK,
    VelocityIK,
    dls_pinv,
    joint_limit_gradient,
    manipulability,
    manipulability_gradient,
    nullspace_projector,
    scale_to_limits,
    secondary_gradient,
    target_feedback,
)

# A numpy 7-DOF arm with the iiwa 14's public geometry (DESIGN.md §6): axes z y z y z y z,
# shoulder 0.36 m, elbow +0.42 m, wrist +0.40 m, flange +0.126 m, all on the base z axis at q = 0.
AXES = (2, 1, 2, 1, 2, 1, 2)
JOINT_HEIGHTS_M = (0.36, 0.36, 0.78, 0.78, 1.18, 1.18, 1.18)
JOINT_POINTS_M = np.array([[0.0, 0.0, z] for z in JOINT_HEIGHTS_M])
FLANGE_M = np.array([0.0, 0.0, 1.306])
P_F_IN_E_M = np.array([0.03, -0.02, 1.1])  # F 1.1 m ahead of the flange, slightly off-axis
Q_MIN = np.radians([-170, -120, -170, -120, -170, -120, -175])
Q_MAX = -Q_MIN
QDOT_MAX = np.radians([85, 85, 100, 75, 130, 135, 135])
Q_HOME = np.radians([0, 45, 0, -90, 0, 0, 0])
Q_POSE = np.radians([10, 30, -20, -60, 30, 40, 15])


def forward(q):
    """Flange pose (R_W_E, p_W_E) and the joint origins and world axes."""
    rot = np.eye(3)
    pos = np.zeros(3)
    prev = np.zeros(3)
    origins, axes = [], []
    for i in range(7):
        pos = pos + rot @ (JOINT_POINTS_M[i] - prev)
        prev = JOINT_POINTS_M[i]
        e = np.zeros(3)
        e[AXES[i]] = 1.0
        origins.append(pos.copy())
        axes.append(rot @ e)
        rot = rot @ Rotation.from_rotvec(e * q[i]).as_matrix()
    return rot, pos + rot @ (FLANGE_M - prev), origins, axes


def flange_jacobian(q):
    """Geometric (6, 7) Jacobian of the flange origin, world frame, rows [linear; angular]."""
    _, p_e, origins, axes = forward(q)
    J = np.zeros((6, 7))
    for i in range(7):
        J[:3, i] = np.cross(axes[i], p_e - origins[i])
        J[3:, i] = axes[i]
    return J


def frame_f(q):
    rot, p_e, _, _ = forward(q)
    p = rot @ P_F_IN_E_M
    return rot, p_e + p, p


def frame_f_jacobian_of(q):
    return frame_f_jacobian(flange_jacobian(q), frame_f(q)[2])


# ------------------------------------------------------------------------------- frame F (eq. 3)
def test_skew_is_the_cross_product_matrix():
    rng = np.random.default_rng(1)
    for _ in range(5):
        p, v = rng.normal(size=3), rng.normal(size=3)
        np.testing.assert_allclose(skew(p) @ v, np.cross(p, v), atol=1e-15)
        np.testing.assert_allclose(skew(p).T @ v, np.cross(v, p), atol=1e-15)  # [p]x^T w = w x p
    with pytest.raises(ValueError, match=r"^skew needs a vector of shape \(3,\), got \(2,\)$"):
        skew(np.zeros(2))


def test_twist_transfer_gives_v_e_plus_omega_cross_p():
    p = np.array([0.1, -0.2, 1.1])
    v_e, omega_e = np.array([0.3, 0.0, -0.1]), np.array([0.0, 0.5, 0.2])
    out = twist_transfer(p) @ np.concatenate([v_e, omega_e])
    np.testing.assert_allclose(out[:3], v_e + np.cross(omega_e, p), atol=1e-15)
    np.testing.assert_allclose(out[3:], omega_e, atol=1e-15)
    J_e = np.random.default_rng(2).normal(size=(6, 7))
    np.testing.assert_allclose(frame_f_jacobian(J_e, p), twist_transfer(p) @ J_e, atol=1e-14)


@pytest.mark.parametrize("q", [Q_HOME, Q_POSE])
def test_frame_f_jacobian_matches_finite_differences_of_f(q):
    J_m = frame_f_jacobian_of(q)
    h = 1e-6
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = h
        rot_p, org_p, _ = frame_f(q + dq)
        rot_m, org_m, _ = frame_f(q - dq)
        lin = (org_p - org_m) / (2 * h)
        ang = Rotation.from_matrix(rot_p @ rot_m.T).as_rotvec() / (2 * h)  # world-frame rate
        np.testing.assert_allclose(J_m[:3, i], lin, atol=1e-8)
        np.testing.assert_allclose(J_m[3:, i], ang, atol=1e-8)


def test_frame_f_jacobian_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"^J_e must have shape \(6, n\), got \(3, 7\)$"):
        frame_f_jacobian(np.zeros((3, 7)), np.zeros(3))
    with pytest.raises(ValueError, match=r"^p must have shape \(3,\), got \(4,\)$"):
        frame_f_jacobian(np.zeros((6, 7)), np.zeros(4))


# ------------------------------------------------------------------------------ damped inverse
def test_dls_pinv_is_the_exact_pseudoinverse_away_from_singularities():
    J = frame_f_jacobian_of(Q_HOME)
    assert np.linalg.svd(J, compute_uv=False)[-1] > Damping().singular_threshold
    J_pinv = dls_pinv(J)
    np.testing.assert_allclose(J_pinv, J.T @ np.linalg.inv(J @ J.T), atol=1e-12)
    np.testing.assert_allclose(J @ J_pinv, np.eye(6), atol=1e-12)


def test_dls_pinv_stays_bounded_at_singular_jacobians():
    damping = Damping(singular_threshold=0.05, max_damping=0.05)
    bound = 1.0 / (2.0 * damping.max_damping)
    stretched = frame_f_jacobian_of(np.zeros(7))  # arm straight up: a singular pose
    assert np.linalg.svd(stretched, compute_uv=False)[-1] < 1e-12
    rank_deficient = np.random.default_rng(3).normal(size=(6, 7))
    rank_deficient[5] = rank_deficient[4]
    for J in (stretched, rank_deficient):
        J_pinv = dls_pinv(J, damping)
        assert np.all(np.isfinite(J_pinv))
        assert np.linalg.norm(J_pinv, 2) <= bound * (1 + 1e-9)
    # the damping rises continuously as sigma_min falls below the threshold
    assert damping.lambda_sq(0.05) == 0.0
    assert damping.lambda_sq(0.025) == pytest.approx(0.75 * 0.05**2)
    assert damping.lambda_sq(0.0) == pytest.approx(0.05**2)


def test_damping_and_pinv_validation_messages():
    with pytest.raises(ValueError, match=r"^singular_threshold must be > 0, got 0.0$"):
        Damping(singular_threshold=0.0)
    with pytest.raises(ValueError, match=r"^max_damping must be > 0, got -1.0$"):
        Damping(max_damping=-1.0)
    with pytest.raises(ValueError, match=r"^J must be a non-empty 2-D matrix, got shape \(6,\)$"):
        dls_pinv(np.zeros(6))


def test_nullspace_projection_does_not_change_the_twist():
    J = frame_f_jacobian_of(Q_POSE)
    P = nullspace_projector(J, dls_pinv(J))
    qdot_0 = np.random.default_rng(4).normal(size=7)
    assert np.linalg.norm(P @ qdot_0) > 1e-3  # the redundant direction is not empty
    np.testing.assert_allclose(J @ P @ qdot_0, np.zeros(6), atol=1e-12)
    np.testing.assert_allclose(P @ P, P, atol=1e-12)


# ----------------------------------------------------------------------------- secondary task
def test_manipulability_gradient_matches_the_closed_form_of_a_planar_arm():
    """Planar 2-link arm: w = l1 l2 |sin q2|, so dw/dq1 = 0 and dw/dq2 = l1 l2 cos q2 sign."""
    l1, l2 = 0.42, 0.40

    def jac(q):
        s1, c1 = math.sin(q[0]), math.cos(q[0])
        s12, c12 = math.sin(q[0] + q[1]), math.cos(q[0] + q[1])
        return np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])

    for q in (np.array([0.3, 0.7]), np.array([-1.0, -2.0])):
        assert manipulability(jac(q)) == pytest.approx(l1 * l2 * abs(math.sin(q[1])), rel=1e-12)
        grad = manipulability_gradient(q, jac)
        expected = [0.0, l1 * l2 * math.cos(q[1]) * math.copysign(1.0, math.sin(q[1]))]
        np.testing.assert_allclose(grad, expected, atol=1e-8)


def test_manipulability_is_the_same_for_j_e_and_j_m():
    for q in (Q_HOME, Q_POSE):
        assert manipulability(frame_f_jacobian_of(q)) == pytest.approx(
            manipulability(flange_jacobian(q)), rel=1e-10
        )


def test_joint_limit_gradient_is_liegeois_and_points_to_mid_range():
    q = np.array([0.5, -1.0, 0.0])
    q_min = np.array([-1.0, -2.0, -1.0])
    q_max = np.array([1.0, 2.0, 3.0])
    grad = joint_limit_gradient(q, q_min, q_max)

    def cost(x):
        return -np.sum(((x - 0.5 * (q_min + q_max)) / (q_max - q_min)) ** 2) / (2 * len(x))

    h = 1e-6
    fd = [(cost(q + h * e) - cost(q - h * e)) / (2 * h) for e in np.eye(3)]
    np.testing.assert_allclose(grad, fd, atol=1e-9)
    assert grad[0] < 0 and grad[1] > 0 and grad[2] > 0
    with pytest.raises(ValueError, match=r"^q_max must exceed q_min for every joint"):
        joint_limit_gradient(q, q_max, q_min)


def test_secondary_gradient_combines_both_terms_with_the_given_gains():
    jl = joint_limit_gradient(Q_POSE, Q_MIN, Q_MAX)
    mg = manipulability_gradient(Q_POSE, flange_jacobian)
    out = secondary_gradient(
        Q_POSE,
        Q_MIN,
        Q_MAX,
        flange_jacobian,
        manipulability_gain=2.0,
        joint_limit_gain=3.0,
    )
    np.testing.assert_allclose(out, 2.0 * mg + 3.0 * jl, atol=1e-12)
    no_fn = secondary_gradient(Q_POSE, Q_MIN, Q_MAX, None, joint_limit_gain=3.0)
    np.testing.assert_allclose(no_fn, 3.0 * jl, atol=1e-15)


# ------------------------------------------------------------------------------ speed scaling
def test_scale_to_limits_keeps_direction_and_respects_every_limit():
    qdot = np.array([2.0, -0.5, 0.1, 0.0, 3.0, -1.0, 0.2])
    out = scale_to_limits(qdot, QDOT_MAX)
    assert np.all(np.abs(out) <= QDOT_MAX * (1 + 1e-12))
    assert float(np.max(np.abs(out) / QDOT_MAX)) == pytest.approx(1.0, rel=1e-12)
    np.testing.assert_allclose(out / np.linalg.norm(out), qdot / np.linalg.norm(qdot))
    small = 0.1 * QDOT_MAX
    np.testing.assert_array_equal(scale_to_limits(small, QDOT_MAX), small)
    with pytest.raises(ValueError, match=r"^qdot_max must be > 0 for every joint"):
        scale_to_limits(qdot, np.zeros(7))


# ------------------------------------------------------------------------------------ solver
def test_frame_f_ik_reproduces_the_twist_away_from_singularities():
    ik: VelocityIK = FrameFIK()
    v_f = np.array([0.01, -0.02, 0.005])
    omega_f = np.radians([3.0, -10.0, 5.0])
    for q in (Q_HOME, Q_POSE):
        J_e = flange_jacobian(q)
        p = frame_f(q)[2]
        qdot = ik.solve(
            q,
            J_e,
            p,
            v_f,
            omega_f,
            q_min=Q_MIN,
            q_max=Q_MAX,
            qdot_max=np.full(7, 100.0),
            jacobian_fn=flange_jacobian,
        )
        np.testing.assert_allclose(
            frame_f_jacobian(J_e, p) @ qdot, np.concatenate([v_f, omega_f]), atol=1e-9
        )


def test_frame_f_ik_scales_the_whole_solution_to_the_speed_limits():
    ik = FrameFIK(manipulability_gain=0.0, joint_limit_gain=0.0)
    q = Q_POSE
    J_e, p = flange_jacobian(q), frame_f(q)[2]
    omega_f = np.array([0.0, 2.0, 0.0])  # far faster than the arm can follow
    kwargs = dict(q_min=Q_MIN, q_max=Q_MAX)
    free = ik.solve(q, J_e, p, np.zeros(3), omega_f, qdot_max=np.full(7, 1e3), **kwargs)
    limited = ik.solve(q, J_e, p, np.zeros(3), omega_f, qdot_max=QDOT_MAX, **kwargs)
    assert float(np.max(np.abs(limited) / QDOT_MAX)) == pytest.approx(1.0, rel=1e-12)
    scale = np.linalg.norm(limited) / np.linalg.norm(free)
    np.testing.assert_allclose(limited, scale * free, atol=1e-12)
    # F's origin still does not move: only the speed of the rotation about the target changes
    twist = frame_f_jacobian(J_e, p) @ limited
    np.testing.assert_allclose(twist[:3], 0.0, atol=1e-12)


def test_null_space_motion_raises_manipulability_without_moving_f():
    ik = FrameFIK(joint_limit_gain=0.0)
    q = Q_POSE
    J_e, p = flange_jacobian(q), frame_f(q)[2]
    qdot = ik.solve(
        q,
        J_e,
        p,
        np.zeros(3),
        np.zeros(3),
        q_min=Q_MIN,
        q_max=Q_MAX,
        qdot_max=QDOT_MAX,
        jacobian_fn=flange_jacobian,
    )
    assert np.linalg.norm(qdot) > 1e-4
    np.testing.assert_allclose(frame_f_jacobian(J_e, p) @ qdot, np.zeros(6), atol=1e-12)
    dt = 0.01
    assert manipulability(flange_jacobian(q + dt * qdot)) > manipulability(J_e)


def test_frame_f_ik_rejects_mismatched_joint_vectors():
    with pytest.raises(ValueError, match=r"^q must have shape \(7,\) to match J_e, got \(6,\)$"):
        FrameFIK().solve(
            np.zeros(6),
            flange_jacobian(Q_HOME),
            np.zeros(3),
            np.zeros(3),
            np.zeros(3),
            q_min=Q_MIN,
            q_max=Q_MAX,
            qdot_max=QDOT_MAX,
        )


def test_target_feedback_is_proportional_and_optionally_capped():
    now = np.array([0.0, 0.0, 0.0])
    target = np.array([0.003, -0.004, 0.0])
    np.testing.assert_allclose(target_feedback(now, target, 2.0), [0.006, -0.008, 0.0])
    capped = target_feedback(now, target, 2.0, max_speed_mps=0.005)
    assert np.linalg.norm(capped) == pytest.approx(0.005)
    np.testing.assert_allclose(capped / 0.005, [0.6, -0.8, 0.0])
    with pytest.raises(ValueError, match=r"^gain must be finite and >= 0 \[1/s\], got -1.0$"):
        target_feedback(now, target, -1.0)
    with pytest.raises(ValueError, match=r"^max_speed_mps must be > 0 or None, got 0.0$"):
        target_feedback(now, target, 1.0, max_speed_mps=0.0)
