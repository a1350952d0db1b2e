"""Markerless registration of a bone model to one depth image (issue 3).

Pipeline, all point-cloud work through Open3D (``perception._open3d.o3d``):

1. **crop** — :func:`perception.scene_prep.prepare_scene`: region of interest, table removal.
2. **features** — voxel downsample (``voxel_m``), normals (radius 2 voxels, oriented toward the
   camera) and FPFH (radius 5 voxels) of the scene; the model's are computed once per voxel size
   and kept in the model's cache.
3. **coarse** — FPFH + RANSAC (Open3D ``registration_ransac_based_on_feature_matching``) or
   fast global registration (``registration_fgr_based_on_feature_matching``), parameters scaled
   from the voxel size.
4. **fine** — ICP (Open3D ``registration_icp``), point-to-plane (default) or point-to-point, first
   on the downsampled scene, then on all cropped points.
5. **verify** — every refined hypothesis is checked: enough scene points near the model surface
   (fitness and inlier RMSE at ``inlier_distance_m``), and the free-space test against the depth
   image: the model placed at the hypothesis must not stand in front of what the camera saw
   (a surface seen *behind* the model means the camera looked through where the model would be).
   Up to ``max_hypotheses`` coarse hypotheses (differently seeded) are tried until one passes.

The scene cloud is the ICP *source* and the model the *target*, so fitness is "the fraction of
what the camera saw near the bone that the model explains" (robust to the bone's far side being
unseen) and point-to-plane uses the mesh's exact normals. ICP then returns T_bone_cam; the result
reports its inverse, ``T_cam_bone``.

Determinism: Open3D's RANSAC, FGR and plane segmentation draw from Open3D's own generator, which
is seeded (``o3d.utility.random.seed``) before every call from ``RegistrationConfig.seed``;
Open3D's RANSAC runs its iterations in parallel threads, so with more than one thread the
hypothesis it returns can differ between runs even with the seed fixed (single-threaded runs,
``OMP_NUM_THREADS=1``, repeat bit for bit).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from perception._open3d import o3d
from perception.model import BoneModel
from perception.scene_prep import (
    MIN_POINTS,
    CameraIntrinsics,
    RegionOfInterest,
    SceneError,
    TablePrior,
    prepare_scene,
    project_points,
)
from perception.transforms import inv_T

__all__ = [
    "COARSE_METHODS",
    "ICP_METHODS",
    "RegistrationConfig",
    "RegistrationResult",
    "RejectedPoseError",
    "Verification",
    "model_cloud",
    "refine",
    "register",
    "verify",
]

COARSE_METHODS = ("ransac", "fgr")
ICP_METHODS = ("plane", "point")


class RejectedPoseError(RuntimeError):
    """Raised when the pose of a rejected registration is read."""


def _depth_sigma_m(z_m: np.ndarray | float) -> np.ndarray:
    """Axial noise of a Kinect-class sensor [m] at planar depth z [m] (DESIGN.md §5)."""
    return 0.0012 + 0.0019 * (np.asarray(z_m) - 0.4) ** 2


@dataclass(frozen=True)
class RegistrationConfig:
    """Parameters of :func:`register` [m, deg, counts]. Defaults chosen by measurement, see
    docs/registration.md."""

    voxel_m: float = 0.005
    method: str = "ransac"
    icp: str = "plane"
    max_hypotheses: int = 4
    ransac_max_iterations: int = 100_000
    ransac_confidence: float = 0.999
    icp_max_iterations: int = 30
    inlier_distance_m: float = 0.005
    min_fitness: float = 0.85
    max_inlier_rmse_m: float = 0.0026
    free_space_margin_m: float = 0.008
    max_free_space_violation: float = 0.05
    min_correspondences: int = MIN_POINTS
    seed: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.voxel_m) and 0.001 <= self.voxel_m <= 0.02):
            raise ValueError(f"voxel size {self.voxel_m * 1e3:g} mm is outside 1-20 mm")
        if self.method not in COARSE_METHODS:
            raise ValueError(f"unknown coarse method '{self.method}'; allowed: "
                             f"{', '.join(COARSE_METHODS)}")
        if self.icp not in ICP_METHODS:
            raise ValueError(f"unknown ICP variant '{self.icp}'; allowed: {', '.join(ICP_METHODS)}")
        for name in ("max_hypotheses", "ransac_max_iterations", "icp_max_iterations",
                     "min_correspondences"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0 < self.ransac_confidence < 1:
            raise ValueError(f"ransac_confidence {self.ransac_confidence} must be in (0, 1)")


@dataclass(frozen=True)
class Verification:
    """How well one pose explains the scene (see module doc)."""

    fitness: float  # fraction of scene points within inlier_distance_m of the model
    inlier_rmse_m: float  # RMS distance of those points [m]
    correspondences: int  # number of those points
    free_space_violation: float  # fraction of visible model samples in front of the seen surface
    support: float  # fraction of visible model samples on the seen surface
    below_table: float  # fraction of model samples inside the table
    reason: str  # "" when every test passed, else the first failed test

    @property
    def passed(self) -> bool:
        return self.reason == ""


@dataclass(frozen=True, eq=False)
class RegistrationResult:
    """Outcome of :func:`register`. ``T_cam_bone`` exists only when the verdict is accepted."""

    verdict: str  # "accepted" or "rejected"
    reason: str  # why it was rejected ("" when accepted)
    fitness: float
    inlier_rmse_m: float
    correspondences: int
    free_space_violation: float
    hypotheses: int  # coarse hypotheses tried
    n_scene_points: int  # points after cropping and table removal (0 if cropping failed)
    times_s: dict[str, float] = field(default_factory=dict)
    _T_cam_bone: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.verdict not in ("accepted", "rejected"):
            raise ValueError(f"verdict must be 'accepted' or 'rejected', got {self.verdict!r}")
        if (self.verdict == "accepted") != (self._T_cam_bone is not None):
            raise ValueError("an accepted result needs a pose and a rejected one must have none")
        if self._T_cam_bone is not None:
            T = np.array(self._T_cam_bone, dtype=float)
            T.setflags(write=False)
            object.__setattr__(self, "_T_cam_bone", T)

    @property
    def accepted(self) -> bool:
        return self.verdict == "accepted"

    @property
    def pose(self) -> np.ndarray | None:
        """``T_cam_bone`` when accepted, else None."""
        return self._T_cam_bone

    @property
    def T_cam_bone(self) -> np.ndarray:
        """The bone pose in the camera frame (4×4); raises :class:`RejectedPoseError` if
        rejected."""
        if self._T_cam_bone is None:
            raise RejectedPoseError(f"registration was rejected ({self.reason}); it has no pose")
        return self._T_cam_bone


# --------------------------------------------------------------------------------------------
# Open3D helpers


def _cloud(points: np.ndarray, normals: np.ndarray | None = None):
    lib = o3d()
    # np.array copies: Open3D refuses read-only buffers (the model's arrays are frozen)
    pcd = lib.geometry.PointCloud(lib.utility.Vector3dVector(np.array(points, float)))
    if normals is not None:
        pcd.normals = lib.utility.Vector3dVector(np.array(normals, float))
    return pcd


def _fpfh(pcd, voxel_m: float):
    lib = o3d()
    return lib.pipelines.registration.compute_fpfh_feature(
        pcd, lib.geometry.KDTreeSearchParamHybrid(radius=5.0 * voxel_m, max_nn=100))


def model_cloud(model: BoneModel):
    """The model's dense samples as an Open3D cloud with normals (cached in the model)."""
    if "dense" not in model.cache:
        model.cache["dense"] = _cloud(model.points_m, model.normals)
    return model.cache["dense"]


