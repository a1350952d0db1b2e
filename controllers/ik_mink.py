"""Frame-F velocity IK with mink, behind the same :class:`controllers.ik.VelocityIK` interface.

The quadratic program (mink 1.3, solver daqp) per control period ``dt_s``:

- ``FrameTask`` on the site ``frame_f``: a site fixed in the flange body whose offset is set
  from ``p`` at every call, so its origin is the target; its goal is F's current pose advanced by
  the commanded twist over one period (``[v_f; omega_f] dt``), i.e. a velocity task;
- ``PostureTask`` toward a rest posture with a small cost: it decides the redundant degree of
  freedom, as ``qdot_0`` does in eq. 5;
- ``ConfigurationLimit`` (joint ranges, kept ``limit_margin_rad`` inside), ``VelocityLimit`` (the
  iiwa's joint speed limits, DESIGN.md §6), and
- ``CollisionAvoidanceLimit`` between the iiwa's forearm, wrist and camera and every link of the
  LWR4+, when the controller model holds the LWR4+.

The model: the iiwa's own MJCF with the camera housing and the site ``frame_f``, plus (optional)
the LWR4+'s MJCF at its base pose in the iiwa base frame.  **Assumption:** the LWR4+'s joint
positions are an input the controller knows (:meth:`MinkFrameFIK.set_obstacle_arm_q`), as from
the obstacle robot's encoders over the lab network, and its base pose is measured once when the
cell is set up.  The LWR4+ joints are frozen in the QP (``DofFreezingTask`` as an equality
constraint): the iiwa avoids the LWR4+, it does not move it.

Failure handling: if the QP has no solution (e.g. an encoder reading outside a joint range makes
the limits infeasible) the step returns zero velocity and counts it in ``failures``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mink
import mujoco
import numpy as np

from controllers.ik import JacobianFn, scale_to_limits

FRAME_F_SITE = "frame_f"
FLANGE_SITE = "flange"
LWR4_PREFIX = "lwr4"
XTION_PREFIX = "xtion"
IIWA_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
AVOIDING_LINKS = ("link4", "link5", "link6", "link7")
"""iiwa bodies (with the camera, attached to link7) kept away from the LWR4+ (chosen: the links
that move when the camera turns about the target; link0-3 stay near the iiwa's own base)."""


@dataclass(frozen=True)
class MinkIKConfig:
    """Weights and limits of the mink QP; the defaults are chosen and justified inline."""

    dt_s: float = 0.01
    """Control period [s] (the paper's 100 Hz)."""
    position_cost: float = 10.0
    """FrameTask position weight [1/m].  Chosen 10x the orientation weight: where the twist
    cannot be met (limits, singularity) the QP keeps F's origin -- the aim -- and gives up
    rotation, as the pinv variant's position priority does."""
    orientation_cost: float = 1.0
    """FrameTask orientation weight [1/rad]."""
    posture_cost: float = 1e-3
    """PostureTask weight [1/rad].  Chosen: the frame task's smallest singular value is ~0.1
    (see controllers.ik.Damping), so the posture pull leaks ~(1e-3 / 0.1)^2 = 1e-4 of itself into
    F's motion, which the target feedback absorbs."""
    posture_gain: float = 0.05
    """Fraction of the posture error corrected per period (chosen: a 5 s time constant at
    100 Hz, slow next to the escape)."""
    damping: float = 1e-9
    """Levenberg-Marquardt damping of the QP (chosen: keeps H positive definite at singular poses
    without biasing the solution)."""
    limit_margin_rad: float = math.radians(3.0)
    """Joint ranges are shrunk by this [rad] (chosen as controllers.ik.PINV_LIMIT_MARGIN_RAD: the
    simulator clips commands 1 deg inside the limits and the servo trails by up to ~1 deg)."""
    collision_min_distance_m: float = 0.05
    """Closest allowed distance between the two arms' collision geoms [m] (chosen)."""
    collision_detection_distance_m: float = 0.15
    """Pairs nearer than this are constrained [m] (chosen: 3x the minimum distance)."""
    collision_gain: float = 0.85
    """Fraction of the remaining clearance that may be closed per period (mink's default)."""
    solver: str = "daqp"
    """QP solver (daqp: the one installed with mink here)."""

    def __post_init__(self) -> None:
        for name in ("dt_s", "position_cost", "orientation_cost", "collision_detection_distance_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be > 0, got {v}")
        for name in ("posture_cost", "damping", "limit_margin_rad", "collision_min_distance_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be >= 0, got {v}")
        if not 0.0 < self.posture_gain <= 1.0:
            raise ValueError(f"posture_gain must be in (0, 1], got {self.posture_gain}")
        if not 0.0 < self.collision_gain <= 1.0:
            raise ValueError(f"collision_gain must be in (0, 1], got {self.collision_gain}")
        if self.collision_detection_distance_m <= self.collision_min_distance_m:
            raise ValueError(
                f"collision_detection_distance_m {self.collision_detection_distance_m} must "
                f"exceed collision_min_distance_m {self.collision_min_distance_m}"
            )


def build_controller_model(
    lwr4_base_pose: np.ndarray | None = None,
    *,
    iiwa_mjcf=None,
    xtion_mjcf=None,
    lwr4_mjcf=None,
) -> mujoco.MjModel:
    """The controller's kinematic model: iiwa + camera + site ``frame_f`` (+ LWR4+), base frame B.

    ``lwr4_base_pose`` (4, 4) is ``T_B_lwr4base`` (None: no second arm).  The MJCF paths default
    to the project's assets (``sim.robots``); contacts are disabled (only distances are queried).
    """
    from dm_control import mjcf

    from sim.robots import IIWA14, LWR4, XTION_ASSET_PATH

    root = mjcf.from_path(str(iiwa_mjcf or IIWA14.asset_path))
    flange = root.find("site", FLANGE_SITE)
    flange.attach(mjcf.from_path(str(xtion_mjcf or XTION_ASSET_PATH)))
    flange.parent.add("site", name=FRAME_F_SITE, pos=list(flange.pos), group=4, size=[0.01])
    if lwr4_base_pose is not None:
        T = np.asarray(lwr4_base_pose, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"lwr4_base_pose must be a finite 4x4 transform, got {T.shape}")
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(T[:3, :3]).reshape(-1))
        frame = root.worldbody.attach(mjcf.from_path(str(lwr4_mjcf or LWR4.asset_path)))
        frame.pos = T[:3, 3].tolist()
        frame.quat = quat.tolist()
    model = mujoco.MjModel.from_xml_string(root.to_xml_string(), root.get_assets())
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    return model


