"""The robot's own model, as its controller knows it: forward kinematics, Jacobians and inverse
dynamics of one arm from its joint readings.

This is not ground truth about the world: a real iiwa's controller has exactly this (its
kinematic and dynamic model and the tool load entered by the user). It is built from the arm's
own MJCF (plus the camera housing as tool load for the iiwa), in the arm's base frame B, with no
table, bone or second arm. Controllers get it injected as plain callables; they never see the
simulator.
"""

from __future__ import annotations

import copy
import functools
from dataclasses import dataclass

import mujoco
import numpy as np
from dm_control import mjcf

from sim.robots import ASSETS_DIR, IIWA14, ArmSpec


@dataclass(frozen=True)
class FlangeState:
    T_base_flange: np.ndarray  # (4, 4)
    J_flange: np.ndarray  # (6, n): [linear; angular] of the flange origin, base frame


@functools.lru_cache(maxsize=4)
def _compiled(spec: ArmSpec, with_camera: bool) -> mujoco.MjModel:
    """The arm's MJCF (with the Xtion housing at the flange if ``with_camera``), compiled.
    Parsing and compiling it took ~0.05 s, and a lab run builds its ArmModel twice."""
    root = mjcf.from_path(str(spec.asset_path))
    if with_camera:
        xtion = mjcf.from_path(str(ASSETS_DIR / "xtion" / "xtion.xml"))
        root.find("site", "flange").attach(xtion)
    root.option.gravity = [0.0, 0.0, -9.81]
    model = mujoco.MjModel.from_xml_string(root.to_xml_string(), root.get_assets())
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    return model


class ArmModel:
    """FK, Jacobian and inverse dynamics of one arm in its base frame.

    ``with_camera`` attaches the Xtion housing at the flange (iiwa only) so its mass is part of
    the dynamics, as when a tool load is entered on the real controller.
    """

    def __init__(self, spec: ArmSpec = IIWA14, with_camera: bool = True) -> None:
        self.spec = spec
        # Its own copy of a model compiled once per process (a copy: it is not shared state).
        self.model = copy.copy(_compiled(spec, with_camera and spec is IIWA14))
        self.data = mujoco.MjData(self.model)
        self._site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "flange")
        self.n = len(spec.joint_names)
        self._jacp = np.zeros((3, self.model.nv))
        self._jacr = np.zeros((3, self.model.nv))
        self.q_min = np.asarray(spec.joint_limits_rad)[:, 0].copy()
        self.q_max = np.asarray(spec.joint_limits_rad)[:, 1].copy()
        self.qdot_max = np.asarray(spec.max_speed_rad_s, dtype=float)

    def _set_q(self, q: np.ndarray) -> None:
        q = np.asarray(q, dtype=float)
        if q.shape != (self.n,) or not np.all(np.isfinite(q)):
            raise ValueError(f"joint vector must be {self.n} finite values, got shape {q.shape}")
        self.data.qpos[: self.n] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)

    def flange(self, q: np.ndarray) -> FlangeState:
        """Pose and Jacobian of the flange E at joint angles q [rad], in base frame B."""
        self._set_q(q)
        T = np.eye(4)
        T[:3, :3] = self.data.site_xmat[self._site].reshape(3, 3)
        T[:3, 3] = self.data.site_xpos[self._site]
        mujoco.mj_jacSite(self.model, self.data, self._jacp, self._jacr, self._site)
        J = np.vstack([self._jacp[:, : self.n], self._jacr[:, : self.n]])
        return FlangeState(T, J)

    def flange_jacobian(self, q: np.ndarray) -> np.ndarray:
        return self.flange(q).J_flange

    def inverse_dynamics(self, q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray) -> np.ndarray:
        """Joint torques [N·m] the model needs for (q, q̇, q̈): M q̈ + c(q, q̇) + g(q), without
        joint damping (the drives' own friction is not part of a torque-sensor reading)."""
        d = self.data
        d.qpos[: self.n] = q
        d.qvel[: self.n] = qdot
        d.qacc[: self.n] = qddot
        mujoco.mj_inverse(self.model, d)
        return d.qfrc_inverse[: self.n] + d.qfrc_passive[: self.n]

    def passive_torques(self, qdot: np.ndarray) -> np.ndarray:
        """Passive joint torques [N·m] of the model at joint velocities q̇ [rad/s]: the MJCF's
        viscous joint damping, ``-D q̇`` (the iiwa file has no joint springs). MuJoCo applies it
        beside the actuator, so a drive-side torque sensor (``jointactuatorfrc``) reads the
        drive overcoming it: the drive torque the model predicts is
        ``inverse_dynamics(q, q̇, q̈) - passive_torques(q̇)``."""
        qdot = np.asarray(qdot, dtype=float)
        if qdot.shape != (self.n,) or not np.all(np.isfinite(qdot)):
            raise ValueError(f"joint velocities must be {self.n} finite values, got shape "
                             f"{qdot.shape}")
        return -self.model.dof_damping[: self.n] * qdot
