"""Frame-F IK on the iiwa's own model: both variants, the orbit controller, and the physics."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from controllers.camera_motion import OrbitConfig, TargetOrbit
from controllers.frame_f import frame_f_jacobian
from controllers.ik import (
    FrameFIK,
    make_ik,
    manipulability_gradient,
    serial_manipulability_gradient,
)
from controllers.ik_mink import MinkFrameFIK, _collision_geoms, build_controller_model
from sim.depth import Intrinsics
from sim.kinematics import ArmModel

ARM = ArmModel()
POSES = [np.radians(p) for p in ([0, 45, 0, -90, 0, 0, 0], [10, 30, -20, -60, 30, 40, 15],
                                 [0, -50.5, 0, 94.5, 0, 101.1, 0])]
# The paper-sim robot-mode placement (scenarios/paper_sim.py RobotModeConfig): bone 0.65 m in
# front of the iiwa, viewed from 35 deg off vertical, camera 1.1 m away.
PLACEMENT = dict(with_lwr4=False, table_x_m=0.65, view_tilt_deg=35.0)
LIMITS = dict(q_min=ARM.q_min, q_max=ARM.q_max, qdot_max=ARM.qdot_max)


def flange_fn(q):
    f = ARM.flange(q)
    return f.T_base_flange, f.J_flange


P_LOCAL_M = np.array([0.05, 0.0, 1.16])
"""F in the flange frame: 1.16 m ahead of the flange, as at the lab's home (measured)."""


def p_and_jm(q):
    """(J_e, E -> F in world, J_m) at q for F at P_LOCAL_M."""
    p_local = P_LOCAL_M
    f = ARM.flange(q)
    p = f.T_base_flange[:3, :3] @ p_local
    return f.J_flange, p, frame_f_jacobian(f.J_flange, p)


@pytest.fixture(scope="module")
def scene():
    from sim.scene import SceneConfig, build_scene

    return build_scene(SceneConfig(**PLACEMENT))


# --------------------------------------------------------------------------- the pinv variant
@pytest.mark.parametrize("q", POSES)
def test_closed_form_manipulability_gradient_matches_finite_differences(q):
    analytic = serial_manipulability_gradient(ARM.flange_jacobian(q))
    numeric = manipulability_gradient(q, ARM.flange_jacobian)
    assert np.abs(numeric).max() > 1e-3
    np.testing.assert_allclose(analytic, numeric, atol=1e-8)


def test_closed_form_gradient_is_zero_at_an_exact_singularity():
    np.testing.assert_array_equal(serial_manipulability_gradient(ARM.flange_jacobian(np.zeros(7))),
                                  np.zeros(7))
    with pytest.raises(ValueError, match=r"^J must have shape \(6, n\), got \(3, 7\)$"):
        serial_manipulability_gradient(np.zeros((3, 7)))


@pytest.mark.parametrize("q", POSES)
def test_pinv_variant_is_eq5_away_from_singularities_and_limits(q):
    J_e, p, J_m = p_and_jm(q)
    v_f, omega_f = np.array([0.004, -0.002, 0.001]), np.radians([5.0, -10.0, 3.0])
    plain = FrameFIK().solve(q, J_e, p, v_f, omega_f, jacobian_fn=ARM.flange_jacobian,
                             q_min=ARM.q_min, q_max=ARM.q_max, qdot_max=np.full(7, 1e3))
    made = make_ik("pinv").solve(q, J_e, p, v_f, omega_f, q_min=ARM.q_min, q_max=ARM.q_max,
                                 qdot_max=np.full(7, 1e3))
    np.testing.assert_allclose(J_m @ made, np.concatenate([v_f, omega_f]), atol=1e-9)
    np.testing.assert_allclose(made, plain, atol=1e-7)  # priority form == eq. 5, same qdot_0


