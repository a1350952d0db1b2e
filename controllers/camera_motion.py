"""Move the camera on a sphere about the target: the frame-F twist command and its joint velocities.

Frame F (DESIGN.md §2-3) is fixed in the flange E with its origin on the registered target.
:meth:`TargetOrbit.lock` fixes it from the current flange pose and the target; afterwards
:meth:`TargetOrbit.joint_velocities` turns the camera's angular velocity about the target
(an escape planner's output, world/base frame) into joint velocities through a
:class:`controllers.ik.VelocityIK`:

    v_f = k (target_measured − F's origin)   (capped at ``max_feedback_mps``)
    omega_f = omega about the target

So the camera point moves as ``a`` rotated about ``omega`` (F's origin stays put), the target stays
on the same pixel (F is rigid with the camera), and if the bone moves, F's origin — and with it
the camera — follows the measured target.

What the controller knows is injected: ``flange_fn(q) -> (T_base_flange, J_flange)`` is the
robot's own kinematic model (encoders in, base frame out); nothing here reads the simulator.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from controllers.ik import JacobianFn, VelocityIK, target_feedback

FlangeFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
"""q (7,) [rad] -> (T_base_flange (4, 4), J_flange (6, 7) [linear; angular], base frame)."""


@dataclass(frozen=True)
class OrbitConfig:
    """Gains of the target feedback."""

    target_gain_per_s: float = 5.0
    """Feedback gain [1/s] on F's origin -> measured target (chosen: a 0.2 s time constant, fast
    next to a bone moving at a few mm/s, slow next to the 100 Hz loop: 0.05 of the error per
    period)."""
    max_feedback_mps: float = 0.05
    """Cap on the feedback speed [m/s] (chosen: a registration jump cannot jerk the arm)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.target_gain_per_s) and self.target_gain_per_s >= 0.0):
            raise ValueError(f"target_gain_per_s must be >= 0, got {self.target_gain_per_s}")
        if not (math.isfinite(self.max_feedback_mps) and self.max_feedback_mps > 0.0):
            raise ValueError(f"max_feedback_mps must be > 0, got {self.max_feedback_mps}")


@dataclass(frozen=True)
class OrbitCommand:
    """One control period's command and the state it was computed from (base frame)."""

    qdot_rad_s: np.ndarray
    v_f_mps: np.ndarray
    omega_f_rad_s: np.ndarray
    f_origin_m: np.ndarray
    """F's origin from the joint readings [m]."""
    p_m: np.ndarray
    """E -> F vector [m]."""


class TargetOrbit:
    """Frame F fixed in the flange at the target; camera angular velocity in, ``qdot`` out."""

    def __init__(
        self,
        flange_fn: FlangeFn,
        ik: VelocityIK,
        *,
        q_min: np.ndarray,
        q_max: np.ndarray,
        qdot_max: np.ndarray,
        config: OrbitConfig | None = None,
        jacobian_fn: JacobianFn | None = None,
    ) -> None:
        self.flange_fn = flange_fn
        self.ik = ik
        self.q_min = np.asarray(q_min, dtype=float)
        self.q_max = np.asarray(q_max, dtype=float)
        self.qdot_max = np.asarray(qdot_max, dtype=float)
        self.config = config or OrbitConfig()
        self.jacobian_fn = jacobian_fn
        self.p_flange_f_m: np.ndarray | None = None
        """F's origin in the flange frame E [m] (set by :meth:`lock`)."""

    @property
    def locked(self) -> bool:
        return self.p_flange_f_m is not None

    def lock(self, q: np.ndarray, target_base_m: np.ndarray) -> np.ndarray:
        """Fix F in the flange with its origin on ``target_base_m`` at joint angles ``q``.

        Returns F's origin in E [m].
        """
        T, _ = self.flange_fn(np.asarray(q, dtype=float))
        target = _vec3(target_base_m, "target_base_m")
        self.p_flange_f_m = T[:3, :3].T @ (target - T[:3, 3])
        return self.p_flange_f_m.copy()

    def f_origin(self, q: np.ndarray) -> np.ndarray:
        """F's origin in the base frame at ``q`` [m]."""
        T, _ = self.flange_fn(np.asarray(q, dtype=float))
        return T[:3, 3] + T[:3, :3] @ self._p_local()

    def _p_local(self) -> np.ndarray:
        if self.p_flange_f_m is None:
            raise ValueError("frame F is not locked yet; call lock(q, target) first")
        return self.p_flange_f_m

    def command(
        self, q: np.ndarray, omega_rad_s: np.ndarray, target_base_m: np.ndarray
    ) -> OrbitCommand:
        """Joint velocities for the camera angular velocity ``omega_rad_s`` about the target
        (base frame [rad/s]) while F's origin is pulled onto ``target_base_m`` [m]."""
        q = np.asarray(q, dtype=float)
        omega = _vec3(omega_rad_s, "omega_rad_s")
        T, J_e = self.flange_fn(q)
        p = T[:3, :3] @ self._p_local()
        f_origin = T[:3, 3] + p
        cfg = self.config
        v_f = target_feedback(f_origin, _vec3(target_base_m, "target_base_m"),
                              cfg.target_gain_per_s, max_speed_mps=cfg.max_feedback_mps)
        qdot = self.ik.solve(q, J_e, p, v_f, omega, q_min=self.q_min, q_max=self.q_max,
                             qdot_max=self.qdot_max, jacobian_fn=self.jacobian_fn)
        if not np.all(np.isfinite(qdot)):
            qdot = np.zeros_like(q)
        return OrbitCommand(qdot, v_f, omega, f_origin, p)


def _vec3(v: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(v, dtype=float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be 3 finite values, got {arr.tolist()}")
    return arr


__all__ = ["FlangeFn", "OrbitCommand", "OrbitConfig", "TargetOrbit"]
