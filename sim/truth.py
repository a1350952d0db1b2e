"""Ground truth of the simulated world. Scenarios use it for metrics and for drawing; perception
and controllers never do."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import mujoco
import numpy as np

from sim.scene import BONE_BODY, CAMERA_NAME, LWR4_PREFIX


def _T(pos: np.ndarray, xmat: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(xmat).reshape(3, 3)
    T[:3, 3] = pos
    return T


@dataclass(frozen=True)
class GeomState:
    geom_id: int
    name: str
    type: int  # mujoco.mjtGeom
    size: np.ndarray
    T_world_geom: np.ndarray


# Geom types with an axis (half-length in size[1]): drawn along it, tested along it.
_AXIAL_TYPES = (int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_CYLINDER))
# The 8 corners of a box as signs of its half-sizes.
_BOX_SIGNS = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])


def _xyz(v) -> list[float]:
    return v.tolist() if isinstance(v, np.ndarray) else [float(c) for c in v]


def segment_distance_m(p0, p1, q0, q1) -> float:
    """Shortest distance between the segments p0-p1 and q0-q1 [m] (either may be a point).

    Minimises |p0 + s (p1 - p0) - q0 - t (q1 - q0)| over s, t in [0, 1]: the unconstrained
    optimum if it lies in the square, and the best point of each of the square's edges (exact
    for segments). Plain floats, written out per axis (one pair at a time is cheap this way);
    :func:`segment_distances_m` does the same arithmetic on rows of pairs.
    """
    p0x, p0y, p0z = _xyz(p0)
    p1x, p1y, p1z = _xyz(p1)
    q0x, q0y, q0z = _xyz(q0)
    q1x, q1y, q1z = _xyz(q1)
    d1x, d1y, d1z = p1x - p0x, p1y - p0y, p1z - p0z
    d2x, d2y, d2z = q1x - q0x, q1y - q0y, q1z - q0z
    rx, ry, rz = p0x - q0x, p0y - q0y, p0z - q0z
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    b = d1x * d2x + d1y * d2y + d1z * d2z
    c = d1x * rx + d1y * ry + d1z * rz
    f = d2x * rx + d2y * ry + d2z * rz

    def dist2(s: float, t: float) -> float:
        x, y, z = rx + s * d1x - t * d2x, ry + s * d1y - t * d2y, rz + s * d1z - t * d2z
        return x * x + y * y + z * z

    def on_p(t: float) -> float:  # best s for a fixed t
        return 0.0 if a <= 1e-18 else min(1.0, max(0.0, (t * b - c) / a))

    def on_q(s: float) -> float:  # best t for a fixed s
        return 0.0 if e <= 1e-18 else min(1.0, max(0.0, (s * b + f) / e))

    best = min(dist2(0.0, on_q(0.0)), dist2(1.0, on_q(1.0)), dist2(on_p(0.0), 0.0),
               dist2(on_p(1.0), 1.0))
    den = a * e - b * b
    if den > 1e-18 * max(a * e, 1e-30):
        s, t = (b * f - c * e) / den, (a * f - b * c) / den
        if 0.0 <= s <= 1.0 and 0.0 <= t <= 1.0:
            best = min(best, dist2(s, t))
    return math.sqrt(best)


def segment_distances_m(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray,
                        q1: np.ndarray) -> np.ndarray:
    """:func:`segment_distance_m` of each row: (..., 3) arrays [m] (broadcast) to (...) [m].

    The same arithmetic in the same order, element by element, so each row gives exactly the
    float the scalar function gives (tested)."""
    p0, p1, q0, q1 = (np.asarray(v, dtype=float) for v in (p0, p1, q0, q1))
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0

    def dot(u, v):
        return u[..., 0] * v[..., 0] + u[..., 1] * v[..., 1] + u[..., 2] * v[..., 2]

    a, e, b, c, f = dot(d1, d1), dot(d2, d2), dot(d1, d2), dot(d1, r), dot(d2, r)

    def dist2(s, t):
        x = r[..., 0] + s * d1[..., 0] - t * d2[..., 0]
        y = r[..., 1] + s * d1[..., 1] - t * d2[..., 1]
        z = r[..., 2] + s * d1[..., 2] - t * d2[..., 2]
        return x * x + y * y + z * z

    with np.errstate(divide="ignore", invalid="ignore"):
        def on_p(t):
            return np.where(a <= 1e-18, 0.0, np.minimum(1.0, np.maximum(0.0, (t * b - c) / a)))

        def on_q(s):
            return np.where(e <= 1e-18, 0.0, np.minimum(1.0, np.maximum(0.0, (s * b + f) / e)))

        best = np.minimum(np.minimum(dist2(0.0, on_q(0.0)), dist2(1.0, on_q(1.0))),
                          np.minimum(dist2(on_p(0.0), 0.0), dist2(on_p(1.0), 1.0)))
        den = a * e - b * b
        s, t = (b * f - c * e) / den, (a * f - b * c) / den
        inner = ((den > 1e-18 * np.maximum(a * e, 1e-30)) & (s >= 0.0) & (s <= 1.0)
                 & (t >= 0.0) & (t <= 1.0))
        best = np.where(inner, np.minimum(best, dist2(s, t)), best)
    return np.sqrt(best)


class TickMetrics(NamedTuple):
    """The truth behind the lab's per-tick metrics, one row per state of
    :meth:`GroundTruth.metric_state` (world frame)."""

    target_m: np.ndarray  # (T, 3) the bone centre [m]
    camera_m: np.ndarray  # (T, 3) the depth camera's origin [m]
    tip_m: np.ndarray  # (T, 3) the LWR4+ tool tip [m]
    clearance_m: np.ndarray  # (T,) end-effector to line-of-sight segment (end_effector_clearance_m)
    in_cone: np.ndarray  # (T,) bool: any LWR4+ geom inside the cone (obstacle_in_cone)


class GroundTruth:
    """Read-only views of the true state of a :class:`~sim.simulation.Simulation`."""

    def __init__(self, sim) -> None:
        self._sim = sim
        m = sim.model
        self._bone = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, BONE_BODY)
        self._bone_mocap = int(m.body_mocapid[self._bone])
        self._cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)
        self._ee_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{LWR4_PREFIX}/ee")
        # Per geom: the body's name, the first component of it (the attached model: "iiwa14",
        # "lwr4", "table", ... or the body itself) as an integer label, and whether it is a robot.
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(b)) or "world"
                 for b in m.geom_bodyid]
        # The LWR4+'s collision geoms, and those of its end-effector body (the tool).
        self._lwr_geom_ids = np.array(
            [g for g in range(m.ngeom) if names[g].startswith(LWR4_PREFIX + "/")
             and m.geom_contype[g] + m.geom_conaffinity[g] > 0], dtype=int)
        self._ee_geom_ids = np.array([g for g in self._lwr_geom_ids
                                      if names[g] == f"{LWR4_PREFIX}/ee"], dtype=int)
        self._ee_rows = np.flatnonzero(np.isin(self._lwr_geom_ids, self._ee_geom_ids))
        # (radius, half-length along z) of each: capsules and cylinders as capsules, anything
        # else (the tool's sphere) as its bounding sphere.
        self._ee_shape = np.array([(float(m.geom_size[g, 0]), float(m.geom_size[g, 1]))
                                   if int(m.geom_type[g]) in _AXIAL_TYPES
                                   else (float(m.geom_rbound[g]), 0.0)
                                   for g in self._ee_geom_ids]).reshape(-1, 2)
        # Sample offsets along each geom's axis [m] for the cone test: 5 over a capsule's or a
        # cylinder's half-length, all at the centre for other shapes.
        half = np.where(np.isin(m.geom_type[self._lwr_geom_ids], _AXIAL_TYPES),
                        m.geom_size[self._lwr_geom_ids, 1], 0.0)
        self._cone_offsets = half[:, None] * np.linspace(-1.0, 1.0, 5)[None, :]
        self._cone_radii = np.repeat(m.geom_size[self._lwr_geom_ids, 0], 5)
        roots = [n.split("/")[0] for n in names]
        labels = {r: i for i, r in enumerate(dict.fromkeys(roots))}
        self._geom_body_name = names
        self._geom_root = np.array([labels[r] for r in roots], dtype=int)
        self._geom_robot = np.array([r in ("iiwa14", "lwr4") for r in roots])
        self._alone: tuple | None = None  # (pose key, window, bone-only depth there)

    @property
    def T_world_bone(self) -> np.ndarray:
        d = self._sim.data
        return _T(d.xpos[self._bone], d.xmat[self._bone])

    @property
    def target_world_m(self) -> np.ndarray:
        """The bone centre (the registration target) in world [m]."""
        T = self.T_world_bone
        return T[:3, :3] @ self._sim.scene.bone_centre_local_m + T[:3, 3]

    def set_bone_pose(self, T_world_bone: np.ndarray) -> None:
        """Move the (mocap) bone; used by scenarios that move the patient's leg."""
        d = self._sim.data
        d.mocap_pos[self._bone_mocap] = T_world_bone[:3, 3]
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, np.ascontiguousarray(T_world_bone[:3, :3]).reshape(-1))
        d.mocap_quat[self._bone_mocap] = q
        mujoco.mj_kinematics(self._sim.model, d)

    @property
    def T_world_cam(self) -> np.ndarray:
        d = self._sim.data
        return _T(d.cam_xpos[self._cam], d.cam_xmat[self._cam])

    @property
    def T_world_flange(self) -> np.ndarray:
        d = self._sim.data
        s = self._sim.arms["iiwa"].flange_site
        return _T(d.site_xpos[s], d.site_xmat[s])

    @property
    def T_flange_cam(self) -> np.ndarray:
        """The true hand-eye transform X = T_E_C (calibration must estimate it)."""
        return np.linalg.inv(self.T_world_flange) @ self.T_world_cam

    @property
    def obstacle_tip_world_m(self) -> np.ndarray | None:
        """The LWR4+ end-effector tip (the moving obstacle) in world [m]."""
        if self._ee_site < 0:
            return None
        return self._sim.data.site_xpos[self._ee_site].copy()

    def end_effector_clearance_m(self, p0: np.ndarray, p1: np.ndarray) -> float | None:
        """Distance from the segment p0-p1 (world [m]) to the nearest point of the LWR4+
        end-effector (the tool body's collision geoms: its sphere exactly, its cylinder as a
        capsule, at most its 15 mm radius too near at the flat end), 0 where they overlap.
        None without an LWR4+. Plain floats: one instant is cheap this way (~25 us against
        ~400 us for one row of :meth:`metrics`, which gives the same value to the last bits:
        it places the bone centre with another order of operations)."""
        if not len(self._ee_geom_ids):
            return None
        d = self._sim.data
        ids = self._ee_geom_ids
        p0, p1 = [float(v) for v in p0], [float(v) for v in p1]
        best = math.inf
        for c, z, (radius, half) in zip(d.geom_xpos[ids].tolist(),
                                        d.geom_xmat[ids][:, [2, 5, 8]].tolist(),
                                        self._ee_shape.tolist(), strict=True):
            ends = [(ci - half * zi, ci + half * zi) for ci, zi in zip(c, z, strict=True)]
            q0, q1 = [e[0] for e in ends], [e[1] for e in ends]
            best = min(best, segment_distance_m(p0, p1, q0, q1) - radius)
        return max(0.0, best)

    def obstacle_in_cone(self, target_world_m: np.ndarray, camera_world_m: np.ndarray,
                         half_angle_deg: float = 15.0) -> bool:
        """Is any part of the LWR4+ inside the cone (apex at the target, axis to the camera,
        nearer than the camera)? Each collision geom is sampled at 5 points along its axis
        (capsules, cylinders; other shapes at their centre) and widened by its radius
        (conservative)."""
        if not len(self._lwr_geom_ids):
            return False
        d = self._sim.data
        ids = self._lwr_geom_ids
        return bool(self._in_cone(np.asarray(target_world_m, float)[None],
                                  np.asarray(camera_world_m, float)[None],
                                  d.geom_xpos[ids][None], d.geom_xmat[ids][None],
                                  half_angle_deg)[0])

    # The lab's per-tick metrics, vectorised over ticks: a state is copied each tick
    # (metric_state, a few microseconds) and the metrics of all of them are computed at once
    # (metrics): the numbers of the calls above at each tick (to ~1e-15 m: the bone centre is
    # placed with another order of operations), at a fraction of the cost.
    def metric_state(self) -> np.ndarray:
        """This instant's state behind :class:`TickMetrics` as one flat array (a copy): the
        bone's pose, the camera's position, the tool tip and the LWR4+'s collision geoms."""
        if self._ee_site < 0 or not len(self._ee_geom_ids):
            raise ValueError("the lab's metrics need the LWR4+; this scene has none")
        d, ids = self._sim.data, self._lwr_geom_ids
        return np.concatenate((d.xpos[self._bone], d.xmat[self._bone], d.cam_xpos[self._cam],
                               d.site_xpos[self._ee_site], d.geom_xpos[ids].ravel(),
                               d.geom_xmat[ids].ravel()))

    def metrics(self, states: np.ndarray, half_angle_deg: float = 15.0) -> TickMetrics:
        """:class:`TickMetrics` of (T, K) rows of :meth:`metric_state` (T may be 1)."""
        states = np.asarray(states, dtype=float)
        n = len(self._lwr_geom_ids)
        if states.ndim != 2 or states.shape[1] != 18 + 12 * n:
            raise ValueError(f"metric states must be (T, {18 + 12 * n}) rows of metric_state(), "
                             f"got shape {states.shape}")
        T = len(states)
        if T == 0:
            empty = np.zeros((0, 3))
            return TickMetrics(empty, empty, empty, np.zeros(0), np.zeros(0, dtype=bool))
        R = states[:, 3:12].reshape(T, 3, 3)
        c = self._sim.scene.bone_centre_local_m
        target = (R[:, :, 0] * c[0] + R[:, :, 1] * c[1] + R[:, :, 2] * c[2]) + states[:, :3]
        cam, tip = states[:, 12:15], states[:, 15:18]
        pos = states[:, 18:18 + 3 * n].reshape(T, n, 3)
        xmat = states[:, 18 + 3 * n:].reshape(T, n, 9)
        rows = self._ee_rows
        clearance = self._clearances(target, cam, pos[:, rows], xmat[:, rows])
        return TickMetrics(target, cam, tip, clearance,
                           self._in_cone(target, cam, pos, xmat, half_angle_deg))

    def _clearances(self, p0: np.ndarray, p1: np.ndarray, pos: np.ndarray,
                    xmat: np.ndarray) -> np.ndarray:
        """(T,) end-effector clearances [m] of the segments p0-p1 (T, 3), its geoms at ``pos``
        (T, k, 3) with rotations ``xmat`` (T, k, 9)."""
        radius, half = self._ee_shape[:, 0], self._ee_shape[:, 1]
        z = xmat[:, :, [2, 5, 8]]  # each geom's axis
        q0 = pos - half[None, :, None] * z
        q1 = pos + half[None, :, None] * z
        gaps = segment_distances_m(p0[:, None], p1[:, None], q0, q1) - radius
        return np.maximum(0.0, gaps.min(axis=1))

    def _in_cone(self, target: np.ndarray, cam: np.ndarray, pos: np.ndarray, xmat: np.ndarray,
                 half_angle_deg: float) -> np.ndarray:
        """(T,) bool of :meth:`obstacle_in_cone` for targets and cameras (T, 3), the LWR4+'s
        geoms at ``pos`` (T, n, 3) with rotations ``xmat`` (T, n, 9)."""
        a = cam - target
        la = np.sqrt(np.sum(a * a, axis=1))[:, None]
        axis = xmat[:, :, [2, 5, 8]]  # each geom's z axis in world
        pts = (pos[:, :, None, :] + self._cone_offsets[None, :, :, None] * axis[:, :, None, :]
               - target[:, None, None, :]).reshape(len(a), -1, 3)
        lp = np.sqrt(np.sum(pts * pts, axis=2))
        ok = (lp < la) & (lp >= 1e-6)
        with np.errstate(divide="ignore", invalid="ignore"):
            cos = np.einsum("tpk,tk->tp", pts, a) / (lp * la)
            ang = np.arccos(np.clip(cos, -1.0, 1.0))
            wide = np.arcsin(np.minimum(1.0, self._cone_radii[None] / lp))
        return np.any(ok & (ang - wide < math.radians(half_angle_deg)), axis=1)

    def obstacle_geoms(self) -> list[GeomState]:
        """The obstacle arm's collision geometry, posed in world."""
        m, d = self._sim.model, self._sim.data
        return [
            GeomState(int(g), mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g)) or f"geom{g}",
                      int(m.geom_type[g]), m.geom_size[g].copy(),
                      _T(d.geom_xpos[g], d.geom_xmat[g]))
            for g in self._lwr_geom_ids
        ]

    def segmentation(self) -> np.ndarray:
        """(H, W) geom id seen by each pixel of the depth camera, −1 for none."""
        return self._sim.camera.render_segmentation(self._sim.data)

    def visible_bone_fraction(self) -> float:
        """Fraction of the bone's unobstructed image (its pixels with everything else hidden)
        that the camera sees now [0, 1]; 0 when the bone is out of view.

        From two clean depth renders: the scene's (the one behind the last sensor frame when it
        is of this instant) and the bone's alone, the latter only in the image block its
        bounding boxes project to. A bone pixel is seen where both agree to 0.1 mm (the same
        triangles under the same transform rasterise to the same depth); the segmentation
        render gives the same counts but costs two colour read-backs.
        """
        cam = self._sim.camera
        d = self._sim.data
        window, alone = self._bone_alone_depth(cam, d)
        if window is None:
            return 0.0
        bone_px = alone > 0
        n_alone = np.count_nonzero(bone_px)
        if n_alone == 0:
            return 0.0
        r0, r1, c0, c1 = window
        scene = cam.clean_depth_now(d)[r0:r1, c0:c1]
        seen = np.count_nonzero(np.abs(scene[bone_px] - alone[bone_px]) <= 1e-4)
        return seen / n_alone

    def _bone_alone_depth(self, cam, d) -> tuple[tuple | None, np.ndarray | None]:
        """(the image block of the bone, the bone-only clean depth there), reused while the
        camera and the bone's geoms are exactly where they were at the last one (it would
        render the same image: a static camera re-rendered it on every call, 1.2-1.5 ms each
        at 320x240). The block, from the bone geoms' boxes, cut the render of a moving camera
        from 2.2 to 1.4 ms at 320x240 and from 3.8 to 1.7 ms at 640x480 (measured, the lab's
        crossing, with the same bone pixels as the whole image's)."""
        ids = self.bone_geom_ids()
        key = (id(cam), np.concatenate([d.cam_xpos[self._cam], d.cam_xmat[self._cam],
                                        d.geom_xpos[ids].ravel(),
                                        d.geom_xmat[ids].ravel()]).tobytes())
        if self._alone is None or self._alone[0] != key:
            window = cam.window_of(d, self._bone_box_corners_world(d, ids))
            alone = None if window is None else cam.render_clean(d, only_geoms=ids,
                                                                 window=window)
            self._alone = (key, window, alone)
        return self._alone[1], self._alone[2]

    def _bone_box_corners_world(self, d, ids: np.ndarray) -> np.ndarray:
        """(8 n, 3) corners of the bone geoms' bounding boxes (``geom_aabb``, in each geom's
        frame) in world [m]."""
        aabb = self._sim.model.geom_aabb[ids]  # (n, 6): centre, half-sizes
        corners = aabb[:, None, :3] + aabb[:, None, 3:] * _BOX_SIGNS[None]  # (n, 8, 3)
        R = d.geom_xmat[ids].reshape(-1, 3, 3)
        return (np.einsum("nij,nkj->nki", R, corners) + d.geom_xpos[ids][:, None]).reshape(-1, 3)

    def bone_geom_ids(self) -> np.ndarray:
        m = self._sim.model
        return np.flatnonzero(m.geom_bodyid == self._bone)

    def arm_contacts(self) -> list[tuple[str, str]]:
        """Pairs of bodies of different robots (or robot and bone/table) in contact now."""
        d = self._sim.data
        if d.ncon == 0:
            return []
        g = d.contact.geom[: d.ncon]
        bad = ((self._geom_root[g[:, 0]] != self._geom_root[g[:, 1]])
               & (self._geom_robot[g[:, 0]] | self._geom_robot[g[:, 1]]))
        return [(self._geom_body_name[a], self._geom_body_name[b]) for a, b in g[bad]]
