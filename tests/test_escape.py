"""Escape planners (paper eq. 1-2) and the camera-sphere helpers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.escape import (
    CAMERA_SPEED_RAD_S,
    PLANNER_NAMES,
    CameraSphereState,
    angle_between_deg,
    angles_between_deg,
    escape_normal,
    get_planner,
    greedy_escape_axis,
    obstacle_angular_velocity,
    paper_escape_axis,
    rotate_about,
)

RNG_SEED = 20170621


def _unit(v):
    return v / np.linalg.norm(v)


def _random_case(rng, *, ratio_range):
    """Random a, b (angle below 60 deg), obstacle axis k_b perpendicular to b, and speeds."""
    a = _unit(rng.normal(size=3)) * rng.uniform(0.8, 1.4)
    while True:
        b = _unit(rng.normal(size=3)) * rng.uniform(0.1, 0.5)
        if 1.0 < angle_between_deg(a, b) < 60.0:
            break
    k_b = _unit(np.cross(b, rng.normal(size=3)))
    omega_a = CAMERA_SPEED_RAD_S
    omega_b = omega_a * rng.uniform(*ratio_range)
    return a, b, k_b, omega_a, omega_b


def _approaching(a, b, k_b):
    return float(k_b @ np.cross(_unit(b), _unit(a))) > 1e-3


# ------------------------------------------------------------------------------------- eq. 1
def test_eq1_matches_finite_differences_of_rotating_a_and_b():
    rng = np.random.default_rng(RNG_SEED)
    h = 1e-6
    for _ in range(50):
        a, b, k_b, omega_a, omega_b = _random_case(rng, ratio_range=(0.2, 3.0))
        k_a = _unit(rng.normal(size=3))

        def dot_at(t, a=a, b=b, k_a=k_a, k_b=k_b, omega_a=omega_a, omega_b=omega_b):
            a_t = rotate_about(a, omega_a * k_a, t)
            b_t = rotate_about(b, omega_b * k_b, t)
            return float(_unit(a_t) @ _unit(b_t))

        fd = (dot_at(h) - dot_at(-h)) / (2 * h)
        eq1 = float(np.cross(_unit(b), _unit(a)) @ (omega_b * k_b - omega_a * k_a))
        assert fd == pytest.approx(eq1, abs=1e-8)


# -------------------------------------------------------------------------------- paper, fast
def test_fast_case_relative_velocity_is_tangent_to_the_circle_of_radius_omega_a():
    rng = np.random.default_rng(RNG_SEED + 1)
    checked = 0
    while checked < 30:
        a, b, k_b, omega_a, omega_b = _random_case(rng, ratio_range=(1.05, 4.0))
        if not _approaching(a, b, k_b):
            continue
        k_a = paper_escape_axis(a, b, omega_b, k_b, omega_a)
        n_hat = _unit(np.cross(_unit(b), _unit(a)))
        rel = omega_b * k_b - omega_a * k_a
        alpha = math.acos(omega_a / omega_b)
        assert np.linalg.norm(k_a) == pytest.approx(1.0, abs=1e-12)
        # tangent from the origin: the radius (-omega_a k_a) is perpendicular to rel
        assert float(rel @ k_a) == pytest.approx(0.0, abs=1e-12)
        assert angle_between_deg(k_a, k_b) == pytest.approx(math.degrees(alpha), abs=1e-9)
        # k_a lies in the plane of k_b and n_hat, turned from k_b toward n_hat
        plane_normal = _unit(np.cross(k_b, n_hat))
        assert float(k_a @ plane_normal) == pytest.approx(0.0, abs=1e-12)
        assert float(np.cross(k_b, k_a) @ plane_normal) > 0.0
        checked += 1


def test_fast_case_maximises_the_angle_of_the_relative_velocity_from_n_hat():
    """Brute force over k_a in the (k_b, n_hat) plane: the paper's choice is the maximiser."""
    rng = np.random.default_rng(RNG_SEED + 2)
    checked = 0
    while checked < 10:
        a, b, k_b, omega_a, omega_b = _random_case(rng, ratio_range=(1.1, 3.0))
        if not _approaching(a, b, k_b):
            continue
        n_hat = _unit(np.cross(_unit(b), _unit(a)))
        e1 = k_b
        e2 = _unit(n_hat - (n_hat @ k_b) * k_b)  # in-plane, toward n_hat
        phis = np.linspace(-math.pi, math.pi, 20001)
        cands = np.cos(phis)[:, None] * e1 + np.sin(phis)[:, None] * e2
        rel = omega_b * k_b - omega_a * cands
        cosines = (rel @ n_hat) / np.linalg.norm(rel, axis=1)
        best = cands[int(np.argmin(cosines))]
        k_a = paper_escape_axis(a, b, omega_b, k_b, omega_a)
        assert angle_between_deg(k_a, best) < 2 * math.degrees(phis[1] - phis[0])
        checked += 1


