"""Velocity inverse kinematics of frame F with a null-space secondary task (paper eq. 5).

``qdot = J_m^+ xdot + (I - J_m^+ J_m) qdot_0`` with ``xdot = [v_f; omega_f]`` (world frame,
[m/s; rad/s]), ``J_m`` from :func:`controllers.frame_f.frame_f_jacobian`, ``J_m^+`` a damped
least-squares pseudoinverse (exact away from singularities) and ``qdot_0`` the gradient of a cost
that keeps the arm away from singularities and joint limits.  The whole vector is then scaled so
that no joint exceeds its speed limit.  MuJoCo-free: Jacobians in, joint velocities out.
"""

from __future__ import annotations

import math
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
    return _dls_pinv_sigma(J, damping)[0]


def _dls_pinv_sigma(J: np.ndarray, damping: Damping | None) -> tuple[np.ndarray, float]:
    """:func:`dls_pinv` and the smallest singular value of ``J``."""
    damping = Damping() if damping is None else damping
    J = np.asarray(J, dtype=float)
    if J.ndim != 2 or 0 in J.shape:
        raise ValueError(f"J must be a non-empty 2-D matrix, got shape {J.shape}")
    if not np.isfinite(J).all():
        raise ValueError("J must be finite, got NaN or inf entries")
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    sigma_min = float(s[-1])
    lam_sq = damping.lambda_sq(sigma_min)
    inv_s = s / (s * s + lam_sq)
    return (Vt.T * inv_s) @ U.T, sigma_min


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


