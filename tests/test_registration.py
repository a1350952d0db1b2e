"""Registration of the bone model to rendered depth: known poses, decoys, bad input, the model.

The camera estimate given to the registration here is the true camera pose: these tests check
registration alone (the studies in test_register_cli.py use the robot's own estimate).
"""

import math

import numpy as np
import pytest
from conftest import BONES_DIR

from perception.model import BoneModel, bone_model_from_mesh, load_bone_model
from perception.registration import (
    RegistrationConfig,
    RegistrationResult,
    RejectedPoseError,
    register,
    tre_sigma,
)
from perception.scene_prep import (
    EmptyRegionError,
    RegionOfInterest,
    TablePrior,
    TooFewPointsError,
    prepare_scene,
    remove_table,
)
from perception.transforms import inv_T, pose_error
from scenarios.calibrate import table_height_m
from scenarios.register import Placer, decoy_mesh_file, tre_m
from sim.depth import XtionNoise
from sim.meshes import TriMesh, write_stl
from sim.scene import PHANTOM_PARTS, BoneConfig, SceneConfig, build_scene
from sim.simulation import SimConfig, Simulation
from sim.truth import GroundTruth

FEMUR = (PHANTOM_PARTS["femur"],)
# (dx, dy, yaw, roll, pitch) [m, m, deg, deg, deg]: spread over the yaw circle
POSES = [(0.0, 0.0, 0.0, 0.0, 0.0), (0.03, -0.02, 95.0, 6.0, -4.0),
         (-0.04, 0.03, -150.0, -8.0, 9.0), (0.01, 0.045, 175.0, 3.0, 7.0)]


class World:
    """One rendered lab scene with its bone placer; the camera is at home."""

    def __init__(self, bone: BoneConfig, res=(640, 480), noise=True, seed=0):
        self.scene = build_scene(SceneConfig(bone=bone, offscreen_size=res, with_lwr4=False))
        self.sim = Simulation(self.scene, SimConfig(resolution=res, seed=seed,
                                                    depth_noise=XtionNoise(enabled=noise)))
        self.truth = GroundTruth(self.sim)
        self.table = TablePrior(height_m=table_height_m(self.scene))
        self.placer = Placer(self.scene, self.truth, self.table.height_m)

    def frame(self):
        return self.sim.camera.render(self.sim.data)

    def roi(self, model: BoneModel, shift=(0.02, -0.02, 0.01)) -> RegionOfInterest:
        h = model.radius_m + 0.05
        return RegionOfInterest(tuple(self.truth.target_world_m + np.asarray(shift)), (h, h, h))

    def register(self, model, cfg=None, roi=None) -> tuple[RegistrationResult, np.ndarray]:
        f = self.frame()
        res = register(f.depth_m, f.intrinsics, model, roi or self.roi(model),
                       self.truth.T_world_cam, self.table, cfg)
        return res, inv_T(self.truth.T_world_cam) @ self.truth.T_world_bone

    def close(self):
        self.sim.close()


@pytest.fixture(scope="module")
def femur():
    return load_bone_model(FEMUR)


@pytest.fixture(scope="module")
def femur_world():
    w = World(BoneConfig(parts=("femur",)))
    yield w
    w.close()


@pytest.mark.parametrize("noise", [True, False], ids=["xtion", "clean"])
def test_recovers_known_poses(noise, femur):
    w = World(BoneConfig(parts=("femur",)), noise=noise)
    try:
        for pose in POSES:
            w.placer.place(*pose)
            res, T_true = w.register(femur)
            assert res.accepted, (pose, res.reason)
            tre = tre_m(femur.vertices_m, res.T_cam_bone, T_true)
            _, rot = pose_error(res.T_cam_bone, T_true)
            # measured (docs/registration.md): with noise TRE 0.1-0.4 mm, without 0.02 mm;
            # the rotation (weakest about the femur's long axis) 0.04-1.53 deg over noise seeds
            assert tre < (1e-3 if noise else 2e-4), (pose, tre)
            assert rot < (2.0 if noise else 0.1), (pose, rot)
            assert set(res.times_s) == {"crop", "features", "coarse", "fine", "verify", "total"}
            assert res.fitness > 0.95 and 0 < res.inlier_rmse_m < 0.003
            assert res.correspondences > 500
    finally:
        w.close()


