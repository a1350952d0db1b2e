"""Cone watch: obstacles inside the line-of-sight cone, seen in the depth image alone.

The cone (DESIGN.md §3) has its apex at the registered target, its axis ``a`` = camera − target
and half-angle ``apex_deg / 2``.  A depth point ``x`` is an obstacle point when ``b = x − target``
makes an angle below the half-angle with ``a``, ``|b| < |a|`` (it is nearer to the target than the
camera), it is farther than ``bone_margin_m`` from the registered bone model and more than
``table_margin_m`` above the table plane.

Cost (DESIGN.md §8, "Cloud size"): the whole cloud is never touched.  Because ``a`` passes through
the camera's optical centre, the cone seen from the camera is a disc of directions about the ray
to the target.  Its part that the sensor can range (planar depth ``z >= near_limit_m``, the Xtion's
0.8 m near limit, DESIGN.md §5) subtends at most
``phi_max = atan((|a| − near_limit) tan(half) / near_limit)`` (5.7 deg for |a| = 1.1 m and a
30 deg apex: a ~60 px radius at 640x480); only the pixels of that disc are back-projected.

Per frame (:meth:`ConeWatch.update`):

1. obstacle points of the disc (the test above), in the camera frame C, then in world W through
   ``T_world_cam`` (the robot's forward kinematics times the hand-eye estimate);
2. the *nearest point to the line of sight*: the mean of the ``nearest_k`` obstacle points
   closest to the line through camera and target (a mean, so that one noisy pixel cannot be the
   answer), and its distance to that line;
3. hysteresis: the obstacle is *present* after ``enter_frames`` consecutive frames with at least
   ``min_points`` obstacle points, and *absent* again after ``leave_frames`` frames without;
4. an alpha-beta filter (world frame) of the tracked point's position and velocity, the vector
   ``b`` = filtered position − target, and the obstacle's angular velocity about the target
   ``omega_b k_b`` (:func:`controllers.escape.obstacle_angular_velocity` of ``b`` and ``b`` one
   frame earlier along the filtered velocity);
5. near-limit evidence (DESIGN.md §4, last paragraph): an obstacle nearer than the sensor's near
   limit reads as invalid depth (0).  The invalid pixels of the disc are eroded with a
   ``(2 hole_erode_px + 1)``-pixel box, which removes the thin rims of invalid pixels that
   grazing incidence leaves around every silhouette; the evidence flag rises when the eroded
   fraction exceeds its recent baseline by ``hole_growth_fraction`` and falls when the excess
   drops below half of that.  It is reported, never turned into a point.

The tracked point (``track``): ``"nearest"`` (default) tracks the nearest point of step 2, as the
paper's method is stated; ``"centroid"`` tracks the mean of all obstacle points instead (more
stable when the obstacle covers the line of sight, where the nearest point sits on the line).
"""

from __future__ import annotations

import functools
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from controllers.escape import obstacle_angular_velocity
from perception.depth_image import as_depth_image

TRACK_MODES = ("centroid", "nearest")


