"""The composed lab: compiles, steps without warnings, home geometry, determinism, commands,
torque sensors, hands, the obstacle line follower and the failure path."""

import dataclasses
import math

import mujoco
import numpy as np
import pytest
from conftest import BONES_DIR

from sim.hands import ProfileError, Push, PushProfile, SurgeonHands
from sim.obstacle import LineFollower, LineMotion, crossing_line
from sim.scene import BoneConfig, SceneConfig, build_scene
from sim.simulation import SimConfig, Simulation, SimulationError, TorqueSensorConfig
from sim.truth import GroundTruth

FEMUR_PLY = BONES_DIR / "lenhart2015_R_distal_femur.ply"


@pytest.fixture(scope="module")
def lab():
    return build_scene(SceneConfig())


def _no_warnings(data) -> bool:
    return all(w.number == 0 for w in data.warning)


SCENES = {
    "knee": SceneConfig(),
    "femur_only": SceneConfig(bone=BoneConfig(parts=("femur",))),
    "no_lwr4": SceneConfig(with_lwr4=False),
    "obstacle_sphere": SceneConfig(with_lwr4=False, obstacle_sphere_radius_m=0.03),
    "near_1m0": SceneConfig(camera_distance_m=1.0),
    "far_1m2_yawed": SceneConfig(camera_distance_m=1.2, bone_yaw_deg=90.0),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENES)
def test_every_scene_compiles_and_steps_10s_without_warnings(name):
    scene = build_scene(SCENES[name])
    sim = Simulation(scene, SimConfig(render=False))
    while sim.time_s < 10.0 - 1e-9:
        sim.step()
    assert _no_warnings(sim.data)
    assert np.all(np.isfinite(sim.data.qpos))


def test_the_built_model_is_the_one_its_mjcf_compiles_to(lab):
    # build_scene parses the MJCF once and adds the home keyframe to the parsed spec and to
    # the MJCF tree alike; export-scene writes the tree.
    m = lab.model
    ref = mujoco.MjModel.from_xml_string(lab.mjcf_root.to_xml_string(),
                                         lab.mjcf_root.get_assets())
    for size in ("nq", "nv", "nu", "nkey", "nbody", "ngeom", "nmeshvert", "nsensordata"):
        assert getattr(m, size) == getattr(ref, size), size
    assert bytes(m.names) == bytes(ref.names)  # every name, keyframes' order included
    assert m.key(0).name == "home"
    for field in ("key_qpos", "key_ctrl", "geom_size", "geom_pos", "body_mass", "jnt_range",
                  "actuator_gainprm", "mesh_vert"):
        np.testing.assert_array_equal(getattr(m, field), getattr(ref, field), err_msg=field)
    assert not np.allclose(m.key("home").qpos, 0.0)  # solved, not the placeholder


@pytest.mark.skipif(not FEMUR_PLY.exists(), reason="shared bone meshes absent")
def test_user_mesh_in_mm_builds_like_metres(tmp_path):
    from sim.meshes import TriMesh, load_mesh, write_stl

    femur = load_mesh(FEMUR_PLY, "m")
    mm = tmp_path / "femur_mm.stl"
    write_stl(TriMesh(femur.vertices_m * 1000.0, femur.faces, "mm"), mm)
    a = build_scene(SceneConfig(bone=BoneConfig(path=FEMUR_PLY, units="m")))
    b = build_scene(SceneConfig(bone=BoneConfig(path=mm, units="mm")))
    assert np.allclose(a.target_world_m, b.target_world_m, atol=1e-6)


def test_a_scene_built_again_is_the_same_scene_and_the_callers_copy():
    cfg = SceneConfig(bone=BoneConfig(parts=("femur",)))
    a, b = build_scene(cfg), build_scene(cfg)
    assert a.mjcf_root is b.mjcf_root  # built once: the tree is shared, to be read only
    assert a.model is not b.model
    assert bytes(a.model.names) == bytes(b.model.names)
    np.testing.assert_array_equal(a.model.mesh_vert, b.model.mesh_vert)
    np.testing.assert_array_equal(a.home_qpos, b.home_qpos)
    # Each caller may change its own model and arrays (the simulator sets the timestep).
    timestep, home, target = b.model.opt.timestep, b.home_qpos.copy(), b.target_world_m.copy()
    centre = b.bone_centre_local_m.copy()
    a.model.opt.timestep = 0.5
    a.model.geom_group[:] = 5
    a.home_qpos[:] = 0.0
    a.target_world_m[:] = 0.0
    a.bone_centre_local_m[:] = 0.0
    a.arms.clear()
    assert b.model.opt.timestep == timestep
    assert not np.any(b.model.geom_group == 5)
    np.testing.assert_array_equal(b.home_qpos, home)
    np.testing.assert_array_equal(b.target_world_m, target)
    np.testing.assert_array_equal(b.bone_centre_local_m, centre)
    assert set(b.arms) == {"iiwa", "lwr4"}
    c = build_scene(cfg)  # and the next caller gets the scene as built
    assert c.model.opt.timestep == timestep and c.arms.keys() == b.arms.keys()
    np.testing.assert_array_equal(c.home_qpos, home)


def test_configs_given_lists_are_the_same_configs():
    listed = SceneConfig(bone=BoneConfig(parts=["femur"]), offscreen_size=[320, 240],
                         bone_offset_m=[0.0, 0.0], lwr4_base_xyz_m=[1.75, 0.0, -0.30])
    tupled = SceneConfig(bone=BoneConfig(parts=("femur",)), offscreen_size=(320, 240))
    assert listed == tupled and hash(listed) == hash(tupled)
    assert build_scene(listed).mjcf_root is build_scene(tupled).mjcf_root


