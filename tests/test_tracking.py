"""Tracking: follows a moving bone, reports loss (and no pose) when it is hidden, re-acquires.

As in test_registration.py the camera estimate is the true camera pose (tracking alone).
"""

import math

import mujoco
import numpy as np
import pytest

from perception.model import load_bone_model
from perception.registration import RejectedPoseError
from perception.scene_prep import RegionOfInterest, TablePrior
from perception.tracking import Tracker, TrackingConfig, TrackResult
from perception.transforms import inv_T
from scenarios.calibrate import table_height_m
from scenarios.register import Placer, tre_m
from sim.scene import PHANTOM_PARTS, BoneConfig, SceneConfig, build_scene
from sim.simulation import SimConfig, Simulation
from sim.truth import GroundTruth


class Lab:
    def __init__(self, res=(640, 480)):
        self.scene = build_scene(SceneConfig(bone=BoneConfig(parts=("femur",)),
                                             offscreen_size=res, with_lwr4=False,
                                             obstacle_sphere_radius_m=0.04))
        self.sim = Simulation(self.scene, SimConfig(resolution=res, seed=4))
        self.truth = GroundTruth(self.sim)
        self.model = load_bone_model([PHANTOM_PARTS["femur"]])
        self.table = TablePrior(height_m=table_height_m(self.scene))
        self.placer = Placer(self.scene, self.truth, self.table.height_m)
        m = self.sim.model
        self.obs = int(m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY,
                                                        "obstacle")])
        self.move_occluder([0.0, 0.0, -5.0])
        c = self.truth.target_world_m
        h = self.model.radius_m + 0.05
        self.roi = RegionOfInterest((float(c[0]) + 0.02, float(c[1]) - 0.02, float(c[2])),
                                    (h, h, h))

    def move_occluder(self, pos) -> None:
        self.sim.data.mocap_pos[self.obs] = pos
        mujoco.mj_kinematics(self.sim.model, self.sim.data)

    def update(self, trk: Tracker) -> TrackResult:
        f = self.sim.camera.render(self.sim.data)
        return trk.update(f.depth_m, f.intrinsics, self.truth.T_world_cam)

    def tre(self, res: TrackResult) -> float:
        T_true = inv_T(self.truth.T_world_cam) @ self.truth.T_world_bone
        return tre_m(self.model.vertices_m, res.T_cam_bone, T_true)


@pytest.fixture(scope="module")
def lab():
    lab_ = Lab()
    yield lab_
    lab_.sim.close()


def test_follows_a_bone_moving_5mm_and_2deg_per_frame(lab):
    trk = Tracker(lab.model, lab.roi, lab.table)
    lab.placer.place(0, 0, 0, 0, 0)
    first = lab.update(trk)
    assert first.tracking and first.reacquired  # the first frame registers globally
    tre = []
    for i in range(1, 25):
        a = i * 0.005 / 0.04  # 5 mm per frame along a 40 mm circle, yaw at 2 deg per frame
        lab.placer.place(0.04 * math.cos(a) - 0.04, 0.04 * math.sin(a), 2.0 * i, 0, 0)
        r = lab.update(trk)
        assert r.tracking and not r.reacquired, (i, r.reason)
        assert r.latency_s > 0 and r.n_points > 500
        tre.append(lab.tre(r))
    # measured in benchmarks/registration.py: TRE median 0.27-0.30 mm, max 0.51-0.62 mm
    assert max(tre) < 1e-3
    assert np.median(tre) < 5e-4


def test_point_to_point_icp_tracks_too(lab):
    trk = Tracker(lab.model, lab.roi, lab.table, TrackingConfig(icp="point"))
    lab.placer.place(0, 0, 0, 0, 0)
    assert lab.update(trk).tracking
    for i in range(1, 6):
        lab.placer.place(0.002 * i, 0.0, 1.0 * i, 0, 0)
        r = lab.update(trk)
        assert r.tracking and not r.reacquired, (i, r.reason)
        assert lab.tre(r) < 1.5e-3