def test_320x240_registers_the_knee():
    knee = load_bone_model([PHANTOM_PARTS["femur"], PHANTOM_PARTS["tibia"]])
    w = World(BoneConfig(), res=(320, 240))
    try:
        for pose in POSES[1:3]:
            w.placer.place(*pose)
            res, T_true = w.register(knee)
            assert res.accepted, res.reason
            assert tre_m(knee.vertices_m, res.T_cam_bone, T_true) < 1e-3
            assert 300 < res.n_scene_points < 1500  # ~600 knee pixels at 1.1 m
    finally:
        w.close()


@pytest.mark.parametrize("kind", ["sphere", "box"])
def test_wrong_objects_are_rejected(kind, femur, tmp_path):
    w = World(BoneConfig(path=decoy_mesh_file(kind, femur.extent_m, tmp_path)))
    try:
        for pose in POSES[:3]:
            w.placer.place(*pose)
            res, _ = w.register(femur)
            assert not res.accepted, pose
            assert res.pose is None
            assert res.hypotheses == RegistrationConfig().max_hypotheses
    finally:
        w.close()


def test_removed_bone_is_rejected_without_a_pose(femur, femur_world):
    roi = femur_world.roi(femur)  # where the knee was
    femur_world.placer.remove()
    try:
        res, _ = femur_world.register(femur, roi=roi)
    finally:
        femur_world.placer.place(0, 0, 0, 0, 0)
    assert res.verdict == "rejected"
    assert res.reason.startswith("only ") and "(need at least 100)" in res.reason
    assert res.pose is None
    with pytest.raises(RejectedPoseError, match=r"^registration was rejected \(only "):
        _ = res.T_cam_bone


def test_accepted_pose_is_read_only(femur, femur_world):
    res, _ = femur_world.register(femur)
    assert res.accepted
    with pytest.raises(ValueError):
        res.T_cam_bone[0, 0] = 2.0


def test_result_invariants():
    from perception.registration import _NO_VERIFICATION

    with pytest.raises(ValueError, match="rejected one must have none"):
        RegistrationResult("rejected", "x", _NO_VERIFICATION, 1, 0, {}, None, np.eye(4))
    with pytest.raises(ValueError, match="an accepted result needs a pose"):
        RegistrationResult("accepted", "", _NO_VERIFICATION, 1, 0, {})
    with pytest.raises(ValueError, match="verdict must be 'accepted' or 'rejected', got 'ok'"):
        RegistrationResult("ok", "", _NO_VERIFICATION, 1, 0, {})


# --------------------------------------------------------------------------------------------
# Scene preparation


def test_empty_region_and_too_few_points(femur_world):
    f = femur_world.frame()
    c = femur_world.truth.target_world_m
    air = RegionOfInterest((float(c[0]), float(c[1]), float(c[2]) + 0.5), (0.05, 0.05, 0.05))
    with pytest.raises(EmptyRegionError, match=r"^the region of interest \(centre .* m, half "
                       r"size 0\.050, 0\.050, 0\.050 m\) contains no depth points; place it "
                       r"around the knee$"):
        prepare_scene(f.depth_m, f.intrinsics, air, femur_world.truth.T_world_cam,
                      femur_world.table)
    top = femur_world.truth.T_world_bone @ np.r_[femur_world.scene.bone_centre_local_m, 1.0]
    tiny = RegionOfInterest(tuple(top[:3] + [0.0, 0.0, 0.03]), (0.006, 0.006, 0.02))
    with pytest.raises(TooFewPointsError, match=r"^only \d+ points remain in the region of "
                       r"interest after removing the table \(need at least 100\); enlarge the "
                       r"region or check the bone is in view$"):
        prepare_scene(f.depth_m, f.intrinsics, tiny, femur_world.truth.T_world_cam,
                      femur_world.table)