def test_a_bone_file_changed_on_disk_is_read_again(tmp_path):
    import os

    from sim.meshes import TriMesh, load_mesh, write_stl
    from sim.scene import PHANTOM_PARTS

    femur = load_mesh(PHANTOM_PARTS["femur"], "m")
    path = tmp_path / "bone.stl"
    write_stl(femur, path)
    cfg = SceneConfig(bone=BoneConfig(path=path, units="m"))
    before = build_scene(cfg)
    stat = path.stat()
    write_stl(TriMesh(femur.vertices_m * 1.1, femur.faces, "bigger"), path)
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns))  # as cp -p would: same size, time
    after = build_scene(cfg)
    assert np.ptp(after.bone_mesh.vertices_m, axis=0) == pytest.approx(
        1.1 * np.ptp(before.bone_mesh.vertices_m, axis=0))


@pytest.mark.parametrize("distance", [1.0, 1.1, 1.2])
def test_home_camera_looks_at_bone_centre_from_distance(distance):
    scene = build_scene(SceneConfig(camera_distance_m=distance))
    sim = Simulation(scene, SimConfig(render=False))
    truth = GroundTruth(sim)
    T = truth.T_world_cam
    v = truth.target_world_m - T[:3, 3]
    assert np.linalg.norm(v) == pytest.approx(distance, abs=1e-3)
    optical_axis = -T[:3, 2]
    assert math.degrees(math.acos(optical_axis @ v / np.linalg.norm(v))) < 0.05


def test_home_view_sees_the_bone_in_range(lab):
    sim = Simulation(lab, SimConfig(resolution=(320, 240)))
    truth = GroundTruth(sim)
    seg = truth.segmentation()
    bone = np.isin(seg, truth.bone_geom_ids())
    frame = sim.camera.render(sim.data)
    assert bone.sum() > 300
    # Silhouette pixels and steep flanks read invalid (grazing incidence, as on the real sensor).
    assert np.count_nonzero(frame.depth_m[bone]) > 0.7 * bone.sum()
    sim.close()


def test_bad_scene_configs():
    with pytest.raises(ValueError, match="camera distance 0.5 m is outside the allowed 1.0-1.2 m"):
        SceneConfig(camera_distance_m=0.5)
    with pytest.raises(ValueError, match="unknown phantom part 'patella'; allowed: femur, tibia"):
        BoneConfig(parts=("patella",))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"physics_hz": 0.0}, "physics rate 0.0 Hz must be a positive number"),
        ({"physics_hz": -5.0}, "physics rate -5.0 Hz must be a positive number"),
        ({"physics_hz": 250.0}, "physics rate 250.0 Hz is below the allowed 500 Hz"),
        ({"control_hz": 0.0}, "control rate 0.0 Hz must be a positive number"),
        ({"control_hz": 300.0}, "control rate 300.0 Hz must divide the physics rate 500.0 Hz"),
        ({"depth_hz": float("nan")}, "depth rate nan Hz must be a positive number"),
        ({"depth_hz": 200.0}, "depth rate 200.0 Hz must not exceed the control rate 100.0 Hz"),
    ],
)
def test_bad_sim_configs(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SimConfig(**kwargs)
    with pytest.raises(ValueError, match="torque sensor noise -1.0 N\\*m must be a finite number"):
        TorqueSensorConfig(noise_std_nm=-1.0)


def test_clocks(lab):
    sim = Simulation(lab, SimConfig(render=False))
    assert sim.model.opt.timestep == pytest.approx(0.002)
    for _ in range(100):
        sim.step()
    assert sim.time_s == pytest.approx(1.0)
    cfg = SimConfig(physics_hz=1000.0, control_hz=200.0, depth_hz=30.0)
    assert cfg.substeps == 5


def test_depth_clock_runs_at_30hz(lab):
    sim = Simulation(lab, SimConfig(resolution=(320, 240)))
    times = []
    while sim.time_s < 1.0 - 1e-9:
        sim.step()
        frame = sim.poll_depth()
        if frame is not None:
            times.append(frame.time_s)
    # Frames are due at k/30 s and delivered at the next control tick (100 Hz): 0.01, 0.04,
    # 0.07, 0.10, 0.14, ... 1.00 s, i.e. 31 frames in [0, 1] s, 30-40 ms apart.
    assert len(times) == 31
    assert np.all((np.diff(times) > 0.03 - 1e-9) & (np.diff(times) < 0.04 + 1e-9))
    sim.close()


def test_deterministic_for_a_seed(lab):
    def run(seed):
        sim = Simulation(lab, SimConfig(resolution=(320, 240), seed=seed))
        sim.command_velocities("iiwa", np.full(7, 0.1))
        for _ in range(10):
            sim.step()
        out = (sim.camera.render(sim.data).depth_m, sim.measured_joint_torques(),
               sim.data.qpos.copy())
        sim.close()
        return out

    a, b, c = run(1), run(1), run(2)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], c[0])
    assert not np.array_equal(a[1], c[1])
    assert np.array_equal(a[2], c[2])  # physics has no randomness