def test_head_on_turns_k_b_about_a_by_alpha_with_a_fixed_sign():
    a = np.array([0.0, 0.0, 1.1])
    b = np.array([-0.25 * math.sin(0.2), 0.0, 0.25 * math.cos(0.2)])  # n_hat = +y = k_b
    k_b = np.array([0.0, 1.0, 0.0])
    omega_a = CAMERA_SPEED_RAD_S
    omega_b = 2.0 * omega_a
    alpha = math.acos(0.5)
    k_a = paper_escape_axis(a, b, omega_b, k_b, omega_a)
    np.testing.assert_allclose(k_a, [-math.sin(alpha), math.cos(alpha), 0.0], atol=1e-15)
    omega = get_planner("paper")(a, b, omega_b, k_b, in_cone=True, omega_a_rad_s=omega_a)
    np.testing.assert_allclose(omega, omega_a * k_a, atol=1e-15)  # already perpendicular to a


# ---------------------------------------------------------------------------- paper, slow etc.
def test_slow_obstacle_escape_decreases_cosine_by_finite_differences():
    rng = np.random.default_rng(RNG_SEED + 3)
    h = 1e-6
    for name in ("paper", "greedy"):
        planner = get_planner(name)
        for _ in range(40):
            a, b, k_b, omega_a, omega_b = _random_case(rng, ratio_range=(0.0, 0.95))
            omega_cam = planner(a, b, omega_b, k_b, in_cone=True, omega_a_rad_s=omega_a)

            def dot_at(t, a=a, b=b, k_b=k_b, omega_b=omega_b, omega_cam=omega_cam):
                a_t = rotate_about(a, omega_cam, t)
                return float(_unit(a_t) @ _unit(rotate_about(b, omega_b * k_b, t)))

            rate = (dot_at(h) - dot_at(-h)) / (2 * h)
            sin_ab = float(np.linalg.norm(np.cross(_unit(a), _unit(b))))
            # eq. 1 with k_a = n_hat: rate = sin(ab) (omega_b k_b . n_hat - omega_a) < 0
            assert rate < -(omega_a - omega_b) * sin_ab * 0.999


def test_slow_or_receding_obstacle_gives_n_hat():
    a = np.array([0.0, 0.0, 1.0])
    b = np.array([0.1, 0.05, 0.3])
    n_hat = _unit(np.cross(_unit(b), _unit(a)))
    k_fast_receding = -n_hat  # (omega_b k_b) . n_hat < 0
    np.testing.assert_allclose(
        paper_escape_axis(a, b, 3 * CAMERA_SPEED_RAD_S, k_fast_receding), n_hat, atol=1e-15
    )
    k_approach = _unit(n_hat + np.array([0.0, 0.0, 0.3]))
    np.testing.assert_allclose(
        paper_escape_axis(a, b, 0.9 * CAMERA_SPEED_RAD_S, k_approach), n_hat, atol=1e-15
    )
    np.testing.assert_allclose(
        greedy_escape_axis(a, b, 3 * CAMERA_SPEED_RAD_S, k_approach), n_hat, atol=1e-15
    )


def test_output_drops_the_component_along_a_without_renormalising():
    a = np.array([0.0, 0.0, 1.1])
    b = np.array([0.05, 0.02, 0.25])
    n_hat = _unit(np.cross(_unit(b), _unit(a)))
    k_b = _unit(n_hat + np.array([0.2, -0.1, 0.6]))  # approaching, with a part along a
    omega_b = 2.5 * CAMERA_SPEED_RAD_S
    k_a = paper_escape_axis(a, b, omega_b, k_b)
    assert abs(float(k_a @ _unit(a))) > 0.1  # the case actually exercises the projection
    omega = get_planner("paper")(a, b, omega_b, k_b, in_cone=True)
    a_hat = _unit(a)
    expected = CAMERA_SPEED_RAD_S * (k_a - (k_a @ a_hat) * a_hat)
    np.testing.assert_allclose(omega, expected, atol=1e-16)
    assert float(omega @ a_hat) == pytest.approx(0.0, abs=1e-16)
    assert np.linalg.norm(omega) < 0.995 * CAMERA_SPEED_RAD_S