def test_table_prior_keeps_a_flat_bone_face_when_the_table_is_hidden():
    """DESIGN.md §8: with the table hidden, plane RANSAC took the femur's flat front for the
    table. A flat 6 cm x 6 cm face 60 mm above the table, and no table points at all."""
    rng = np.random.default_rng(3)
    face = np.c_[rng.uniform(-0.03, 0.03, (2000, 2)), np.full(2000, 0.06)]
    face[:, 2] += rng.normal(0, 0.001, 2000)
    keep, _, fitted = remove_table(face, face, TablePrior(height_m=0.0), np.eye(4))
    assert keep.all() and not fitted
    # with the table present it is found and removed, the face kept
    table = np.c_[rng.uniform(-0.15, 0.15, (4000, 2)), rng.normal(0, 0.001, 4000)]
    pts = np.vstack([face, table])
    keep, plane, fitted = remove_table(pts, pts, TablePrior(height_m=0.004), np.eye(4))
    assert fitted and keep[:2000].all() and not keep[2000:].any()
    assert plane[:3] == pytest.approx([0, 0, 1], abs=0.01) and abs(plane[3]) < 0.002


def test_region_and_prior_validation():
    with pytest.raises(ValueError, match=r"^region of interest half size \(0\.1, 0\.0, 0\.1\) m "
                       r"must be in \(0, 1\] m$"):
        RegionOfInterest((0, 0, 0), (0.1, 0.0, 0.1))
    with pytest.raises(ValueError, match=r"^region of interest centre \[m\] must be 3 finite "
                       r"numbers, got \(0, nan, 0\)$"):
        RegionOfInterest((0, math.nan, 0))
    with pytest.raises(ValueError, match=r"^table normal \(0, 0, 2\) must be a unit vector$"):
        TablePrior(height_m=0.0, normal_world=(0, 0, 2))


def test_config_validation():
    with pytest.raises(ValueError, match=r"^voxel size 0\.5 mm is outside 1-20 mm$"):
        RegistrationConfig(voxel_m=0.0005)
    with pytest.raises(ValueError, match=r"^unknown coarse method 'icp'; allowed: ransac, fgr$"):
        RegistrationConfig(method="icp")
    with pytest.raises(ValueError, match=r"^unknown ICP variant 'gicp'; allowed: plane, point$"):
        RegistrationConfig(icp="gicp")
    with pytest.raises(ValueError, match=r"^max_hypotheses must be >= 1, got 0$"):
        RegistrationConfig(max_hypotheses=0)


# --------------------------------------------------------------------------------------------
# The model


def test_model_is_sampled_once_and_cached(tmp_path):
    a = load_bone_model(FEMUR)
    assert load_bone_model(FEMUR) is a  # same content, units, spacing: the cached model
    assert load_bone_model(FEMUR, spacing_m=0.002) is not a
    copy = tmp_path / "femur_copy.stl"
    copy.write_bytes(FEMUR[0].read_bytes())
    assert load_bone_model(copy).points_m.shape == a.points_m.shape  # keyed on content
    # about area / spacing² samples with outward unit normals
    assert len(a.points_m) == pytest.approx(0.02021 / 0.0015**2, rel=0.02)
    assert np.allclose(np.linalg.norm(a.normals, axis=1), 1.0)
    outward = np.einsum("ij,ij->i", a.normals, a.points_m - a.points_m.mean(axis=0)) > 0
    assert outward.mean() > 0.8
    assert not a.points_m.flags.writeable


def test_model_bad_input(tmp_path):
    from sim.meshes import MeshError

    with pytest.raises(MeshError, match=r"^mesh file not found: .*nope\.stl$"):
        load_bone_model(tmp_path / "nope.stl")
    mesh = TriMesh(np.eye(3), np.array([[0, 1, 2]]), "t")
    with pytest.raises(ValueError, match=r"^model sample spacing 0\.05 m is outside "
                       r"0\.0002-0\.01 m$"):
        bone_model_from_mesh(mesh, 0.05)


