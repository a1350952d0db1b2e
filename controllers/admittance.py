"""Joint admittance driven by the sensed external torque, projected about the target (eq. 6-8).

Each joint is a pure damper: ``qdot = Y * tau_ext`` (eq. 6) with ``Y`` [rad/(N·m·s)] per joint and
``tau_ext`` from :mod:`controllers.torque_estimate` (encoders and torque sensors only). In
``projected`` mode the command is ``P qdot`` with ``P = I - J_m1^+ J_m1`` (eq. 8), ``J_m1`` the
linear rows of frame F's Jacobian ``J_m`` (eq. 4), so F's origin does not move and every push
turns the camera about the target. ``free`` mode is eq. 6 alone. F is fixed in the flange E, its
origin put on the target estimate at the controller's first tick.

Order of operations in :meth:`AdmittanceController.step` (all joint vectors [rad/s]):

1. ``qdot_hands = Y * tau_ext``, projected by ``P`` in ``projected`` mode.
2. Composition with an escape command (:func:`compose_with_escape`): the two add up, and where
   they disagree about leaving the cone the escape wins: the part of the hands' command that would
   turn the camera toward the obstacle is removed (inside the projected space, so F still holds).
3. F hold (``projected`` only): ``J_m1^+ v_f`` with ``v_f = k (target - F's origin)`` from the
   encoders, capped, so servo lag and compliance do not leave F off the target.
4. Joint limits (:func:`limit_locks`, :func:`lock_correction`): a joint that the command would
   carry past ``limit - limit_margin_rad`` within one tick is stopped, the rest of the command
   changed as little as possible with F's velocity kept; so a push stops at the limit.
5. The whole vector is scaled (direction kept) to the joint speed limits, then so that the
   camera's Cartesian speed is at most ``camera_speed_max_mps`` (250 mm/s: the reduced speed of
   ISO 10218-1 for hand guiding).
6. Friction feed-forward (optional, :class:`ServoModel`): the servo set-point is led by
   ``f_c tanh(qdot / v_s) / k_p`` so the stiff position servos break the joints' Coulomb friction
   together instead of one after another (stick-slip that moved F by several mm/s, measured).

MuJoCo-free: the robot's kinematics come in as a callable, ``q -> (T_B_E, J_E)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from controllers.ik import Damping, dls_pinv
from controllers.torque_estimate import ExternalTorqueEstimator, TorqueEstimate

MODES = ("projected", "free")

CAMERA_SPEED_MAX_MPS = 0.25
"""Camera Cartesian speed cap [m/s]: 250 mm/s, the reduced speed of ISO 10218-1 (5.6.3) that
applies to hand guiding."""

LIMIT_MARGIN_RAD = math.radians(2.0)
"""Joints stop this far inside their limits [rad]. Chosen: 1 deg outside the simulator's own
command clip (1 deg inside the limits), so the admittance stops a joint before the servo target
is clipped (a clipped joint would let F's origin move)."""

DEFAULT_ADMITTANCE = (0.048, 0.048, 0.087, 0.087, 0.094, 0.256, 0.256)
"""Default ``Y`` [rad/(N·m·s)], tuned by the experiment in docs/admittance.md
(``benchmarks/admittance.py --tuning``). The shape is inverse to the joints' rated torques
(320, 320, 176, 176 | 110, 40, 40 N·m, DESIGN.md §6), so a push that loads joints to the same
fraction of their rating moves them equally fast; joints 1-4 are scaled x3 and the wrist 5-7 x2
from ``20.5 rad/s / tau_max`` (the ``1/tau_max`` vector with ``Y_1 = 0.016``). Measured with the
default profile: camera rotation 28.7 deg, F's origin speed <= 3.9 mm/s (4 seeds), and in free
mode the same push takes the target out of view; x4 on joints 1-4 reaches 4.5 mm/s."""

TARGET_GAIN_PER_S = 10.0
"""Gain [1/s] of the feedback that keeps F's origin on the target estimate (projected mode).
Chosen (docs/admittance.md): the servos lag the command by ~27 ms (kv/kp of the iiwa MJCF), so a
loop gain of 10/s keeps 0.27 rad of phase margin loss small; measured F speed peak 3.4 mm/s
against 9.1 mm/s without it (with the friction feed-forward)."""

TARGET_SPEED_MAX_MPS = 0.005
"""Cap on that feedback's own F velocity [m/s] (chosen: well inside the 5 mm/s F-speed target)."""

TARGET_DEADBAND_M = 1e-5
"""F-hold feedback acts on the part of the offset beyond this [m] (soft deadband; chosen: far
above the round-off of anchoring F, ~1e-16 m, far below the measured 0.25 mm transient offsets),
so a robot at rest gets an exactly zero command."""

FRICTION_SMOOTHING_RAD_S = 0.001
"""Joint speed [rad/s] over which the friction feed-forward turns on (tanh); chosen from the
sweep in docs/admittance.md (1 mrad/s: F speed peak 3.4 mm/s, 2 mrad/s: 3.7, 5 mrad/s: 5.0)."""

FlangeFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
"""``q [rad] -> (T_B_E (4, 4), J_E (6, n) [linear; angular])`` of the flange, base frame B."""


# ----------------------------------------------------------------------------- configuration
def validate_admittance(values, n: int = 7) -> tuple[float, ...]:
    """``values`` as a tuple of ``n`` finite, non-negative admittances [rad/(N·m·s)]."""
    try:
        vals = [float(v) for v in values]
    except (TypeError, ValueError):
        raise ValueError(f"admittance must be {n} numbers in rad/(N*m*s), got {values!r}") from None
    if len(vals) != n:
        raise ValueError(f"admittance needs {n} values (one per joint), got {len(vals)}")
    for i, v in enumerate(vals):
        if not (math.isfinite(v) and v >= 0.0):
            raise ValueError(f"admittance[{i}] = {v} rad/(N*m*s) must be a finite number >= 0")
    return tuple(vals)


@dataclass(frozen=True)
class AdmittanceConfig:
    """Admittance ``Y`` [rad/(N·m·s)] per joint, mode, caps and limits (see the module doc)."""

    admittance: tuple[float, ...] = DEFAULT_ADMITTANCE
    mode: str = "projected"
    camera_speed_max_mps: float = CAMERA_SPEED_MAX_MPS
    limit_margin_rad: float = LIMIT_MARGIN_RAD
    control_dt_s: float = 0.01
    target_gain_per_s: float = TARGET_GAIN_PER_S
    target_speed_max_mps: float = TARGET_SPEED_MAX_MPS
    damping: Damping = field(default_factory=Damping)

    def __post_init__(self) -> None:
        object.__setattr__(self, "admittance",
                           validate_admittance(self.admittance, len(self.admittance)))
        if self.mode not in MODES:
            raise ValueError(f"unknown admittance mode '{self.mode}'; allowed: {', '.join(MODES)}")
        if not (math.isfinite(self.camera_speed_max_mps) and self.camera_speed_max_mps > 0):
            raise ValueError(
                f"camera_speed_max_mps {self.camera_speed_max_mps} m/s must be a positive number")
        if not (math.isfinite(self.limit_margin_rad) and self.limit_margin_rad >= 0):
            raise ValueError(
                f"limit_margin_rad {self.limit_margin_rad} rad must be a finite number >= 0")
        if not (math.isfinite(self.control_dt_s) and self.control_dt_s > 0):
            raise ValueError(f"control_dt_s {self.control_dt_s} s must be a positive number")
        if not (math.isfinite(self.target_gain_per_s) and self.target_gain_per_s >= 0):
            raise ValueError(
                f"target_gain_per_s {self.target_gain_per_s} 1/s must be a finite number >= 0")
        if not (math.isfinite(self.target_speed_max_mps) and self.target_speed_max_mps > 0):
            raise ValueError(
                f"target_speed_max_mps {self.target_speed_max_mps} m/s must be a positive number")


# ----------------------------------------------------------------------------- pure math
def admittance_velocity(admittance: np.ndarray, tau_ext_nm: np.ndarray) -> np.ndarray:
    """Eq. 6: ``qdot = Y * tau_ext`` elementwise [rad/s]."""
    return np.asarray(admittance, dtype=float) * np.asarray(tau_ext_nm, dtype=float)


def constrained_projector(A: np.ndarray, damping: Damping | None = None) -> np.ndarray:
    """``I - A^+ A`` (n, n) with the damped pseudoinverse: the motions that leave ``A x`` at 0."""
    A = np.asarray(A, dtype=float)
    if A.ndim != 2 or A.shape[0] == 0:
        raise ValueError(f"A must be a non-empty 2-D matrix, got shape {A.shape}")
    return np.eye(A.shape[1]) - dls_pinv(A, damping) @ A


def target_projector(J_m: np.ndarray, damping: Damping | None = None) -> np.ndarray:
    """Eq. 8: ``P = I - J_m1^+ J_m1``, ``J_m1 = J_m[:3]`` (F's linear rows). ``J_m1 P = 0`` and
    ``P^2 = P`` hold exactly wherever the damping is off (``sigma_min >= threshold``)."""
    J_m = np.asarray(J_m, dtype=float)
    if J_m.ndim != 2 or J_m.shape[0] != 6:
        raise ValueError(f"J_m must have shape (6, n), got {J_m.shape}")
    return constrained_projector(J_m[:3], damping)


def cone_closing_row(J_cam_lin: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row ``c`` (n,) with ``c . qdot = d/dt (a_hat . b_hat)`` for a still obstacle and target.

    ``a`` = camera - target, ``b`` = obstacle - target [m] (base frame); ``J_cam_lin`` (3, n) is the
    camera point's linear Jacobian. ``c . qdot > 0`` closes the angle between ``a`` and ``b``
    (moves the camera toward the obstacle), ``< 0`` opens it (leaves the cone).
    """
    J = np.asarray(J_cam_lin, dtype=float)
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if J.ndim != 2 or J.shape[0] != 3 or a.shape != (3,) or b.shape != (3,):
        raise ValueError(f"need J_cam_lin (3, n), a (3,), b (3,); got {J.shape}, {a.shape}, "
                         f"{b.shape}")
    if na == 0.0 or nb == 0.0:
        raise ValueError("a (camera - target) and b (obstacle - target) must be non-zero")
    a_hat, b_hat = a / na, b / nb
    # d(a_hat)/dt = (I - a_hat a_hat^T) a_dot / |a|, a_dot = J_cam_lin qdot
    return J.T @ ((b_hat - a_hat * float(a_hat @ b_hat)) / na)


def compose_with_escape(qdot_hands: np.ndarray, qdot_escape: np.ndarray,
                        closing_row: np.ndarray, projector: np.ndarray | None = None,
                        tol: float = 1e-12) -> np.ndarray:
    """Escape + hands, the escape winning when the two disagree about leaving the cone.

    Rule (pure): with ``c = closing_row`` (:func:`cone_closing_row`), the escape is active when
    ``qdot_escape`` is non-zero. If it is, and the hands would close the angle to the obstacle
    (``c . qdot_hands > 0``), that part of the hands' command is removed along ``d = P c`` (``P`` =
    ``projector``, identity if None, so the result stays in the projected space):
    ``qdot_hands' = qdot_hands - (c . qdot_hands) / (c . d) * d``, giving ``c . qdot_hands' = 0``.
    If ``c . d <= tol`` the hands' command is dropped. Otherwise (escape idle, or the hands also
    open the angle) the hands' command is kept as is. Returns ``qdot_escape + qdot_hands'``, whose
    closing rate is never above the escape's own.
    """
    qh = np.asarray(qdot_hands, dtype=float)
    qe = np.asarray(qdot_escape, dtype=float)
    c = np.asarray(closing_row, dtype=float)
    if qh.shape != qe.shape or c.shape != qh.shape or qh.ndim != 1:
        raise ValueError(f"qdot_hands {qh.shape}, qdot_escape {qe.shape} and closing_row "
                         f"{c.shape} must be vectors of one length")
    if not np.any(qe):
        return qh.copy()
    closing = float(c @ qh)
    if closing <= 0.0:
        return qe + qh
    d = c if projector is None else np.asarray(projector, dtype=float) @ c
    cd = float(c @ d)
    if cd <= tol:
        return qe.copy()
    return qe + (qh - (closing / cd) * d)


def limit_locks(q: np.ndarray, qdot: np.ndarray, q_min: np.ndarray, q_max: np.ndarray,
                margin_rad: float, dt_s: float) -> np.ndarray:
    """Joints (bool mask) that ``qdot`` would carry past ``[q_min + margin, q_max - margin]``
    within ``dt_s``, moving outward (a joint already outside and moving back is not locked)."""
    q = np.asarray(q, dtype=float)
    qdot = np.asarray(qdot, dtype=float)
    nxt = q + qdot * dt_s
    lo = np.asarray(q_min, dtype=float) + margin_rad
    hi = np.asarray(q_max, dtype=float) - margin_rad
    return ((nxt > hi) & (qdot > 0.0)) | ((nxt < lo) & (qdot < 0.0))


def speed_cap_scale(qdot: np.ndarray, J_point_lin: np.ndarray, speed_max_mps: float) -> float:
    """Factor in (0, 1] that brings the point's speed ``|J_point_lin qdot|`` to <= the cap."""
    speed = float(np.linalg.norm(np.asarray(J_point_lin, dtype=float) @ qdot))
    return 1.0 if speed <= speed_max_mps else speed_max_mps / speed