def _model_features(model: BoneModel, voxel_m: float):
    """(downsampled model cloud, its FPFH), once per voxel size."""
    key = ("fpfh", round(voxel_m, 6))
    if key not in model.cache:
        down = model_cloud(model).voxel_down_sample(voxel_m)
        down.normalize_normals()
        model.cache[key] = (down, _fpfh(down, voxel_m))
    return model.cache[key]


def _visible_samples(model: BoneModel, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    down, _ = _model_features(model, voxel_m)
    return np.asarray(down.points), np.asarray(down.normals)


# --------------------------------------------------------------------------------------------
# Stages


def _scene_features(points_cam: np.ndarray, voxel_m: float):
    lib = o3d()
    down = _cloud(points_cam).voxel_down_sample(voxel_m)
    down.estimate_normals(lib.geometry.KDTreeSearchParamHybrid(radius=2.0 * voxel_m, max_nn=30))
    down.orient_normals_towards_camera_location(np.zeros(3))
    return down, _fpfh(down, voxel_m)


def _coarse(scene_down, scene_fpfh, model: BoneModel, cfg: RegistrationConfig,
            seed: int) -> np.ndarray:
    """One coarse hypothesis T_bone_cam."""
    lib = o3d()
    reg = lib.pipelines.registration
    model_down, model_fpfh = _model_features(model, cfg.voxel_m)
    lib.utility.random.seed(seed)
    dist = 1.5 * cfg.voxel_m
    if cfg.method == "fgr":
        res = reg.registration_fgr_based_on_feature_matching(
            scene_down, model_down, scene_fpfh, model_fpfh,
            reg.FastGlobalRegistrationOption(maximum_correspondence_distance=dist,
                                             seed=seed))
    else:
        res = reg.registration_ransac_based_on_feature_matching(
            scene_down, model_down, scene_fpfh, model_fpfh, True, dist,
            reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
             reg.CorrespondenceCheckerBasedOnDistance(dist)],
            reg.RANSACConvergenceCriteria(cfg.ransac_max_iterations, cfg.ransac_confidence))
    return np.asarray(res.transformation)