def test_tre_sigma_grows_when_less_is_seen(femur):
    """The predicted TRE of a fit to the whole femur, to its front half and to a small patch."""
    p, n = femur.points_m, femur.normals
    whole = tre_sigma(p, n, 0.002, femur)
    front = p[:, 0] > np.median(p[:, 0])
    patch = np.linalg.norm(p - p[np.argmax(p[:, 0])], axis=1) < 0.015
    assert whole < tre_sigma(p[front], n[front], 0.002, femur) < tre_sigma(p[patch], n[patch],
                                                                          0.002, femur)
    assert tre_sigma(p[:3], n[:3], 0.002, femur) == math.inf


def test_tre_sigma_is_the_mean_over_the_vertices_of_the_propagated_covariance(femur):
    """The closed form (mean and second moment of the vertices) against the definition: per
    vertex v, E|δv|² = tr(A cov Aᵀ) with δv = A [δθ; δt], A = [−[v]×, I], then the RMS."""
    rng = np.random.default_rng(3)
    p, n = femur.points_m, femur.normals
    front = p[:, 0] > np.median(p[:, 0])
    pts = p[front][rng.choice(int(front.sum()), 300, replace=False)]
    nrm = n[front][rng.choice(int(front.sum()), 300, replace=False)]  # any normals will do
    c = femur.centre_m
    J = np.hstack([np.cross(pts - c, nrm), nrm])
    cov = 0.002**2 * np.linalg.inv(J.T @ J)
    v = femur.vertices_m[:: max(1, len(femur.vertices_m) // 200)] - c
    per_vertex = []
    for vi in v:
        A = np.hstack([-np.array([[0, -vi[2], vi[1]], [vi[2], 0, -vi[0]], [-vi[1], vi[0], 0]]),
                       np.eye(3)])
        per_vertex.append(np.trace(A @ cov @ A.T))
    assert tre_sigma(pts, nrm, 0.002, femur) == pytest.approx(math.sqrt(np.mean(per_vertex)),
                                                              rel=1e-9)


# --------------------------------------------------------------------------------------------
# User meshes: millimetres, mirrored, origin far away; the real knee bones


def _variant(tmp_path, kind: str):
    from sim.meshes import load_mesh


    mesh = load_mesh(FEMUR[0], "m")
    if kind == "mm":
        T, units = np.diag([1000.0, 1000.0, 1000.0, 1.0]), "mm"
    elif kind == "mirrored":
        T, units = np.diag([1.0, -1.0, 1.0, 1.0]), "m"  # a left knee
    else:
        T, units = np.eye(4), "m"
        T[:3, 3] = [0.4, -0.7, 1.3]
    path = tmp_path / f"femur_{kind}.stl"
    write_stl(mesh.transformed(T), path)
    return path, units


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["mm", "mirrored", "far_origin"])
def test_user_meshes_register_like_the_phantom(kind, tmp_path):
    path, units = _variant(tmp_path, kind)
    model = load_bone_model(path, units)
    w = World(BoneConfig(path=path, units=units))
    try:
        for pose in POSES[1:3]:
            w.placer.place(*pose)
            res, T_true = w.register(model)
            assert res.accepted, res.reason
            assert tre_m(model.vertices_m, res.T_cam_bone, T_true) < 1e-3
    finally:
        w.close()


REAL = ["lenhart2015_R_distal_femur.ply", "lenhart2015_R_proximal_tibia.ply"]


@pytest.mark.slow
@pytest.mark.skipif(not BONES_DIR.is_dir(), reason=f"no real bone meshes in {BONES_DIR}")
@pytest.mark.parametrize("name", REAL)
def test_real_knee_meshes_register_at_least_as_well_as_the_phantom(name):
    path = BONES_DIR / name
    model = load_bone_model(path, "m")
    w = World(BoneConfig(path=path, units="m"))
    try:
        for pose in POSES:
            w.placer.place(*pose)
            res, T_true = w.register(model)
            assert res.accepted, res.reason
            # the phantom's bound in test_recovers_known_poses
            assert tre_m(model.vertices_m, res.T_cam_bone, T_true) < 1e-3
    finally:
        w.close()
