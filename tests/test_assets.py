"""Tests for the robot and prop MJCF assets and their spec module (sim/robots.py).

The expected figures are written out here from /work/shared/DESIGN.md §5–6 (and, for the LWR4+
torques and speeds, the "KUKA LWR4+ public specification" figures of the brief), independently of
both the MJCF files and sim/robots.py, so that a wrong number in either is caught.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest
from dm_control import mjcf

from sim import robots
from sim.robots import IIWA14, LWR4, XTION, ArmSpec, CameraSpec

TIMESTEP_S = 0.002  # the scene's physics step (500 Hz), see the brief
JOINTS = tuple(f"joint{i}" for i in range(1, 8))
AXES_ZYZYZYZ = np.array([[0, 0, 1], [0, 1, 0]] * 3 + [[0, 0, 1]], dtype=float)

# Independent figures: DESIGN.md §6 (iiwa, LWR4+ geometry and limits), brief (LWR4+ torque/speed).
EXPECTED = {
    "iiwa14": {
        "lengths_m": (0.36, 0.42, 0.40, 0.126),
        "limits_deg": (170, 120, 170, 120, 170, 120, 175),
        "speeds_deg_s": (85, 85, 100, 75, 130, 135, 135),
        "torques_nm": (320, 320, 176, 176, 110, 40, 40),
        "masses_kg": (5.8, 6.4, 3.5, 3.5, 3.5, 1.8, 1.2),
        "home_deg": (0, 45, 0, -90, 0, 0, 0),
    },
    "lwr4": {
        "lengths_m": (0.31, 0.40, 0.39, 0.078),
        "limits_deg": (170, 120, 170, 120, 170, 120, 170),
        "speeds_deg_s": (110, 110, 128, 128, 204, 184, 184),
        "torques_nm": (176, 176, 100, 100, 100, 38, 38),
        # Not given by DESIGN.md: "realistic, about 2–2.7 kg per link, ~16 kg in total".
        "masses_kg": None,
        "home_deg": (0, 45, 0, -45, 0, 90, 0),
    },
}
ARMS = {"iiwa14": IIWA14, "lwr4": LWR4}
ALL_ASSETS = {
    "iiwa14": IIWA14.asset_path,
    "lwr4": LWR4.asset_path,
    "xtion": robots.XTION_ASSET_PATH,
    "table": robots.TABLE_ASSET_PATH,
}


def _load(path: Path) -> mujoco.MjModel:
    model = mujoco.MjModel.from_xml_path(str(path))
    model.opt.timestep = TIMESTEP_S
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    return model


def _iiwa_with_xtion() -> mujoco.MjModel:
    """The iiwa with the Xtion attached at its flange site, composed as the scene does."""
    arm = mjcf.from_path(str(IIWA14.asset_path))
    arm.find("site", robots.FLANGE_SITE).attach(mjcf.from_path(str(robots.XTION_ASSET_PATH)))
    physics = mjcf.Physics.from_mjcf_model(arm)
    model = physics.model.ptr
    model.opt.timestep = TIMESTEP_S
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    return model


def _rotation(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rodrigues: rotation by angle about the unit axis."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle_rad) * k + (1 - math.cos(angle_rad)) * k @ k


def _poe_flange(lengths_m: tuple[float, ...], q_rad: np.ndarray) -> np.ndarray:
    """T_base_flange by the product of exponentials, from the four link figures only.

    At q = 0 the arm is straight up: joints 1, 3, 5, 7 turn about z through the base axis, joints
    2, 4, 6 about y through points at heights l0, l0 + l1, l0 + l1 + l2, and the flange frame is
    the base frame lifted by the sum of the lengths.
    """
    l0, l1, l2, l3 = lengths_m
    heights = (0.0, l0, 0.0, l0 + l1, 0.0, l0 + l1 + l2, 0.0)
    t_base_flange = np.eye(4)
    for axis, height, angle in zip(AXES_ZYZYZYZ, heights, q_rad, strict=True):
        rot = _rotation(axis, angle)
        point = np.array([0.0, 0.0, height])
        screw = np.eye(4)
        screw[:3, :3] = rot
        screw[:3, 3] = (np.eye(3) - rot) @ point
        t_base_flange = t_base_flange @ screw
    home = np.eye(4)
    home[2, 3] = l0 + l1 + l2 + l3
    return t_base_flange @ home


def _joint_ids(model: mujoco.MjModel) -> list[int]:
    return [model.joint(name).id for name in JOINTS]


# --- every asset --------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(ALL_ASSETS))
def test_asset_loads_alone_and_steps_2s_without_warnings(name: str) -> None:
    model = _load(ALL_ASSETS[name])
    data = mujoco.MjData(model)
    if model.nkey:
        mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    for _ in range(round(2.0 / TIMESTEP_S)):
        mujoco.mj_step(model, data)
    assert data.time == pytest.approx(2.0)
    assert data.warning.number.sum() == 0
    assert np.all(np.isfinite(data.qpos))


@pytest.mark.parametrize("name", sorted(ALL_ASSETS))
def test_asset_parses_with_dm_control(name: str) -> None:
    root = mjcf.from_path(str(ALL_ASSETS[name]))
    assert root.model == name


@pytest.mark.parametrize("name", sorted(ALL_ASSETS))
def test_asset_visual_and_collision_classes(name: str) -> None:
    model = _load(ALL_ASSETS[name])
    visual = model.geom_group == 2
    collision = model.geom_group == 3
    assert np.all(visual | collision)
    assert visual.any() and collision.any()
    assert np.all(model.geom_contype[visual] == 0) and np.all(model.geom_conaffinity[visual] == 0)
    assert np.all(model.geom_contype[collision] == 1)
    allowed = {
        mujoco.mjtGeom.mjGEOM_CAPSULE,
        mujoco.mjtGeom.mjGEOM_CYLINDER,
        mujoco.mjtGeom.mjGEOM_BOX,
        mujoco.mjtGeom.mjGEOM_SPHERE,
    }
    assert set(model.geom_type.tolist()) <= {int(t) for t in allowed}


# --- arms: kinematics ---------------------------------------------------------------------------


@pytest.mark.parametrize("arm", sorted(ARMS))
def test_flange_matches_independent_product_of_exponentials(arm: str) -> None:
    model = _load(ARMS[arm].asset_path)
    data = mujoco.MjData(model)
    qpos_adr = model.jnt_qposadr[_joint_ids(model)]
    limits = model.jnt_range[_joint_ids(model)]
    site = model.site(robots.FLANGE_SITE).id
    rng = np.random.default_rng(20170621)
    for _ in range(50):
        q = rng.uniform(limits[:, 0], limits[:, 1])
        data.qpos[qpos_adr] = q
        mujoco.mj_kinematics(model, data)
        expected = _poe_flange(EXPECTED[arm]["lengths_m"], q)
        np.testing.assert_allclose(data.site_xpos[site], expected[:3, 3], rtol=0, atol=1e-6)
        np.testing.assert_allclose(
            data.site_xmat[site].reshape(3, 3), expected[:3, :3], rtol=0, atol=1e-6
        )


@pytest.mark.parametrize("arm", sorted(ARMS))
def test_flange_at_zero_is_straight_up_with_identity_orientation(arm: str) -> None:
    model = _load(ARMS[arm].asset_path)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    site = model.site(robots.FLANGE_SITE).id
    height_m = sum(EXPECTED[arm]["lengths_m"])
    np.testing.assert_allclose(data.site_xpos[site], [0, 0, height_m], atol=1e-12)
    np.testing.assert_allclose(data.site_xmat[site].reshape(3, 3), np.eye(3), atol=1e-12)
    # link0 is a direct child of the worldbody and nothing is free-floating.
    assert model.body_parentid[model.body("link0").id] == 0
    assert mujoco.mjtJoint.mjJNT_FREE not in model.jnt_type


@pytest.mark.parametrize("arm", sorted(ARMS))
def test_joint_axes_are_zyzyzyz_in_the_zero_configuration(arm: str) -> None:
    model = _load(ARMS[arm].asset_path)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    ids = _joint_ids(model)
    assert model.njnt == 7
    assert np.all(model.jnt_type[ids] == mujoco.mjtJoint.mjJNT_HINGE)
    np.testing.assert_allclose(data.xaxis[ids], AXES_ZYZYZYZ, atol=1e-12)
    # Every axis passes through the base z-axis at q = 0.
    np.testing.assert_allclose(data.xanchor[ids][:, :2], 0.0, atol=1e-12)


# --- arms: limits, torques, speeds, masses, home --------------------------------------------------


@pytest.mark.parametrize("arm", sorted(ARMS))
def test_joint_limits_read_back_from_model_and_spec(arm: str) -> None:
    model = _load(ARMS[arm].asset_path)
    ids = _joint_ids(model)
    limits_rad = np.deg2rad(EXPECTED[arm]["limits_deg"])
    expected = np.column_stack([-limits_rad, limits_rad])
    assert np.all(model.jnt_limited[ids])
    np.testing.assert_allclose(model.jnt_range[ids], expected, atol=1e-9)
    np.testing.assert_allclose(ARMS[arm].joint_limits_rad, expected, atol=1e-12)
    # Servo targets are limited to the joint range.
    acts = [model.actuator(f"actuator{i}").id for i in range(1, 8)]
    assert np.all(model.actuator_ctrllimited[acts])
    np.testing.assert_array_equal(model.actuator_trnid[acts, 0], ids)
    np.testing.assert_allclose(model.actuator_ctrlrange[acts], expected, atol=1e-9)


@pytest.mark.parametrize("arm", sorted(ARMS))
def test_torque_limits_read_back_from_model_and_spec(arm: str) -> None:
    model = _load(ARMS[arm].asset_path)
    torques = np.array(EXPECTED[arm]["torques_nm"], dtype=float)
    expected = np.column_stack([-torques, torques])
    acts = [model.actuator(f"actuator{i}").id for i in range(1, 8)]
    assert np.all(model.actuator_forcelimited[acts])
    np.testing.assert_array_equal(model.actuator_forcerange[acts], expected)
    # The joint-level cap bounds servo + gravity compensation together.
    ids = _joint_ids(model)
    assert np.all(model.jnt_actfrclimited[ids])
    np.testing.assert_array_equal(model.jnt_actfrcrange[ids], expected)
    np.testing.assert_array_equal(ARMS[arm].max_torque_nm, torques)


@pytest.mark.parametrize("arm", sorted(ARMS))
def test_speed_limits_and_lengths_in_spec(arm: str) -> None:
    spec = ARMS[arm]
    np.testing.assert_allclose(
        spec.max_speed_rad_s, np.deg2rad(EXPECTED[arm]["speeds_deg_s"]), atol=1e-12
    )
    assert spec.link_lengths_m == EXPECTED[arm]["lengths_m"]
    assert spec.joint_names == JOINTS
    assert spec.name == arm
    assert spec.asset_path.is_file()


@pytest.mark.parametrize("arm", sorted(ARMS))
def test_link_masses_match_spec(arm: str) -> None:
    model = _load(ARMS[arm].asset_path)
    masses = np.array([model.body_mass[model.body(f"link{i}").id] for i in range(1, 8)])
    np.testing.assert_allclose(masses, ARMS[arm].link_masses_kg, atol=1e-12)
    if EXPECTED[arm]["masses_kg"] is not None:
        np.testing.assert_allclose(masses, EXPECTED[arm]["masses_kg"], atol=1e-12)
    else:
        assert np.all((masses >= 0.2) & (masses <= 2.7))
        assert 15.0 <= model.body_mass.sum() <= 17.0
    # Explicit, positive inertia on every body (none inferred from geoms: geoms have density 0).
    assert np.all(model.body_inertia[1:] > 0)


@pytest.mark.parametrize("arm", sorted(ARMS))
def test_home_keyframe_matches_spec(arm: str) -> None:
    model = _load(ARMS[arm].asset_path)
    key = model.key("home")
    home = np.deg2rad(EXPECTED[arm]["home_deg"])
    np.testing.assert_allclose(key.qpos, home, atol=1e-9)
    np.testing.assert_allclose(key.ctrl, home, atol=1e-9)
    np.testing.assert_allclose(ARMS[arm].home_qpos_rad, home, atol=1e-12)


@pytest.mark.parametrize("arm", sorted(ARMS))
def test_no_self_contact_at_zero_and_home(arm: str) -> None:
    model = _load(ARMS[arm].asset_path)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert data.ncon == 0
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    mujoco.mj_forward(model, data)
    assert data.ncon == 0


def test_lwr4_tool_tip_site_is_past_the_flange() -> None:
    model = _load(LWR4.asset_path)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    tip = data.site_xpos[model.site(robots.EE_SITE).id]
    flange = data.site_xpos[model.site(robots.FLANGE_SITE).id]
    assert tip[2] - flange[2] == pytest.approx(0.14, abs=1e-12)
    radii = model.geom_size[model.geom_bodyid == model.body("ee").id][:, 0]
    assert radii.max() == pytest.approx(0.04)


# --- arms: gravity compensation, torque sensors, servos ------------------------------------------


@pytest.mark.parametrize("with_camera", [False, True], ids=["bare", "with_xtion"])
def test_iiwa_holds_home_for_2s(with_camera: bool) -> None:
    model = _iiwa_with_xtion() if with_camera else _load(IIWA14.asset_path)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    for _ in range(round(2.0 / TIMESTEP_S)):
        mujoco.mj_step(model, data)
    np.testing.assert_allclose(data.qpos[:7], IIWA14.home_qpos_rad, rtol=0, atol=1e-3)
    assert data.warning.number.sum() == 0


def test_iiwa_gravity_compensation_is_delivered_through_the_actuators() -> None:
    model = _load(IIWA14.asset_path)
    assert np.all(model.jnt_actgravcomp)
    assert np.all(model.body_gravcomp[[model.body(f"link{i}").id for i in range(1, 8)]] == 1)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    for _ in range(50):
        mujoco.mj_step(model, data)
    torque_sensors = np.array([data.sensor(f"torque{i}").data[0] for i in range(1, 8)])
    # At rest the joint torque sensors read the gravity torque (qfrc_bias at zero velocity) ...
    np.testing.assert_allclose(torque_sensors, data.qfrc_bias, atol=1e-3)
    assert abs(torque_sensors[1]) > 10.0  # joint2 carries the arm at home: tens of N·m
    # ... while the servos themselves push (almost) nothing.
    np.testing.assert_allclose(data.actuator_force, 0.0, atol=1e-3)


def _step_response(model: mujoco.MjModel, joint: int, step_rad: float, duration_s: float):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    start = data.qpos[joint]
    data.ctrl[joint] = start + step_rad
    trace = []
    for _ in range(round(duration_s / TIMESTEP_S)):
        mujoco.mj_step(model, data)
        trace.append(data.qpos[joint] - start)
    return np.array(trace), data


@pytest.mark.parametrize("joint", range(7))
@pytest.mark.parametrize("arm", sorted(ARMS))
def test_servo_step_settles_without_overshoot(arm: str, joint: int) -> None:
    step_rad = 0.1
    trace, data = _step_response(_load(ARMS[arm].asset_path), joint, step_rad, 1.0)
    overshoot = (trace.max() - step_rad) / step_rad
    assert overshoot < 0.10
    settled = trace[round(0.3 / TIMESTEP_S) :]  # measured settling (2 %): 0.07–0.14 s
    assert np.all(np.abs(settled - step_rad) < 0.02 * step_rad)
    assert abs(trace[-1] - step_rad) < 1e-4
    assert data.warning.number.sum() == 0


@pytest.mark.parametrize("joint", range(7))
@pytest.mark.parametrize("arm", sorted(ARMS))
def test_servo_tracks_a_ramp(arm: str, joint: int) -> None:
    speed_rad_s = 0.5
    model = _load(ARMS[arm].asset_path)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    start = data.qpos[joint]
    lags = []
    for k in range(1, round(0.6 / TIMESTEP_S) + 1):
        data.ctrl[joint] = start + speed_rad_s * k * TIMESTEP_S
        mujoco.mj_step(model, data)
        lags.append(data.ctrl[joint] - data.qpos[joint])
    steady = np.array(lags[round(0.3 / TIMESTEP_S) :])
    # Type-1 servo: steady lag = v kv / kp ≈ 0.013 rad (measured 0.012–0.014 rad).
    assert np.all((steady > 0) & (steady < 0.02))
    assert np.ptp(steady[-50:]) < 1e-3  # the lag has stopped growing
    assert abs(data.qvel[joint] - speed_rad_s) < 0.02


@pytest.mark.parametrize("arm", ["iiwa14", "iiwa14+xtion", "lwr4"])
def test_servo_damping_ratio_over_the_workspace(arm: str) -> None:
    if arm == "iiwa14+xtion":
        model = _iiwa_with_xtion()
    else:
        model = _load(ARMS[arm].asset_path)
    data = mujoco.MjData(model)
    acts = [model.actuator(f"actuator{i}").id for i in range(1, 8)]
    kp = model.actuator_gainprm[acts, 0]
    kv = -model.actuator_biasprm[acts, 2]
    np.testing.assert_allclose(model.actuator_biasprm[acts, 1], -kp)
    mass_matrix = np.zeros((model.nv, model.nv))
    limits = model.jnt_range[:7]
    rng = np.random.default_rng(7)
    for _ in range(200):
        data.qpos[:7] = rng.uniform(limits[:, 0], limits[:, 1])
        mujoco.mj_forward(model, data)
        mujoco.mj_fullM(model, data, mass_matrix)
        zeta = kv / (2 * np.sqrt(kp * np.diag(mass_matrix)[:7]))
        assert np.all(zeta >= 0.7), zeta


# --- camera ------------------------------------------------------------------------------------


def test_xtion_camera_fov_and_resolution() -> None:
    model = _load(robots.XTION_ASSET_PATH)
    cam = model.camera(robots.DEPTH_CAMERA)
    assert cam.fovy[0] == pytest.approx(45.0)
    assert cam.fovy[0] == pytest.approx(XTION.fovy_deg)
    resolution = model.cam_resolution[cam.id]
    np.testing.assert_array_equal(resolution, [640, 480])
    width, height = resolution
    hfov_deg = math.degrees(2 * math.atan(width / height * math.tan(math.radians(cam.fovy[0]) / 2)))
    assert abs(hfov_deg - 58.0) < 0.5
    assert XTION.horizontal_fov_deg(640, 480) == pytest.approx(hfov_deg)


def test_xtion_optical_axis_is_mount_plus_z_with_offset() -> None:
    model = _load(robots.XTION_ASSET_PATH)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)
    cam = model.camera(robots.DEPTH_CAMERA).id
    body = model.body("xtion").id
    assert model.body_parentid[body] == 0
    rot_mount_cam = data.cam_xmat[cam].reshape(3, 3)  # the mount frame is the world here
    np.testing.assert_allclose(rot_mount_cam @ [0, 0, -1], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(data.cam_xpos[cam], [0.05, 0.0, 0.06], atol=1e-12)
    assert 0.17 <= model.body_mass[body] <= 0.23


def test_xtion_on_iiwa_flange_looks_along_flange_z() -> None:
    model = _iiwa_with_xtion()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)
    cam = [i for i in range(model.ncam) if model.camera(i).name.endswith(robots.DEPTH_CAMERA)]
    assert len(cam) == 1
    np.testing.assert_allclose(data.cam_xpos[cam[0]], [0.05, 0.0, 1.306 + 0.06], atol=1e-12)
    np.testing.assert_allclose(
        data.cam_xmat[cam[0]].reshape(3, 3) @ [0, 0, -1], [0, 0, 1], atol=1e-12
    )


def test_xtion_spec_values() -> None:
    assert XTION.fovy_deg == 45.0
    assert XTION.modes == ((640, 480), (320, 240))
    assert XTION.rate_hz == 30.0
    assert (XTION.range_min_m, XTION.range_max_m) == (0.8, 3.5)
    assert XTION.baseline_m == 0.075


# --- table -------------------------------------------------------------------------------------


def test_table_top_and_bone_mount() -> None:
    model = _load(robots.TABLE_ASSET_PATH)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    top = model.geom("top").id
    half = model.geom_size[top]
    assert data.geom_xpos[top][2] + half[2] == pytest.approx(0.78)
    np.testing.assert_allclose(2 * half, [0.5, 1.2, 0.05])
    np.testing.assert_allclose(data.site_xpos[model.site(robots.BONE_MOUNT_SITE).id], [0, 0, 0.78])
    body = model.body("table").id
    assert model.body_parentid[body] == 0
    np.testing.assert_allclose(data.xpos[body], 0.0)
    boxes = model.geom_type == mujoco.mjtGeom.mjGEOM_BOX
    solid = (model.geom_bodyid == body) & (model.geom_group == 3) & boxes
    assert solid.sum() == 5  # the top and four legs
    # Nothing below the floor, and the legs reach it.
    bottoms = data.geom_xpos[solid][:, 2] - model.geom_size[solid][:, 2]
    assert bottoms.min() == pytest.approx(0.0, abs=1e-12)


# --- spec validation ---------------------------------------------------------------------------


def test_arm_spec_rejects_wrong_length() -> None:
    with pytest.raises(ValueError) as err:
        dataclasses.replace(IIWA14, max_speed_rad_s=IIWA14.max_speed_rad_s[:6])
    assert str(err.value) == (
        "ArmSpec 'iiwa14': max_speed_rad_s has 6 values, expected 7 (one per joint)"
    )


def test_arm_spec_rejects_inverted_limits() -> None:
    limits = list(IIWA14.joint_limits_rad)
    limits[2] = (1.0, -1.0)
    with pytest.raises(ValueError) as err:
        dataclasses.replace(IIWA14, joint_limits_rad=tuple(limits))
    assert str(err.value) == (
        "ArmSpec 'iiwa14': joint_limits_rad[2] = (1.0, -1.0) is not (low, high) with low < high"
    )


def test_arm_spec_rejects_non_positive_torque() -> None:
    with pytest.raises(ValueError) as err:
        dataclasses.replace(LWR4, max_torque_nm=(176.0, 176.0, 100.0, 0.0, 100.0, 38.0, 38.0))
    assert str(err.value) == "ArmSpec 'lwr4': max_torque_nm[3] = 0.0 must be > 0"


def test_arm_spec_rejects_home_outside_limits() -> None:
    with pytest.raises(ValueError) as err:
        dataclasses.replace(IIWA14, home_qpos_rad=(0.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    low, high = IIWA14.joint_limits_rad[1]
    assert str(err.value) == (
        f"ArmSpec 'iiwa14': home_qpos_rad[1] = 3.0 is outside joint_limits_rad[1] = "
        f"({low!r}, {high!r})"
    )


def test_arm_spec_rejects_no_joints() -> None:
    with pytest.raises(ValueError) as err:
        ArmSpec("x", (), (), (), (), (), (), (), Path("x.xml"))
    assert str(err.value) == "ArmSpec 'x': joint_names is empty, need at least one joint"


def test_camera_spec_rejects_bad_values() -> None:
    with pytest.raises(ValueError) as err:
        dataclasses.replace(XTION, range_min_m=4.0)
    assert str(err.value) == (
        "CameraSpec: range (4.0, 3.5) m must satisfy 0 < range_min_m < range_max_m"
    )
    with pytest.raises(ValueError) as err:
        dataclasses.replace(XTION, fovy_deg=180.0)
    assert str(err.value) == "CameraSpec: fovy_deg = 180.0 must be in (0, 180)"
    with pytest.raises(ValueError) as err:
        dataclasses.replace(XTION, modes=((640, 0),))
    assert str(err.value) == (
        "CameraSpec: mode (640, 0) must be (width, height) in positive integer pixels"
    )
    with pytest.raises(ValueError) as err:
        XTION.horizontal_fov_deg(0, 480)
    assert str(err.value) == "image size 0x480 px must have positive width and height"


def test_specs_are_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        IIWA14.name = "other"  # type: ignore[misc]
    assert isinstance(XTION, CameraSpec)
    assert robots.ASSETS_DIR == Path(robots.__file__).resolve().parents[1] / "assets"