def serial_manipulability_gradient(J: np.ndarray) -> np.ndarray:
    """``d w / d q`` (n,) of ``w = sqrt(det(J J^T))`` in closed form, from ``J`` alone.

    ``J`` (6, n) must be the geometric Jacobian (world frame, rows [linear; angular]) of a point
    fixed on the last link of a serial chain of revolute joints, columns ordered base to tip,
    ``J_i = [z_i x (p - o_i); z_i]``.  Then (the kinematic Hessian of a serial chain)
    ``dJ_j/dq_i = [z_i x J_v,j; z_i x z_j]`` for ``i < j``, ``[z_j x J_v,j; 0]`` for ``i = j`` and
    ``[z_j x J_v,i; 0]`` for ``i > j``, and ``dw/dq_i = w tr(J^+ dJ/dq_i)`` (Jacobi's formula for
    the derivative of a determinant).  Costs no forward kinematics, unlike
    :func:`manipulability_gradient`.  Returns zeros where ``w`` is 0 to round-off (at an exact
    singularity ``w`` is not differentiable).
    """
    J = np.asarray(J, dtype=float)
    if J.ndim != 2 or J.shape[0] != 6 or J.shape[1] < 1:
        raise ValueError(f"J must have shape (6, n), got {J.shape}")
    n = J.shape[1]
    A = J @ J.T
    try:
        w = float(np.linalg.cholesky(A).diagonal().prod())  # sqrt(det A) = prod diag(L)
    except np.linalg.LinAlgError:  # not positive definite: singular to round-off
        return np.zeros(n)
    if not w > 1e-12:
        return np.zeros(n)
    P = np.linalg.solve(A, J)  # (J^+)^T = A^-1 J: (6, n), column j is row j of J^+
    # tr(J^+ dJ_i) = sum_j <J^+[j], dJ_i[:, j]>; with the triple-product identity this is
    # z_i . (sum_{j>=i} Jv_j x Pv_j + sum_{j>i} z_j x Pw_j) + Jv_i . sum_{j<i} Pv_j x z_j,
    # evaluated column-wise on (3, n) blocks (numpy's per-call overhead dominates at n = 7)
    Jv, z = J[:3], J[3:]
    U = np.concatenate([Jv, z, P[:3]], axis=1)
    V = np.concatenate([P[:3], P[3:], z], axis=1)
    C = np.empty_like(U)
    C[0] = U[1] * V[2] - U[2] * V[1]
    C[1] = U[2] * V[0] - U[0] * V[2]
    C[2] = U[0] * V[1] - U[1] * V[0]
    a, b, c = C[:, :n], C[:, n: 2 * n], C[:, 2 * n:]
    tail = np.cumsum((a + b)[:, ::-1], axis=1)[:, ::-1] - b  # sum_{j>=i} a_j + sum_{j>i} b_j
    head = np.cumsum(c, axis=1) - c  # sum_{j<i} c_j
    return w * ((z * tail).sum(axis=0) + (Jv * head).sum(axis=0))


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
    q_min = np.asarray(q_min, dtype=float)
    q_max = np.asarray(q_max, dtype=float)
    if q_min.shape != q.shape:
        q_min = np.broadcast_to(q_min, q.shape)
    if q_max.shape != q.shape:
        q_max = np.broadcast_to(q_max, q.shape)
    if not (q_max > q_min).all():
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
    analytic_manipulability: bool = False
    """True: the manipulability term uses :func:`serial_manipulability_gradient` of ``J_e``
    (no ``jacobian_fn`` needed; measured ~40 us against ~300 us for the 14 finite-difference
    Jacobians of the iiwa); ``J_e`` must then be a serial chain's geometric
    flange Jacobian.  False: finite differences of ``jacobian_fn`` (left out if it is None)."""
    limit_margin_rad: float = 0.0
    """Joint-limit clamping (Baerlocher & Boulic 2004): a joint nearer than this to a limit [rad]
    whose velocity would take it nearer is locked (its column of ``J_m`` and its ``qdot_0``
    entry set to 0) and eq. 5 is solved again with the others, at most n times.  With one joint
    locked the other six still realise the twist exactly.  0 disables it."""
    position_priority: bool = False
    """True: F's linear velocity has priority over its angular velocity (Siciliano & Slotine 1991):
    ``qdot = J_p^+ v_f + (J_w P_p)^+ (omega_f - J_w J_p^+ v_f) + P qdot_0`` with
    ``P_p = I - J_p^+ J_p`` and ``P`` the projector onto the null space of both.  Where ``J_m`` has
    full row rank this is exactly eq. 5's ``J_m^+ xdot`` (both are the minimum-norm solution);
    where it has not (a singularity, or joints locked at their limits) the camera keeps F's
    origin on the target -- the aim -- and gives up rotation, instead of spreading the error."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.limit_margin_rad) and self.limit_margin_rad >= 0.0):
            raise ValueError(f"limit_margin_rad must be >= 0, got {self.limit_margin_rad}")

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
        qdot_0 = secondary_gradient(
            q,
            q_min,
            q_max,
            None if self.analytic_manipulability else jacobian_fn,
            manipulability_gain=self.manipulability_gain,
            joint_limit_gain=self.joint_limit_gain,
        )
        if self.analytic_manipulability and self.manipulability_gain != 0.0:
            qdot_0 = qdot_0 + self.manipulability_gain * serial_manipulability_gradient(J_e)
        qdot = self._solve_once(J_m, xdot, qdot_0)
        if self.limit_margin_rad > 0.0:
            qdot = self._clamped(q, J_m, xdot, qdot, qdot_0, q_min, q_max)
        return scale_to_limits(qdot, qdot_max)

    def _clamped(
        self,
        q: np.ndarray,
        J_m: np.ndarray,
        xdot: np.ndarray,
        qdot: np.ndarray,
        qdot_0: np.ndarray,
        q_min: np.ndarray,
        q_max: np.ndarray,
    ) -> np.ndarray:
        q, q_min, q_max = _joint_vectors(q, q_min, q_max)
        m = self.limit_margin_rad
        near_low, near_high = q - q_min < m, q_max - q < m
        locked = np.zeros(q.shape[0], dtype=bool)
        for _ in range(q.shape[0]):
            toward = (near_low & (qdot < 0.0)) | (near_high & (qdot > 0.0))
            new = toward & ~locked
            if not new.any():
                break
            locked |= new
            J_c = J_m.copy()
            J_c[:, locked] = 0.0
            qdot = self._solve_once(J_c, xdot, np.where(locked, 0.0, qdot_0))
            qdot[locked] = 0.0  # exactly (the solve leaves round-off of ~1e-17 there)
        return qdot

    def _solve_once(self, J: np.ndarray, xdot: np.ndarray, qdot_0: np.ndarray) -> np.ndarray:
        """Eq. 5 (or its position-first form) for one Jacobian.  Where ``J`` is undamped (full
        row rank, sigma_min >= the damping threshold) both forms give the same, minimum-norm
        solution, so the cheaper eq. 5 is used."""
        J_pinv, sigma_min = _dls_pinv_sigma(J, self.damping)
        if not self.position_priority or sigma_min >= self.damping.singular_threshold:
            return J_pinv @ xdot + nullspace_projector(J, J_pinv) @ qdot_0
        J_p, J_w = J[:3], J[3:]
        Jp_pinv = dls_pinv(J_p, self.damping)
        P_p = nullspace_projector(J_p, Jp_pinv)
        q_lin = Jp_pinv @ xdot[:3]
        J_wp = J_w @ P_p
        Jwp_pinv = dls_pinv(J_wp, self.damping)
        P = P_p - Jwp_pinv @ J_wp
        return q_lin + Jwp_pinv @ (xdot[3:] - J_w @ q_lin) + P @ qdot_0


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


# ------------------------------------------------------------------------------ selection
IK_NAMES: tuple[str, ...] = ("mink", "pinv")
"""Selectable frame-F IK variants: "pinv" (eq. 5, :class:`FrameFIK`) and "mink" (a QP,
:class:`controllers.ik_mink.MinkFrameFIK`)."""


PINV_LIMIT_MARGIN_RAD = math.radians(3.0)
"""Clamping margin of ``make_ik("pinv")`` [rad].  Chosen: the simulator stops commands 1 deg inside
the limits and the servo trails the command by up to ~1 deg at escape speeds, so clamping at
3 deg leaves the joint room to stop before the command is clipped (a clipped joint moves F)."""


def make_ik(name: str, **kwargs) -> VelocityIK:
    """The frame-F IK called ``name`` (one of ``IK_NAMES``); ``kwargs`` go to its constructor.

    ``"pinv"`` is :class:`FrameFIK` with the closed-form manipulability gradient, joint-limit
    clamping at ``PINV_LIMIT_MARGIN_RAD`` and position priority;
    ``"mink"`` is :class:`controllers.ik_mink.MinkFrameFIK` (mink is imported only then).
    """
    if name == "pinv":
        kwargs.setdefault("analytic_manipulability", True)
        kwargs.setdefault("limit_margin_rad", PINV_LIMIT_MARGIN_RAD)
        kwargs.setdefault("position_priority", True)
        return FrameFIK(**kwargs)
    if name == "mink":
        from controllers.ik_mink import MinkFrameFIK

        return MinkFrameFIK(**kwargs)
    raise ValueError(f"unknown IK '{name}'; allowed: {', '.join(IK_NAMES)}")