def test_null_space_term_of_the_pinv_variant_does_not_change_the_twist():
    q = POSES[1]
    J_e, p, J_m = p_and_jm(q)
    ik = make_ik("pinv", manipulability_gain=50.0, joint_limit_gain=50.0)
    zero = np.zeros(3)
    qdot = ik.solve(q, J_e, p, zero, zero, q_min=ARM.q_min, q_max=ARM.q_max,
                    qdot_max=np.full(7, 1e3))
    assert np.linalg.norm(qdot) > 1e-3
    assert np.abs(J_m @ qdot).max() < 1e-9


def test_a_joint_at_its_limit_is_locked_and_the_other_six_keep_the_twist():
    q = POSES[1].copy()
    q[2] = ARM.q_min[2] + math.radians(1.0)  # joint 3 one degree from its lower limit
    J_e, p, J_m = p_and_jm(q)
    xdot = J_m @ np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0])  # what joint 3 alone would do
    kw = dict(q_min=ARM.q_min, q_max=ARM.q_max, qdot_max=np.full(7, 1e3))
    free = make_ik("pinv", limit_margin_rad=0.0).solve(q, J_e, p, xdot[:3], xdot[3:], **kw)
    assert free[2] < -0.2  # unclamped, joint 3 would run into its limit
    qdot = make_ik("pinv").solve(q, J_e, p, xdot[:3], xdot[3:], **kw)
    assert qdot[2] == 0.0
    np.testing.assert_allclose(J_m @ qdot, xdot, atol=1e-9)
    with pytest.raises(ValueError, match=r"^limit_margin_rad must be >= 0, got -1.0$"):
        FrameFIK(limit_margin_rad=-1.0)


def test_make_ik_names_the_allowed_variants():
    assert isinstance(make_ik("pinv"), FrameFIK)
    assert isinstance(make_ik("mink"), MinkFrameFIK)
    with pytest.raises(ValueError, match=r"^unknown IK 'dls'; allowed: mink, pinv$"):
        make_ik("dls")


# --------------------------------------------------------------------- singular / unreachable
@pytest.mark.parametrize("name", ["pinv", "mink"])
def test_singular_or_unreachable_commands_stay_finite_and_within_the_speed_limits(name):
    ik = make_ik(name)
    huge = np.array([50.0, -30.0, 20.0])
    for q in (np.zeros(7), np.radians([0, 0, 0, 0, 0, 0, 90]), POSES[0]):
        J_e, p, _ = p_and_jm(q)
        qdot = ik.solve(q, J_e, p, huge, 10.0 * huge, **LIMITS)
        assert np.all(np.isfinite(qdot))
        assert np.all(np.abs(qdot) <= ARM.qdot_max * (1 + 1e-9))
    # a target 5 m away cannot be reached: the orbit's feedback saturates, velocities stay bounded
    orbit = TargetOrbit(flange_fn, ik, **LIMITS, config=OrbitConfig(max_feedback_mps=10.0))
    orbit.lock(POSES[0], np.array([1.0, 0.0, 0.0]))
    cmd = orbit.command(POSES[0], np.array([0.0, 3.0, 0.0]), np.array([6.0, 0.0, 0.0]))
    assert np.all(np.isfinite(cmd.qdot_rad_s))
    assert np.all(np.abs(cmd.qdot_rad_s) <= ARM.qdot_max * (1 + 1e-9))


# ------------------------------------------------------------------------- the orbit controller
def test_orbit_needs_a_lock_and_follows_a_moved_target(scene):
    ik = make_ik("pinv")
    orbit = TargetOrbit(flange_fn, ik, **LIMITS)
    q = scene.home_qpos.copy()
    with pytest.raises(ValueError, match=r"^frame F is not locked yet; call lock\(q, target\)"):
        orbit.command(q, np.zeros(3), scene.target_world_m)
    orbit.lock(q, scene.target_world_m)
    np.testing.assert_allclose(orbit.f_origin(q), scene.target_world_m, atol=1e-12)
    moved = scene.target_world_m + np.array([0.01, -0.005, 0.0])  # the bone moved 11 mm
    for _ in range(100):  # 1 s at 100 Hz, exact integration of the commanded velocity
        q = q + 0.01 * orbit.command(q, np.zeros(3), moved).qdot_rad_s
    # gain 5/s: the error decays as exp(-5 t) -> 11 mm * e^-5 = 0.08 mm after 1 s
    assert np.linalg.norm(orbit.f_origin(q) - moved) < 2e-4


