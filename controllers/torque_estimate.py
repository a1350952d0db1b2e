"""External joint torque from the joint torque sensors, as a real iiwa estimates it (issue 5).

Inputs are what the robot has: encoder positions ``q`` [rad] and velocities ``qdot`` [rad/s], and
the torque sensors' readings ``tau_measured`` [N·m]. The robot's own dynamic model is injected as
``drive_torque_fn(q, qdot, qddot)``: the drive torque the model predicts for that motion with no
external load (gravity, Coriolis/centrifugal, inertia, and whatever the drive must overcome besides,
e.g. the joint damping and friction of the model; see docs/admittance.md).

Sign convention. The sensors read the drive torque (MuJoCo's actuator force: positive drives the
joint in its positive direction). A hand that pushes with the joint torque ``J^T f`` is resisted by
the drive, which then delivers ``tau_model - J^T f``. We define

    tau_ext = tau_model - tau_measured            (= J^T f when the model is exact)

i.e. the issue's "measured minus model" with the sign flipped, so that ``tau_ext`` is the torque
the hands apply to the joints and an admittance ``qdot = Y * tau_ext`` moves *with* the push.

Pipeline per control tick: ``qddot`` by a backward difference of encoder velocities; raw estimate
``tau_model - tau_measured``; minus the bias found at start-up (hands off, averaged over
``calibration_s``); a first-order low-pass (time constant ``filter_time_constant_s``); a soft
deadband (``|x| - w`` kept with its sign, 0 inside; continuous, so a damper driven by it has no
jump at the threshold).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

DriveTorqueFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""``(q [rad], qdot [rad/s], qddot [rad/s^2]) -> drive torque [N·m]`` of the robot's model."""

FILTER_TIME_CONSTANT_S = 0.02
"""Low-pass time constant [s]. Chosen (docs/admittance.md, measured): it halves the sensor noise
(0.1 -> 0.049 N·m rms at 100 Hz) while its lag (20 ms) is short against a hand's force ramp
(0.05-0.4 s): the hands' command ends within one 10 ms tick after the force does."""

DEADBAND_NM = 0.5
"""Soft deadband [N·m] on every joint. Chosen from measurements (docs/admittance.md): hands off,
the filtered estimate peaks at 0.22 N·m over 10 s (3 seeds; rms 0.049 N·m), and while a joint
stands still its Coulomb friction (frictionloss 0.1-0.3 N·m in the iiwa MJCF) holds an unknown
part of any load, an error the model cannot remove; 0.5 N·m clears both with margin."""

CALIBRATION_S = 1.0
"""Hands-off bias calibration at start-up [s]: 100 samples at 100 Hz average the 0.1 N·m sensor
noise down to 0.01 N·m (the issue asks for 0.5-1 s)."""


def soft_deadband(x: np.ndarray, width: np.ndarray | float) -> np.ndarray:
    """``sign(x) * max(|x| - width, 0)`` elementwise: zero inside the band, continuous outside."""
    x = np.asarray(x, dtype=float)
    return np.sign(x) * np.maximum(np.abs(x) - width, 0.0)


def lowpass_coefficient(dt_s: float, time_constant_s: float) -> float:
    """Exact discrete first-order low-pass weight ``1 - exp(-dt / T)``; 1 (no filter) for T = 0."""
    if time_constant_s == 0.0:
        return 1.0
    return 1.0 - math.exp(-dt_s / time_constant_s)


