"""Frame-to-frame tracking of the registered bone at the camera's rate (issue 3).

Each frame:

1. **predict** — constant velocity in the world frame: the bone's last motion between frames is
   applied once more, T_W_bone⁺ = (T_W_bone[k] T_W_bone[k−1]⁻¹) T_W_bone[k]. The world frame is
   the robot's estimate (forward kinematics × hand-eye), so a moving camera does not look like a
   moving bone.
2. **crop** — only the image rectangle that the predicted model box (grown by
   ``crop_margin_m``) projects to is back-projected, then the points inside that box and above
   the table plane are kept (DESIGN.md §8: never process the whole cloud every frame).
3. **refine** — one point-to-plane ICP (:class:`perception.icp.IcpTarget`, its nearest-sample
   grid built once per model) from the prediction, on the crop voxel-downsampled to
   ``voxel_m``, against the camera-facing part of the model downsampled to ``model_voxel_m``
   (exact mesh normals).
4. **check** — the same tests as registration (local fitness, inlier RMSE, free space against
   the depth image, enough correspondences, the predicted TRE; not the visible-surface support,
   which occlusion lowers by design) plus the jump between the prediction and the result. A
   failure makes the state ``lost``: no pose is reported until a pose passes the checks again.
   While lost, each frame first tries the same ICP and checks from the last tracked pose (held
   still: an obstacle passing in front hides the bone, it rarely moves it). A global
   registration (perception.registration.register) is tried every ``reacquire_every`` frames
   when that attempt contradicts the held pose (or there is none), but only every
   ``hidden_reacquire_every``-th lost frame when it merely lacks evidence (too few points, or
   too few to pin the pose down: the bone is hidden, and a global search on the same points,
   with stricter checks, would not do better).

Latency is measured per frame (``TrackResult.latency_s``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from perception.depth_image import as_depth_image
from perception.icp import ICP_VARIANTS, IcpTarget
from perception.model import BoneModel
from perception.registration import (
    RegistrationConfig,
    RejectedPoseError,
    Verification,
    as_cloud,
    facing_samples,
    model_down,
    read_only_pose,
    register,
    verify,
)
from perception.scene_prep import (
    CameraIntrinsics,
    RegionOfInterest,
    TablePrior,
    backproject_rect,
    image_rect,
)
from perception.transforms import R_to_rotvec, inv_T, pose_error, rotvec_to_R

__all__ = ["TrackResult", "Tracker", "TrackingConfig"]

TRACKING = "tracking"
LOST = "lost"


@dataclass(frozen=True)
class TrackingConfig:
    """Parameters of :class:`Tracker` [m, deg, counts]. Defaults chosen by measurement
    (benchmarks/registration.py, docs/registration.md).

    - ``max_distance_m`` 12 mm covers the prediction error of the issue's worst case (5 mm and
      2° between frames, reversing direction: 10 mm plus 2° at the bone's 60 mm radius) and
      stays below the ~20 mm single-ICP capture range the issue reports.
    - jumps above 25 mm / 10° between prediction and result are refused: beyond what ICP follows
      from one frame to the next (that capture range), so they mean ICP slid into a wrong
      minimum.
    - ``voxel_m`` / ``model_voxel_m`` 3 mm: ~1,000 femur points at 640×480, ICP in ~1.2 ms;
      a bigger view (the knee: ~1,700) is downsampled again with the voxel scaled by
      √(n / ``max_points``), because the knee at 3 mm took 8-12 ms per frame against the
      femur's 5 ms. That aims at ``max_points`` but does not cap it: where a 3 mm voxel holds
      few crop points the count falls less (the lab's femur at 640×480: 2,376 crop points,
      1,722 at 3 mm, ~1,434 after the second pass; measured 2026-12-21).
    - ``max_tre_sigma_m`` 0.9 mm (predicted TRE, :func:`perception.registration.tre_sigma`):
      measured on the femur, 0.39 / 0.51 / 0.94 mm with 0 / 30 / 60 % hidden at 640×480 and
      0.76 / 1.08 / 2.03 mm at 320×240. With 1.2 mm one frame in 150 at 60 % hidden was
      reported valid at 3.4 mm TRE (slow drift along the direction the visible part leaves
      free); at 0.9 mm 60 % hidden mostly reports loss, as the issue allows.
    - ``max_facing_deg`` 120°: ICP matches the scene only to model samples whose normal is
      within this angle of the direction to the camera at the predicted pose (a scene point
      whose nearest sample faces away has no correspondence), not to the back of the bone. A
      surface the camera sees faces it by less than 75° (steeper reads invalid, see
      sim.depth.XtionNoise), the prediction is off by at most the 10° jump limit, and the
      other 35° cover the rim; 180° matches them all.
    - ``velocity_gain`` 1: the constant-velocity prediction (0.5 and 0 gave the same TRE on the
      issue's 5 mm / 2° motions).
    - ``local_reacquire`` on: a local attempt costs one tracking step (~3-5 ms) against
      0.1-0.8 s for a global registration, and passes the same checks; in the lab experiment
      the LWR4+ hides the bone for a few frames and leaves it where it was.
    - ``hidden_reacquire_every`` 10 (3 Hz at 30 Hz, so a bone that did move while hidden is
      still found within 0.4 s of reappearing): in the lab experiment with a static camera at
      320×240 the LWR4+ hid the bone for 9 frames, and every one of the 9 global
      registrations (0.25-0.8 s each) was rejected, as the local attempts were.
    """

    icp: str = "plane"
    velocity_gain: float = 1.0
    max_iterations: int = 20
    max_distance_m: float = 0.012
    crop_margin_m: float = 0.015
    voxel_m: float = 0.003
    model_voxel_m: float = 0.003
    max_jump_m: float = 0.025
    max_jump_deg: float = 10.0
    min_correspondences: int = 60
    max_tre_sigma_m: float = 0.0009
    max_points: int = 1200
    max_facing_deg: float = 120.0
    reacquire_every: int = 1
    local_reacquire: bool = True
    hidden_reacquire_every: int = 10
    registration: RegistrationConfig = field(default_factory=RegistrationConfig)

    def __post_init__(self) -> None:
        for name in ("max_distance_m", "crop_margin_m", "voxel_m", "model_voxel_m",
                     "max_jump_m", "max_jump_deg", "max_tre_sigma_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"tracking {name} {v} must be a positive number")
        for name in ("max_iterations", "min_correspondences", "reacquire_every", "max_points",
                     "hidden_reacquire_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"tracking {name} must be >= 1, got {getattr(self, name)}")
        if self.icp not in ICP_VARIANTS:
            raise ValueError(f"unknown tracking ICP variant '{self.icp}'; allowed: "
                             f"{', '.join(ICP_VARIANTS)}")
        if not (math.isfinite(self.max_facing_deg) and 0.0 < self.max_facing_deg <= 180.0):
            raise ValueError(f"tracking max_facing_deg {self.max_facing_deg} must be in (0, 180]")


@dataclass(frozen=True, eq=False)
class TrackResult:
    """One frame's tracking outcome; ``T_cam_bone`` exists only while tracking."""

    state: str  # "tracking" or "lost"
    reason: str  # why the pose was lost or not re-acquired ("" while tracking)
    latency_s: float  # wall time of this update [s]
    reacquired: bool  # the pose was re-acquired this frame (from the last pose, or globally)
    verification: Verification | None
    n_points: int  # cropped scene points used
    _T_cam_bone: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if (self.state == TRACKING) != (self._T_cam_bone is not None):
            raise ValueError("a tracking result needs a pose and a lost one must have none")
        if self._T_cam_bone is not None:
            object.__setattr__(self, "_T_cam_bone", read_only_pose(self._T_cam_bone))

    @property
    def tracking(self) -> bool:
        return self.state == TRACKING

    @property
    def pose(self) -> np.ndarray | None:
        return self._T_cam_bone

    @property
    def T_cam_bone(self) -> np.ndarray:
        """The tracked pose (4×4, read-only); raises :class:`RejectedPoseError` when lost."""
        if self._T_cam_bone is None:
            raise RejectedPoseError(f"tracking is lost ({self.reason}); there is no pose")
        return self._T_cam_bone


class _Step(NamedTuple):
    """One ICP from a predicted pose and its checks (:meth:`Tracker._step`)."""

    T_cam_bone: np.ndarray | None  # None: refused
    reason: str  # why it was refused ("" when accepted)
    n_points: int  # cropped scene points
    verification: Verification | None
    undetermined: bool  # refused for lack of evidence only (too few points to pin it down)


class Tracker:
    """Tracks one bone model through depth frames (see module doc).

    ``roi`` and ``table`` are in the world frame; every ``update`` takes the robot's current
    camera estimate ``T_world_cam_est``. Start it with :meth:`start` from an accepted
    registration, or just call :meth:`update`: while not tracking it registers globally.
    """

    def __init__(self, model: BoneModel, roi: RegionOfInterest, table: TablePrior | None,
                 cfg: TrackingConfig | None = None) -> None:
        self.model = model
        self.roi = roi
        self.table = table
        self.cfg = cfg or TrackingConfig()
        self._T_wb: np.ndarray | None = None  # last tracked pose, world
        self._T_wb_prev: np.ndarray | None = None
        self._T_wb_held: np.ndarray | None = None  # last tracked pose while lost, world
        self._lost_frames = 0
        self._icp = _icp_target(model, self.cfg.model_voxel_m, self.cfg.max_distance_m)
        self._corners = model.box_corners_m(self.cfg.crop_margin_m)
        self._lo = model.vertices_m.min(axis=0) - self.cfg.crop_margin_m
        self._hi = model.vertices_m.max(axis=0) + self.cfg.crop_margin_m
        self._ver_cfg = _replace(self.cfg.registration, min_support=0.0,
                                 min_correspondences=self.cfg.min_correspondences,
                                 max_tre_sigma_m=self.cfg.max_tre_sigma_m)

    @property
    def state(self) -> str:
        return TRACKING if self._T_wb is not None else LOST

    def start(self, T_cam_bone: np.ndarray, T_world_cam_est: np.ndarray) -> None:
        """Begin tracking from a known pose (e.g. an accepted registration), at rest."""
        self._T_wb = np.asarray(T_world_cam_est, float) @ np.asarray(T_cam_bone, float)
        self._T_wb_prev = None
        self._T_wb_held = None
        self._lost_frames = 0

    def lose(self) -> None:
        if self._T_wb is not None:
            self._T_wb_held = self._T_wb
        self._T_wb_prev = None
        self._T_wb = None
        self._lost_frames = 0

    def predicted_world(self) -> np.ndarray | None:
        """The constant-velocity prediction of T_world_bone for the next frame."""
        if self._T_wb is None:
            return None
        if self._T_wb_prev is None or self.cfg.velocity_gain == 0.0:
            return self._T_wb
        D = self._T_wb @ inv_T(self._T_wb_prev)
        g = self.cfg.velocity_gain
        step = np.eye(4)
        step[:3, :3] = rotvec_to_R(g * R_to_rotvec(D[:3, :3]))
        # the motion D moves a point p to R p + t; scaling the twist moves the bone's centre
        c = self._T_wb[:3, :3] @ self.model.centre_m + self._T_wb[:3, 3]
        step[:3, 3] = c + g * (D[:3, :3] @ c + D[:3, 3] - c) - step[:3, :3] @ c
        return step @ self._T_wb

    def update(self, depth_m: np.ndarray, k: CameraIntrinsics,
               T_world_cam_est: np.ndarray) -> TrackResult:
        t0 = time.perf_counter()
        depth_m = as_depth_image(depth_m)  # while tracking only the bone's region is read
        T_wc = np.asarray(T_world_cam_est, float)
        if self._T_wb is None:
            return self._reacquire(depth_m, k, T_wc, t0)
        step = self._step(depth_m, k, T_wc, self.predicted_world())
        if step.T_cam_bone is None:
            return self._fail(step.reason, t0, step.n_points, step.verification)
        self._T_wb_prev, self._T_wb = self._T_wb, T_wc @ step.T_cam_bone
        return TrackResult(TRACKING, "", time.perf_counter() - t0, False, step.verification,
                           step.n_points, step.T_cam_bone)

    # ----------------------------------------------------------------------------------------

    def _step(self, depth_m, k, T_wc: np.ndarray, T_wb_pred: np.ndarray) -> _Step:
        """One ICP from the predicted world pose, and the checks."""
        T_cb_pred = inv_T(T_wc) @ T_wb_pred
        pts = self._crop(depth_m, k, T_cb_pred, T_wc)
        if len(pts) < self.cfg.min_correspondences:
            return _Step(None, f"only {len(pts)} points where the bone should be", len(pts),
                         None, True)
        crop = as_cloud(pts)
        cloud = crop.voxel_down_sample(self.cfg.voxel_m)
        if len(cloud.points) > self.cfg.max_points:  # a big bone: coarser, same time budget
            scale = math.sqrt(len(cloud.points) / self.cfg.max_points)
            cloud = crop.voxel_down_sample(self.cfg.voxel_m * scale)
        T_bc_pred = inv_T(T_cb_pred)
        T_bc = self._icp.align(np.asarray(cloud.points), T_bc_pred, self.cfg.icp,
                               self.cfg.max_iterations,
                               allowed=self._facing(T_bc_pred[:3, 3])).T_target_source
        T_cb = inv_T(T_bc)
        jump_m, jump_deg = pose_error(T_cb, T_cb_pred)
        ver = verify(T_cb, cloud, self.model, depth_m, k, None, self._ver_cfg)
        if jump_m > self.cfg.max_jump_m or jump_deg > self.cfg.max_jump_deg:
            return _Step(None, f"jumped {jump_m * 1e3:.1f} mm / {jump_deg:.1f} deg from the "
                         "prediction", len(pts), ver, False)
        if not ver.passed:
            return _Step(None, ver.reason, len(pts), ver, ver.undetermined)
        return _Step(T_cb, "", len(pts), ver, False)

    def _facing(self, camera_bone_m: np.ndarray) -> np.ndarray | None:
        """The model samples ICP may match (None: all): those whose normal is within
        ``max_facing_deg`` of the direction to the camera (``camera_bone_m``, its centre in the
        bone frame [m])."""
        if self.cfg.max_facing_deg >= 180.0:
            return None
        return facing_samples(self.model, self.cfg.model_voxel_m, camera_bone_m,
                              self.cfg.max_facing_deg)

    def _crop(self, depth_m, k, T_cb_pred: np.ndarray, T_wc: np.ndarray) -> np.ndarray:
        corners = self._corners @ T_cb_pred[:3, :3].T + T_cb_pred[:3, 3]
        pts = backproject_rect(depth_m, k, image_rect(corners, k))
        T_bc = inv_T(T_cb_pred)
        pb = T_bc[:3, :3] @ pts.T + T_bc[:3, 3:]  # (3, N): a row per axis, tested per row
        keep = (pb[0] >= self._lo[0]) & (pb[0] <= self._hi[0])
        for i in (1, 2):
            keep &= (pb[i] >= self._lo[i]) & (pb[i] <= self._hi[i])
        if self.table is not None:  # height above the table: n·(R p + t) = (Rᵀn)·p + n·t
            n = np.asarray(self.table.normal_world)
            keep &= pts @ (T_wc[:3, :3].T @ n) + (n @ T_wc[:3, 3] - self.table.height_m) \
                > self.table.clearance_m
        return pts.compress(keep, axis=0)

    def _fail(self, reason: str, t0: float, n: int, ver: Verification | None = None):
        self.lose()
        return TrackResult(LOST, reason, time.perf_counter() - t0, False, ver, n)

    def _reacquire(self, depth_m, k, T_wc: np.ndarray, t0: float) -> TrackResult:
        self._lost_frames += 1
        due = (self._lost_frames - 1) % self.cfg.reacquire_every == 0
        why, ver, n = "waiting to re-register", None, 0
        if self._T_wb_held is not None and self.cfg.local_reacquire:
            step = self._step(depth_m, k, T_wc, self._T_wb_held)
            ver, n = step.verification, step.n_points
            if step.T_cam_bone is not None:
                self.start(step.T_cam_bone, T_wc)
                return TrackResult(TRACKING, "", time.perf_counter() - t0, True, ver, n,
                                   step.T_cam_bone)
            if step.undetermined:
                due = self._lost_frames % self.cfg.hidden_reacquire_every == 0
                why = f"hidden: {step.reason}"
            else:
                why = f"not at the last pose: {step.reason}"
        if not due:
            return TrackResult(LOST, why, time.perf_counter() - t0, False, ver, n)
        res = register(depth_m, k, self.model, self.roi, T_wc, self.table,
                       self.cfg.registration)
        if not res.accepted:
            return TrackResult(LOST, f"re-registration rejected: {res.reason}",
                               time.perf_counter() - t0, False, res.verification,
                               res.n_scene_points)
        self.start(res.T_cam_bone, T_wc)
        return TrackResult(TRACKING, "", time.perf_counter() - t0, True, res.verification,
                           res.n_scene_points, res.T_cam_bone)


def _replace(cfg: RegistrationConfig, **changes) -> RegistrationConfig:
    from dataclasses import replace

    return replace(cfg, **changes)


def _icp_target(model: BoneModel, voxel_m: float, max_distance_m: float) -> IcpTarget:
    """The ICP target of a model's ``voxel_m`` samples, kept in the model's cache: its grid
    takes 0.6-0.8 s to build (the knee phantom, 1.5 mm cells; measured), once per process."""
    key = ("icp", round(voxel_m, 6), round(max_distance_m, 6))
    if key not in model.cache:
        down = model_down(model, voxel_m)
        model.cache[key] = IcpTarget(np.asarray(down.points), np.asarray(down.normals),
                                     max_distance_m)
    return model.cache[key]
