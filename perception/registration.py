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
   on the downsampled scene (correspondences up to 3 voxels), then on every cropped point (up to
   the inlier distance).
5. **verify** — every refined hypothesis is tested (:func:`verify`), and up to
   ``max_hypotheses`` differently seeded coarse hypotheses are tried until one passes:

   - *local fitness*: of the scene points near the model (within twice the inlier distance),
     the fraction on it (within the inlier distance); and their RMS distance;
   - *free space*: the model at the hypothesis must not stand in front of what the camera saw —
     a surface seen *behind* the model means the camera looked through where the model would be;
     nor may it sink into the table;
   - *support*: most of the model's camera-facing surface must have been seen;
   - *conditioning*: the predicted TRE of the fit (:func:`tre_sigma`, from the points' geometry
     and the sensor's noise) must be small: a few points on a patch that can slide do not pin
     the bone down even when they fit.

The scene cloud is the ICP *source* and the model the *target*, so fitness is "the fraction of
what the camera saw that the model explains" (the bone's far side, never seen, does not count)
and point-to-plane uses the mesh's exact normals. ICP returns T_bone_cam; results report its
inverse, ``T_cam_bone``. A rejected result has no pose (``pose`` is None and ``T_cam_bone``
raises :class:`RejectedPoseError`).

Determinism: Open3D's RANSAC, FGR and plane segmentation draw from Open3D's own generator, which
is seeded (``o3d.utility.random.seed``) before every call from ``RegistrationConfig.seed``.
With Open3D's thread pool, results still differ in the last digits between runs (measured: TRE
within 0.002 mm, one scene point more or less after table removal, the same verdicts), because
its parallel loops sum in a varying order, also with ``OMP_NUM_THREADS=1``. With one Open3D
thread (``REGASSIST_OPEN3D_THREADS=1``, see :mod:`sim._open3d`) they are bit-reproducible
(tested through ``regassist reproduce``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from perception._open3d import o3d
from perception.depth_image import as_depth_image
from perception.model import BoneModel
from perception.scene_prep import (
    MIN_POINTS,
    CameraIntrinsics,
    RegionOfInterest,
    SceneError,
    TablePrior,
    prepare_scene,
)
from perception.transforms import inv_T, skew

__all__ = [
    "COARSE_METHODS",
    "ICP_METHODS",
    "RegistrationConfig",
    "RegistrationResult",
    "RejectedPoseError",
    "Verification",
    "as_cloud",
    "below_table",
    "depth_agreement",
    "facing_samples",
    "model_cloud",
    "model_down",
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
    """Parameters of :func:`register` and :func:`verify` [m, deg, counts].

    Defaults were chosen by measurement (docs/registration.md has the tables): the phantom at
    1.1 m with Xtion noise, random poses on the table.

    - ``voxel_m`` 5 mm: at 4 mm one RANSAC found the femur in 28 % of 320×240 views against
      58 % at 5 mm and 60 % at 6 mm; the knee study at 4 mm took 3× as long for the same TRE.
    - RANSAC without the mutual filter and with a 30° normal checker: one hypothesis succeeded
      in 90 % (320×240) / 98 % (640×480) of femur views, against 58 % / 87 % with the mutual
      filter and no normal checker.
    - ``min_fitness`` 0.95 (local fitness), ``max_free_space_violation`` 0.02, ``min_support``
      0.8: over 355 correct and 857 wrong refined hypotheses (femur, knee, real femur and tibia,
      sphere and box decoys; 640×480 and 320×240; with and without noise) correct ones had local
      fitness ≥ 0.987, violation ≤ 0.009 and support ≥ 0.961; every wrong one failed at least
      one of the three.
    - ``max_tre_sigma_m`` 1 mm: unoccluded views predict 0.2-0.8 mm (femur, 640×480 to 320×240).
    - inlier distance ``max(inlier_distance_m, 2.5 σ_z)`` at the scene's median depth, σ_z the
      sensor's axial noise (DESIGN.md §5): 5.3 mm at 1.1 m.
    """

    voxel_m: float = 0.005
    method: str = "ransac"
    icp: str = "plane"
    max_hypotheses: int = 5
    feature_radius_voxels: float = 5.0
    normal_radius_voxels: float = 2.0
    ransac_max_iterations: int = 100_000
    ransac_confidence: float = 0.999
    ransac_normal_angle_deg: float = 30.0
    icp_max_iterations: int = 30
    inlier_distance_m: float = 0.004
    min_fitness: float = 0.95
    local_distance_factor: float = 2.0
    max_rmse_fraction: float = 0.5
    free_space_margin_m: float = 0.008
    max_incidence_deg: float = 70.0
    max_free_space_violation: float = 0.02
    min_support: float = 0.8
    max_tre_sigma_m: float = 0.001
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
        for name in ("min_fitness", "max_free_space_violation", "min_support",
                     "max_rmse_fraction"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name} {getattr(self, name)} must be in [0, 1]")

    def inlier_distance_at(self, depth_m: float) -> float:
        """Inlier distance [m] for a scene at planar depth ``depth_m``."""
        return max(self.inlier_distance_m, 2.5 * float(_depth_sigma_m(depth_m)))


@dataclass(frozen=True)
class Verification:
    """How well one pose explains the scene (see module doc)."""

    fitness: float  # fraction of the cropped scene points within the inlier distance
    local_fitness: float  # the same among the scene points near the model (see config)
    inlier_rmse_m: float  # RMS distance of those points [m]
    correspondences: int  # number of those points
    free_space_violation: float  # fraction of visible model samples in front of the seen surface
    support: float  # fraction of visible model samples on the seen surface
    below_table: float  # fraction of model samples inside the table
    tre_sigma_m: float  # predicted RMS TRE from the points' geometry and the sensor noise [m]
    reason: str  # "" when every test passed, else the first failed test
    undetermined: bool = False  # failed only for too little evidence, not for contradicting it

    @property
    def passed(self) -> bool:
        return self.reason == ""


def read_only_pose(T) -> np.ndarray:
    """A float copy of the 4×4 pose that cannot be written to (results hand out their pose)."""
    out = np.array(T, dtype=float)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class RegistrationResult:
    """Outcome of :func:`register`. ``T_cam_bone`` exists only when the verdict is accepted:
    reading it from a rejected result raises :class:`RejectedPoseError`, and ``pose`` is None."""

    verdict: str  # "accepted" or "rejected"
    reason: str  # why it was rejected ("" when accepted)
    verification: Verification  # of the best hypothesis (all zero if none was formed)
    hypotheses: int  # coarse hypotheses tried
    n_scene_points: int  # points after cropping and table removal (0 if cropping failed)
    times_s: dict[str, float] = field(default_factory=dict)  # crop, features, coarse, fine,
    # verify, total [s]
    scene_points_cam: np.ndarray | None = field(default=None, repr=False)  # (N, 3) the cropped
    # scene registered against [m, C]; None if cropping failed
    _T_cam_bone: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.verdict not in ("accepted", "rejected"):
            raise ValueError(f"verdict must be 'accepted' or 'rejected', got {self.verdict!r}")
        if (self.verdict == "accepted") != (self._T_cam_bone is not None):
            raise ValueError("an accepted result needs a pose and a rejected one must have none")
        if self._T_cam_bone is not None:
            object.__setattr__(self, "_T_cam_bone", read_only_pose(self._T_cam_bone))

    @property
    def accepted(self) -> bool:
        return self.verdict == "accepted"

    @property
    def pose(self) -> np.ndarray | None:
        """``T_cam_bone`` when accepted, else None."""
        return self._T_cam_bone

    @property
    def T_cam_bone(self) -> np.ndarray:
        """The bone pose in the camera frame (4×4, read-only); raises
        :class:`RejectedPoseError` if the registration was rejected."""
        if self._T_cam_bone is None:
            raise RejectedPoseError(f"registration was rejected ({self.reason}); it has no pose")
        return self._T_cam_bone

    @property
    def fitness(self) -> float:
        return self.verification.fitness

    @property
    def inlier_rmse_m(self) -> float:
        return self.verification.inlier_rmse_m

    @property
    def correspondences(self) -> int:
        return self.verification.correspondences


# --------------------------------------------------------------------------------------------
# Open3D helpers


def as_cloud(points: np.ndarray, normals: np.ndarray | None = None):
    """An Open3D point cloud of (N, 3) points [m] (and normals)."""
    lib = o3d()
    # np.array copies: Open3D refuses read-only buffers (the model's arrays are frozen)
    pcd = lib.geometry.PointCloud(lib.utility.Vector3dVector(np.array(points, float)))
    if normals is not None:
        pcd.normals = lib.utility.Vector3dVector(np.array(normals, float))
    return pcd


def _fpfh(pcd, radius_m: float):
    lib = o3d()
    return lib.pipelines.registration.compute_fpfh_feature(
        pcd, lib.geometry.KDTreeSearchParamHybrid(radius=radius_m, max_nn=100))


def model_cloud(model: BoneModel):
    """The model's dense samples as an Open3D cloud with normals (cached in the model)."""
    if "dense" not in model.cache:
        model.cache["dense"] = as_cloud(model.points_m, model.normals)
    return model.cache["dense"]


def model_down(model: BoneModel, voxel_m: float):
    """The model voxel-downsampled (normals averaged and renormalised), cached per size."""
    key = ("down", round(voxel_m, 6))
    if key not in model.cache:
        down = model_cloud(model).voxel_down_sample(voxel_m)
        down.normalize_normals()
        model.cache[key] = down
    return model.cache[key]


def _model_fpfh(model: BoneModel, voxel_m: float, radius_m: float):
    key = ("fpfh", round(voxel_m, 6), round(radius_m, 6))
    if key not in model.cache:
        model.cache[key] = _fpfh(model_down(model, voxel_m), radius_m)
    return model.cache[key]


def _check_sample_size(voxel_m: float) -> float:
    # visibility tests use the model at 5 mm: ~1,000 samples for the femur, enough to measure
    # a 2 % violation and cheap to project (well under 1 ms). Chosen.
    return max(voxel_m, 0.005)


# --------------------------------------------------------------------------------------------
# Stages


def _scene_features(points_cam: np.ndarray, cfg: RegistrationConfig):
    lib = o3d()
    v = cfg.voxel_m
    down = as_cloud(points_cam).voxel_down_sample(v)
    down.estimate_normals(lib.geometry.KDTreeSearchParamHybrid(
        radius=cfg.normal_radius_voxels * v, max_nn=30))
    down.orient_normals_towards_camera_location(np.zeros(3))
    return down, _fpfh(down, cfg.feature_radius_voxels * v)


def _coarse(scene_down, scene_fpfh, model: BoneModel, cfg: RegistrationConfig,
            seed: int) -> np.ndarray:
    """One coarse hypothesis T_bone_cam (scene → model)."""
    lib = o3d()
    reg = lib.pipelines.registration
    v = cfg.voxel_m
    target = model_down(model, v)
    target_fpfh = _model_fpfh(model, v, cfg.feature_radius_voxels * v)
    lib.utility.random.seed(seed)
    dist = 1.5 * v
    if cfg.method == "fgr":
        res = reg.registration_fgr_based_on_feature_matching(
            scene_down, target, scene_fpfh, target_fpfh,
            reg.FastGlobalRegistrationOption(maximum_correspondence_distance=dist))
    else:
        res = reg.registration_ransac_based_on_feature_matching(
            scene_down, target, scene_fpfh, target_fpfh, False, dist,
            reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
             reg.CorrespondenceCheckerBasedOnDistance(dist),
             reg.CorrespondenceCheckerBasedOnNormal(math.radians(cfg.ransac_normal_angle_deg))],
            reg.RANSACConvergenceCriteria(cfg.ransac_max_iterations, cfg.ransac_confidence))
    return np.asarray(res.transformation)


def _estimation(kind: str):
    reg = o3d().pipelines.registration
    if kind == "point":
        return reg.TransformationEstimationPointToPoint(False)
    return reg.TransformationEstimationPointToPlane()


def refine(scene, target, T_bone_cam_init: np.ndarray, max_distance_m: float,
           icp: str = "plane", max_iterations: int = 30) -> np.ndarray:
    """ICP from ``T_bone_cam_init``: the scene (source, an (N, 3) array in C or an Open3D cloud)
    onto ``target`` (a :class:`BoneModel`, or an Open3D cloud with normals in the bone frame).
    Returns T_bone_cam."""
    reg = o3d().pipelines.registration
    src = scene if hasattr(scene, "points") else as_cloud(scene)
    tgt = model_cloud(target) if isinstance(target, BoneModel) else target
    res = reg.registration_icp(
        src, tgt, max_distance_m, np.asarray(T_bone_cam_init, float), _estimation(icp),
        reg.ICPConvergenceCriteria(1e-6, 1e-6, max_iterations))
    return np.asarray(res.transformation)


def _model_nns(model: BoneModel):
    """Open3D's nearest-neighbour index over the model's dense samples, built once per model."""
    if "nns" not in model.cache:
        lib = o3d()
        nns = lib.core.nns.NearestNeighborSearch(lib.core.Tensor(np.array(model.points_m)))
        nns.knn_index()
        model.cache["nns"] = nns
    return model.cache["nns"]


def scene_distances(T_cam_bone: np.ndarray, scene, model: BoneModel,
                    return_index: bool = False):
    """Distance [m] of every scene point (Open3D cloud or (N, 3) array in C) to the nearest
    model sample; with ``return_index`` also (that sample's index, the points in the bone
    frame)."""
    pts = np.asarray(scene.points) if hasattr(scene, "points") else np.asarray(scene)
    T = inv_T(T_cam_bone)
    pb = np.ascontiguousarray(pts @ T[:3, :3].T + T[:3, 3])
    if len(pb) == 0:
        empty = np.zeros(0)
        return (empty, np.zeros(0, int), pb) if return_index else empty
    idx, d2 = _model_nns(model).knn_search(o3d().core.Tensor(pb), 1)
    d = np.sqrt(d2.numpy()[:, 0])
    return (d, idx.numpy()[:, 0], pb) if return_index else d


def tre_sigma(points_bone: np.ndarray, normals_bone: np.ndarray, sigma_m: float,
              model: BoneModel) -> float:
    """Predicted RMS target registration error [m] of a point-to-plane fit.

    The fit's Gauss-Newton normal matrix H = Σ JᵢᵀJᵢ, Jᵢ = [(pᵢ × nᵢ)ᵀ, nᵢᵀ] (rotation, then
    translation, about the bone frame's origin), gives the pose covariance σ² H⁻¹ for residuals
    of standard deviation σ. Propagated to the model's vertices v (δv = δt − [v]× δθ) and
    averaged, it says how well the points seen pin the bone down: it grows when they cover
    only a part of it that can slide (a cylinder-like shaft, a small visible patch).
    """
    if len(points_bone) < 6:
        return math.inf
    c = model.centre_m  # about the centre: better conditioned than a far-away file origin
    p = points_bone - c
    n = normals_bone
    J = np.empty((len(p), 6))  # [p × n, n] per row, written out (np.cross + hstack: 3x slower)
    J[:, 0] = p[:, 1] * n[:, 2] - p[:, 2] * n[:, 1]
    J[:, 1] = p[:, 2] * n[:, 0] - p[:, 0] * n[:, 2]
    J[:, 2] = p[:, 0] * n[:, 1] - p[:, 1] * n[:, 0]
    J[:, 3:] = n
    H = J.T @ J
    try:
        cov = sigma_m**2 * np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return math.inf
    # δv = δt − [v]× δθ: A_v = [−[v]×, I]; E|δv|² = tr(A_v cov A_vᵀ)
    #   = tr(Ctt) + tr(Crr ([v]×ᵀ[v]×)) − 2 tr([v]× Crt),  [v]×ᵀ[v]× = |v|² I − v vᵀ,
    # so its mean over the vertices needs only their mean v̄ and second moment S = mean(v vᵀ).
    v_mean, S = _tre_vertex_moments(model)
    Ctt, Crr, Crt = cov[3:, 3:], cov[:3, :3], cov[:3, 3:]
    rot = np.trace(Crr) * np.trace(S) - np.sum(Crr * S)  # tr(Crr (tr(S) I − S)), S symmetric
    cross = np.trace(skew(v_mean) @ Crt)
    return float(np.sqrt(max(np.trace(Ctt) + rot - 2.0 * cross, 0.0)))


def _tre_vertex_moments(model: BoneModel) -> tuple[np.ndarray, np.ndarray]:
    """(mean, mean of v vᵀ) of ~200 evenly strided model vertices about the centre, the
    points :func:`tre_sigma` averages over; kept in the model's cache."""
    if "tre_moments" not in model.cache:
        v = model.vertices_m[:: max(1, len(model.vertices_m) // 200)] - model.centre_m
        model.cache["tre_moments"] = (v.mean(axis=0), v.T @ v / len(v))
    return model.cache["tre_moments"]


def verify(T_cam_bone: np.ndarray, scene, model: BoneModel, depth_m: np.ndarray,
           k: CameraIntrinsics, plane_cam: np.ndarray | None, cfg: RegistrationConfig,
           inlier_distance_m: float | None = None) -> Verification:
    """Test a pose against the scene cloud (Open3D cloud in C), the depth image and the table
    plane (``n·p + d = 0`` in C, normal up; None: no table test)."""
    pts = np.asarray(scene.points if hasattr(scene, "points") else scene)
    z_median = -float(np.median(pts[:, 2])) if len(pts) else math.nan  # scene range [m]
    if inlier_distance_m is None:
        inlier_distance_m = cfg.inlier_distance_at(z_median)
    d, idx, pb = scene_distances(T_cam_bone, pts, model, return_index=True)
    inl = d < inlier_distance_m
    n_corr = int(inl.sum())
    near = int((d < cfg.local_distance_factor * inlier_distance_m).sum())
    fitness = n_corr / max(1, len(d))
    local = n_corr / max(1, near)
    rmse = float(np.sqrt(np.mean(d[inl] ** 2))) if n_corr else 0.0
    sigma_tre = tre_sigma(pb[inl], model.normals[idx[inl]], float(_depth_sigma_m(z_median)),
                          model) if n_corr else math.inf
    violation, support = depth_agreement(T_cam_bone, model, depth_m, k, cfg)
    sunk = below_table(T_cam_bone, model, plane_cam, cfg)
    max_rmse = cfg.max_rmse_fraction * inlier_distance_m
    undetermined = False
    if n_corr < cfg.min_correspondences:
        reason = (f"only {n_corr} scene points lie on the model (need "
                  f"{cfg.min_correspondences})")
        undetermined = local >= cfg.min_fitness  # the few points there do fit
    elif local < cfg.min_fitness:
        reason = (f"only {local:.1%} of the scene points near the model lie on it (need "
                  f"{cfg.min_fitness:.0%})")
    elif rmse > max_rmse:
        reason = f"inlier RMSE {rmse * 1e3:.2f} mm > {max_rmse * 1e3:.2f} mm"
    elif violation > cfg.max_free_space_violation:
        reason = (f"{violation:.1%} of the model stands in front of the observed surface "
                  f"(allowed {cfg.max_free_space_violation:.1%})")
    elif sunk > cfg.max_free_space_violation:
        reason = f"{sunk:.1%} of the model lies inside the table"
    elif sigma_tre > cfg.max_tre_sigma_m:
        reason = (f"the points seen pin the bone down to {sigma_tre * 1e3:.2f} mm only "
                  f"(allowed {cfg.max_tre_sigma_m * 1e3:.2f} mm)")
        undetermined = True  # everything seen agrees with the pose; there is too little of it
    elif support < cfg.min_support:
        reason = (f"only {support:.0%} of the model's visible surface was seen (need "
                  f"{cfg.min_support:.0%})")
    else:
        reason = ""
    return Verification(fitness, local, rmse, n_corr, violation, support, sunk, sigma_tre,
                        reason, undetermined)


def depth_agreement(T_cam_bone: np.ndarray, model: BoneModel, depth_m: np.ndarray,
                    k: CameraIntrinsics, cfg: RegistrationConfig) -> tuple[float, float]:
    """Compare the camera-facing model samples at ``T_cam_bone`` with the depth image.

    Samples seen at less than ``max_incidence_deg`` (so not on the silhouette, where a pixel
    may show the bone or what lies behind it) that project into the image onto valid depth are
    compared with the depth of their pixel's 3×3 neighbourhood. Returns (fraction more than the
    margin in front of the *nearest* neighbour's depth — free-space violations: the camera saw
    past where the model would be; fraction within the margin of the pixel's own depth —
    supported). The margin is ``free_space_margin_m`` or 4 σ of the sensor's depth noise there,
    whichever is larger. Measured on noise-free renders, a correct pose gave 3.6-8 % violations
    when only the pixel itself was compared and without the incidence limit, 0.0 % with both.
    """
    voxel_m = _check_sample_size(cfg.voxel_m)
    R, t = T_cam_bone[:3, :3], T_cam_bone[:3, 3]
    # Only the facing samples are transformed (3x faster than transforming all as row arrays);
    # the camera sits at −Rᵀt in the bone frame.
    facing = facing_samples(model, voxel_m, -(R.T @ t), cfg.max_incidence_deg)
    pc = R @ _check_samples(model, voxel_m)[0].compress(facing, axis=1) + t[:, None]
    z = -pc[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = k.cx + k.fx * pc[0] / z
        v = k.cy - k.fy * pc[1] / z
    ok = (z > 0) & np.isfinite(u) & np.isfinite(v)
    u, v, z = u[ok], v[ok], z[ok]
    ui, vi = np.floor(u).astype(int), np.floor(v).astype(int)
    inside = (ui >= 1) & (ui < k.width - 1) & (vi >= 1) & (vi < k.height - 1)
    ui, vi, z = ui[inside], vi[inside], z[inside]
    if not len(z):
        return 1.0, 0.0
    # only the block under the samples (and their neighbours) is read from the image
    c0, r0 = int(ui.min()) - 1, int(vi.min()) - 1
    block = as_depth_image(depth_m)[r0:int(vi.max()) + 2, c0:int(ui.max()) + 2]
    flat, w = np.ravel(block), block.shape[1]
    pix = (vi - r0) * w + (ui - c0)  # flat pixel index in the block
    d = flat.take(pix)
    valid = d > 0
    if not np.any(valid):
        return 1.0, 0.0
    pix, z, d = pix[valid], z[valid], d[valid]
    # the 3x3 neighbourhood of each pixel (never off the image: 1 <= u < W - 1, same for v)
    around = flat.take(pix[None, :] + np.array([-w - 1, -w, -w + 1, -1, 0, 1, w - 1, w, w + 1])
                       [:, None])
    around[around <= 0] = np.inf
    near = around.min(axis=0)
    margin = np.maximum(cfg.free_space_margin_m, 4.0 * _depth_sigma_m(d))
    return float(np.mean(z < near - margin)), float(np.mean(np.abs(z - d) <= margin))


def facing_samples(model: BoneModel, voxel_m: float, camera_bone_m: np.ndarray,
                   max_angle_deg: float) -> np.ndarray:
    """(N,) bool over the model's ``voxel_m`` samples (:func:`model_down` order): those whose
    normal lies within ``max_angle_deg`` of the direction to the camera at ``camera_bone_m``
    (its centre in the bone frame [m]).

    n·(c − p) > cos · |c − p| with n·p and |p|² kept per sample: mat-vec products on (3, N)
    rows, no (N, 3) temporaries.
    """
    P, N, n_dot_p, p_sq = _check_samples(model, voxel_m)
    c = np.asarray(camera_bone_m, dtype=float)
    dist = np.sqrt(np.maximum(p_sq - 2.0 * (c @ P) + c @ c, 0.0))
    return c @ N - n_dot_p > math.cos(math.radians(max_angle_deg)) * dist


def _check_samples(model: BoneModel, voxel_m: float):
    """The model's ``voxel_m`` samples as (3, N) points and normals [m], with n·p and |p|²
    per sample (bone frame; kept in the model's cache)."""
    key = ("check", round(voxel_m, 6))
    if key not in model.cache:
        down = model_down(model, voxel_m)
        P = np.ascontiguousarray(np.asarray(down.points).T)
        N = np.ascontiguousarray(np.asarray(down.normals).T)
        model.cache[key] = (P, N, np.einsum("ij,ij->j", N, P), np.einsum("ij,ij->j", P, P))
    return model.cache[key]


def below_table(T_cam_bone: np.ndarray, model: BoneModel, plane_cam: np.ndarray | None,
                cfg: RegistrationConfig) -> float:
    """Fraction of the model samples more than ``free_space_margin_m`` below the table plane."""
    if plane_cam is None:
        return 0.0
    pts = np.asarray(model_down(model, _check_sample_size(cfg.voxel_m)).points)
    pc = pts @ T_cam_bone[:3, :3].T + T_cam_bone[:3, 3]
    return float(np.mean(pc @ plane_cam[:3] + plane_cam[3] < -cfg.free_space_margin_m))


# --------------------------------------------------------------------------------------------
# The pipeline

_NO_VERIFICATION = Verification(0.0, 0.0, 0.0, 0, 0.0, 0.0, 0.0, math.inf, "no hypothesis")


def register(depth_m: np.ndarray, intrinsics: CameraIntrinsics, model: BoneModel,
             roi: RegionOfInterest, T_world_cam_est: np.ndarray, table: TablePrior | None,
             cfg: RegistrationConfig | None = None,
             trace: list | None = None) -> RegistrationResult:
    """Register ``model`` to one depth image; returns an accepted or a rejected result.

    ``T_world_cam_est`` is the robot's estimate of the camera pose (forward kinematics × the
    hand-eye estimate); it places ``roi`` and ``table`` (both in the world frame) in the image.
    A region that holds no depth or too few points gives a *rejected* result whose reason is
    the :class:`~perception.scene_prep.SceneError` message (callers that must treat that as bad
    input call :func:`~perception.scene_prep.prepare_scene` first). ``trace``, if given, receives
    ``(Verification, T_cam_bone)`` of every refined hypothesis (diagnostics only).
    """
    cfg = cfg or RegistrationConfig()
    times = {"crop": 0.0, "features": 0.0, "coarse": 0.0, "fine": 0.0, "verify": 0.0}
    t0 = time.perf_counter()
    try:
        prepared = prepare_scene(depth_m, intrinsics, roi, T_world_cam_est, table,
                                 cfg.min_correspondences, cfg.seed)
    except SceneError as err:
        times["crop"] = times["total"] = time.perf_counter() - t0
        return RegistrationResult("rejected", str(err), _NO_VERIFICATION, 0, 0, times)
    t1 = time.perf_counter()
    times["crop"] = t1 - t0
    pts = prepared.points_cam
    scene_down, scene_fpfh = _scene_features(pts, cfg)
    scene_full = as_cloud(pts)
    inlier_m = cfg.inlier_distance_at(-float(np.median(pts[:, 2])))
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
        T_bc = refine(scene_full, model, T_bc, inlier_m, cfg.icp, cfg.icp_max_iterations)
        tc = time.perf_counter()
        T_cb = inv_T(T_bc)
        ver = verify(T_cb, scene_full, model, depth_m, intrinsics, prepared.table_plane_cam,
                     cfg, inlier_m)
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
        return RegistrationResult("rejected", ver.reason, ver, hyp, len(pts), times, pts)
    return RegistrationResult("accepted", "", ver, hyp, len(pts), times, pts, T_cb)


def _score(v: Verification) -> tuple:
    return (v.passed, v.local_fitness - v.free_space_violation, -v.inlier_rmse_m)