def test_velocity_commands_are_scaled_to_speed_limits_and_clipped_to_joint_limits(lab):
    sim = Simulation(lab, SimConfig(render=False))
    arm = sim.arms["iiwa"]
    qd = np.array([10.0, 0, 0, 0, 0, 0, 5.0])
    applied = sim.command_velocities("iiwa", qd)
    assert np.max(np.abs(applied) / arm.max_speed) == pytest.approx(1.0)
    assert applied[6] / applied[0] == pytest.approx(0.5)  # direction kept
    sim = Simulation(lab, SimConfig(render=False))
    q = sim.command_positions("iiwa", arm.limits[:, 1] + 1.0)
    step = arm.max_speed * sim.config.control_dt_s
    assert np.all(q <= arm.limits[:, 1])
    assert np.all(np.abs(q - sim.scene.home_qpos) <= step + 1e-12)
    for _ in range(2000):
        sim.command_velocities("iiwa", np.full(7, 1.0))
        sim.step()
    q = sim.joint_positions("iiwa")
    assert np.all(q <= arm.limits[:, 1] + 1e-3)
    with pytest.raises(ValueError, match="unknown arm 'kuka'; allowed: iiwa, lwr4"):
        sim.command_velocities("kuka", np.zeros(7))
    with pytest.raises(ValueError, match="joint velocity command for 'iiwa' must be 7 finite"):
        sim.command_velocities("iiwa", np.array([np.nan] * 7))


def test_a_zero_velocity_command_repeated_changes_nothing(lab):
    # a still camera's every tick: the cheap hold path must leave the state as it was
    sim = Simulation(lab, SimConfig(render=False, interpolate_commands=True))
    for qd in (np.full(7, 0.3), np.zeros(7)):
        sim.command_velocities("iiwa", qd)
        sim.step()
    target, ctrl = sim.arms["iiwa"].target_q.copy(), sim.data.ctrl.copy()
    assert np.array_equal(sim.command_velocities("iiwa", np.zeros(7)), np.zeros(7))
    assert np.array_equal(sim.arms["iiwa"].target_q, target)
    assert np.array_equal(sim.data.ctrl, ctrl)


def test_torque_sensors_read_drive_torque_with_noise_and_bias(lab):
    cfg = TorqueSensorConfig(noise_std_nm=0.2, bias_max_nm=0.5)
    sim = Simulation(lab, SimConfig(render=False, torque_sensor=cfg))
    for _ in range(50):
        sim.step()
    clean = sim.data.sensordata[sim.arms["iiwa"].torque_sensor_adr].copy()
    # At rest, the drives hold gravity: compare with the model's gravity torque.
    mujoco.mj_forward(sim.model, sim.data)
    gravity = sim.data.qfrc_bias[sim.arms["iiwa"].dof_adr]
    assert np.allclose(clean, gravity, atol=0.05)
    samples = np.array([sim.measured_joint_torques() for _ in range(2000)])
    assert np.allclose(samples.mean(axis=0) - clean, sim.torque_bias_nm, atol=0.03)
    assert np.all(np.abs(sim.torque_bias_nm) <= 0.5)
    assert np.allclose(samples.std(axis=0), 0.2, rtol=0.1)


def test_hands_push_moves_arm_and_shows_in_torque_sensors(lab):
    sim = Simulation(lab, SimConfig(render=False,
                                    torque_sensor=TorqueSensorConfig(0.0, 0.0)))
    for _ in range(20):
        sim.step()
    before = sim.measured_joint_torques()
    profile = PushProfile("test", (Push("link4", 0.0, 5.0, (0.0, 30.0, 0.0), ramp_s=0.05),))
    hands = SurgeonHands(sim, profile)
    sim.add_agent(hands)
    for _ in range(30):
        sim.step()
    after = sim.measured_joint_torques()
    assert np.max(np.abs(after - before)) > 5.0  # the servos resist the push
    assert np.any(sim.data.xfrc_applied[:, :3] != 0)
    with pytest.raises(ProfileError, match="unknown link 'link9' in push profile; allowed: link1"):
        SurgeonHands(sim, PushProfile("x", (Push("link9", 0, 1, (1.0, 0, 0)),)))


def test_push_profile_validation(tmp_path):
    with pytest.raises(ProfileError, match=r"p: pushes\[0\]: missing field 'link'"):
        PushProfile.from_dict({"pushes": [{"start_s": 0}]}, source="p")
    with pytest.raises(ProfileError, match=r"force_world_n must be 3 finite numbers"):
        PushProfile.from_dict({"pushes": [{"link": "link4", "start_s": 0, "duration_s": 1,
                                           "force_world_n": [1, 2]}]}, source="p")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ProfileError, match="is not valid JSON"):
        PushProfile.load(bad)


def test_obstacle_reaches_through_line_of_sight_and_follows_line_within_2mm(lab):
    sim = Simulation(lab, SimConfig(render=False))
    truth = GroundTruth(sim)
    start, end = crossing_line(truth.target_world_m, truth.T_world_cam[:3, 3], 0.25)
    # The crossing point is inside the sensor's range: >= 0.8 m from the camera.
    mid = 0.5 * (start + end)
    assert np.linalg.norm(mid - truth.T_world_cam[:3, 3]) >= 0.8
    motion = LineMotion(tuple(start), tuple(end), 0.4, start_delay_s=0.2)
    follower = LineFollower(sim, motion, 2.5)
    sim.add_agent(follower)
    worst, closest_los = 0.0, np.inf
    a = truth.T_world_cam[:3, 3] - truth.target_world_m
    a_hat = a / np.linalg.norm(a)
    while sim.time_s < 2.5:
        sim.step()
        tip = truth.obstacle_tip_world_m
        worst = max(worst, motion.distance_to_line_m(tip))
        b = tip - truth.target_world_m
        closest_los = min(closest_los, np.linalg.norm(b - (b @ a_hat) * a_hat))
    assert np.linalg.norm(tip - end) < 2e-3  # it got to the end
    assert worst < 2e-3
    assert closest_los < 5e-3  # it really crossed the line of sight
    assert not truth.arm_contacts()