def test_not_in_cone_and_static_give_zero():
    a = np.array([0.0, 0.0, 1.1])
    b = np.array([0.05, 0.0, 0.25])
    k_b = np.array([0.0, 1.0, 0.0])
    for name in PLANNER_NAMES:
        omega = get_planner(name)(a, b, 0.5, k_b, in_cone=False)
        np.testing.assert_array_equal(omega, np.zeros(3))
    np.testing.assert_array_equal(get_planner("static")(a, b, 0.5, k_b, in_cone=True), np.zeros(3))
    # without an obstacle the caller may pass placeholders: they are not used
    for name in PLANNER_NAMES:
        omega = get_planner(name)(a, np.zeros(3), 0.0, np.zeros(3), in_cone=False)
        np.testing.assert_array_equal(omega, np.zeros(3))


def test_obstacle_on_the_line_of_sight_uses_documented_sides():
    a = np.array([0.0, 0.0, 1.1])
    b = np.array([0.0, 0.0, 0.25])
    k_b = np.array([0.0, 1.0, 0.0])
    # moving: n_hat = unit(k_b x a_hat) = +x; the camera leaves perpendicular to the path
    np.testing.assert_allclose(escape_normal(_unit(a), _unit(b), 0.4, k_b), [1.0, 0.0, 0.0])
    omega = get_planner("paper")(a, b, 0.4, k_b, in_cone=True)
    np.testing.assert_allclose(omega, [CAMERA_SPEED_RAD_S, 0.0, 0.0], atol=1e-16)
    # not moving: unit(e x a_hat) with e the least aligned world axis (x) -> -y
    np.testing.assert_allclose(escape_normal(_unit(a), _unit(b), 0.0, np.zeros(3)), [0, -1, 0])
    # moving along the line of sight (k_b parallel to a) falls back to the world axis too
    np.testing.assert_allclose(
        escape_normal(_unit(a), _unit(b), 0.4, np.array([0.0, 0.0, 1.0])), [0, -1, 0]
    )


def test_get_planner_rejects_unknown_names():
    with pytest.raises(ValueError) as err:
        get_planner("x")
    assert str(err.value) == "unknown planner 'x'; allowed: greedy, paper, static"
    assert PLANNER_NAMES == ("greedy", "paper", "static")


def test_planner_input_validation_messages():
    a = np.array([0.0, 0.0, 1.0])
    b = np.array([0.1, 0.0, 0.3])
    k_b = np.array([0.0, 1.0, 0.0])
    with pytest.raises(ValueError, match=r"^omega_b_rad_s must be finite and >= 0, got -1.0$"):
        paper_escape_axis(a, b, -1.0, k_b)
    with pytest.raises(ValueError, match=r"^omega_a_rad_s must be finite and > 0, got 0.0$"):
        paper_escape_axis(a, b, 1.0, k_b, 0.0)
    with pytest.raises(
        ValueError,
        match=r"^k_b must be a unit vector when omega_b_rad_s > 0, got \[0.0, 2.0, 0.0\]$",
    ):
        paper_escape_axis(a, b, 1.0, 2 * k_b)
    with pytest.raises(ValueError, match=r"^a must be non-zero, got \[0.0, 0.0, 0.0\]$"):
        paper_escape_axis(np.zeros(3), b, 1.0, k_b)
    with pytest.raises(ValueError, match=r"^b must have shape \(3,\), got \(2,\)$"):
        paper_escape_axis(a, np.zeros(2), 1.0, k_b)


# ----------------------------------------------------------------------------------- helpers
def test_rotate_about_is_an_exact_rodrigues_step():
    v = np.array([1.0, 0.0, 0.5])
    out = rotate_about(v, np.array([0.0, 0.0, math.pi / 2]), 1.0)
    np.testing.assert_allclose(out, [0.0, 1.0, 0.5], atol=1e-15)
    np.testing.assert_array_equal(rotate_about(v, np.zeros(3), 0.01), v)
    rng = np.random.default_rng(RNG_SEED + 4)
    for _ in range(20):
        v = rng.normal(size=3)
        omega = rng.normal(size=3)
        out = rotate_about(v, omega, 0.3)
        assert np.linalg.norm(out) == pytest.approx(np.linalg.norm(v), rel=1e-14)
        assert float(out @ omega) == pytest.approx(float(v @ omega), abs=1e-13)
        # composing two half steps equals one step (constant angular velocity)
        np.testing.assert_allclose(rotate_about(rotate_about(v, omega, 0.15), omega, 0.15), out)


def test_angle_between_deg_is_accurate_at_small_and_large_angles():
    assert angle_between_deg(np.array([1.0, 0, 0]), np.array([0, 2.0, 0])) == pytest.approx(90.0)
    tiny = math.radians(1e-7)
    u = np.array([0.0, 0.0, 1.0])
    assert angle_between_deg(u, np.array([math.sin(tiny), 0, math.cos(tiny)])) == pytest.approx(
        1e-7, rel=1e-9
    )
    assert angle_between_deg(u, -u) == 180.0
    with pytest.raises(ValueError, match=r"^angle_between_deg needs non-zero vectors"):
        angle_between_deg(u, np.zeros(3))