def _orbit_in_physics(scene, name, direction_deg, seconds=2.0):
    """Turn the camera about the target at 15 deg/s for ``seconds`` on the simulated iiwa, then
    hold for 0.5 s; returns (arc [deg], max target pixel offset [px], max |a| - 1.1 [mm], q)."""
    from sim.simulation import SimConfig, Simulation
    from sim.truth import GroundTruth

    s = Simulation(scene, SimConfig(render=False))
    truth = GroundTruth(s)
    ik = make_ik(name, rest_q=scene.home_qpos) if name == "mink" else make_ik(name)
    orbit = TargetOrbit(flange_fn, ik, **LIMITS)
    target = scene.target_world_m  # the registered target (known here)
    orbit.lock(s.joint_positions("iiwa"), target)
    T0 = truth.T_world_cam
    a0 = T0[:3, 3] - target
    t = math.radians(direction_deg)
    move = math.cos(t) * T0[:3, 0] + math.sin(t) * T0[:3, 1]  # in the image plane
    k = np.cross(a0, move)
    omega = math.radians(15.0) * k / np.linalg.norm(k)
    K = Intrinsics.from_fovy(45.0, 640, 480)
    px_dev = dist_dev = 0.0
    for i in range(int((seconds + 0.5) * 100)):
        q = s.joint_positions("iiwa")
        cmd = orbit.command(q, omega if i < seconds * 100 else np.zeros(3), target)
        s.command_velocities("iiwa", cmd.qdot_rad_s)
        s.step()
        T = truth.T_world_cam
        T_cw = np.linalg.inv(T)
        uv = K.project((T_cw[:3, :3] @ target + T_cw[:3, 3])[None, :])[0]
        px_dev = max(px_dev, float(np.abs(uv - [K.cx, K.cy]).max()))
        dist_dev = max(dist_dev, abs(float(np.linalg.norm(T[:3, 3] - target)) - 1.1))
    a = truth.T_world_cam[:3, 3] - target
    arc = math.degrees(math.acos(float(a @ a0) / (np.linalg.norm(a) * np.linalg.norm(a0))))
    return arc, px_dev, 1e3 * dist_dev, s.joint_positions("iiwa")


@pytest.mark.parametrize("name", ["pinv", "mink"])
def test_ik_carries_the_camera_around_a_30_deg_arc_with_the_target_fixed_in_the_image(
    scene, name
):
    # direction 60 deg from image x toward image y: within the reachable cap (docs/paper_sim.md)
    arc, px_dev, dist_mm, q = _orbit_in_physics(scene, name, 60.0)
    assert arc == pytest.approx(30.0, abs=0.5)
    assert px_dev < 5.0  # 5 px at 640x480 is 0.5 deg
    assert dist_mm < 5.0
    assert np.all(q > ARM.q_min) and np.all(q < ARM.q_max)


def test_at_the_edge_of_the_workspace_the_camera_stops_but_keeps_the_target(scene):
    # toward image -x the cap ends near 17 deg: the joints lock, the arc stops short of 30 deg
    arc, px_dev, dist_mm, _ = _orbit_in_physics(scene, "pinv", 180.0)
    assert arc < 25.0
    assert px_dev < 5.0 and dist_mm < 5.0