def test_line_motion_profile():
    m = LineMotion((0, 0, 0), (0.6, 0, 0), 0.4, start_delay_s=0.5, accel_mps2=2.0)
    assert m.travel_s == pytest.approx(0.6 / 0.4 + 0.2)
    assert np.allclose(m.position(0.0), 0) and np.allclose(m.position(0.5), 0)
    assert np.allclose(m.position(10.0), [0.6, 0, 0])
    v = (m.position(1.2) - m.position(1.19)) / 0.01
    assert v[0] == pytest.approx(0.4, rel=1e-6)
    pp = LineMotion((0, 0, 0), (0.6, 0, 0), 0.4, start_delay_s=0.0, ping_pong=True)
    assert np.allclose(pp.position(pp.travel_s * 1.5), [0.3, 0, 0])
    with pytest.raises(ValueError, match="obstacle speed 0.0 m/s is outside the allowed"):
        LineMotion((0, 0, 0), (1, 0, 0), 0.0)


def test_nan_stops_the_run(lab):
    sim = Simulation(lab, SimConfig(render=False))
    sim.inject_fault(0.05)
    with pytest.raises(SimulationError, match="physics diverged at t=0.050 s"):
        for _ in range(20):
            sim.step()


def test_ground_truth_bone_can_move(lab):
    sim = Simulation(lab, SimConfig(render=False))
    truth = GroundTruth(sim)
    T = truth.T_world_bone.copy()
    T[:3, 3] += [0.01, 0.02, 0.0]
    truth.set_bone_pose(T)
    assert np.allclose(truth.T_world_bone, T)


def test_visible_bone_fraction_renders_the_bone_alone_again_only_after_a_move(lab):
    sim = Simulation(lab, SimConfig(resolution=(320, 240)))
    truth = GroundTruth(sim)
    cam = sim.camera
    render = cam.render_clean
    alone_renders = []

    def counted(data, only_geoms=None, window=None):
        alone_renders.append(only_geoms is not None)
        return render(data, only_geoms, window)

    cam.render_clean = counted
    first = truth.visible_bone_fraction()
    assert truth.visible_bone_fraction() == first
    assert sum(alone_renders) == 1  # nothing moved: the bone-only image is reused
    T = truth.T_world_bone.copy()
    T[:3, 3] += [0.02, 0.0, 0.0]
    truth.set_bone_pose(T)  # the bone moves
    moved = truth.visible_bone_fraction()
    assert sum(alone_renders) == 2
    sim.data.qpos[sim.arms["iiwa"].qpos_adr[0]] += 0.01  # the camera moves
    mujoco.mj_forward(sim.model, sim.data)  # cam_xpos is set there, not in mj_kinematics
    truth.visible_bone_fraction()
    assert sum(alone_renders) == 3
    # the reused image is the one a fresh render gives
    cam.render_clean = render
    truth.set_bone_pose(T)
    assert GroundTruth(sim).visible_bone_fraction() == truth.visible_bone_fraction()
    assert moved == pytest.approx(1.0)
    sim.close()


def test_visible_bone_fraction_drops_when_the_obstacle_covers_the_bone(lab):
    sim = Simulation(lab, SimConfig(resolution=(320, 240)))
    truth = GroundTruth(sim)
    assert truth.visible_bone_fraction() == pytest.approx(1.0)
    # Park the obstacle tip on the line of sight, 0.25 m above the bone.
    start, end = crossing_line(truth.target_world_m, truth.T_world_cam[:3, 3], 0.25)
    motion = LineMotion(tuple(0.5 * (start + end)), tuple(end), 0.1, start_delay_s=5.0)
    sim.add_agent(LineFollower(sim, motion, 0.2))
    sim.step()
    frac = truth.visible_bone_fraction()
    assert frac < 0.7
    assert sim.model.geom_group.max() < 5  # groups restored after the bone-only render
    # The depth-based count agrees with the ground-truth segmentation's.
    bone = truth.bone_geom_ids()
    seen = np.count_nonzero(np.isin(sim.camera.render_segmentation(sim.data), bone))
    alone = np.count_nonzero(np.isin(sim.camera.render_segmentation(sim.data, bone), bone))
    assert frac == pytest.approx(seen / alone, abs=0.02)
    sim.close()


def _camera_moves(sim, rng, scale=0.08):
    """Turn the iiwa's joints a little (the camera moves) and update cam_xpos."""
    adr = sim.arms["iiwa"].qpos_adr
    sim.data.qpos[adr] = sim.scene.home_qpos[adr] + rng.uniform(-scale, scale, len(adr))
    mujoco.mj_forward(sim.model, sim.data)


def test_a_window_renders_the_same_pixels_as_the_whole_image(lab):
    sim = Simulation(lab, SimConfig(resolution=(320, 240)))
    truth = GroundTruth(sim)
    cam, bone = sim.camera, truth.bone_geom_ids()
    rng = np.random.default_rng(4)
    for _ in range(12):
        _camera_moves(sim, rng)
        for only in (None, bone):
            whole = cam.render_clean(sim.data, only_geoms=only).copy()
            r0, c0 = int(rng.integers(0, 200)), int(rng.integers(0, 280))
            win = (r0, r0 + int(rng.integers(1, 240 - r0 + 1)), c0,
                   c0 + int(rng.integers(1, 320 - c0 + 1)))
            block = cam.render_clean(sim.data, only_geoms=only, window=win)
            want = whole[win[0]:win[1], win[2]:win[3]]
            assert block.shape == want.shape
            assert np.array_equal(block > 0, want > 0)  # the same pixels covered
            np.testing.assert_allclose(block, want, rtol=0, atol=1e-5)
    assert np.array_equal(cam.render_clean(sim.data, window=(0, 240, 0, 320)),
                          cam.render_clean(sim.data))
    sim.close()