def test_icp_matches_against_the_camera_facing_samples_with_the_same_result(lab):
    facing = Tracker(lab.model, lab.roi, lab.table)
    every = Tracker(lab.model, lab.roi, lab.table, TrackingConfig(max_facing_deg=180.0))
    def both():  # the same frame for both
        f = lab.sim.camera.render(lab.sim.data)
        return [t.update(f.depth_m, f.intrinsics, lab.truth.T_world_cam) for t in (facing, every)]

    lab.placer.place(0, 0, 0, 0, 0)
    assert all(r.tracking for r in both())
    # the target at the tracked pose: only samples facing the camera within 120 deg
    T_bc = inv_T(inv_T(lab.truth.T_world_cam) @ facing._T_wb)
    mask = facing._facing(T_bc[:3, 3])
    p, n = facing._icp.points_m, facing._icp.normals
    to_cam = T_bc[:3, 3] - p
    cos = np.einsum("ij,ij->i", n, to_cam) / np.linalg.norm(to_cam, axis=1)
    np.testing.assert_array_equal(mask, cos > math.cos(math.radians(120.0)))
    assert 0.5 * len(p) < mask.sum() < 0.75 * len(p)  # 70 % here, 71 % in the lab
    assert every._facing(T_bc[:3, 3]) is None
    for i in range(1, 8):
        lab.placer.place(0.005 * i, 0.0, 2.0 * i, 0, 0)
        a, b = both()
        assert a.tracking and b.tracking
        assert tre_m(lab.model.vertices_m, a.T_cam_bone, b.T_cam_bone) < 5e-5  # 0.05 mm


def test_tracking_reads_only_the_bones_region_of_a_noisy_frame(lab):
    trk = Tracker(lab.model, lab.roi, lab.table)
    lab.placer.place(0, 0, 0, 0, 0)
    f = lab.sim.camera.render(lab.sim.data)
    assert trk.update(f.depth, f.intrinsics, lab.truth.T_world_cam).reacquired
    assert f.depth.computed_fraction == 1.0  # the global registration reads the whole image
    for i in range(1, 4):
        lab.placer.place(0.003 * i, 0.0, 1.0 * i, 0, 0)
        f = lab.sim.camera.render(lab.sim.data, predict=False)  # what the tracker reads alone
        # one step from the same state (two trackers would differ by Open3D's 1e-16 in the
        # global registration) on the frame as it comes and on the whole image
        pred = trk.predicted_world()
        lazy = trk._step(f.depth, f.intrinsics, lab.truth.T_world_cam, pred)
        seen = f.depth.computed_fraction
        whole = trk._step(np.array(f.depth_m), f.intrinsics, lab.truth.T_world_cam, pred)
        assert lazy.T_cam_bone is not None
        np.testing.assert_array_equal(lazy.T_cam_bone, whole.T_cam_bone)
        assert lazy.verification == whole.verification
        assert 0.005 < seen < 0.1, (i, seen)  # the bone's rectangle: 2.5 % here, 4 % in the lab
        assert trk.update(f.depth, f.intrinsics, lab.truth.T_world_cam).tracking


def test_reports_loss_when_hidden_and_reacquires(lab):
    trk = Tracker(lab.model, lab.roi, lab.table)
    lab.placer.place(0.01, 0.0, 30, 0, 0)
    assert lab.update(trk).tracking
    lab.placer.remove()
    reasons = []
    for _ in range(12):  # hidden: lost, and the automatic re-registration is rejected
        r = lab.update(trk)
        assert r.state == "lost" and r.pose is None and not r.tracking
        assert trk.state == "lost"
        with pytest.raises(RejectedPoseError, match=r"^tracking is lost \("):
            _ = r.T_cam_bone
        reasons.append(r.reason)
    # the frame that loses it; then, while the attempts at the last pose find too few points,
    # only every hidden_reacquire_every-th (10th) lost frame registers globally
    assert reasons[0].startswith("only ") and reasons[0].endswith("where the bone should be")
    assert reasons[10].startswith("re-registration rejected: only "), reasons
    del reasons[10]
    assert all(x.startswith("hidden: only ") for x in reasons[1:]), reasons
    lab.placer.place(0.01, 0.0, 30, 0, 0)  # back in view
    r = lab.update(trk)
    assert r.tracking and r.reacquired and lab.tre(r) < 1e-3


@pytest.mark.parametrize("local, global_calls", [(True, 0), (False, 1)])
def test_reacquires_from_the_last_pose_before_registering_globally(lab, monkeypatch,
                                                                   local, global_calls):
    import perception.tracking as tracking

    trk = Tracker(lab.model, lab.roi, lab.table, TrackingConfig(local_reacquire=local))
    lab.placer.place(0.0, 0.01, 15, 0, 0)
    assert lab.update(trk).tracking
    c = lab.truth.target_world_m
    T_wc = lab.truth.T_world_cam
    ray = (T_wc[:3, 3] - c) / np.linalg.norm(T_wc[:3, 3] - c)
    lab.move_occluder(c + 0.25 * ray)  # the sphere hides most of the bone
    try:
        r = lab.update(trk)
        assert not r.tracking and r.pose is None
    finally:
        lab.move_occluder([0.0, 0.0, -5.0])
    calls = []
    real = tracking.register
    monkeypatch.setattr(tracking, "register", lambda *a, **kw: calls.append(1) or real(*a, **kw))
    r = lab.update(trk)  # the bone is back where it was
    assert r.tracking and r.reacquired and lab.tre(r) < 1e-3
    assert len(calls) == global_calls