def friction_feedforward(qdot_rad_s: np.ndarray, servo: ServoModel) -> np.ndarray:
    """Servo set-point offset [rad] that makes a position servo deliver the joints' Coulomb
    friction ahead of the motion: ``f_c tanh(qdot / v_s) / k_p`` per joint (0 at rest)."""
    qdot = np.asarray(qdot_rad_s, dtype=float)
    return servo.friction * np.tanh(qdot / servo.smoothing_rad_s) / servo.stiffness


def lock_correction(qdot: np.ndarray, locked: np.ndarray, J_keep: np.ndarray | None,
                    damping: Damping | None = None) -> np.ndarray:
    """``qdot`` with the ``locked`` joints stopped, changed as little as possible (least squares)
    while ``J_keep qdot`` (F's linear velocity; None in free mode) stays what it was:
    ``qdot - A^+ [0; qdot_locked]`` with ``A = [J_keep; E_locked]``."""
    qdot = np.asarray(qdot, dtype=float)
    E = np.eye(qdot.shape[0])[locked]
    if J_keep is None:
        A, rhs = E, qdot[locked]
    else:
        A = np.vstack([J_keep, E])
        rhs = np.concatenate([np.zeros(J_keep.shape[0]), qdot[locked]])
    out = qdot - dls_pinv(A, damping) @ rhs
    out[locked] = 0.0  # exact (the damped inverse leaves ~1e-16)
    return out


