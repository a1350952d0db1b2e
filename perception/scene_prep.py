"""Scene preparation: depth image → the points that can belong to the bone, in the camera frame.

Steps (issue 3): crop to a region of interest, remove the table plane, then (in registration)
voxel-downsample and estimate normals.

- **Region of interest.** An axis-aligned box in the world (robot base) frame that the user places
  around the expected knee. It reaches the camera frame through the robot's own estimate of the
  camera pose, ``T_world_cam_est`` = flange forward kinematics × the hand-eye estimate, never
  through the simulator. Only the image rectangle the box projects to is back-projected (at
  640×480 the box covers a few percent of the frame; DESIGN.md §8 "cloud size").
- **Table.** RANSAC plane segmentation (Open3D), restricted by a prior on the table (DESIGN.md §8:
  without one, plane RANSAC took the flat front of the femur for the table when an occluder hid
  the table). Only points within ``height_tol_m`` of the expected table height are candidates,
  and the fitted plane is kept only if its normal and height agree with the prior; otherwise the
  prior plane itself is used. Points less than ``clearance_m`` above the plane are removed.

Camera frame C is MuJoCo's: +x right, +y up, optical axis −z; depth images hold planar depth
(−z) in metres, 0 = invalid, pixel (u, v) has its centre at (u + 0.5, v + 0.5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from perception._open3d import o3d
from perception.transforms import inv_T

__all__ = [
    "MIN_POINTS",
    "CameraIntrinsics",
    "EmptyRegionError",
    "RegionOfInterest",
    "SceneError",
    "ScenePoints",
    "TablePrior",
    "TooFewPointsError",
    "backproject_rect",
    "crop_to_region",
    "prepare_scene",
    "project_points",
    "remove_table",
]

#: Fewest points the bone may leave after cropping and table removal (issue 3: "fewer than about
#: 100 points after cropping" is bad input). At 320×240 the femur alone covers ~370 pixels at
#: 1.1 m (measured with the scene's segmentation), so 100 is a quarter of the smallest view.
MIN_POINTS = 100


class SceneError(ValueError):
    """The depth image cannot be registered as given (one-line message)."""


class EmptyRegionError(SceneError):
    """The region of interest contains no valid depth points."""


class TooFewPointsError(SceneError):
    """Too few points remain after cropping and table removal."""


class CameraIntrinsics(Protocol):
    """What a pinhole camera's intrinsics must provide [pixels] (e.g. ``sim.depth.Intrinsics``)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float