def test_a_jump_beyond_the_capture_range_is_refused(lab):
    trk = Tracker(lab.model, lab.roi, lab.table)
    lab.placer.place(0, 0, 0, 0, 0)
    assert lab.update(trk).tracking
    lab.placer.place(0, 0, 35, 0, 0)  # 35 deg in one frame
    r = lab.update(trk)
    assert not r.tracking and r.pose is None
    r = lab.update(trk)  # next frame: global re-registration finds it again
    assert r.tracking and r.reacquired and lab.tre(r) < 1e-3


def test_keeps_tracking_with_30_percent_occluded(lab):
    trk = Tracker(lab.model, lab.roi, lab.table)
    lab.placer.place(0, 0, 10, 0, 0)
    assert lab.update(trk).tracking
    # the sphere 0.25 m in front of the bone, moved sideways until ~30 % of the bone is hidden
    ids = lab.truth.bone_geom_ids()
    full = np.isin(lab.truth.segmentation(), ids).sum()
    T_wc = lab.truth.T_world_cam
    c = lab.truth.target_world_m
    ray = (T_wc[:3, 3] - c) / np.linalg.norm(T_wc[:3, 3] - c)
    lo, hi = 0.0, 0.15
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        lab.move_occluder(c + 0.25 * ray + mid * T_wc[:3, 0])
        hidden = 1 - np.isin(lab.truth.segmentation(), ids).sum() / full
        lo, hi = (mid, hi) if hidden > 0.3 else (lo, mid)
    assert hidden == pytest.approx(0.3, abs=0.03)
    try:
        for i in range(1, 10):
            lab.placer.place(0.002 * i, 0, 10 + 0.5 * i, 0, 0)
            r = lab.update(trk)
            assert r.tracking, r.reason
            assert lab.tre(r) < 2e-3  # issue 3 target at 30 % occlusion
    finally:
        lab.move_occluder([0.0, 0.0, -5.0])


def test_result_invariants_and_config_validation():
    with pytest.raises(ValueError, match="a lost one must have none"):
        TrackResult("lost", "x", 0.0, False, None, 0, np.eye(4))
    with pytest.raises(ValueError, match="a tracking result needs a pose"):
        TrackResult("tracking", "", 0.0, False, None, 0)
    with pytest.raises(ValueError, match=r"^tracking max_jump_m -1 must be a positive number$"):
        TrackingConfig(max_jump_m=-1)
    with pytest.raises(ValueError, match=r"^tracking reacquire_every must be >= 1, got 0$"):
        TrackingConfig(reacquire_every=0)
    with pytest.raises(ValueError, match=r"^tracking hidden_reacquire_every must be >= 1, got 0$"):
        TrackingConfig(hidden_reacquire_every=0)
    for bad in (0.0, 181.0, math.nan):
        with pytest.raises(ValueError, match=rf"^tracking max_facing_deg {bad} must be in "
                                             r"\(0, 180\]$"):
            TrackingConfig(max_facing_deg=bad)
    with pytest.raises(ValueError, match=r"^unknown tracking ICP variant 'gicp'; allowed: "
                                         r"plane, point$"):
        TrackingConfig(icp="gicp")


def test_the_free_space_test_reads_a_noisy_frame_an_array_or_nested_lists_alike(lab):
    from perception.registration import RegistrationConfig, depth_agreement

    lab.placer.place(0, 0, 0, 0, 0)
    f = lab.sim.camera.render(lab.sim.data, predict=False)  # what the test reads alone
    T_cam_bone = inv_T(lab.truth.T_world_cam) @ lab.truth.T_world_bone
    cfg = RegistrationConfig()
    lazy = depth_agreement(T_cam_bone, lab.model, f.depth, f.intrinsics, cfg)
    assert 0.0 < f.depth.computed_fraction < 0.1  # the block under the samples alone
    for depth in (np.array(f.depth_m), f.depth_m.tolist()):
        assert depth_agreement(T_cam_bone, lab.model, depth, f.intrinsics, cfg) == lazy
    violation, support = lazy
    assert violation < 0.01 and support > 0.5, lazy  # the true pose
