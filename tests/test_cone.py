"""Cone watch (perception/cone.py): geometry, hysteresis, filter, holes, and the rendered scene."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from perception.cone import (
    AlphaBetaFilter,
    ConeWatch,
    ConeWatchConfig,
    cone_exit_depth_m,
    cone_mask,
    direction_disc_roi,
    line_of_sight_distance_m,
    ray_axis_sin,
    visible_cone_half_angle_rad,
)
from sim.depth import Intrinsics, NoiseModel, XtionNoise

K320 = Intrinsics.from_fovy(45.0, 320, 240)
RAYS320 = K320.pixel_rays()
TARGET_CAM = np.array([0.0, 0.0, -1.1])  # the target straight ahead, 1.1 m (camera frame C)


def synthetic_depth(rays, wall_depth_m=1.15, spheres=()):
    """Planar depth of a wall perpendicular to the optical axis plus spheres (centre_cam, r)."""
    depth = np.full(rays.shape[:2], wall_depth_m, dtype=np.float32)
    r = rays.astype(np.float64)
    rr = np.einsum("ijk,ijk->ij", r, r)
    for centre, radius in spheres:
        c = np.asarray(centre, dtype=float)
        rc = r @ c
        disc = rc * rc - rr * (c @ c - radius * radius)
        hit = disc >= 0.0
        t = (rc - np.sqrt(np.where(hit, disc, 0.0))) / rr  # planar depth, since ray z = -1
        closer = hit & (t > 0.0) & (t < depth)
        depth[closer] = t[closer]
    return depth


def point_at(angle_deg, dist_from_target_m, azimuth_deg=0.0):
    """Camera-frame point at angle_deg from the cone axis, dist_from_target_m from the target."""
    a = math.radians(angle_deg)
    az = math.radians(azimuth_deg)
    b = dist_from_target_m * np.array([math.sin(a) * math.cos(az), math.sin(a) * math.sin(az),
                                       math.cos(a)])
    return TARGET_CAM + b  # the axis (target -> camera) is +z in C


# -------------------------------------------------------------------------------- geometry
def test_cone_mask_follows_the_definition():
    a = -TARGET_CAM
    pts = np.array([point_at(14.9, 0.25), point_at(15.1, 0.25), point_at(0.0, 1.2),
                    point_at(5.0, 1.05), point_at(170.0, 0.1)])
    np.testing.assert_array_equal(cone_mask(pts, TARGET_CAM, a, math.radians(15.0)),
                                  [True, False, False, True, False])
    d = line_of_sight_distance_m(pts[:1], TARGET_CAM, a)
    assert d[0] == pytest.approx(0.25 * math.sin(math.radians(14.9)), rel=1e-12)


@pytest.mark.parametrize("half_deg", [15.0, 5.0, 1.0])
def test_rays_leave_the_cone_at_the_exit_depth(half_deg):
    """Against cone_mask on 200,000 random points seen from the camera at the origin, a tenth
    of them on rays within ~2e-5 rad of the axis (where float32 √(1 − cos²ψ) would cancel)."""
    rng = np.random.default_rng(3)
    half = math.radians(half_deg)
    for target in (TARGET_CAM, np.array([0.2, -0.1, -0.9])):
        dist = float(np.linalg.norm(target))
        rays = np.column_stack([rng.uniform(-0.5, 0.5, (200_000, 2)), -np.ones(200_000)])
        axis = target / -target[2]  # the ray (z = -1) through the target
        rays[:20_000, :2] = axis[:2] + rng.normal(scale=2e-5, size=(20_000, 2))
        depth = rng.uniform(0.05, 1.2, 200_000) * dist
        depth[:20_000] = -target[2] * (1.0 - rng.uniform(0.0, 1e-3, 20_000))  # before the apex
        rays32 = rays.astype(np.float32)
        pts = rays32 * depth.astype(np.float32)[:, None]
        inside = cone_mask(pts, target.astype(np.float32), -target, half)
        inv_norm = (1.0 / np.linalg.norm(rays32, axis=1)).astype(np.float32)
        t_hat = (target / dist).astype(np.float32)
        cos_psi = (rays32 @ t_hat) * inv_norm
        sin_psi = ray_axis_sin(rays32, t_hat, inv_norm)
        np.testing.assert_allclose(np.hypot(cos_psi, sin_psi), 1.0, atol=1e-6)
        exit_m = cone_exit_depth_m(cos_psi, sin_psi, inv_norm, dist, half)
        assert exit_m.dtype == np.float32 and inside[:20_000].sum() > 1_000
        # nothing inside lies beyond it (the watch's 1e-3 margin is far above this 1e-5)
        assert np.all(depth[inside] < exit_m[inside] * (1 + 1e-5))
        # and what is nearer lies inside the angle: inside, if within |b| < |a| of the apex
        # (1e-4 short of it, and not within 1 mm of the apex: cone_mask's own float32
        # b = p - t cancels there, by ~1e-7 m / |b| of the angle)
        b2 = np.sum((pts - target) ** 2, axis=1)
        near = (depth < exit_m * (1 - 1e-4)) & (b2 < dist**2 * (1 - 1e-5)) & (b2 > 1e-6)
        assert near.sum() > 0.9 * (inside & (b2 > 1e-6)).sum()
        assert np.all(inside[near])


def test_a_point_just_before_the_apex_on_its_own_ray_is_an_obstacle():
    """The pixel whose ray runs through the target: sin ψ ~ 0 there."""
    k = Intrinsics.from_fovy(45.0, 640, 480)
    rays = k.pixel_rays()
    for v, u in ((295, 182), (240, 320), (17, 611)):
        target = rays[v, u].astype(float) * 0.95
        depth = np.zeros((480, 640), np.float32)
        depth[v, u] = np.float32(0.95 * (1 - 1e-4))
        watch = ConeWatch(ConeWatchConfig(min_points=1))
        assert watch.update(0.0, depth, rays, k, target).n_points == 1, (v, u)


def test_visible_disc_and_its_image_block_cover_the_cone_beyond_the_near_limit():
    half = math.radians(15.0)
    phi = visible_cone_half_angle_rad(1.1, half, 0.8)
    assert phi == pytest.approx(math.atan(0.3 * math.tan(half) / 0.8))
    assert visible_cone_half_angle_rad(0.7, half, 0.8) == 0.0
    r0, r1, c0, c1 = direction_disc_roi(TARGET_CAM, phi, K320)
    unit = RAYS320 / np.linalg.norm(RAYS320, axis=2, keepdims=True)
    inside = unit @ (TARGET_CAM / 1.1) >= math.cos(phi)
    rows, cols = np.nonzero(inside)
    assert r0 <= rows.min() and rows.max() < r1 and c0 <= cols.min() and cols.max() < c1
    assert (r1 - r0) * (c1 - c0) < 0.1 * inside.size  # a small block, not the image
    # every cone point ranged at >= 0.8 m lies inside that disc of directions
    rng = np.random.default_rng(0)
    s = rng.uniform(0.0, 0.3, 2000)
    az = rng.uniform(0.0, 2 * math.pi, 2000)
    rad = s * math.tan(half) * np.sqrt(rng.uniform(0.0, 1.0, 2000))
    p = TARGET_CAM + np.stack([rad * np.cos(az), rad * np.sin(az), s], axis=1)
    ang = np.arccos((p @ (TARGET_CAM / 1.1)) / np.linalg.norm(p, axis=1))
    assert ang.max() <= phi + 1e-12


def test_alpha_beta_filter_starts_on_two_points_and_tracks_constant_velocity():
    f = AlphaBetaFilter(0.5, 0.5**2 / 1.5)
    v = np.array([0.1, -0.2, 0.05])
    for i in range(30):
        f.update(i / 30.0, np.array([1.0, 2.0, 3.0]) + v * i / 30.0)
        if i == 1:
            np.testing.assert_allclose(f.velocity, v, atol=1e-12)
    np.testing.assert_allclose(f.velocity, v, atol=1e-9)
    np.testing.assert_allclose(f.predict(2.0), np.array([1.0, 2.0, 3.0]) + 2.0 * v, atol=1e-9)
    with pytest.raises(ValueError, match=r"^filter measurements must be in time order"):
        f.update(0.5, np.zeros(3))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"apex_deg": 180.0}, "cone apex angle must be in (0, 180) deg, got 180.0"),
        ({"apex_deg": 0.0}, "cone apex angle must be in (0, 180) deg, got 0.0"),
        ({"min_points": 0}, "min_points must be an integer >= 1, got 0"),
        ({"track": "middle"}, "unknown track mode 'middle'; allowed: centroid, nearest"),
    ],
)
def test_config_validation_messages(kwargs, message):
    with pytest.raises(ValueError) as err:
        ConeWatchConfig(**kwargs)
    assert str(err.value) == message


# ------------------------------------------------------------------------ synthetic frames
def _update(watch, t, depth, **kw):
    return watch.update(t, depth, RAYS320, K320, TARGET_CAM, **kw)


def test_sphere_in_the_cone_is_found_and_one_outside_is_ignored():
    inside = synthetic_depth(RAYS320, spheres=[(point_at(8.0, 0.25), 0.02)])
    outside = synthetic_depth(RAYS320, spheres=[(point_at(25.0, 0.25), 0.02)])
    w = ConeWatch()
    obs = _update(w, 0.0, inside)
    assert obs.detected and obs.n_points >= 20
    expected = 0.25 * math.sin(math.radians(8.0)) - 0.02  # the sphere's surface nearest the axis
    assert obs.nearest_distance_m == pytest.approx(expected, abs=2e-3)
    w.reset()
    obs = _update(w, 0.0, outside)
    assert not obs.detected and obs.n_points == 0


def test_hysteresis_enters_after_two_frames_and_leaves_after_three():
    sphere = synthetic_depth(RAYS320, spheres=[(point_at(5.0, 0.25), 0.02)])
    empty = synthetic_depth(RAYS320)
    w = ConeWatch()
    seq = [sphere, empty, sphere, sphere, empty, empty, sphere, empty, empty, empty]
    present = [_update(w, 0.1 * (i + 1), d).present for i, d in enumerate(seq)]
    assert present == [False, False, False, True, True, True, True, True, True, False]


def test_moving_obstacle_gives_b_and_its_angular_velocity_about_the_target():
    omega_true = math.radians(30.0)  # 2 x 15 deg/s, about the camera frame's y axis
    w = ConeWatch(ConeWatchConfig(track="centroid"))
    obs = None
    for i in range(12):
        ang = -12.0 + math.degrees(omega_true) * i / 30.0  # sweeps through the axis along x
        c = TARGET_CAM + 0.25 * np.array([math.sin(math.radians(ang)), 0.0,
                                          math.cos(math.radians(ang))])
        obs = _update(w, i / 30.0, synthetic_depth(RAYS320, spheres=[(c, 0.02)]))
    assert obs.present
    # the tracked point moves on a circle of ~0.24 m about the target at the sphere's linear
    # speed (0.25 m x omega), so its angular rate is a little above omega
    assert obs.omega_b_rad_s == pytest.approx(omega_true * 0.25 / 0.24, rel=0.15)
    np.testing.assert_allclose(obs.k_b, [0.0, 1.0, 0.0], atol=0.1)
    b_later = obs.predict_b(obs.time_s + 0.1)
    np.testing.assert_allclose(b_later, obs.b_m + 0.1 * obs.velocity_mps)


def test_points_are_reported_in_the_world_frame_given_by_the_camera_pose():
    T = np.eye(4)
    T[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = [0.5, -0.2, 1.0]
    depth = synthetic_depth(RAYS320, spheres=[(point_at(0.0, 0.25), 0.02)])
    obs_c = _update(ConeWatch(), 0.0, depth)
    obs_w = _update(ConeWatch(), 0.0, depth, T_world_cam=T)
    np.testing.assert_allclose(obs_w.nearest_point_m, T[:3, :3] @ obs_c.nearest_point_m + T[:3, 3],
                               atol=1e-9)
    np.testing.assert_allclose(obs_w.target_m, T[:3, :3] @ TARGET_CAM + T[:3, 3], atol=1e-12)


def test_a_growing_hole_is_near_limit_evidence_and_thin_rims_are_not():
    w = ConeWatch()
    empty = synthetic_depth(RAYS320)
    for i in range(5):
        assert not _update(w, 0.1 * i, empty).near_limit_evidence
    # thin rings of invalid pixels (grazing rims) over the disc: no evidence
    yy, xx = np.mgrid[0:240, 0:320]
    r = np.hypot(xx + 0.5 - 160, yy + 0.5 - 120)
    rim = empty.copy()
    rim[(np.abs(r - 12) < 0.8) | (np.abs(r - 25) < 0.8)] = 0.0
    obs = _update(w, 0.6, rim)
    assert not obs.near_limit_evidence and obs.hole_fraction < 0.01
    # an obstacle nearer than 0.8 m reads as a growing blob of zeros
    flags = []
    for i, radius in enumerate((4, 8, 12, 16)):
        d = empty.copy()
        d[np.hypot(xx + 0.5 - 150, yy + 0.5 - 120) < radius] = 0.0
        flags.append(_update(w, 0.7 + 0.1 * i, d).near_limit_evidence)
    assert flags[-1] and not flags[0]
    # gone again: evidence clears
    assert not _update(w, 1.2, empty).near_limit_evidence


def test_frames_must_arrive_in_time_order_and_match_their_rays():
    w = ConeWatch()
    depth = synthetic_depth(RAYS320)
    _update(w, 1.0, depth)
    with pytest.raises(ValueError, match=r"^frames must arrive in time order: 1.0 s after 1.0 s$"):
        _update(w, 1.0, depth)
    with pytest.raises(ValueError, match=r"^depth_m \(H, W\) and rays \(H, W, 3\) must match"):
        w.update(2.0, depth[:10], RAYS320, K320, TARGET_CAM)


# ---------------------------------------------------------------------- the rendered scene
@pytest.fixture(scope="module")
def lab():
    """The paper-sim robot-mode lab (no LWR4+, a mocap obstacle sphere), rendered at 640x480."""
    from sim.scene import SceneConfig, build_scene
    from sim.simulation import SimConfig, Simulation
    from sim.truth import GroundTruth

    scene = build_scene(SceneConfig(with_lwr4=False, obstacle_sphere_radius_m=0.02,
                                    table_x_m=0.65, view_tilt_deg=35.0))
    s = Simulation(scene, SimConfig(depth_noise=XtionNoise(enabled=False)))
    truth = GroundTruth(s)
    top = mujoco.mj_name2id(s.model, mujoco.mjtObj.mjOBJ_SITE, "table/bone_mount")
    table = (np.array([0.0, 0.0, 1.0]), -float(s.data.site_xpos[top][2]))
    yield s, truth, scene, table
    s.close()


def _render_with_obstacle(s, truth, world_pos, predict=True):
    mocap = int(s.model.body_mocapid[s.model.body("obstacle").id])
    s.data.mocap_pos[mocap] = world_pos
    mujoco.mj_kinematics(s.model, s.data)
    mujoco.mj_camlight(s.model, s.data)
    return s.camera.render(s.data, predict=predict)


def _watch_inputs(truth):
    T_wc = truth.T_world_cam
    T_cw = np.linalg.inv(T_wc)
    target_cam = T_cw[:3, :3] @ truth.target_world_m + T_cw[:3, 3]
    return T_wc, target_cam, T_cw @ truth.T_world_bone


def _direction(truth, angle_deg):
    """Unit vector from the target at angle_deg from the line of sight (toward image x)."""
    T = truth.T_world_cam
    a = T[:3, 3] - truth.target_world_m
    a /= np.linalg.norm(a)
    x = T[:3, 0] - float(T[:3, 0] @ a) * a
    x /= np.linalg.norm(x)
    t = math.radians(angle_deg)
    return math.cos(t) * a + math.sin(t) * x


def test_rendered_sphere_in_the_cone_is_found_outside_ignored(lab):
    s, truth, scene, table = lab
    T_wc, target_cam, T_cb = _watch_inputs(truth)
    target = truth.target_world_m
    for angle_deg, expect in ((0.0, True), (8.0, True), (25.0, False)):
        frame = _render_with_obstacle(s, truth, target + 0.25 * _direction(truth, angle_deg))
        w = ConeWatch(bone_points_m=scene.bone_mesh.vertices_m, table_plane_world=table)
        obs = w.update(frame.time_s, frame.depth_m, frame.rays, frame.intrinsics, target_cam,
                       T_world_cam=T_wc, T_cam_bone=T_cb)
        assert obs.detected is expect, angle_deg
        if expect:
            exp_d = max(0.0, 0.25 * math.sin(math.radians(angle_deg)) - 0.02)
            assert obs.nearest_distance_m == pytest.approx(exp_d, abs=3e-3)
            # a point of the sphere's camera-facing surface, within r of its centre
            assert np.linalg.norm(obs.nearest_point_m - (target + 0.25 * _direction(
                truth, angle_deg))) == pytest.approx(0.02, abs=2e-3)


def test_the_watch_reads_only_its_block_of_a_noisy_frame(lab):
    s, truth, scene, table = lab
    T_wc, target_cam, T_cb = _watch_inputs(truth)
    frame = _render_with_obstacle(s, truth, truth.target_world_m + 0.25 * _direction(truth, 5.0))
    obs = [ConeWatch(bone_points_m=scene.bone_mesh.vertices_m, table_plane_world=table).update(
        frame.time_s, depth, frame.rays, frame.intrinsics, target_cam, T_world_cam=T_wc,
        T_cam_bone=T_cb) for depth in (frame.depth, np.array(frame.depth_m))]
    assert 0.0 < frame.depth.computed_fraction == 1.0  # depth_m read it all, after the watch
    lazy, whole = obs
    assert lazy.detected and lazy.n_points == whole.n_points > 50
    np.testing.assert_array_equal(lazy.nearest_point_m, whole.nearest_point_m)
    again = _render_with_obstacle(s, truth, truth.target_world_m + 0.25 * _direction(truth, 5.0),
                                  predict=False)  # what the watch reads alone
    ConeWatch().update(again.time_s, again.depth, again.rays, again.intrinsics, target_cam,
                       T_world_cam=T_wc)
    assert 0.01 < again.depth.computed_fraction < 0.15  # its block: 6 % in the lab


def test_bone_and_table_are_not_obstacles_but_are_seen_without_their_models(lab):
    s, truth, scene, table = lab
    T_wc, target_cam, T_cb = _watch_inputs(truth)
    frame = _render_with_obstacle(s, truth, truth.target_world_m + np.array([0.0, 0.0, -3.0]))
    args = (frame.time_s, frame.depth_m, frame.rays, frame.intrinsics, target_cam)
    # the bone surface facing the camera is inside the 30 deg cone
    bare = ConeWatch().update(*args, T_world_cam=T_wc)
    assert bare.n_points > 20
    with_bone = ConeWatch(bone_points_m=scene.bone_mesh.vertices_m)
    assert with_bone.update(*args, T_world_cam=T_wc, T_cam_bone=T_cb).n_points == 0
    # a 160 deg cone also takes in the table around the knee
    wide = ConeWatchConfig(apex_deg=160.0)
    no_table = ConeWatch(wide, bone_points_m=scene.bone_mesh.vertices_m)
    assert no_table.update(*args, T_world_cam=T_wc, T_cam_bone=T_cb).n_points > 100
    full = ConeWatch(wide, bone_points_m=scene.bone_mesh.vertices_m, table_plane_world=table)
    assert full.update(*args, T_world_cam=T_wc, T_cam_bone=T_cb).n_points == 0


def test_speckle_noise_alone_never_raises_an_obstacle(lab):
    """300 frames (10 s at 30 Hz) of Xtion noise over the empty cone at 640x480."""
    s, truth, scene, table = lab
    T_wc, target_cam, T_cb = _watch_inputs(truth)
    frame = _render_with_obstacle(s, truth, truth.target_world_m + np.array([0.0, 0.0, -3.0]))
    clean = s.camera.render_clean(s.data)
    noise = NoiseModel(XtionNoise(), seed=7)
    w = ConeWatch(bone_points_m=scene.bone_mesh.vertices_m, table_plane_world=table)
    worst = 0
    for i in range(300):
        depth = noise.frame(clean, frame.intrinsics)  # noised where the watch reads it
        obs = w.update(i / 30.0, depth, frame.rays, frame.intrinsics, target_cam,
                       T_world_cam=T_wc, T_cam_bone=T_cb)
        worst = max(worst, obs.n_points)
        assert not obs.present and not obs.detected and not obs.near_limit_evidence, i
    assert worst < ConeWatchConfig().min_points


def test_erode_is_the_box_erosion_written_out():
    from perception.cone import _erode

    def brute(mask, r):
        h, w = mask.shape
        out = np.zeros_like(mask)
        for i in range(h):
            for j in range(w):
                if r <= i < h - r and r <= j < w - r:
                    out[i, j] = mask[i - r: i + r + 1, j - r: j + r + 1].all()
        return out

    rng = np.random.default_rng(12)
    for _ in range(300):
        h, w = (int(v) for v in rng.integers(1, 25, 2))
        r = int(rng.integers(0, 4))
        m = rng.random((h, w)) < rng.uniform(0.5, 0.99)
        np.testing.assert_array_equal(_erode(m, r), brute(m, r) if r else m)