def _estimation(kind: str):
    reg = o3d().pipelines.registration
    if kind == "point":
        return reg.TransformationEstimationPointToPoint(False)
    return reg.TransformationEstimationPointToPlane()


def refine(scene_points_cam: np.ndarray | object, model: BoneModel, T_bone_cam_init: np.ndarray,
           max_distance_m: float, icp: str = "plane", max_iterations: int = 30) -> np.ndarray:
    """ICP from ``T_bone_cam_init``: scene (source) onto the model's dense samples (target).

    ``scene_points_cam`` is an (N, 3) array or an Open3D cloud. Returns T_bone_cam.
    """
    reg = o3d().pipelines.registration
    src = scene_points_cam if hasattr(scene_points_cam, "points") else _cloud(scene_points_cam)
    res = reg.registration_icp(
        src, model_cloud(model), max_distance_m, np.asarray(T_bone_cam_init, float),
        _estimation(icp), reg.ICPConvergenceCriteria(1e-6, 1e-6, max_iterations))
    return np.asarray(res.transformation)


def verify(T_cam_bone: np.ndarray, scene, model: BoneModel, depth_m: np.ndarray,
           k: CameraIntrinsics, plane_cam: np.ndarray | None,
           cfg: RegistrationConfig) -> Verification:
    """Test a pose against the scene cloud (Open3D cloud in C), the depth image and the table."""
    reg = o3d().pipelines.registration
    ev = reg.evaluate_registration(scene, model_cloud(model), cfg.inlier_distance_m,
                                   inv_T(T_cam_bone))
    n_scene = len(scene.points)
    fitness, rmse = float(ev.fitness), float(ev.inlier_rmse)
    n_corr = int(round(fitness * n_scene))
    violation, support = depth_agreement(T_cam_bone, model, depth_m, k, cfg)
    sunk = below_table(T_cam_bone, model, plane_cam, cfg.free_space_margin_m)
    if n_corr < cfg.min_correspondences:
        reason = (f"only {n_corr} scene points lie on the model (need "
                  f"{cfg.min_correspondences})")
    elif fitness < cfg.min_fitness:
        reason = f"fitness {fitness:.3f} < {cfg.min_fitness}"
    elif rmse > cfg.max_inlier_rmse_m:
        reason = f"inlier RMSE {rmse * 1e3:.2f} mm > {cfg.max_inlier_rmse_m * 1e3:.2f} mm"
    elif violation > cfg.max_free_space_violation:
        reason = (f"{violation:.0%} of the model stands in front of the observed surface "
                  f"(allowed {cfg.max_free_space_violation:.0%})")
    elif sunk > cfg.max_free_space_violation:
        reason = f"{sunk:.0%} of the model lies inside the table"
    else:
        reason = ""
    return Verification(fitness, rmse, n_corr, violation, support, sunk, reason)


def depth_agreement(T_cam_bone: np.ndarray, model: BoneModel, depth_m: np.ndarray,
                    k: CameraIntrinsics, cfg: RegistrationConfig) -> tuple[float, float]:
    """Compare the camera-facing model samples at ``T_cam_bone`` with the depth image.

    Of the samples that project into the image onto valid depth, returns (fraction more than
    the margin in front of the observed depth — free-space violations; fraction within the
    margin of it — supported). The margin is ``free_space_margin_m`` or 4 σ of the sensor's
    depth noise there, whichever is larger.
    """
    pts, nrm = _visible_samples(model, cfg.voxel_m)
    R, t = T_cam_bone[:3, :3], T_cam_bone[:3, 3]
    pc = pts @ R.T + t
    nc = nrm @ R.T
    facing = np.einsum("ij,ij->i", nc, -pc) > 0
    uv, z = project_points(pc[facing], k)
    ok = (z > 0) & np.all(np.isfinite(uv), axis=1)
    uv, z = uv[ok], z[ok]
    ui, vi = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    inside = (ui >= 0) & (ui < k.width) & (vi >= 0) & (vi < k.height)
    d = np.asarray(depth_m)[vi[inside], ui[inside]]
    z = z[inside]
    valid = d > 0
    if not np.any(valid):
        return 1.0, 0.0
    d, z = d[valid], z[valid]
    margin = np.maximum(cfg.free_space_margin_m, 4.0 * _depth_sigma_m(d))
    return float(np.mean(z < d - margin)), float(np.mean(np.abs(z - d) <= margin))