def _finite_vec(value, n: int, what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be {n} finite numbers, got {value!r}")
    return arr


@dataclass(frozen=True)
class RegionOfInterest:
    """Axis-aligned box in the world (robot base) frame around the expected bone [m]."""

    centre_world_m: tuple[float, float, float]
    half_size_m: tuple[float, float, float] = (0.15, 0.15, 0.12)

    def __post_init__(self) -> None:
        _finite_vec(self.centre_world_m, 3, "region of interest centre [m]")
        h = _finite_vec(self.half_size_m, 3, "region of interest half size [m]")
        if np.any(h <= 0) or np.any(h > 1.0):
            raise ValueError(
                f"region of interest half size {tuple(h.tolist())} m must be in (0, 1] m"
            )

    def corners_world_m(self) -> np.ndarray:
        c, h = np.asarray(self.centre_world_m), np.asarray(self.half_size_m)
        s = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
        return c + s * h

    def contains(self, points_world_m: np.ndarray) -> np.ndarray:
        d = np.abs(points_world_m - np.asarray(self.centre_world_m))
        return np.all(d <= np.asarray(self.half_size_m), axis=1)


@dataclass(frozen=True)
class TablePrior:
    """What the set-up tells about the table top, in the world frame.

    ``height_m`` is the table top's height (world z) and ``height_tol_m`` how far it may be from
    it in the robot's estimate of the world (hand-eye error included). ``clearance_m``: points
    closer than this above the table plane are removed. Chosen defaults: 3 σ of the Xtion's axial
    noise at 1.1 m (σ = 0.0012 + 0.0019 · 0.7² = 2.1 mm, DESIGN.md §5) rounded up to 7 mm; the
    angle tolerance admits the ±10° a table may be tilted.
    """

    height_m: float
    normal_world: tuple[float, float, float] = (0.0, 0.0, 1.0)
    height_tol_m: float = 0.02
    angle_tol_deg: float = 10.0
    clearance_m: float = 0.007
    ransac_distance_m: float = 0.005

    def __post_init__(self) -> None:
        if not math.isfinite(self.height_m):
            raise ValueError(f"table height {self.height_m} m must be finite")
        n = _finite_vec(self.normal_world, 3, "table normal")
        if abs(np.linalg.norm(n) - 1.0) > 1e-6:
            raise ValueError(f"table normal {self.normal_world} must be a unit vector")
        for name in ("height_tol_m", "clearance_m", "ransac_distance_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 < v <= 0.2):
                raise ValueError(f"table prior {name} {v} must be in (0, 0.2] m")
        if not 0 < self.angle_tol_deg < 90:
            raise ValueError(f"table prior angle tolerance {self.angle_tol_deg} deg is not "
                             "in (0, 90)")


@dataclass(frozen=True, eq=False)
class ScenePoints:
    """The cropped scene: points in the camera frame and what was done to them."""

    points_cam: np.ndarray  # (N, 3) [m] after cropping and table removal
    n_in_region: int  # valid depth points inside the region of interest
    table_plane_cam: np.ndarray | None  # (4,) n·p + d = 0, n toward the camera side; None: none
    table_from_ransac: bool  # True: the fitted plane was used; False: the prior plane


def project_points(points_cam: np.ndarray, k: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (u, v) [px] and planar depth (−z) [m] of camera-frame points."""
    z = -points_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = k.cx + k.fx * points_cam[:, 0] / z
        v = k.cy - k.fy * points_cam[:, 1] / z
    return np.stack([u, v], axis=1), z


def image_rect(points_cam: np.ndarray, k: CameraIntrinsics, pad_px: int = 2):
    """The pixel rectangle (u0, u1, v0, v1), end-exclusive and clipped to the image, holding the
    projections of ``points_cam``; the whole image if any point is not in front of the camera."""
    uv, z = project_points(points_cam, k)
    if np.any(z <= 1e-3):
        return 0, k.width, 0, k.height
    u0 = int(max(0, math.floor(uv[:, 0].min()) - pad_px))
    u1 = int(min(k.width, math.ceil(uv[:, 0].max()) + pad_px + 1))
    v0 = int(max(0, math.floor(uv[:, 1].min()) - pad_px))
    v1 = int(min(k.height, math.ceil(uv[:, 1].max()) + pad_px + 1))
    return u0, max(u0, u1), v0, max(v0, v1)


def backproject_rect(depth_m: np.ndarray, k: CameraIntrinsics, rect) -> np.ndarray:
    """(N, 3) camera-frame points [m] of the valid pixels inside ``rect`` = (u0, u1, v0, v1)."""
    u0, u1, v0, v1 = rect
    d = depth_m[v0:v1, u0:u1]
    vv, uu = np.nonzero(d > 0)
    z = d[vv, uu].astype(np.float64)
    x = (uu + u0 + 0.5 - k.cx) / k.fx * z
    y = -(vv + v0 + 0.5 - k.cy) / k.fy * z
    return np.stack([x, y, -z], axis=1)


def _check_depth(depth_m: np.ndarray, k: CameraIntrinsics) -> np.ndarray:
    d = np.asarray(depth_m)
    if d.shape != (k.height, k.width):
        raise ValueError(f"depth image shape {d.shape} does not match the intrinsics "
                         f"({k.height}, {k.width})")
    return d


def crop_to_region(depth_m: np.ndarray, k: CameraIntrinsics, roi: RegionOfInterest,
                   T_world_cam_est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Valid points inside ``roi``: (points in C, the same points in the estimated world)."""
    d = _check_depth(depth_m, k)
    T_cam_world = inv_T(T_world_cam_est)
    corners_cam = roi.corners_world_m() @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    pts = backproject_rect(d, k, image_rect(corners_cam, k))
    pw = pts @ T_world_cam_est[:3, :3].T + T_world_cam_est[:3, 3]
    keep = roi.contains(pw)
    return pts[keep], pw[keep]


def remove_table(points_cam: np.ndarray, points_world: np.ndarray, prior: TablePrior,
                 T_world_cam_est: np.ndarray, seed: int = 0):
    """Drop the table (and anything below it): returns (kept mask, plane in C, fitted?).

    RANSAC (Open3D ``segment_plane``, seeded through ``o3d.utility.random.seed``) runs on the
    points within ``prior.height_tol_m`` of the prior plane only; the fit is used when its normal
    is within ``angle_tol_deg`` of the prior's and its height within ``height_tol_m``.
    """
    n_prior = np.asarray(prior.normal_world, float)
    h = points_world @ n_prior - prior.height_m  # height above the prior plane [m]
    cand = np.flatnonzero(np.abs(h) <= prior.height_tol_m)
    plane_w = np.append(n_prior, -prior.height_m)  # n·p + d = 0 in world
    fitted = False
    if cand.size >= 50:
        lib = o3d()
        lib.utility.random.seed(seed)
        pcd = lib.geometry.PointCloud(lib.utility.Vector3dVector(points_world[cand]))
        model, inliers = pcd.segment_plane(prior.ransac_distance_m, 3, 200)
        n = np.asarray(model[:3], float)
        norm = float(np.linalg.norm(n))
        if norm > 0 and len(inliers) >= 50:
            n, d0 = n / norm, model[3] / norm
            if n @ n_prior < 0:
                n, d0 = -n, -d0
            centre = points_world[cand].mean(axis=0)
            angle = math.degrees(math.acos(min(1.0, float(n @ n_prior))))
            # height of the fitted plane where the prior plane is, at the candidates' centre
            off = abs(float(n @ (centre - (centre @ n_prior - prior.height_m) * n_prior) + d0))
            if angle <= prior.angle_tol_deg and off <= prior.height_tol_m:
                plane_w, fitted = np.append(n, d0), True
    height = points_world @ plane_w[:3] + plane_w[3]
    keep = height > prior.clearance_m
    # the plane in the camera frame: n_c = R^T n_w, d_c = d_w + n_w · t
    R, t = T_world_cam_est[:3, :3], T_world_cam_est[:3, 3]
    plane_c = np.append(R.T @ plane_w[:3], plane_w[3] + plane_w[:3] @ t)
    return keep, plane_c, fitted


def prepare_scene(depth_m: np.ndarray, k: CameraIntrinsics, roi: RegionOfInterest,
                  T_world_cam_est: np.ndarray, table: TablePrior | None,
                  min_points: int = MIN_POINTS, seed: int = 0) -> ScenePoints:
    """Crop to ``roi`` and remove the table. Raises :class:`EmptyRegionError` when the region
    holds no valid depth, :class:`TooFewPointsError` when fewer than ``min_points`` remain."""
    pts, pw = crop_to_region(depth_m, k, roi, T_world_cam_est)
    if len(pts) == 0:
        c = ", ".join(f"{x:.3f}" for x in roi.centre_world_m)
        raise EmptyRegionError(
            f"the region of interest (centre {c} m, half size "
            f"{', '.join(f'{x:.3f}' for x in roi.half_size_m)} m) contains no depth points; "
            "place it around the knee"
        )
    plane_c, fitted = None, False
    if table is not None:
        keep, plane_c, fitted = remove_table(pts, pw, table, T_world_cam_est, seed)
        kept = pts[keep]
    else:
        kept = pts
    if len(kept) < min_points:
        raise TooFewPointsError(
            f"only {len(kept)} points remain in the region of interest after removing the table "
            f"(need at least {min_points}); enlarge the region or check the bone is in view"
        )
    return ScenePoints(kept, len(pts), plane_c, fitted)