def test_the_bone_window_holds_every_bone_pixel_and_the_same_visible_fraction(lab):
    sim = Simulation(lab, SimConfig(resolution=(320, 240)))
    truth = GroundTruth(sim)
    cam, bone = sim.camera, truth.bone_geom_ids()
    rng = np.random.default_rng(6)
    start, end = crossing_line(truth.target_world_m, truth.T_world_cam[:3, 3], 0.25)
    sim.add_agent(LineFollower(sim, LineMotion(tuple(start), tuple(end), 0.4), 3.0))
    fractions = []
    for _ in range(15):  # the LWR4+ crossing, the camera moving
        for _ in range(8):
            sim.step()
        _camera_moves(sim, rng, 0.05)
        alone = cam.render_clean(sim.data, only_geoms=bone)
        r0, r1, c0, c1 = cam.window_of(sim.data, truth._bone_box_corners_world(sim.data, bone))
        rows, cols = np.nonzero(alone > 0)
        assert rows.min() >= r0 and rows.max() < r1 and cols.min() >= c0 and cols.max() < c1
        assert (r1 - r0) * (c1 - c0) < 0.25 * alone.size  # a small part of the image
        # the fraction as before the window: both whole images
        scene = cam.render_clean(sim.data)
        px = alone > 0
        whole = np.count_nonzero(np.abs(scene[px] - alone[px]) <= 1e-4) / px.sum()
        fractions.append(truth.visible_bone_fraction())
        assert fractions[-1] == whole
    assert min(fractions) < 0.9 < max(fractions)  # the obstacle hid part of the bone
    sim.close()



def _lazy_lab_frame(lab, seed=3):
    """A 320x240 frame of the lab, the LWR4+ halfway through the crossing, and its sim."""
    sim = Simulation(lab, SimConfig(resolution=(320, 240), seed=seed))
    truth = GroundTruth(sim)
    start, end = crossing_line(truth.target_world_m, truth.T_world_cam[:3, 3], 0.25)
    sim.add_agent(LineFollower(sim, LineMotion(tuple(start), tuple(end), 0.4), 3.0))
    for _ in range(60):
        sim.step()
    return sim, truth


def test_a_lazy_frame_draws_the_blocks_read_and_equals_a_whole_render(lab):
    from sim.camera import LazyCleanDepth

    sim, _ = _lazy_lab_frame(lab)
    cam = sim.camera
    seed = cam.noise.seed
    cam.noise.reseed(seed)
    eager = cam.render(sim.data, lazy=False).depth_m.copy()  # the whole image at once
    cam.noise.reseed(seed)  # the same draws again
    frame = cam.render(sim.data)
    clean = cam.clean_depth_now(sim.data)
    assert isinstance(clean, LazyCleanDepth) and clean.renders == 0
    blocks = [(80, 150, 130, 190), (90, 140, 120, 200), (100, 120, 140, 160)]
    seen = {}
    for r0, r1, c0, c1 in blocks:
        seen[(r0, r1, c0, c1)] = frame.depth[r0:r1, c0:c1].copy()
    # the first block renders (with its one-pixel ring); the second, not inside it, renders
    # whole again (what was drawn is kept); the third lies inside the first
    assert clean.renders == 2
    want = np.zeros((240, 320), dtype=bool)
    for r0, r1, c0, c1 in blocks:
        want[r0 - 1:r1 + 1, c0 - 1:c1 + 1] = True
    assert clean.drawn_fraction == want.mean()
    drawn = clean.buffer[want].copy()
    # the noisy pixels read: the eager frame's, to the rounding of the block they were drawn in
    for (r0, r1, c0, c1), block in seen.items():
        assert np.array_equal(block > 0, eager[r0:r1, c0:c1] > 0)
        np.testing.assert_allclose(block, eager[r0:r1, c0:c1], rtol=0, atol=1e-4)
    # the ground truth's slices draw through the same image, and so does the whole of it
    whole_clean = cam.render_clean(sim.data)
    part = clean[20:40, 10:30]
    assert clean.renders == 3 and not part.flags.writeable
    np.testing.assert_allclose(part, whole_clean[20:40, 10:30], rtol=0, atol=1e-5)
    assert clean[25:35, 12:20].base is not None and clean.renders == 3  # inside: no render
    got = np.asarray(clean)
    assert clean.renders == 4 and clean.drawn_fraction == 1.0
    assert np.array_equal(got[want], drawn)  # what was drawn kept its value, bit for bit
    assert np.array_equal(got > 0, whole_clean > 0)  # the same pixels covered
    np.testing.assert_allclose(got, whole_clean, rtol=0, atol=1e-5)
    sim.close()


def test_the_next_lazy_frame_draws_the_last_frames_reads_in_one_render(lab):
    sim, _ = _lazy_lab_frame(lab)
    cam = sim.camera
    regions = [(80, 150, 130, 190), (85, 145, 120, 200)]  # the tracker's and the cone's
    counts = []
    for _ in range(4):
        frame = cam.render(sim.data)
        for r0, r1, c0, c1 in regions:
            frame.depth[r0:r1, c0:c1]
        counts.append(cam.clean_depth_now(sim.data).renders)
        sim.step()
    assert counts == [2, 1, 1, 1]
    # a whole-image read (a recording) is no hint: the next frame draws what it reads
    frame = cam.render(sim.data)
    np.asarray(frame.depth)
    sim.step()
    frame = cam.render(sim.data)
    frame.depth[80:90, 130:140]
    assert cam.clean_depth_now(sim.data).drawn_fraction == 12 * 12 / 76800  # and around
    sim.close()