def test_angle_between_deg_matches_the_cross_and_dot_product_formula():
    rng = np.random.default_rng(RNG_SEED)
    for u, v in rng.normal(size=(200, 2, 3)):
        ref = math.degrees(math.atan2(np.linalg.norm(np.cross(u, v)), u @ v))
        assert angle_between_deg(u, v) == pytest.approx(ref, abs=1e-12)


def test_camera_sphere_state_steps_on_its_sphere():
    state = CameraSphereState(np.array([0.0, 0.0, 1.1]))
    nxt = state.stepped(np.array([0.0, CAMERA_SPEED_RAD_S, 0.0]), 1.0)
    assert nxt.radius_m == pytest.approx(1.1, rel=1e-15)
    assert state.angle_to_deg(nxt.a_m) == pytest.approx(15.0, abs=1e-12)
    assert nxt.a_m[0] > 0.0  # +y rotation moves +z toward +x
    with pytest.raises(ValueError, match=r"^a_m must be non-zero, got \[0.0, 0.0, 0.0\]$"):
        CameraSphereState(np.zeros(3))


def test_obstacle_angular_velocity_recovers_a_known_rotation():
    rng = np.random.default_rng(RNG_SEED + 5)
    dt = 0.01
    for _ in range(20):
        b0 = rng.normal(size=3)
        k = _unit(np.cross(b0, rng.normal(size=3)))
        omega = rng.uniform(0.05, 3.0)
        b1 = rotate_about(b0, omega * k, dt) * 1.3  # |b| changes are ignored
        omega_est, k_est = obstacle_angular_velocity(b0, b1, dt)
        assert omega_est == pytest.approx(omega, rel=1e-9)
        np.testing.assert_allclose(k_est, k, atol=1e-9)
    # a spin component along b is not observable: the perpendicular part is recovered, exactly
    # in the limit dt -> 0 (the minimal rotation between the two samples differs at second order)
    b0 = np.array([0.0, 0.0, 0.3])
    dt_small = 1e-4
    b1 = rotate_about(b0, np.array([0.0, 1.0, 5.0]), dt_small)
    omega_est, k_est = obstacle_angular_velocity(b0, b1, dt_small)
    assert omega_est == pytest.approx(1.0, rel=1e-6)
    np.testing.assert_allclose(k_est, [0.0, 1.0, 0.0], atol=1e-3)
    assert abs(k_est[0]) > 1e-6  # the residual is real: the test is not vacuous at this dt


def test_obstacle_angular_velocity_edge_cases():
    b = np.array([0.1, 0.2, 0.3])
    omega, k = obstacle_angular_velocity(b, 2 * b, 0.01)
    assert omega == 0.0
    np.testing.assert_array_equal(k, np.zeros(3))
    with pytest.raises(ValueError, match=r"^dt_s must be > 0, got 0.0$"):
        obstacle_angular_velocity(b, b, 0.0)
    with pytest.raises(ValueError, match=r"^b_prev_m and b_now_m are opposite"):
        obstacle_angular_velocity(b, -b, 0.01)


# ------------------------------------------------------------------------- angles, row by row
def test_angles_between_rows_are_the_scalar_floats():
    rng = np.random.default_rng(RNG_SEED + 40)
    u, v = rng.normal(size=(2, 2000, 3))
    v[::5] = 3.0 * u[::5]  # parallel: 0 deg
    v[::7] = -2.0 * u[::7]  # opposite: 180 deg
    v[::11] = u[::11] + 1e-9 * rng.normal(size=(len(u[::11]), 3))  # nearly parallel
    got = angles_between_deg(u, v)
    assert got.shape == (2000,)
    # the same formula; numpy's SIMD arctan2 (AVX-512 builds) may round the last bit otherwise
    want = [angle_between_deg(a, b) for a, b in zip(u, v, strict=True)]
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-12)
    assert angles_between_deg(u[0], v[0]) == pytest.approx(angle_between_deg(u[0], v[0]),
                                                           rel=1e-14)  # one row: a scalar


def test_angles_between_a_zero_or_non_finite_vector_are_nan():
    u = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [np.nan, 0.0, 1.0]])
    v = np.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    got = angles_between_deg(u, v)
    assert got[0] == 90.0
    assert np.isnan(got[1:]).all()


def test_angles_between_needs_rows_of_three():
    with pytest.raises(ValueError) as e:
        angles_between_deg(np.zeros((4, 2)), np.ones((4, 3)))
    assert str(e.value) == "angles_between_deg needs (..., 3) arrays, got shapes (4, 2) and (4, 3)"
