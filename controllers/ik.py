"""Velocity inverse kinematics of frame F with a null-space secondary task (paper eq. 5).

``qdot = J_m^+ xdot + (I - J_m^+ J_m) qdot_0`` with ``xdot = [v_f; omega_f]`` (world frame,
[m/s; rad/s]), ``J_m`` from :func:`controllers.frame_f.frame_f_jacobian`, ``J_m^+`` a damped
least-squares pseudoinverse (exact away from singularities) and ``qdot_0`` the gradient of a cost
that keeps the arm away from singularities and joint limits.  The whole vector is then scaled so
that no joint exceeds its speed limit.  MuJoCo-free: Jacobians in, joint velocities out.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from controllers.frame_f import frame_f_jacobian

JacobianFn = Callable[[np.ndarray], np.ndarray]
"""Maps joint positions q (n,) [rad] to a (6, n) Jacobian (world frame, rows [linear; angular])."""


# ----------------------------------------------------------------------------- damped inverse
@dataclass(frozen=True)
class Damping:
    """Variable damping of the least-squares inverse (Nakamura & Hanafusa 1986; Chiaverini 1997).

    ``lambda^2 = 0`` while the smallest singular value ``sigma_min >= singular_threshold``, else
    ``lambda^2 = (1 - (sigma_min / singular_threshold)^2) * max_damping^2``.  Defaults are chosen:
    the frame-F Jacobian of an iiwa 14 holding F 1.1 m ahead of the flange has a measured
    ``sigma_min`` of 0.11-0.13 at ordinary poses (home, and two poses 30-45 deg away), so a
    threshold of 0.05 leaves those poses undamped; ``max_damping`` 0.05 bounds ``||J^+||_2`` by
    ``1 / (2 * 0.05) = 10`` at an exact singularity.
    """

    singular_threshold: float = 0.05
    max_damping: float = 0.05

    def __post_init__(self) -> None:
        if not self.singular_threshold > 0.0:
            raise ValueError(f"singular_threshold must be > 0, got {self.singular_threshold}")
        if not self.max_damping > 0.0:
            raise ValueError(f"max_damping must be > 0, got {self.max_damping}")

    def lambda_sq(self, sigma_min: float) -> float:
        """Squared damping for a given smallest singular value."""
        if sigma_min >= self.singular_threshold:
            return 0.0
        ratio = sigma_min / self.singular_threshold
        return (1.0 - ratio * ratio) * self.max_damping**2


def dls_pinv(J: np.ndarray, damping: Damping | None = None) -> np.ndarray:
    """Damped least-squares pseudoinverse ``V diag(s / (s^2 + lambda^2)) U^T`` of a 2-D ``J``.

    Equal to the Moore-Penrose pseudoinverse ``J^T (J J^T)^-1`` (for full row rank) wherever the
    smallest singular value is at least ``damping.singular_threshold``.
    """
    damping = Damping() if damping is None else damping
    J = np.asarray(J, dtype=float)
    if J.ndim != 2 or 0 in J.shape:
        raise ValueError(f"J must be a non-empty 2-D matrix, got shape {J.shape}")
    if not np.all(np.isfinite(J)):
        raise ValueError("J must be finite, got NaN or inf entries")
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    lam_sq = damping.lambda_sq(float(s[-1]))
    inv_s = s / (s * s + lam_sq)
    return (Vt.T * inv_s) @ U.T


def nullspace_projector(J: np.ndarray, J_pinv: np.ndarray) -> np.ndarray:
    """``I - J^+ J`` (n, n): projects joint velocities onto the null space of ``J`` (m, n)."""
    J = np.asarray(J, dtype=float)
    J_pinv = np.asarray(J_pinv, dtype=float)
    if J.ndim != 2 or J_pinv.shape != (J.shape[1], J.shape[0]):
        raise ValueError(
            f"J_pinv must have shape {J.shape[::-1]} for J {J.shape}, got {J_pinv.shape}"
        )
    return np.eye(J.shape[1]) - J_pinv @ J


# ---------------------------------------------------------------------------- secondary task
MANIPULABILITY_GAIN = 1.0
"""Gain on grad w [rad/s per (unit of w per rad)]. Chosen: the measured |grad w| of an iiwa 14 at
home ([0, 45, 0, -90, 0, 0, 0] deg) is 0.078 per rad, so this gives about 4.5 deg/s before the
null-space projection."""

JOINT_LIMIT_GAIN = 4.0
"""Gain on the gradient of Liegeois' joint-limit cost [rad/s]. Chosen: at a joint limit the raw
gradient is 1 / (2 n range_i), i.e. 0.012-0.017 rad^-1 for the iiwa's 340 and 240 deg ranges, so
the pull is 2.8-3.9 deg/s, comparable with the manipulability term."""

FD_STEP_RAD = 1e-6
"""Central finite-difference step for grad w [rad] (chosen: truncation ~1e-12, round-off ~1e-10)."""


def manipulability(J: np.ndarray) -> float:
    """Yoshikawa's measure ``w = sqrt(det(J J^T))`` (0 at a singularity).

    For frame F it does not matter whether ``J_e`` or ``J_m`` is used: the twist transfer of
    eq. 3 is unit upper-triangular (determinant 1), so ``det(J_m J_m^T) = det(J_e J_e^T)``.
    """
    J = np.asarray(J, dtype=float)
    return float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))


def manipulability_gradient(
    q: np.ndarray, jacobian_fn: JacobianFn, step_rad: float = FD_STEP_RAD
) -> np.ndarray:
    """``d w / d q`` (n,) by central finite differences of ``manipulability(jacobian_fn(q))``."""
    q = np.asarray(q, dtype=float)
    grad = np.zeros(q.shape[0])
    for i in range(q.shape[0]):
        dq = np.zeros_like(q)
        dq[i] = step_rad
        w_plus = manipulability(jacobian_fn(q + dq))
        w_minus = manipulability(jacobian_fn(q - dq))
        grad[i] = (w_plus - w_minus) / (2.0 * step_rad)
    return grad


def joint_limit_gradient(q: np.ndarray, q_min: np.ndarray, q_max: np.ndarray) -> np.ndarray:
    """Gradient (n,) [1/rad] of Liegeois' (1977) ``H = -1/(2n) sum(((q - q_mid) / range)^2)``.

    Ascending it pulls every joint toward the middle of its range, harder for narrow ranges.
    """
    q, q_min, q_max = _joint_vectors(q, q_min, q_max)
    q_mid = 0.5 * (q_min + q_max)
    span = q_max - q_min
    return -(q - q_mid) / (q.shape[0] * span * span)


def secondary_gradient(
    q: np.ndarray,
    q_min: np.ndarray,
    q_max: np.ndarray,
    jacobian_fn: JacobianFn | None,
    *,
    manipulability_gain: float = MANIPULABILITY_GAIN,
    joint_limit_gain: float = JOINT_LIMIT_GAIN,
) -> np.ndarray:
    """``qdot_0`` (n,) [rad/s]: ascent of ``k_w w(q) + k_l H_liegeois(q)``.

    With ``jacobian_fn=None`` the manipulability term is left out (joint-limit term only).
    """
    q, q_min, q_max = _joint_vectors(q, q_min, q_max)
    qdot_0 = joint_limit_gain * joint_limit_gradient(q, q_min, q_max)
    if jacobian_fn is not None and manipulability_gain != 0.0:
        qdot_0 = qdot_0 + manipulability_gain * manipulability_gradient(q, jacobian_fn)
    return qdot_0


def scale_to_limits(qdot: np.ndarray, qdot_max: np.ndarray) -> np.ndarray:
    """Scale the whole ``qdot`` by one factor so that every ``|qdot_i| <= qdot_max_i``.

    Keeps the direction (never clips a single joint); unchanged if already within the limits.
    """
    qdot = np.asarray(qdot, dtype=float)
    qdot_max = np.broadcast_to(np.asarray(qdot_max, dtype=float), qdot.shape)
    if not np.all(qdot_max > 0.0):
        raise ValueError(f"qdot_max must be > 0 for every joint, got {qdot_max.tolist()}")
    if not np.all(np.isfinite(qdot)):
        raise ValueError(f"qdot must be finite, got {qdot.tolist()}")
    ratio = float(np.max(np.abs(qdot) / qdot_max))
    return qdot / ratio if ratio > 1.0 else qdot.copy()


def _joint_vectors(
    q: np.ndarray, q_min: np.ndarray, q_max: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    q = np.asarray(q, dtype=float)
    if q.ndim != 1:
        raise ValueError(f"q must be a 1-D joint vector, got shape {q.shape}")
    q_min = np.broadcast_to(np.asarray(q_min, dtype=float), q.shape)
    q_max = np.broadcast_to(np.asarray(q_max, dtype=float), q.shape)
    if not np.all(q_max > q_min):
        raise ValueError(
            f"q_max must exceed q_min for every joint, got q_min={q_min.tolist()}, "
            f"q_max={q_max.tolist()}"
        )
    return q, q_min, q_max


# -------------------------------------------------------------------------------- the solver
class VelocityIK(Protocol):
    """Joint velocities that realise a frame-F twist; Jacobians in, ``qdot`` (n,) [rad/s] out."""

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
    ) -> np.ndarray: ...


@dataclass(frozen=True)
class FrameFIK:
    """Eq. 5: damped pseudoinverse, Liegeois + manipulability null-space task, speed scaling."""

    damping: Damping = Damping()
    manipulability_gain: float = MANIPULABILITY_GAIN
    joint_limit_gain: float = JOINT_LIMIT_GAIN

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
        """``qdot`` [rad/s] for F's linear ``v_f`` [m/s] and angular ``omega_f`` [rad/s] (world).

        ``J_e`` (6, n) is the flange Jacobian at ``q`` and ``p`` [m] the E->F vector (world).
        ``jacobian_fn`` (q -> J_e or J_m) enables the manipulability term of ``qdot_0``.
        """
        q = np.asarray(q, dtype=float)
        J_m = frame_f_jacobian(J_e, p)
        if q.shape != (J_m.shape[1],):
            raise ValueError(f"q must have shape ({J_m.shape[1]},) to match J_e, got {q.shape}")
        xdot = np.concatenate([_vec3(v_f, "v_f"), _vec3(omega_f, "omega_f")])
        J_pinv = dls_pinv(J_m, self.damping)
        qdot_0 = secondary_gradient(
            q,
            q_min,
            q_max,
            jacobian_fn,
            manipulability_gain=self.manipulability_gain,
            joint_limit_gain=self.joint_limit_gain,
        )
        qdot = J_pinv @ xdot + nullspace_projector(J_m, J_pinv) @ qdot_0
        return scale_to_limits(qdot, qdot_max)


def _vec3(v: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(v, dtype=float)
    if arr.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {arr.shape}")
    return arr


def target_feedback(
    p_F_world_now: np.ndarray,
    p_target_measured: np.ndarray,
    gain: float,
    *,
    max_speed_mps: float | None = None,
) -> np.ndarray:
    """Linear velocity ``v_f`` [m/s] = ``gain`` [1/s] x (measured target - F's origin), world.

    Added to the escape command (whose ``v_f`` is otherwise 0) it keeps F's origin on the measured
    target when the bone moves.  ``max_speed_mps`` optionally caps its norm (direction kept).
    """
    if not (np.isfinite(gain) and gain >= 0.0):
        raise ValueError(f"gain must be finite and >= 0 [1/s], got {gain}")
    err = _vec3(p_target_measured, "p_target_measured") - _vec3(p_F_world_now, "p_F_world_now")
    v_f = gain * err
    if max_speed_mps is not None:
        if not max_speed_mps > 0.0:
            raise ValueError(f"max_speed_mps must be > 0 or None, got {max_speed_mps}")
        speed = float(np.linalg.norm(v_f))
        if speed > max_speed_mps:
            v_f = v_f * (max_speed_mps / speed)
    return v_f