def test_a_lazy_frame_read_after_the_state_changed_is_refused(lab):
    from sim.camera import StaleFrameError

    sim, _ = _lazy_lab_frame(lab)
    frame = sim.camera.render(sim.data)
    frame.depth[80:150, 130:190]
    t = sim.time_s
    sim.step()
    frame.depth[80:150, 130:190]  # drawn before the step: still the frame's own pixels
    with pytest.raises(StaleFrameError, match=(
            rf"^the depth frame of t={t:.3f} s was read after the simulation moved on \(now "
            rf"t={sim.time_s:.3f} s\); read a frame before stepping, or read it whole first "
            r"\(frame.depth_m\) to keep it$")):
        frame.depth[0:10, 0:10]
    kept = sim.camera.render(sim.data)
    whole = kept.depth_m.copy()
    sim.step()
    assert np.array_equal(kept.depth_m, whole)  # read whole first: kept
    # the ground truth's clean image of a state that moved on is a fresh render
    assert isinstance(sim.camera.clean_depth_now(sim.data), np.ndarray)
    sim.close()

def test_window_of_points_behind_or_beside_the_camera(lab):
    sim = Simulation(lab, SimConfig(resolution=(320, 240)))
    cam = sim.camera
    c = sim.data.cam_xpos[cam.camera_id]
    R = sim.data.cam_xmat[cam.camera_id].reshape(3, 3)
    ahead = c + R @ np.array([0.0, 0.0, -1.0])  # on the optical axis, 1 m out
    r0, r1, c0, c1 = cam.window_of(sim.data, ahead[None], margin_px=0)
    assert (r0, r1, c0, c1) == (120, 121, 160, 161)  # the pixel at the principal point
    behind = c + R @ np.array([0.0, 0.0, 0.5])
    assert cam.window_of(sim.data, np.stack([ahead, behind])) == (0, 240, 0, 320)
    beside = c + R @ np.array([5.0, 0.0, -1.0])  # far right of the view
    assert cam.window_of(sim.data, beside[None]) is None
    sim.close()


@pytest.mark.parametrize(("window", "message"), [
    ((0, 0, 0, 10), "window (0, 0, 0, 10) must satisfy 0 <= row0 < row1 <= 240 and "
                    "0 <= col0 < col1 <= 320"),
    ((0, 10, 5, 321), "window (0, 10, 5, 321) must satisfy 0 <= row0 < row1 <= 240 and "
                      "0 <= col0 < col1 <= 320"),
    ((0, 10), "window (0, 10) must be (row0, row1, col0, col1)"),
])
def test_bad_windows(window, message):
    from sim.camera import check_window

    with pytest.raises(ValueError) as e:
        check_window(window, 320, 240)
    assert str(e.value) == message


def test_sub_frustum_splits_the_near_plane_into_pixels():
    from sim.camera import sub_frustum

    full = (0.0, 0.4, -0.3, 0.3)  # center, halfwidth, bottom, top: 0.8 x 0.6 over 8 x 6 px
    assert sub_frustum(*full, 8, 6, (0, 6, 0, 8)) == pytest.approx(full)
    # the left half: centre at -0.2; the top two rows (image rows 0-1): y from 0.1 to 0.3
    assert sub_frustum(*full, 8, 6, (0, 2, 0, 4)) == pytest.approx((-0.2, 0.2, 0.1, 0.3))
    # one pixel, bottom right: x 0.3-0.4, y -0.3 to -0.2
    assert sub_frustum(*full, 8, 6, (5, 6, 7, 8)) == pytest.approx((0.35, 0.05, -0.3, -0.2))


def test_frustum_culling_leaves_the_depth_image_unchanged(lab):
    from sim.camera import hidden_geoms

    sim = Simulation(lab, SimConfig(resolution=(320, 240)))
    truth = GroundTruth(sim)
    start, end = crossing_line(truth.target_world_m, truth.T_world_cam[:3, 3], 0.25)
    motion = LineMotion(tuple(start), tuple(end), 0.4, start_delay_s=0.0)
    sim.add_agent(LineFollower(sim, motion, 3.0))
    renderer = sim.camera._renderer
    culled_total = 0
    for _ in range(6):  # the LWR4+ on its way through the view
        for _ in range(25):
            sim.step()
        culled = renderer._culler.outside(sim.data)
        culled_total += int(culled.sum())
        with_culling = renderer.render(sim.data).copy()
        none = np.zeros_like(culled)
        renderer._culler.outside = lambda data, window=None, none=none: none
        try:
            without = renderer.render(sim.data)
        finally:
            del renderer._culler.outside
        assert np.array_equal(with_culling, without)
    # The iiwa's own links are behind the camera: culled on every frame.
    iiwa_link1 = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_BODY, "iiwa14/link1")
    assert renderer._culler.outside(sim.data)[sim.model.geom_bodyid == iiwa_link1].all()
    assert culled_total > 0
    with hidden_geoms(sim.model, np.ones(sim.model.ngeom, dtype=bool)):
        assert sim.model.geom_group.min() == 5
    assert sim.model.geom_group.max() < 5
    sim.close()