def _point_jacobian(J_E: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Linear Jacobian (3, n) of the point ``r`` [m] (world) away from E's origin: the linear rows
    of :func:`controllers.frame_f.frame_f_jacobian`, ``v = v_e + omega x r``, without its checks
    (the controller calls it twice per tick)."""
    x, y, z = float(r[0]), float(r[1]), float(r[2])
    skew_r = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return J_E[:3] - skew_r @ J_E[3:]


def _dls_pinv_wide(J: np.ndarray, damping: Damping) -> np.ndarray:
    """:func:`controllers.ik.dls_pinv` for a wide, full-row-rank ``J`` (m < n), through the
    m x m Gram matrix: ``J^T (J J^T + lambda^2 I)^-1`` equals ``V diag(s/(s^2+lambda^2)) U^T``
    with the same ``lambda^2(sigma_min)``; about 3x cheaper than the SVD for a 3 x 7 ``J``."""
    G = J @ J.T
    sigma_min = math.sqrt(max(float(np.linalg.eigvalsh(G)[0]), 0.0))
    lam_sq = damping.lambda_sq(sigma_min)
    if lam_sq:
        G = G + lam_sq * np.eye(G.shape[0])
    return np.linalg.solve(G, J).T


# ----------------------------------------------------------------------------- the controller
@dataclass(frozen=True)
class ServoModel:
    """The joint position servo and joint friction as the robot's controller knows them: servo
    stiffness ``k_p`` [N·m/rad] (its own gains) and Coulomb friction ``f_c`` [N·m] (its friction
    model), per joint; ``smoothing_rad_s`` [rad/s] rounds the friction's sign at rest."""

    stiffness_nm_per_rad: tuple[float, ...]
    friction_nm: tuple[float, ...]
    smoothing_rad_s: float = FRICTION_SMOOTHING_RAD_S

    def __post_init__(self) -> None:
        if len(self.stiffness_nm_per_rad) != len(self.friction_nm):
            raise ValueError(f"stiffness_nm_per_rad ({len(self.stiffness_nm_per_rad)}) and "
                             f"friction_nm ({len(self.friction_nm)}) need one value per joint")
        for i, k in enumerate(self.stiffness_nm_per_rad):
            if not (math.isfinite(k) and k > 0):
                raise ValueError(f"stiffness_nm_per_rad[{i}] = {k} must be a positive number")
        for i, f in enumerate(self.friction_nm):
            if not (math.isfinite(f) and f >= 0):
                raise ValueError(f"friction_nm[{i}] = {f} N*m must be a finite number >= 0")
        if not (math.isfinite(self.smoothing_rad_s) and self.smoothing_rad_s > 0):
            raise ValueError(f"smoothing_rad_s {self.smoothing_rad_s} must be a positive number")

    @property
    def stiffness(self) -> np.ndarray:
        return np.asarray(self.stiffness_nm_per_rad, dtype=float)

    @property
    def friction(self) -> np.ndarray:
        return np.asarray(self.friction_nm, dtype=float)


@dataclass(frozen=True)
class EscapeInput:
    """An escape command to compose with: ``qdot`` [rad/s] and the obstacle point [m], base B."""

    qdot: np.ndarray
    obstacle_base_m: np.ndarray


@dataclass(frozen=True)
class AdmittanceCommand:
    """One tick's output. ``qdot`` [rad/s] is what to send to the servos; the rest explains it."""

    qdot: np.ndarray  # qdot_motion plus the friction feed-forward's set-point change
    qdot_motion: np.ndarray  # the commanded joint motion (hands, escape, F hold, limits, caps)
    qdot_hands: np.ndarray  # Y * tau_ext (eq. 6), before projection [rad/s]
    tau_ext: TorqueEstimate
    locked: np.ndarray  # joints stopped at their limit (bool)
    joint_speed_scale: float  # 1 unless the joint speed limits scaled the command
    camera_speed_scale: float  # 1 unless the camera speed cap scaled the command
    camera_speed_mps: float  # the camera speed the motion command asks for
    target_offset_m: float  # |target estimate - F's origin| from the encoders


class AdmittanceController:
    """Eq. 6-8 on one arm, from encoders and torque sensors (see the module docstring).

    ``flange_fn`` is the robot's kinematic model, ``estimator`` the external-torque estimator
    (it calibrates on its first ticks: keep the hands off), ``p_flange_cam_m`` the camera's
    position in the flange frame E [m] (hand-eye estimate; used for the camera speed cap and the
    cone geometry), limits in [rad] and [rad/s]; ``servo`` enables the friction feed-forward.
    F is anchored in the flange at the first :meth:`step`, on the target estimate given then.
    """

    def __init__(self, config: AdmittanceConfig, flange_fn: FlangeFn,
                 estimator: ExternalTorqueEstimator, *, q_min: np.ndarray, q_max: np.ndarray,
                 qdot_max: np.ndarray, p_flange_cam_m: np.ndarray,
                 servo: ServoModel | None = None) -> None:
        n = len(config.admittance)
        if estimator.n != n:
            raise ValueError(f"estimator has {estimator.n} joints, admittance {n}")
        if servo is not None and len(servo.friction_nm) != n:
            raise ValueError(f"servo model has {len(servo.friction_nm)} joints, admittance {n}")
        self.config = config
        self.n = n
        self._flange = flange_fn
        self.estimator = estimator
        self.servo = servo
        self._Y = np.asarray(config.admittance, dtype=float)
        self.q_min = np.broadcast_to(np.asarray(q_min, dtype=float), (n,)).copy()
        self.q_max = np.broadcast_to(np.asarray(q_max, dtype=float), (n,)).copy()
        self.qdot_max = np.broadcast_to(np.asarray(qdot_max, dtype=float), (n,)).copy()
        self.p_flange_cam_m = np.asarray(p_flange_cam_m, dtype=float)
        if self.p_flange_cam_m.shape != (3,):
            raise ValueError(
                f"p_flange_cam_m must have shape (3,), got {self.p_flange_cam_m.shape}")
        self.p_flange_F_m: np.ndarray | None = None  # F's origin in E, set at the first step
        self._ff_prev = np.zeros(n)

    def step(self, q: np.ndarray, qdot: np.ndarray, tau_measured: np.ndarray,
             target_base_m: np.ndarray, escape: EscapeInput | None = None) -> AdmittanceCommand:
        """One control tick: encoders ``q`` [rad], ``qdot`` [rad/s], sensors ``tau_measured``
        [N·m], and the target estimate in the base frame [m]."""
        cfg = self.config
        tau = self.estimator.update(q, qdot, tau_measured)
        q = np.asarray(q, dtype=float)
        target = np.asarray(target_base_m, dtype=float)
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            raise ValueError(
                f"target_base_m must be 3 finite values, got {np.shape(target_base_m)}")
        T_B_E, J_E = self._flange(q)
        R, p_E = T_B_E[:3, :3], T_B_E[:3, 3]
        if self.p_flange_F_m is None:
            self.p_flange_F_m = R.T @ (target - p_E)
        p = R @ self.p_flange_F_m
        J_m1 = _point_jacobian(J_E, p)  # = frame_f_jacobian(J_E, p)[:3], eq. 4
        r_cam = R @ self.p_flange_cam_m
        J_cam = _point_jacobian(J_E, r_cam)
        offset = target - (p_E + p)
        projected = cfg.mode == "projected"

        qdot_hands = admittance_velocity(self._Y, tau.value)
        if projected:
            J_pinv = _dls_pinv_wide(J_m1, cfg.damping)
            P = np.eye(self.n) - J_pinv @ J_m1  # eq. 8
            cmd = P @ qdot_hands
        else:
            P = None
            cmd = qdot_hands
        if escape is not None:
            a = p_E + r_cam - target
            b = np.asarray(escape.obstacle_base_m, dtype=float) - target
            cmd = compose_with_escape(cmd, escape.qdot, cone_closing_row(J_cam, a, b), P)
        err = float(np.linalg.norm(offset))
        if projected and cfg.target_gain_per_s > 0.0 and err > TARGET_DEADBAND_M:
            speed = min(cfg.target_gain_per_s * (err - TARGET_DEADBAND_M),
                        cfg.target_speed_max_mps)
            cmd = cmd + J_pinv @ (offset * (speed / err))

        locked = np.zeros(self.n, dtype=bool)
        for _ in range(self.n):
            new = limit_locks(q, cmd, self.q_min, self.q_max, cfg.limit_margin_rad,
                              cfg.control_dt_s) & ~locked
            if not new.any():
                break
            locked |= new
            cmd = lock_correction(cmd, locked, J_m1 if projected else None, cfg.damping)

        ratio = float(np.max(np.abs(cmd) / self.qdot_max))  # = scale_to_limits, inlined
        joint_scale = 1.0 if ratio <= 1.0 else 1.0 / ratio
        scaled = cmd * joint_scale
        cam_scale = speed_cap_scale(scaled, J_cam, cfg.camera_speed_max_mps)
        motion = scaled * cam_scale
        send = motion
        if self.servo is not None:
            ff = friction_feedforward(motion, self.servo)
            send = motion + (ff - self._ff_prev) / cfg.control_dt_s
            self._ff_prev = ff
        return AdmittanceCommand(
            qdot=send,
            qdot_motion=motion,
            qdot_hands=qdot_hands,
            tau_ext=tau,
            locked=locked,
            joint_speed_scale=joint_scale,
            camera_speed_scale=cam_scale,
            camera_speed_mps=float(np.linalg.norm(J_cam @ motion)),
            target_offset_m=err,
        )