@dataclass(frozen=True)
class ConeWatchConfig:
    """Parameters of the cone watch; lengths [m], angles [deg], counts of frames or pixels."""

    apex_deg: float = 30.0
    """Full apex angle of the cone [deg] (paper: 30 deg, half-angle 15 deg)."""
    near_limit_m: float = 0.8
    """Nearest planar depth the sensor ranges [m] (Xtion PRO LIVE: 0.8 m, DESIGN.md §5)."""
    roi_pad: float = 0.1
    """Relative widening of the disc of directions examined (chosen: covers an aim error of
    ~0.5 deg, the robot-mode target, at 1.1 m with room to spare)."""
    bone_margin_m: float = 0.015
    """Points nearer than this to the registered bone model are bone [m].  Chosen: 7 sigma of the
    Xtion's axial noise at the bone (sigma(1.05 m) = 0.0012 + 0.0019 * 0.65^2 = 2.0 mm,
    DESIGN.md §5) plus the phantom's largest mesh edge (2.3 mm, measured)."""
    table_margin_m: float = 0.01
    """Points less than this above the table plane are table [m] (chosen: 5 sigma at 1.1 m)."""
    min_points: int = 8
    """Obstacle points a frame needs to count as a detection (chosen: a 2 cm sphere at 0.85 m
    gave 508-584 points at 640x480 (measured), a 1 cm one ~145, ~36 at 320x240; Xtion speckle
    over the empty cone gave 0 points per frame, and at most 4 with a 4 mm bone margin)."""
    enter_frames: int = 2
    """Consecutive detections before the obstacle is present (chosen: 67 ms at 30 Hz)."""
    leave_frames: int = 3
    """Consecutive frames without detection before it is absent again (chosen: 100 ms at 30 Hz)."""
    nearest_k: int = 5
    """Points averaged into the nearest point (chosen: robust to a single noisy pixel)."""
    track: str = "nearest"
    """Point filtered and turned into ``b``: one of TRACK_MODES (see the module doc)."""
    filter_alpha: float = 0.5
    """Alpha-beta filter position gain [-] (chosen: halves the ~2 mm per-frame noise)."""
    filter_beta: float | None = None
    """Velocity gain [-]; ``None``: Benedict-Bordner's ``alpha^2 / (2 - alpha)`` (1/6 here)."""
    hole_erode_px: int = 2
    """Erosion radius for the near-limit hole test [px] (chosen: grazing rims are 1-3 px wide)."""
    hole_growth_fraction: float = 0.02
    """Growth of the eroded hole fraction of the disc that counts as evidence [-] (chosen)."""
    hole_baseline_frames: int = 30
    """Frames (1 s at 30 Hz) over which the hole baseline is the minimum (chosen)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.apex_deg) and 0.0 < self.apex_deg < 180.0):
            raise ValueError(f"cone apex angle must be in (0, 180) deg, got {self.apex_deg}")
        for name in ("near_limit_m", "bone_margin_m", "table_margin_m", "roi_pad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        if not self.near_limit_m > 0.0:
            raise ValueError(f"near_limit_m must be > 0, got {self.near_limit_m}")
        for name in ("min_points", "enter_frames", "leave_frames", "nearest_k",
                     "hole_baseline_frames"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        if not (isinstance(self.hole_erode_px, int) and self.hole_erode_px >= 0):
            raise ValueError(f"hole_erode_px must be an integer >= 0, got {self.hole_erode_px!r}")
        if self.track not in TRACK_MODES:
            raise ValueError(f"unknown track mode '{self.track}'; allowed: "
                             f"{', '.join(TRACK_MODES)}")
        if not 0.0 < self.filter_alpha <= 1.0:
            raise ValueError(f"filter_alpha must be in (0, 1], got {self.filter_alpha}")
        if self.filter_beta is not None and not 0.0 < self.filter_beta <= 2.0:
            raise ValueError(f"filter_beta must be in (0, 2] or None, got {self.filter_beta}")
        if not 0.0 < self.hole_growth_fraction < 1.0:
            raise ValueError(
                f"hole_growth_fraction must be in (0, 1), got {self.hole_growth_fraction}"
            )

    @property
    def half_angle_rad(self) -> float:
        return math.radians(0.5 * self.apex_deg)

    @property
    def beta(self) -> float:
        a = self.filter_alpha
        return a * a / (2.0 - a) if self.filter_beta is None else self.filter_beta


@dataclass(frozen=True)
class ConeObservation:
    """What the cone watch reports for one depth frame; vectors in world W [m, m/s]."""

    time_s: float
    present: bool
    """Hysteresis state: an obstacle is in the cone (the planner reacts only while True)."""
    detected: bool
    """This frame alone had at least ``min_points`` obstacle points."""
    n_points: int
    """Obstacle points in the cone this frame (bone and table excluded)."""
    target_m: np.ndarray
    """The registered target the cone was built on."""
    a_m: np.ndarray
    """Target -> camera (the cone axis)."""
    nearest_point_m: np.ndarray | None
    """This frame's nearest obstacle point to the line of sight (None without obstacle points)."""
    nearest_distance_m: float | None
    """Its distance to the line of sight [m]."""
    position_m: np.ndarray | None
    """Filtered position of the tracked point (None while no track)."""
    velocity_mps: np.ndarray | None
    """Filtered velocity of the tracked point [m/s]."""
    b_m: np.ndarray | None
    """Filtered position − target (None while no track)."""
    omega_b_rad_s: float
    """Angular speed of ``b`` about the target [rad/s] (0 without a track)."""
    k_b: np.ndarray
    """Unit axis of that rotation (zeros without a track or motion)."""
    hole_fraction: float
    """Eroded invalid-pixel fraction of the cone's image disc [-]."""
    near_limit_evidence: bool
    """The hole over the disc grew: evidence of an obstacle nearer than the near limit."""
    roi_px: tuple[int, int, int, int]
    """Examined image block (row0, row1, col0, col1), half-open."""
    obstacle_points_m: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 3)))
    """(N, 3) this frame's obstacle points."""

    def predict_b(self, time_s: float) -> np.ndarray | None:
        """``b`` extrapolated with the filtered velocity to ``time_s`` [s] (None: no track)."""
        if self.b_m is None or self.velocity_mps is None:
            return None
        return self.b_m + self.velocity_mps * (float(time_s) - self.time_s)