def test_window_planes_hold_the_window_s_rays_and_cull_a_pixel_beyond_its_margin():
    from sim.camera import FrustumCuller

    model = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><camera name="c" fovy="45"/></worldbody></mujoco>')
    culler = FrustumCuller(model, 0, 320, 240)
    rows, cols = 240, 320
    ty = math.tan(math.radians(22.5))
    tx = ty * cols / rows

    def ray(r: float, c: float) -> np.ndarray:  # through the image point (row r, column c)
        return np.array([-tx + 2 * tx * c / cols, ty - 2 * ty * r / rows, -1.0])

    whole = culler.side_normals(None)  # the image's corners lie on two planes each
    for r, c in [(0, 0), (0, cols), (rows, 0), (rows, cols)]:
        d = whole @ ray(r, c)
        assert (np.abs(d) < 1e-12).sum() == 2 and (d <= 1e-12).all()
    window, m = (100, 130, 40, 90), FrustumCuller.WINDOW_MARGIN_PX
    n = culler.side_normals(window)
    for r, c in [(100, 40), (130, 90), (100, 90), (130, 40), (115.5, 65.2)]:  # corners, inside
        assert (n @ (2.0 * ray(r, c)) <= 1e-12).all()
    for r, c in [(100 - m, 65), (130 + m, 65), (115, 40 - m), (115, 90 + m)]:  # the margin
        assert np.abs(n @ ray(r, c)).min() < 1e-12 and (n @ ray(r, c) <= 1e-12).all()
    for r, c in [(100 - m - 0.5, 65), (130 + m + 0.5, 65), (115, 40 - m - 0.5),
                 (115, 90 + m + 0.5)]:  # beyond it
        assert (n @ ray(r, c) > 0).any()