def below_table(T_cam_bone: np.ndarray, model: BoneModel, plane_cam: np.ndarray | None,
                margin_m: float) -> float:
    """Fraction of the model samples more than ``margin_m`` below the table plane (in C)."""
    if plane_cam is None:
        return 0.0
    pts, _ = _visible_samples(model, 0.005)
    pc = pts @ T_cam_bone[:3, :3].T + T_cam_bone[:3, 3]
    return float(np.mean(pc @ plane_cam[:3] + plane_cam[3] < -margin_m))


# --------------------------------------------------------------------------------------------
# The pipeline


def _rejected(reason: str, times: dict, n_points: int, hyp: int = 0,
              ver: Verification | None = None) -> RegistrationResult:
    v = ver or Verification(0.0, 0.0, 0, 0.0, 0.0, 0.0, reason)
    return RegistrationResult("rejected", reason, v.fitness, v.inlier_rmse_m, v.correspondences,
                              v.free_space_violation, hyp, n_points, times)


def register(depth_m: np.ndarray, intrinsics: CameraIntrinsics, model: BoneModel,
             roi: RegionOfInterest, T_world_cam_est: np.ndarray, table: TablePrior | None,
             cfg: RegistrationConfig | None = None,
             trace: list | None = None) -> RegistrationResult:
    """Register ``model`` to one depth image; returns an accepted or rejected result.

    A region that holds no depth or too few points gives a *rejected* result whose reason is
    the :class:`~perception.scene_prep.SceneError` message (callers that must treat that as bad
    input call :func:`~perception.scene_prep.prepare_scene` themselves first).
    """
    cfg = cfg or RegistrationConfig()
    times = {"crop": 0.0, "features": 0.0, "coarse": 0.0, "fine": 0.0, "verify": 0.0}
    t0 = time.perf_counter()
    try:
        prepared = prepare_scene(depth_m, intrinsics, roi, T_world_cam_est, table,
                                 cfg.min_correspondences, cfg.seed)
    except SceneError as err:
        times["crop"] = time.perf_counter() - t0
        times["total"] = times["crop"]
        return _rejected(str(err), times, 0)
    t1 = time.perf_counter()
    times["crop"] = t1 - t0
    pts = prepared.points_cam
    scene_down, scene_fpfh = _scene_features(pts, cfg.voxel_m)
    scene_full = _cloud(pts)
    t2 = time.perf_counter()
    times["features"] = t2 - t1
    best: tuple[Verification, np.ndarray] | None = None
    hyp = 0
    for hyp in range(1, cfg.max_hypotheses + 1):
        ta = time.perf_counter()
        T_bc = _coarse(scene_down, scene_fpfh, model, cfg, cfg.seed + hyp - 1)
        tb = time.perf_counter()
        T_bc = refine(scene_down, model, T_bc, 3.0 * cfg.voxel_m, cfg.icp,
                      cfg.icp_max_iterations)
        T_bc = refine(scene_full, model, T_bc, cfg.inlier_distance_m, cfg.icp,
                      cfg.icp_max_iterations)
        tc = time.perf_counter()
        T_cb = inv_T(T_bc)
        ver = verify(T_cb, scene_full, model, depth_m, intrinsics, prepared.table_plane_cam, cfg)
        td = time.perf_counter()
        times["coarse"] += tb - ta
        times["fine"] += tc - tb
        times["verify"] += td - tc
        if trace is not None:
            trace.append((ver, T_cb))
        if best is None or _score(ver) > _score(best[0]):
            best = (ver, T_cb)
        if ver.passed:
            break
    times["total"] = time.perf_counter() - t0
    assert best is not None
    ver, T_cb = best
    if not ver.passed:
        return _rejected(ver.reason, times, len(pts), hyp, ver)
    return RegistrationResult("accepted", "", ver.fitness, ver.inlier_rmse_m,
                              ver.correspondences, ver.free_space_violation, hyp, len(pts),
                              times, T_cb)


def _score(v: Verification) -> tuple:
    return (v.passed, v.fitness - v.free_space_violation, -v.inlier_rmse_m)