# ------------------------------------------------------------------------------ pure geometry
def visible_cone_half_angle_rad(
    distance_m: float, half_angle_rad: float, near_limit_m: float
) -> float:
    """Half-angle [rad], seen from the camera, of the cone's part at planar depth >= near limit.

    The camera sits on the axis at ``distance_m`` from the apex; a cone point at axial distance
    ``s`` from the apex has radius ``s tan(half)`` and depth ``distance_m - s`` (aim aligned), so
    the disc is widest at ``s = distance_m - near_limit_m``.  0 if the camera is nearer to the
    target than the near limit (nothing in the cone can be ranged).
    """
    s_max = distance_m - near_limit_m
    if s_max <= 0.0:
        return 0.0
    return math.atan(s_max * math.tan(half_angle_rad) / near_limit_m)


@functools.lru_cache(maxsize=4)
def _ring(samples: int) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin of ``samples`` angles evenly around a circle."""
    ang = np.linspace(0.0, 2.0 * math.pi, samples, endpoint=False)
    return np.cos(ang), np.sin(ang)


def direction_disc_roi(
    direction_cam: np.ndarray, half_angle_rad: float, intrinsics, samples: int = 16
) -> tuple[int, int, int, int]:
    """Image block (row0, row1, col0, col1) holding every pixel whose ray is within
    ``half_angle_rad`` of ``direction_cam`` (camera frame C, optical axis -z).

    The whole image if the disc reaches 80 deg or behind the camera; empty if it misses it.
    Scalars and one 16-sample ring: it runs every frame (~4x cheaper than (N, 3) arrays).
    """
    w, h = int(intrinsics.width), int(intrinsics.height)
    dx, dy, dz = (float(x) for x in direction_cam)
    n = math.sqrt(dx * dx + dy * dy + dz * dz)
    dx, dy, dz = dx / n, dy / n, dz / n
    if half_angle_rad >= math.radians(80.0) or math.acos(max(-1.0, min(1.0, -dz))) + \
            half_angle_rad >= math.radians(80.0):
        return 0, h, 0, w
    # two unit vectors perpendicular to d: p1 = d × e (e the axis least along d), p2 = d × p1
    ax, ay, az = abs(dx), abs(dy), abs(dz)
    if ax <= ay and ax <= az:
        p1 = (0.0, dz, -dy)
    elif ay <= az:
        p1 = (-dz, 0.0, dx)
    else:
        p1 = (dy, -dx, 0.0)
    m = math.sqrt(p1[0] ** 2 + p1[1] ** 2 + p1[2] ** 2)
    p1x, p1y, p1z = p1[0] / m, p1[1] / m, p1[2] / m
    p2x, p2y, p2z = dy * p1z - dz * p1y, dz * p1x - dx * p1z, dx * p1y - dy * p1x
    cos_a, sin_a = _ring(samples)
    # directions on the cone of half-angle `half_angle_rad` about d, widened by 1/cos(pi/samples)
    # so that the polygon of samples encloses the circle; and d itself
    c, ws = math.cos(half_angle_rad), math.sin(half_angle_rad) / math.cos(math.pi / samples)
    x = c * dx + ws * (cos_a * p1x + sin_a * p2x)
    y = c * dy + ws * (cos_a * p1y + sin_a * p2y)
    z = -(c * dz + ws * (cos_a * p1z + sin_a * p2z))
    u = intrinsics.cx + intrinsics.fx * x / z
    v = intrinsics.cy - intrinsics.fy * y / z
    ud = intrinsics.cx + intrinsics.fx * dx / -dz
    vd = intrinsics.cy - intrinsics.fy * dy / -dz
    c0 = max(0, int(math.floor(min(float(u.min()), ud))) - 1)
    c1 = min(w, int(math.ceil(max(float(u.max()), ud))) + 1)
    r0 = max(0, int(math.floor(min(float(v.min()), vd))) - 1)
    r1 = min(h, int(math.ceil(max(float(v.max()), vd))) + 1)
    if c0 >= c1 or r0 >= r1:
        return 0, 0, 0, 0
    return r0, r1, c0, c1


def cone_mask(
    points_m: np.ndarray, target_m: np.ndarray, a_m: np.ndarray, half_angle_rad: float
) -> np.ndarray:
    """Boolean mask of the points inside the cone (apex ``target_m``, axis ``a_m`` = target ->
    camera): angle(a, b) < half-angle and |b| < |a| with ``b`` = point − target (same frame)."""
    pts = np.asarray(points_m)
    b = pts - np.asarray(target_m, dtype=pts.dtype)[None, :]
    a = np.asarray(a_m, dtype=float)
    dist_a = float(np.linalg.norm(a))
    a_hat = (a / dist_a).astype(b.dtype)
    along = b @ a_hat
    norm_b2 = np.einsum("ij,ij->i", b, b)
    cos_h = math.cos(half_angle_rad)
    # angle < half  <=>  along > |b| cos(half)  (and along > 0 for half < 90 deg)
    inside = (along > 0.0) & (along * along > norm_b2 * cos_h * cos_h) if cos_h > 0.0 else (
        along > np.sqrt(norm_b2) * cos_h
    )
    return inside & (norm_b2 < dist_a * dist_a) & (norm_b2 > 0.0)


def ray_axis_sin(rays: np.ndarray, axis_hat: np.ndarray, inv_ray_norm: np.ndarray) -> np.ndarray:
    """sin ψ of each ray (..., 3) against the unit ``axis_hat``, as |r × â| / |r|
    (``inv_ray_norm`` = 1/|r|). From the cross product, not √(1 − cos²ψ): near the axis that
    cancels in float32 to ~3e-4 where the true value is ~0."""
    ax, ay, az = (np.float32(c) for c in axis_hat)
    rx, ry, rz = rays[..., 0], rays[..., 1], rays[..., 2]
    cx = ry * az - rz * ay
    cy = rz * ax - rx * az
    cz = rx * ay - ry * ax
    cx *= cx
    cx += cy * cy
    cx += cz * cz
    return np.sqrt(cx, out=cx) * inv_ray_norm


def cone_exit_depth_m(cos_psi: np.ndarray, sin_psi: np.ndarray, inv_ray_norm: np.ndarray,
                      dist_m: float, half_angle_rad: float) -> np.ndarray:
    """Planar depth [m] at which each pixel's ray leaves the cone seen from its base: the
    camera on the axis, ``dist_m`` from the apex, half-angle ``half_angle_rad``.

    A ray at ψ from the axis (``cos_psi``, ``sin_psi``, see :func:`ray_axis_sin`) leaves
    through the side at the range |t| sin h / sin(ψ + h) (law of sines in camera, apex, exit
    point); planar depth is range over the ray's length |r| (``inv_ray_norm`` = 1/|r|). Points
    of the ray nearer than that are inside the cone's angle, farther ones are not (float32,
    like the inputs)."""
    f32 = np.float32
    sin_sum = sin_psi * f32(math.cos(half_angle_rad)) + cos_psi * f32(math.sin(half_angle_rad))
    with np.errstate(divide="ignore"):
        return f32(dist_m * math.sin(half_angle_rad)) * inv_ray_norm / sin_sum


def line_of_sight_distance_m(
    points_m: np.ndarray, target_m: np.ndarray, a_m: np.ndarray
) -> np.ndarray:
    """Distance [m] of each point to the (infinite) line through the target along ``a_m``."""
    a = np.asarray(a_m, dtype=float)
    a_hat = a / np.linalg.norm(a)
    b = np.asarray(points_m) - np.asarray(target_m)[None, :]
    along = b @ a_hat
    return np.sqrt(np.maximum(np.einsum("ij,ij->i", b, b) - along * along, 0.0))


def _erode(mask: np.ndarray, radius_px: int) -> np.ndarray:
    """Binary erosion with a (2r+1)^2 box (outside the block counts as False): the box is the
    AND of a row erosion and a column erosion, 2 (2r) boolean ANDs over the block (the
    integral-image version it replaced took 210 against 56 us for a 134 x 134 block, the size of
    a 640x480 cone block)."""
    if radius_px == 0 or mask.size == 0:
        return mask
    k = 2 * radius_px + 1
    h, w = mask.shape
    if h < k or w < k:
        return np.zeros_like(mask)
    rows = mask[:, : w - k + 1].copy()  # rows[:, j]: mask[:, j .. j + k - 1] all True
    for j in range(1, k):
        rows &= mask[:, j: w - k + 1 + j]
    box = rows[: h - k + 1].copy()
    for i in range(1, k):
        box &= rows[i: h - k + 1 + i]
    out = np.zeros_like(mask)
    out[radius_px: h - radius_px, radius_px: w - radius_px] = box
    return out


# ------------------------------------------------------------------------------ the watcher
class AlphaBetaFilter:
    """Constant-velocity alpha-beta filter of a 3-D point (Kalata 1984), world frame.

    The first measurement sets the position (velocity 0), the second sets the velocity from the
    difference (two-point start); later ones are blended with gains alpha and beta.
    """

    def __init__(self, alpha: float, beta: float) -> None:
        self.alpha = alpha
        self.beta = beta
        self.reset()

    def reset(self) -> None:
        self.position: np.ndarray | None = None
        self.velocity: np.ndarray | None = None
        self.time_s: float | None = None
        self._n = 0

    @property
    def started(self) -> bool:
        return self.position is not None

    def predict(self, time_s: float) -> np.ndarray:
        assert self.position is not None and self.velocity is not None and self.time_s is not None
        return self.position + self.velocity * (time_s - self.time_s)

    def coast(self, time_s: float) -> None:
        """Advance the estimate to ``time_s`` without a measurement."""
        if self.started:
            self.position = self.predict(time_s)
            self.time_s = time_s

    def update(self, time_s: float, z: np.ndarray) -> None:
        z = np.asarray(z, dtype=float)
        if not self.started:
            self.position, self.velocity, self.time_s, self._n = z.copy(), np.zeros(3), time_s, 1
            return
        dt = time_s - self.time_s
        if not dt > 0.0:
            raise ValueError(f"filter measurements must be in time order, got dt = {dt} s")
        if self._n == 1:
            self.velocity = (z - self.position) / dt
            self.position = z.copy()
        else:
            pred = self.predict(time_s)
            r = z - pred
            self.position = pred + self.alpha * r
            self.velocity = self.velocity + (self.beta / dt) * r
        self.time_s = time_s
        self._n += 1


class ConeWatch:
    """Stateful cone watch over a stream of depth frames (see the module doc).

    ``bone_points_m`` (N, 3): the bone model's points in its own frame [m] (a KD-tree of them is
    built once).  ``table_plane_world``: ``(n, d)`` with unit normal ``n`` pointing up out of the
    table and ``n . x + d = 0`` on its top, world frame; None: no table exclusion.
    """

    def __init__(
        self,
        config: ConeWatchConfig | None = None,
        *,
        bone_points_m: np.ndarray | None = None,
        table_plane_world: tuple[np.ndarray, float] | None = None,
    ) -> None:
        self.config = config or ConeWatchConfig()
        self._tree = None
        if bone_points_m is not None:
            pts = np.asarray(bone_points_m, dtype=float)
            if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
                raise ValueError(f"bone_points_m must have shape (N, 3), N >= 1, got {pts.shape}")
            self._tree = cKDTree(pts)
        self._ray_key: tuple | None = None
        self._inv_norms = np.zeros((0, 0), dtype=np.float32)
        self._plane = None
        if table_plane_world is not None:
            n, d = table_plane_world
            n = np.asarray(n, dtype=float)
            if n.shape != (3,) or not math.isclose(float(np.linalg.norm(n)), 1.0, rel_tol=1e-6):
                raise ValueError(f"table plane normal must be a unit 3-vector, got {n.tolist()}")
            self._plane = (n, float(d))
        self.reset()

    def reset(self) -> None:
        """Forget the track, the hysteresis state and the hole baseline."""
        self._filter = AlphaBetaFilter(self.config.filter_alpha, self.config.beta)
        self._present = False
        self._hits = 0
        self._misses = 0
        self._holes: deque[float] = deque(maxlen=self.config.hole_baseline_frames)
        self._evidence = False
        self._last_time: float | None = None

    @property
    def present(self) -> bool:
        return self._present

    def _inverse_ray_norms(self, rays: np.ndarray) -> np.ndarray:
        """1 / |ray| per pixel, cached for the camera's (shared, read-only) ray image."""
        key = (id(rays), rays.shape)
        if self._ray_key != key:
            self._inv_norms = (1.0 / np.linalg.norm(rays, axis=2)).astype(np.float32)
            self._ray_key = key
        return self._inv_norms

    # ------------------------------------------------------------------------------ per frame
    def update(
        self,
        time_s: float,
        depth_m: np.ndarray,
        rays: np.ndarray,
        intrinsics,
        target_cam_m: np.ndarray,
        *,
        T_world_cam: np.ndarray | None = None,
        T_cam_bone: np.ndarray | None = None,
    ) -> ConeObservation:
        """Process one depth frame.

        ``depth_m`` (H, W) planar depth [m], 0 invalid (only the cone's block is read, see
        :mod:`perception.depth_image`); ``rays`` (H, W, 3) per-pixel rays with
        z = -1 (so the organised cloud is ``rays * depth``); ``intrinsics`` has fx, fy, cx, cy,
        width, height [px]; ``target_cam_m`` the registered target in camera frame C [m];
        ``T_world_cam`` the camera pose (robot FK x hand-eye; identity if None);
        ``T_cam_bone`` the registered bone pose (no bone exclusion if None).
        """
        cfg = self.config
        time_s = float(time_s)
        if self._last_time is not None and not time_s > self._last_time:
            raise ValueError(
                f"frames must arrive in time order: {time_s} s after {self._last_time} s"
            )
        depth = as_depth_image(depth_m)
        shape = tuple(depth.shape)
        if len(shape) != 2 or rays.shape != shape + (3,):
            raise ValueError(
                f"depth_m (H, W) and rays (H, W, 3) must match, got {shape} and {rays.shape}"
            )
        t_c = np.asarray(target_cam_m, dtype=float)
        if t_c.shape != (3,) or not np.all(np.isfinite(t_c)):
            raise ValueError(f"target_cam_m must be 3 finite values, got {t_c.tolist()}")
        T_wc = np.eye(4) if T_world_cam is None else np.asarray(T_world_cam, dtype=float)
        R_wc, p_wc = T_wc[:3, :3], T_wc[:3, 3]
        dist = float(np.linalg.norm(t_c))
        if dist == 0.0:
            raise ValueError("target_cam_m must not be the camera's own position")
        a_c = -t_c
        half = cfg.half_angle_rad

        # 1. the cone's image disc
        phi = visible_cone_half_angle_rad(dist, half, cfg.near_limit_m) * (1.0 + cfg.roi_pad)
        r0, r1, c0, c1 = (0, 0, 0, 0) if phi == 0.0 else direction_disc_roi(t_c, phi, intrinsics)
        d_blk = depth[r0:r1, c0:c1]
        ray_blk = rays[r0:r1, c0:c1]
        if d_blk.size:
            t_hat = (t_c / dist).astype(np.float32)
            inv_norm = self._inverse_ray_norms(rays)[r0:r1, c0:c1]
            cos_psi = (ray_blk @ t_hat) * inv_norm  # ψ: the pixel's ray against the axis
            disc = cos_psi >= np.float32(math.cos(phi))
            valid = disc & (d_blk > 0.0)
            # Pixels deeper than where their ray leaves the cone (most: the bone and the table
            # behind the apex) cannot be inside; the margin leaves borderline ones to the exact
            # test below, so it keeps the same points.
            sin_psi = ray_axis_sin(ray_blk, t_hat, inv_norm)
            valid &= d_blk < cone_exit_depth_m(cos_psi, sin_psi, inv_norm, dist, half) * (
                np.float32(1.0 + 1e-3))
        else:
            disc = valid = np.zeros(d_blk.shape, dtype=bool)
        pts_c = ray_blk[valid] * d_blk[valid][:, None]

        # 2. obstacle points: inside the cone, not bone, not table
        pts_c = pts_c[cone_mask(pts_c, t_c.astype(np.float32), a_c, half)].astype(np.float64)
        if len(pts_c) and self._plane is not None:
            n_w, d_w = self._plane
            n_c = R_wc.T @ n_w
            d_c = d_w + float(n_w @ p_wc)
            pts_c = pts_c[pts_c @ n_c + d_c > cfg.table_margin_m]
        if len(pts_c) and self._tree is not None and T_cam_bone is not None:
            T_cb = np.asarray(T_cam_bone, dtype=float)
            in_bone = (pts_c - T_cb[:3, 3]) @ T_cb[:3, :3]
            d_bone, _ = self._tree.query(in_bone, k=1, distance_upper_bound=cfg.bone_margin_m)
            pts_c = pts_c[~np.isfinite(d_bone)]
        n_pts = len(pts_c)
        detected = n_pts >= cfg.min_points

        target_w = R_wc @ t_c + p_wc
        a_w = p_wc - target_w
        pts_w = pts_c @ R_wc.T + p_wc
        nearest_w = None
        nearest_d = None
        tracked = None
        if n_pts:
            d_los = line_of_sight_distance_m(pts_w, target_w, a_w)
            k = min(cfg.nearest_k, n_pts)
            idx = np.argpartition(d_los, k - 1)[:k] if k < n_pts else np.arange(n_pts)
            nearest_w = pts_w[idx].mean(axis=0)
            nearest_d = float(line_of_sight_distance_m(nearest_w[None, :], target_w, a_w)[0])
            tracked = nearest_w if cfg.track == "nearest" else pts_w.mean(axis=0)

        # 3. hysteresis
        if detected:
            self._hits += 1
            self._misses = 0
        else:
            self._misses += 1
            self._hits = 0
        was_present = self._present
        if not self._present and self._hits >= cfg.enter_frames:
            self._present = True
        elif self._present and self._misses >= cfg.leave_frames:
            self._present = False

        # 4. filter: runs on detections; coasts through misses while present
        if detected and tracked is not None:
            if not was_present and self._hits == 1:
                self._filter.reset()
            self._filter.update(time_s, tracked)
        elif self._present:
            self._filter.coast(time_s)
        if not self._present and not detected:
            self._filter.reset()
        position = velocity = b = None
        omega_b, k_b = 0.0, np.zeros(3)
        if self._filter.started:
            position = self._filter.position.copy()
            velocity = self._filter.velocity.copy()
            b = position - target_w
            dt_ref = time_s - self._last_time if self._last_time is not None else 1.0 / 30.0
            b_prev = b - velocity * dt_ref
            if np.any(b) and float(b_prev @ b) > 0.0:
                omega_b, k_b = obstacle_angular_velocity(b_prev, b, dt_ref)

        # 5. near-limit holes
        hole_fraction = 0.0
        n_disc = int(np.count_nonzero(disc))
        if n_disc:
            holes = _erode(disc & (d_blk <= 0.0), cfg.hole_erode_px) & disc
            hole_fraction = float(np.count_nonzero(holes)) / n_disc
        baseline = min(self._holes) if self._holes else hole_fraction
        excess = hole_fraction - baseline
        if not self._evidence and excess >= cfg.hole_growth_fraction:
            self._evidence = True
        elif self._evidence and excess < 0.5 * cfg.hole_growth_fraction:
            self._evidence = False
        if not self._evidence:
            self._holes.append(hole_fraction)

        self._last_time = time_s
        return ConeObservation(
            time_s=time_s,
            present=self._present,
            detected=detected,
            n_points=n_pts,
            target_m=target_w,
            a_m=a_w,
            nearest_point_m=nearest_w,
            nearest_distance_m=nearest_d,
            position_m=position,
            velocity_mps=velocity,
            b_m=b,
            omega_b_rad_s=float(omega_b),
            k_b=k_b,
            hole_fraction=hole_fraction,
            near_limit_evidence=self._evidence,
            roi_px=(r0, r1, c0, c1),
            obstacle_points_m=pts_w,
        )


__all__ = [
    "TRACK_MODES",
    "AlphaBetaFilter",
    "ConeObservation",
    "ConeWatch",
    "ConeWatchConfig",
    "cone_exit_depth_m",
    "cone_mask",
    "direction_disc_roi",
    "line_of_sight_distance_m",
    "ray_axis_sin",
    "visible_cone_half_angle_rad",
]