def test_culling_for_a_window_leaves_its_pixels_bit_identical(lab):
    sim = Simulation(lab, SimConfig(resolution=(320, 240)))
    truth = GroundTruth(sim)
    start, end = crossing_line(truth.target_world_m, truth.T_world_cam[:3, 3], 0.25)
    sim.add_agent(LineFollower(sim, LineMotion(tuple(start), tuple(end), 0.4,
                                               start_delay_s=0.0), 3.0))
    renderer, rng = sim.camera._renderer, np.random.default_rng(11)
    culler = renderer._culler
    extra = 0
    for _ in range(6):  # the LWR4+ on its way through the view
        for _ in range(25):
            sim.step()
        corners = truth.target_world_m + 0.08 * np.array(  # a box about the bone, as tracked
            [[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
        bone = sim.camera.window_of(sim.data, corners)
        r0, c0 = int(rng.integers(0, 200)), int(rng.integers(0, 280))
        random = (r0, r0 + int(rng.integers(1, 41)), c0, c0 + int(rng.integers(1, 41)))
        for win in (bone, random, (0, 240, 0, 320)):
            if win is None:
                continue
            extra += int((culler.outside(sim.data, win) & ~culler.outside(sim.data)).sum())
            block = renderer.render(sim.data, window=win).copy()
            culler.outside = lambda data, window=None, full=culler.outside: full(data)
            try:
                whole_frustum = renderer.render(sim.data, window=win)
            finally:
                del culler.outside
            assert np.array_equal(block, whole_frustum), win
    assert extra > 0  # windows cull geoms that the whole frustum keeps
    sim.close()


def test_render_mesh_decimation_stays_within_0_3_mm_of_the_bone():
    from sim._open3d import o3d
    from sim.meshes import load_mesh
    from sim.scene import PHANTOM_PARTS, RENDER_TRIANGLES_PER_PART, render_mesh

    open3d = o3d()
    for path in PHANTOM_PARTS.values():
        full = load_mesh(path, "m")
        coarse = render_mesh(full)
        assert len(coarse.faces) <= RENDER_TRIANGLES_PER_PART < len(full.faces)
        scene = open3d.t.geometry.RaycastingScene()
        scene.add_triangles(open3d.core.Tensor(coarse.vertices_m.astype(np.float32)),
                            open3d.core.Tensor(coarse.faces.astype(np.uint32)))
        d = scene.compute_distance(open3d.core.Tensor(full.vertices_m.astype(np.float32))).numpy()
        assert np.percentile(d, 99) < 2e-4, (path, np.percentile(d, 99))
        assert d.max() < 3e-4, (path, d.max())


def test_arm_contacts_name_the_bodies_of_a_robot_touching_something_else(lab):
    sim = Simulation(lab, SimConfig(render=False))
    truth = GroundTruth(sim)
    assert truth.arm_contacts() == []
    T = truth.T_world_bone.copy()
    T[:3, 3] += truth.obstacle_tip_world_m - truth.target_world_m  # bone onto the LWR4+ tip
    truth.set_bone_pose(T)
    mujoco.mj_forward(sim.model, sim.data)
    pairs = truth.arm_contacts()
    assert pairs and all({a.split("/")[0], b.split("/")[0]} & {"lwr4"} for a, b in pairs)
    assert any("bone" in a + b or "knee" in a + b for a, b in pairs), pairs


def test_lwr4_render_proxies_draw_the_same_depth_as_its_primitives():
    from sim.render_proxies import capsule_mesh, cylinder_mesh

    v, f = capsule_mesh(0.06, 0.05)
    assert len(f) == 768 and np.allclose(np.linalg.norm(v[:, :2], axis=1)[
        np.abs(v[:, 2]) <= 0.05], 0.06)
    # outward winding: the signed volume is the capsule's, less its facets
    vol = np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6
    exact = math.pi * 0.06**2 * 0.1 + 4 / 3 * math.pi * 0.06**3
    assert 0.97 * exact < vol < exact
    assert len(cylinder_mesh(0.06, 0.05)[1]) == 128
    images = {}
    for proxies in (True, False):
        scene = build_scene(SceneConfig(offscreen_size=(320, 240), lwr4_render_proxies=proxies))
        sim = Simulation(scene, SimConfig(resolution=(320, 240)))
        truth = GroundTruth(sim)
        start, end = crossing_line(truth.target_world_m, truth.T_world_cam[:3, 3], 0.25)
        sim.add_agent(LineFollower(sim, LineMotion(tuple(start), tuple(end), 0.4,
                                                   start_delay_s=0.0), 3.0))
        frames = []
        for _ in range(4):  # the LWR4+ on its way through the view
            for _ in range(30):
                sim.step()
            frames.append(sim.camera.render_clean(sim.data).copy())
        images[proxies] = np.stack(frames)
        assert (sim.model.geom_type == mujoco.mjtGeom.mjGEOM_MESH).sum() == 2 + 12 * proxies
        sim.close()
    a, b = images[True], images[False]
    assert (np.abs(a[0] - a[-1]) > 0.01).sum() > 500  # the LWR4+ moved through the view
    both = (a > 0) & (b > 0)
    assert np.array_equal(a > 0, b > 0) or np.mean((a > 0) != (b > 0)) < 1e-3
    diff = np.abs(a - b)[both]
    assert np.percentile(diff, 99.9) < 5e-4 and diff.max() < 2e-3, (np.percentile(diff, 99.9),
                                                                    diff.max())


def test_a_line_is_planned_once_for_the_same_inputs(lab):
    from sim.obstacle import plan_line

    sim = Simulation(lab, SimConfig(resolution=(320, 240)))
    truth = GroundTruth(sim)
    start, end = crossing_line(truth.target_world_m, truth.T_world_cam[:3, 3], 0.25)
    sim.close()
    motion = LineMotion(tuple(start), tuple(end), 0.4, start_delay_s=0.1)
    traj, err = plan_line(motion, lab.config, 0.3, 0.01)
    again, err_again = plan_line(motion, lab.config, 0.3, 0.01)
    assert again is traj and err_again == err  # the lab's second planner reuses the plan
    with pytest.raises(ValueError, match="read-only"):
        traj[0, 0] = 0.0
    other, _ = plan_line(motion, lab.config, 0.2, 0.01)
    assert other is not traj and len(other) < len(traj)  # other inputs, another plan
    assert np.allclose(other, traj[:len(other)])  # ... of the same line
    from sim.obstacle import _lwr_model, _plan_line

    _plan_line.cache_clear()
    _lwr_model.cache_clear()  # planned on a freshly compiled arm, and on the kept one
    fresh, _ = plan_line(motion, lab.config, 0.3, 0.01)
    _plan_line.cache_clear()
    kept, _ = plan_line(motion, lab.config, 0.3, 0.01)
    assert np.array_equal(fresh, traj) and np.array_equal(kept, traj)
    assert _lwr_model.cache_info().hits == 1  # the second plan compiled no arm


def test_a_plan_kept_on_disk_is_reused_by_another_process(lab, tmp_path, monkeypatch):
    import sim.obstacle as obstacle

    motion = LineMotion((0.9, -0.1, 0.4), (0.9, 0.1, 0.4), 0.4, start_delay_s=0.1)
    obstacle._plan_line.cache_clear()
    planned, err = obstacle.plan_line(motion, lab.config, 0.3, 0.01, cache_dir=tmp_path)
    (kept,) = tmp_path.glob("lwr4_line_*.npz")
    assert not list(tmp_path.glob(".lwr4_line_*"))  # no temporary file left behind

    def no_solving(*args):
        raise AssertionError("planned again")

    monkeypatch.setattr(obstacle, "_solve_plan", no_solving)
    obstacle._plan_line.cache_clear()  # as in a fresh process
    again, err_again = obstacle.plan_line(motion, lab.config, 0.3, 0.01, cache_dir=tmp_path)
    assert np.array_equal(again, planned) and err_again == err
    with pytest.raises(ValueError, match="read-only"):
        again[0, 0] = 0.0
    # Other inputs of the same plan length have another key: with the solver gone, planning
    # them fails (rather than finding the kept file).
    slower = dataclasses.replace(motion, speed_mps=0.3)
    turned = dataclasses.replace(lab.config, lwr4_base_yaw_deg=170.0)
    for args in ((slower, lab.config), (motion, turned)):
        with pytest.raises(AssertionError, match="planned again"):
            obstacle.plan_line(*args, 0.3, 0.01, cache_dir=tmp_path)
    with pytest.raises(AssertionError, match="planned again"):
        obstacle.plan_line(motion, lab.config, 0.3, 0.01, q_home=np.zeros(7), cache_dir=tmp_path)
    monkeypatch.setattr(obstacle, "_library_versions", lambda: ("mink==0.0.1",))
    obstacle._plan_line.cache_clear()
    with pytest.raises(AssertionError, match="planned again"):
        obstacle.plan_line(motion, lab.config, 0.3, 0.01, cache_dir=tmp_path)
    monkeypatch.undo()
    # A file that is not this plan (cut short, or of another shape) is planned over.
    for junk in (kept.read_bytes()[:100], b"not a plan"):
        kept.write_bytes(junk)
        obstacle._plan_line.cache_clear()
        mended, _ = obstacle.plan_line(motion, lab.config, 0.3, 0.01, cache_dir=tmp_path)
        assert np.array_equal(mended, planned)
    obstacle._plan_line.cache_clear()
    assert obstacle._load_plan(kept, (len(planned), 7)) is not None  # rewritten whole
    assert obstacle._load_plan(kept, (len(planned) + 1, 7)) is None


def test_a_plan_that_cannot_be_kept_on_disk_warns_and_is_still_returned(lab, tmp_path):
    import sim.obstacle as obstacle

    blocker = tmp_path / "file"
    blocker.write_text("")
    motion = LineMotion((0.9, -0.1, 0.4), (0.9, 0.1, 0.4), 0.4, start_delay_s=0.1)
    obstacle._plan_line.cache_clear()
    with pytest.warns(UserWarning, match="could not keep the LWR4\\+ line plan in"):
        traj, _ = obstacle.plan_line(motion, lab.config, 0.2, 0.01, cache_dir=blocker / "sub")
    assert traj.shape == (21, 7)