@dataclass(frozen=True)
class TorqueEstimatorConfig:
    """Filtering of the external torque estimate. ``deadband_nm``: one value or one per joint."""

    control_dt_s: float = 0.01
    filter_time_constant_s: float = FILTER_TIME_CONSTANT_S
    deadband_nm: float | tuple[float, ...] = DEADBAND_NM
    calibration_s: float = CALIBRATION_S

    def __post_init__(self) -> None:
        if not (math.isfinite(self.control_dt_s) and self.control_dt_s > 0.0):
            raise ValueError(f"control_dt_s {self.control_dt_s} s must be a positive number")
        if not (math.isfinite(self.filter_time_constant_s) and self.filter_time_constant_s >= 0):
            raise ValueError(
                f"filter_time_constant_s {self.filter_time_constant_s} s must be a number >= 0")
        if not (math.isfinite(self.calibration_s) and self.calibration_s > 0.0):
            raise ValueError(f"calibration_s {self.calibration_s} s must be a positive number")
        band = np.atleast_1d(np.asarray(self.deadband_nm, dtype=float))
        for i, w in enumerate(band):
            if not (math.isfinite(w) and w >= 0.0):
                raise ValueError(f"deadband_nm[{i}] = {w} N*m must be a finite number >= 0")

    @property
    def calibration_ticks(self) -> int:
        return max(1, int(round(self.calibration_s / self.control_dt_s)))


@dataclass(frozen=True)
class TorqueEstimate:
    """One tick of the estimator [N·m]: ``raw`` = model - measured (bias not removed),
    ``filtered`` = low-passed, bias removed; ``value`` = ``filtered`` after the deadband (what the
    admittance uses; zeros while calibrating)."""

    raw: np.ndarray
    filtered: np.ndarray
    value: np.ndarray
    calibrated: bool


class ExternalTorqueEstimator:
    """``tau_ext`` from encoders and joint torque sensors; see the module docstring.

    The first ``config.calibration_ticks`` updates are the start-up calibration: the hands must be
    off; their mean raw estimate becomes the bias and the output stays zero meanwhile.
    """

    def __init__(self, drive_torque_fn: DriveTorqueFn, n_joints: int = 7,
                 config: TorqueEstimatorConfig | None = None) -> None:
        self.config = config or TorqueEstimatorConfig()
        self._model = drive_torque_fn
        self.n = int(n_joints)
        band = np.asarray(self.config.deadband_nm, dtype=float)
        if band.ndim and band.shape != (self.n,):
            raise ValueError(f"deadband_nm needs 1 or {self.n} values, got {band.size}")
        self._band = np.broadcast_to(band, (self.n,)).copy()
        self._alpha = lowpass_coefficient(self.config.control_dt_s,
                                          self.config.filter_time_constant_s)
        self.reset()

    def reset(self) -> None:
        """Forget everything, including the bias: the next updates calibrate again."""
        self._qdot_prev: np.ndarray | None = None
        self._sum = np.zeros(self.n)
        self._count = 0
        self.bias_nm: np.ndarray | None = None
        self._filtered = np.zeros(self.n)

    @property
    def calibrated(self) -> bool:
        return self.bias_nm is not None

    def update(self, q: np.ndarray, qdot: np.ndarray, tau_measured: np.ndarray) -> TorqueEstimate:
        """One control tick with encoder ``q`` [rad], ``qdot`` [rad/s] and sensor torques [N·m]."""
        q = self._vector(q, "q")
        qdot = self._vector(qdot, "qdot")
        tau_measured = self._vector(tau_measured, "tau_measured")
        if self._qdot_prev is None:
            qddot = np.zeros(self.n)
        else:
            qddot = (qdot - self._qdot_prev) / self.config.control_dt_s
        self._qdot_prev = qdot
        raw = np.asarray(self._model(q, qdot, qddot), dtype=float) - tau_measured
        if self.bias_nm is None:
            self._sum += raw
            self._count += 1
            if self._count >= self.config.calibration_ticks:
                self.bias_nm = self._sum / self._count
            zeros = np.zeros(self.n)
            return TorqueEstimate(raw, zeros, zeros.copy(), False)
        self._filtered = self._filtered + self._alpha * (raw - self.bias_nm - self._filtered)
        value = soft_deadband(self._filtered, self._band)
        return TorqueEstimate(raw, self._filtered.copy(), value, True)

    def _vector(self, v: np.ndarray, name: str) -> np.ndarray:
        arr = np.asarray(v, dtype=float)
        if arr.shape != (self.n,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be {self.n} finite values, got {np.shape(v)}")
        return arr