def _collision_geoms(model: mujoco.MjModel) -> tuple[list[int], list[int]]:
    """(iiwa geoms that avoid, LWR4+ geoms avoided): collision geoms (contype/conaffinity set)."""
    mine, theirs = [], []
    for g in range(model.ngeom):
        if not (model.geom_contype[g] or model.geom_conaffinity[g]):
            continue
        body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[g])) or ""
        if body.startswith(LWR4_PREFIX + "/"):
            theirs.append(g)
        elif body in AVOIDING_LINKS or body.startswith(XTION_PREFIX + "/"):
            mine.append(g)
    return mine, theirs


class MinkFrameFIK:
    """Frame-F IK as a mink QP (see the module doc); ``solve`` has FrameFIK's signature.

    ``rest_q`` (7,) [rad]: the posture the redundancy is pulled toward (None: the first ``q``
    solved at).  The model's base frame must be the frame of ``p``, ``v_f``, ``omega_f``.
    """

    def __init__(
        self,
        model: mujoco.MjModel | None = None,
        config: MinkIKConfig | None = None,
        *,
        rest_q: np.ndarray | None = None,
    ) -> None:
        self.config = config or MinkIKConfig()
        self.model = model if model is not None else build_controller_model()
        m = self.model
        self._site_f = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, FRAME_F_SITE)
        self._site_e = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, FLANGE_SITE)
        if self._site_f < 0 or self._site_e < 0:
            raise ValueError(
                f"controller model needs sites '{FLANGE_SITE}' and '{FRAME_F_SITE}' "
                "(build it with build_controller_model)"
            )
        if m.site_bodyid[self._site_f] != m.site_bodyid[self._site_e]:
            raise ValueError(f"site '{FRAME_F_SITE}' must be on the flange's body")
        jids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in IIWA_JOINTS]
        if min(jids) < 0:
            raise ValueError(f"controller model lacks iiwa joints {', '.join(IIWA_JOINTS)}")
        self._qadr = np.array([m.jnt_qposadr[j] for j in jids])
        self._dadr = np.array([m.jnt_dofadr[j] for j in jids])
        lwr = [j for j in range(m.njnt)
               if (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) or "")
               .startswith(LWR4_PREFIX + "/")]
        self._lwr_qadr = np.array([m.jnt_qposadr[j] for j in lwr], dtype=int)
        self._lwr_dadr = [int(m.jnt_dofadr[j]) for j in lwr]
        self.configuration = mink.Configuration(m)
        self._q = self.configuration.q.copy()
        cfg = self.config
        self.frame_task = mink.FrameTask(FRAME_F_SITE, "site", position_cost=cfg.position_cost,
                                         orientation_cost=cfg.orientation_cost)
        self.posture_task = mink.PostureTask(m, cost=cfg.posture_cost, gain=cfg.posture_gain)
        self._rest_q = None if rest_q is None else np.asarray(rest_q, dtype=float).copy()
        self._posture_set = False
        self._limits: list = [
            mink.ConfigurationLimit(m, min_distance_from_limits=cfg.limit_margin_rad),
        ]
        mine, theirs = _collision_geoms(m)
        self.collision_pairs = 0
        if mine and theirs:
            limit = mink.CollisionAvoidanceLimit(
                m, [(mine, theirs)], gain=cfg.collision_gain,
                minimum_distance_from_collisions=cfg.collision_min_distance_m,
                collision_detection_distance=cfg.collision_detection_distance_m,
            )
            self.collision_pairs = len(limit.geom_id_pairs)
            self._limits.append(limit)
        self._constraints = (
            [mink.DofFreezingTask(m, dof_indices=self._lwr_dadr)] if self._lwr_dadr else []
        )
        self._velocity_limit: mink.VelocityLimit | None = None
        self._velocity_key: tuple[float, ...] | None = None
        self.failures = 0
        self._p_local = np.zeros(3)

    @property
    def has_obstacle_arm(self) -> bool:
        return len(self._lwr_qadr) > 0

    def set_obstacle_arm_q(self, q_lwr4: np.ndarray) -> None:
        """The LWR4+'s joint positions [rad] (from its encoders) for the next solves."""
        q = np.asarray(q_lwr4, dtype=float)
        if not self.has_obstacle_arm:
            raise ValueError("controller model has no LWR4+; build it with lwr4_base_pose")
        if q.shape != self._lwr_qadr.shape or not np.all(np.isfinite(q)):
            raise ValueError(f"LWR4+ joint vector must be {len(self._lwr_qadr)} finite values, "
                             f"got shape {q.shape}")
        self._q[self._lwr_qadr] = q

    def set_rest_posture(self, q: np.ndarray) -> None:
        """The posture [rad] the redundant degree of freedom is pulled toward."""
        self._rest_q = np.asarray(q, dtype=float).copy()
        self._posture_set = False

    def _velocity_limits(self, qdot_max: np.ndarray) -> mink.VelocityLimit:
        key = tuple(float(v) for v in qdot_max)
        if self._velocity_key != key:
            self._velocity_limit = mink.VelocityLimit(
                self.model, {j: v for j, v in zip(IIWA_JOINTS, key, strict=True)})
            self._velocity_key = key
        assert self._velocity_limit is not None
        return self._velocity_limit

    def frame_f_pose(self) -> np.ndarray:
        """T_B_F (4, 4) at the last configuration solved at."""
        d = self.configuration.data
        T = np.eye(4)
        T[:3, :3] = d.site_xmat[self._site_f].reshape(3, 3)
        T[:3, 3] = d.site_xpos[self._site_f]
        return T

    def solve(
        self,
        q: np.ndarray,
        J_e: np.ndarray,
        p: np.ndarray,
        v_f: np.ndarray,
        omega_f: np.ndarray,
        *,
        q_min: np.ndarray,
        q_max: np.ndarray,
        qdot_max: np.ndarray,
        jacobian_fn: JacobianFn | None = None,
    ) -> np.ndarray:
        """``qdot`` [rad/s] realising F's twist ``[v_f; omega_f]`` (base frame) as well as the
        limits allow.  ``J_e`` and ``jacobian_fn`` are not used (the model has its own);
        ``p`` [m], E -> F in the base frame, places F; ``q_min``/``q_max`` must match the
        model's joint ranges (the model's are used)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise ValueError(f"q must be 7 finite values, got shape {q.shape}")
        p = _finite3(p, "p")
        v_f = _finite3(v_f, "v_f")
        omega_f = _finite3(omega_f, "omega_f")
        qdot_max = np.asarray(qdot_max, dtype=float)
        m, cfg, conf = self.model, self.config, self.configuration
        self._q[self._qadr] = q
        conf.update(self._q)
        d = conf.data
        # place F: p in the flange frame, then in the flange body's frame
        R_be = d.site_xmat[self._site_e].reshape(3, 3)
        p_e = R_be.T @ p
        if not np.allclose(p_e, self._p_local, atol=1e-12, rtol=0.0):
            R_body_site = np.zeros(9)
            mujoco.mju_quat2Mat(R_body_site, m.site_quat[self._site_e])
            m.site_pos[self._site_f] = m.site_pos[self._site_e] + R_body_site.reshape(3, 3) @ p_e
            self._p_local = p_e
            conf.update(self._q)
        if not self._posture_set:
            rest = self._q.copy()
            if self._rest_q is not None:
                rest[self._qadr] = self._rest_q
            self.posture_task.set_target(rest)
            self._posture_set = True
        T_bf = self.frame_f_pose()
        R_goal = _rotation(omega_f * cfg.dt_s) @ T_bf[:3, :3]
        goal = mink.SE3.from_rotation_and_translation(
            mink.SO3.from_matrix(R_goal), T_bf[:3, 3] + v_f * cfg.dt_s)
        self.frame_task.set_target(goal)
        limits = [*self._limits, self._velocity_limits(qdot_max)]
        try:
            v = mink.solve_ik(conf, [self.frame_task, self.posture_task], cfg.dt_s, cfg.solver,
                              damping=cfg.damping, limits=limits,
                              constraints=self._constraints or None)
        except mink.NoSolutionFound:
            self.failures += 1
            return np.zeros(7)
        qdot = np.asarray(v)[self._dadr]
        if not np.all(np.isfinite(qdot)):
            self.failures += 1
            return np.zeros(7)
        return scale_to_limits(qdot, qdot_max)


def _finite3(v: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(v, dtype=float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be 3 finite values, got {arr.tolist()}")
    return arr


def _rotation(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector [rad] (Rodrigues)."""
    theta = float(np.linalg.norm(rotvec))
    if theta == 0.0:
        return np.eye(3)
    k = rotvec / theta
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * K + (1.0 - math.cos(theta)) * (K @ K)


__all__ = [
    "FRAME_F_SITE",
    "MinkFrameFIK",
    "MinkIKConfig",
    "build_controller_model",
]
