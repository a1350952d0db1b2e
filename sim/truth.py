"""Ground truth of the simulated world. Scenarios use it for metrics and for drawing; perception
and controllers never do."""

from __future__ import annotations

from dataclasses import dataclass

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
        self._lwr_geoms = [g for g in range(m.ngeom) if names[g].startswith(LWR4_PREFIX + "/")
                           and m.geom_contype[g] + m.geom_conaffinity[g] > 0]
        self._lwr_geom_names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
                                for g in self._lwr_geoms]
        roots = [n.split("/")[0] for n in names]
        labels = {r: i for i, r in enumerate(dict.fromkeys(roots))}
        self._geom_body_name = names
        self._geom_root = np.array([labels[r] for r in roots], dtype=int)
        self._geom_robot = np.array([r in ("iiwa14", "lwr4") for r in roots])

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

    def obstacle_geoms(self) -> list[GeomState]:
        """The obstacle arm's collision geometry, posed in world."""
        m, d = self._sim.model, self._sim.data
        return [
            GeomState(g, name, int(m.geom_type[g]), m.geom_size[g].copy(),
                      _T(d.geom_xpos[g], d.geom_xmat[g]))
            for g, name in zip(self._lwr_geoms, self._lwr_geom_names, strict=True)
        ]

    def segmentation(self) -> np.ndarray:
        """(H, W) geom id seen by each pixel of the depth camera, −1 for none."""
        return self._sim.camera.render_segmentation(self._sim.data)

    def visible_bone_fraction(self) -> float:
        """Fraction of the bone's unobstructed image (its pixels with everything else hidden)
        that the camera sees now [0, 1]; 0 when the bone is out of view.

        From two clean depth renders: the scene's (the one behind the last sensor frame when it
        is of this instant) and the bone's alone. A bone pixel is seen where both agree to
        0.1 mm (the same triangles under the same transform rasterise to the same depth); the
        segmentation render gives the same counts but costs two colour read-backs.
        """
        cam = self._sim.camera
        d = self._sim.data
        scene = cam.clean_depth_now(d)
        alone = cam.render_clean(d, only_geoms=self.bone_geom_ids())
        bone_px = alone > 0
        n_alone = np.count_nonzero(bone_px)
        if n_alone == 0:
            return 0.0
        seen = np.count_nonzero(np.abs(scene[bone_px] - alone[bone_px]) <= 1e-4)
        return seen / n_alone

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