# ------------------------------------------------------------------------------- mink variant
def test_mink_variant_realises_the_twist_like_eq5(scene):
    ik = make_ik("mink", rest_q=scene.home_qpos)
    q = scene.home_qpos
    T, _ = flange_fn(q)
    p = scene.target_world_m - T[:3, 3]
    J_m = frame_f_jacobian(ARM.flange_jacobian(q), p)
    omega = np.radians([3.0, -10.0, 5.0])
    qdot = ik.solve(q, None, p, np.zeros(3), omega, **LIMITS)
    twist = J_m @ qdot
    np.testing.assert_allclose(twist[3:], omega, rtol=0.02, atol=1e-4)
    assert np.linalg.norm(twist[:3]) < 1e-3  # F's origin stays within 10 um per 10 ms period
    np.testing.assert_allclose(ik.frame_f_pose()[:3, 3], scene.target_world_m, atol=1e-9)


def test_mink_collision_avoidance_keeps_the_camera_off_the_lwr4(scene):
    """The LWR4+ stands straight up with its tool 0.15 m beside the camera housing; turning the
    camera toward it, the pinv variant runs into it and the mink variant stops short."""
    q0 = scene.home_qpos
    probe = build_controller_model()
    d = mujoco.MjData(probe)
    d.qpos[:7] = q0
    mujoco.mj_kinematics(probe, d)
    housing = [g for g in range(probe.ngeom) if probe.geom_contype[g]
               and (probe.body(probe.geom_bodyid[g]).name or "").startswith("xtion")][-1]
    tool_height = 0.11 + 4 * 0.20 + 0.19 + 0.04 + 0.038 + 0.10  # LWR4+ MJCF: base to tool ball
    T_lwr = np.eye(4)
    T_lwr[:3, 3] = d.geom_xpos[housing] + np.array([0.0, 0.15, -tool_height])
    model = build_controller_model(T_lwr)
    data = mujoco.MjData(model)
    mine, theirs = _collision_geoms(model)
    fromto = np.zeros(6)

    def clearance(q):
        data.qpos[:7] = q
        data.qpos[7:] = 0.0
        mujoco.mj_kinematics(model, data)
        return min(mujoco.mj_geomDistance(model, data, a, b, 1.0, fromto)
                   for a in mine for b in theirs)

    target = scene.target_world_m
    a0 = d.cam_xpos[0] - target
    k = np.cross(a0, [0.0, 1.0, 0.0])
    omega = math.radians(15.0) * k / np.linalg.norm(k)  # the camera moves toward +y
    results = {}
    for name in ("pinv", "mink"):
        if name == "mink":
            ik = MinkFrameFIK(model, rest_q=q0)
            ik.set_obstacle_arm_q(np.zeros(7))
            assert ik.collision_pairs > 0
        else:
            ik = make_ik("pinv")
        orbit = TargetOrbit(flange_fn, ik, **LIMITS)
        orbit.lock(q0, target)
        q, worst = q0.copy(), clearance(q0)
        for _ in range(150):
            q = q + 0.01 * orbit.command(q, omega, target).qdot_rad_s
            worst = min(worst, clearance(q))
        results[name] = (worst, np.linalg.norm(orbit.f_origin(q) - target))
    assert results["pinv"][0] < 0.0  # collides
    assert results["mink"][0] > 0.05 - 0.005  # the minimum distance, up to one step's overshoot
    assert results["mink"][1] < 1e-3  # and F's origin is still on the target


def test_mink_obstacle_arm_input_is_checked():
    ik = MinkFrameFIK(build_controller_model())
    with pytest.raises(ValueError, match=r"^controller model has no LWR4\+"):
        ik.set_obstacle_arm_q(np.zeros(7))
    with_lwr = MinkFrameFIK(build_controller_model(np.eye(4)))
    with pytest.raises(ValueError, match=r"^LWR4\+ joint vector must be 7 finite values"):
        with_lwr.set_obstacle_arm_q(np.zeros(6))
