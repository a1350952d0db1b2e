"""Escape planners for the line-of-sight cone (paper §2, eq. 1-2), as pure numpy math.

Conventions (DESIGN.md §3):
- ``a`` is the target->camera vector and ``b`` the target->obstacle vector, world frame [m].
- An angular velocity ``omega * k`` [rad/s] about the target moves a point ``v`` on its sphere as
  ``dv/dt = omega * k x v`` (right-hand rule).  With this convention the paper's eq. 1 holds:
  ``d/dt(a_hat . b_hat) = (b_hat x a_hat) . (omega_b k_b - omega_a k_a)``.
- ``n_hat = unit(b_hat x a_hat)``: rotating ``a`` about ``n_hat`` moves it directly away from ``b``.

A planner returns the camera's angular velocity about the target, ``omega_a * k_a`` with the
component along ``a_hat`` removed and *not* renormalised ([rad/s], shape (3,)), or zeros when no
obstacle is inside the cone (then ``b`` and ``k_b`` are neither used nor validated, so a caller
without an obstacle may pass anything).  Only the perpendicular part moves the camera point.

Documented deterministic choices (not specified by the paper):
- Head-on (fast obstacle whose ``k_b`` is parallel to ``n_hat`` within ``PARALLEL_TOL``, so the
  paper's rotation axis ``k_b x n_hat`` is undefined): ``k_a`` is ``k_b`` turned about ``+a_hat``
  by ``alpha = arccos(omega_a / omega_b)`` (right-hand rule).  This is the limit of the paper's rule
  for ``k_b`` approaching ``n_hat`` from one side; the mirror choice gives mirrored, equal angles.
- Obstacle on the line of sight (``b_hat x a_hat`` shorter than ``PARALLEL_TOL``, so ``n_hat`` is
  undefined): ``n_hat = unit(k_b x a_hat)``, i.e. the camera leaves sideways, perpendicular to the
  obstacle's path.  If the obstacle is also not moving across the line of sight (``omega_b == 0``
  or ``k_b`` parallel to ``a_hat``), ``n_hat = unit(e x a_hat)`` with ``e`` the world axis (x, y, z
  in that order of preference) least aligned with ``a_hat``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

CAMERA_SPEED_RAD_S = math.radians(15.0)
"""Camera angular speed about the target [rad/s]: 15 deg/s, the paper's simulation (§3)."""

PARALLEL_TOL = 1e-9
"""Sine of the angle [-] below which two unit vectors count as parallel (chosen: far above
float64 round-off, ~1e-16, and far below any geometrically meaningful angle)."""

UNIT_TOL = 1e-6
"""Allowed deviation of |k_b| from 1 [-] (chosen: accepts round-off of a normalised vector)."""


# ----------------------------------------------------------------------------- small vector math
def _as_vec3(v: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(v, dtype=float)
    if arr.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def _unit(v: np.ndarray, name: str) -> np.ndarray:
    norm = float(np.linalg.norm(v))
    if norm == 0.0:
        raise ValueError(f"{name} must be non-zero, got {np.asarray(v).tolist()}")
    return v / norm


def rotate_about(v: np.ndarray, omega_vec_rad_s: np.ndarray, dt_s: float) -> np.ndarray:
    """Rotate ``v`` by the constant angular velocity ``omega_vec_rad_s`` [rad/s] for ``dt_s`` [s].

    Exact Rodrigues step: angle ``|omega| dt`` about ``unit(omega)``; a zero ``omega`` returns
    ``v`` unchanged (bit for bit).
    """
    v = _as_vec3(v, "v")
    omega = _as_vec3(omega_vec_rad_s, "omega_vec_rad_s")
    speed = float(np.linalg.norm(omega))
    if speed == 0.0 or dt_s == 0.0:
        return v.copy()
    k = omega / speed
    theta = speed * dt_s
    c, s = math.cos(theta), math.sin(theta)
    return v * c + np.cross(k, v) * s + k * float(k @ v) * (1.0 - c)


def angle_between_deg(u: np.ndarray, v: np.ndarray) -> float:
    """Angle between two non-zero vectors [deg], in [0, 180]; robust near 0 and 180 (atan2)."""
    ux, uy, uz = _as_vec3(u, "u").tolist()  # plain floats: the lab measures it every tick
    vx, vy, vz = _as_vec3(v, "v").tolist()
    if not (ux or uy or uz) or not (vx or vy or vz):
        raise ValueError(
            f"angle_between_deg needs non-zero vectors, got {[ux, uy, uz]}, {[vx, vy, vz]}"
        )
    cx, cy, cz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    return math.degrees(math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz),
                                   ux * vx + uy * vy + uz * vz))


def angles_between_deg(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """:func:`angle_between_deg` of each row of (..., 3) arrays (broadcast) [deg]: the same
    arithmetic element by element, so each row gives the scalar function's value to the last
    bit or two (numpy's arctan2 may run SIMD code that rounds unlike libm's, e.g. on AVX-512);
    NaN where either vector is zero or not finite."""
    u, v = np.asarray(u, dtype=float), np.asarray(v, dtype=float)
    if u.shape[-1:] != (3,) or v.shape[-1:] != (3,):
        raise ValueError(f"angles_between_deg needs (..., 3) arrays, got shapes {u.shape} and "
                         f"{v.shape}")
    ux, uy, uz = u[..., 0], u[..., 1], u[..., 2]
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    cx, cy, cz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    deg = np.degrees(np.arctan2(np.sqrt(cx * cx + cy * cy + cz * cz), ux * vx + uy * vy + uz * vz))
    zero = ~np.any(u != 0.0, axis=-1) | ~np.any(v != 0.0, axis=-1)
    return np.where(zero | ~np.isfinite(deg), np.nan, deg)


@dataclass(frozen=True)
class CameraSphereState:
    """The camera as a point on a sphere about the target: ``a_m`` = target->camera [m], world."""

    a_m: np.ndarray

    def __post_init__(self) -> None:
        a = _as_vec3(self.a_m, "a_m").copy()
        if not np.any(a):
            raise ValueError(f"a_m must be non-zero, got {a.tolist()}")
        a.setflags(write=False)
        object.__setattr__(self, "a_m", a)

    @property
    def radius_m(self) -> float:
        """Camera distance from the target [m]."""
        return float(np.linalg.norm(self.a_m))

    def stepped(self, omega_vec_rad_s: np.ndarray, dt_s: float) -> CameraSphereState:
        """State after rotating about the target by ``omega_vec_rad_s`` [rad/s] for ``dt_s`` [s]."""
        return CameraSphereState(rotate_about(self.a_m, omega_vec_rad_s, dt_s))

    def angle_to_deg(self, b_m: np.ndarray) -> float:
        """Angle between the line of sight ``a`` and a target->point vector ``b_m`` [deg]."""
        return angle_between_deg(self.a_m, b_m)


def obstacle_angular_velocity(
    b_prev_m: np.ndarray, b_now_m: np.ndarray, dt_s: float
) -> tuple[float, np.ndarray]:
    """Angular velocity of the obstacle about the target from two successive b vectors.

    Returns ``(omega_b_rad_s, k_b)``: the smallest rotation taking ``unit(b_prev)`` to
    ``unit(b_now)`` divided by ``dt_s`` [rad/s], and its unit axis ``unit(b_prev x b_now)``
    (perpendicular to both; a spin about ``b`` itself is unobservable).  Changes of |b| are
    ignored.  A direction change below ``PARALLEL_TOL`` returns ``(0.0, zeros(3))``.
    """
    if not dt_s > 0.0:
        raise ValueError(f"dt_s must be > 0, got {dt_s}")
    b0 = _unit(_as_vec3(b_prev_m, "b_prev_m"), "b_prev_m")
    b1 = _unit(_as_vec3(b_now_m, "b_now_m"), "b_now_m")
    cross = np.cross(b0, b1)
    sin_angle = float(np.linalg.norm(cross))
    cos_angle = float(b0 @ b1)
    if sin_angle < PARALLEL_TOL:
        if cos_angle < 0.0:
            raise ValueError(
                "b_prev_m and b_now_m are opposite, the rotation axis is undefined; "
                "allowed: a turn below 180 deg per step"
            )
        return 0.0, np.zeros(3)
    return math.atan2(sin_angle, cos_angle) / dt_s, cross / sin_angle


# ------------------------------------------------------------------------------- escape geometry
def _validate_inputs(
    a: np.ndarray, b: np.ndarray, omega_b_rad_s: float, k_b: np.ndarray, omega_a_rad_s: float
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, float]:
    a_hat = _unit(_as_vec3(a, "a"), "a")
    b_hat = _unit(_as_vec3(b, "b"), "b")
    k_b = _as_vec3(k_b, "k_b")
    omega_b = float(omega_b_rad_s)
    omega_a = float(omega_a_rad_s)
    if not (math.isfinite(omega_b) and omega_b >= 0.0):
        raise ValueError(f"omega_b_rad_s must be finite and >= 0, got {omega_b_rad_s}")
    if not (math.isfinite(omega_a) and omega_a > 0.0):
        raise ValueError(f"omega_a_rad_s must be finite and > 0, got {omega_a_rad_s}")
    if omega_b > 0.0 and abs(float(np.linalg.norm(k_b)) - 1.0) > UNIT_TOL:
        raise ValueError(f"k_b must be a unit vector when omega_b_rad_s > 0, got {k_b.tolist()}")
    return a_hat, b_hat, omega_b, k_b, omega_a


def _least_aligned_axis(a_hat: np.ndarray) -> np.ndarray:
    return np.eye(3)[int(np.argmin(np.abs(a_hat)))]


def escape_normal(
    a_hat: np.ndarray, b_hat: np.ndarray, omega_b_rad_s: float, k_b: np.ndarray
) -> np.ndarray:
    """``n_hat = unit(b_hat x a_hat)``, with the documented fallbacks for ``b`` parallel to ``a``.

    Inputs are unit vectors; returns a unit vector perpendicular to ``a_hat``.
    """
    c = np.cross(b_hat, a_hat)
    norm = float(np.linalg.norm(c))
    if norm >= PARALLEL_TOL:
        return c / norm
    if omega_b_rad_s > 0.0:
        c = np.cross(k_b, a_hat)
        norm = float(np.linalg.norm(c))
        if norm >= PARALLEL_TOL:
            return c / norm
    c = np.cross(_least_aligned_axis(a_hat), a_hat)
    return c / float(np.linalg.norm(c))


def rodrigues(v: np.ndarray, axis_unit: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rotate ``v`` about the unit ``axis_unit`` by ``angle_rad`` (paper eq. 2's formula)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return v * c + np.cross(axis_unit, v) * s + axis_unit * float(axis_unit @ v) * (1.0 - c)


def paper_escape_axis(
    a: np.ndarray,
    b: np.ndarray,
    omega_b_rad_s: float,
    k_b: np.ndarray,
    omega_a_rad_s: float = CAMERA_SPEED_RAD_S,
) -> np.ndarray:
    """The paper's unit camera rotation axis ``k_a`` (eq. 2), before dropping its ``a_hat`` part.

    Slow (``omega_b <= omega_a``) or not approaching (``(omega_b k_b) . n_hat <= 0``): ``n_hat``.
    Fast: ``k_b`` rotated toward ``n_hat`` by ``alpha = arccos(omega_a / omega_b)`` about
    ``unit(k_b x n_hat)``; head-on: ``k_b`` rotated about ``+a_hat`` by ``alpha`` (module doc).
    """
    a_hat, b_hat, omega_b, k_b, omega_a = _validate_inputs(a, b, omega_b_rad_s, k_b, omega_a_rad_s)
    n_hat = escape_normal(a_hat, b_hat, omega_b, k_b)
    if omega_b <= omega_a or omega_b * float(k_b @ n_hat) <= 0.0:
        return n_hat
    alpha = math.acos(omega_a / omega_b)
    axis = np.cross(k_b, n_hat)
    axis_norm = float(np.linalg.norm(axis))
    if axis_norm < PARALLEL_TOL:
        return rodrigues(k_b, a_hat, alpha)
    return rodrigues(k_b, axis / axis_norm, alpha)


def greedy_escape_axis(
    a: np.ndarray,
    b: np.ndarray,
    omega_b_rad_s: float,
    k_b: np.ndarray,
    omega_a_rad_s: float = CAMERA_SPEED_RAD_S,
) -> np.ndarray:
    """Steepest descent of a_hat . b_hat: always ``k_a = n_hat`` (a baseline, not the paper)."""
    a_hat, b_hat, omega_b, k_b, _ = _validate_inputs(a, b, omega_b_rad_s, k_b, omega_a_rad_s)
    return escape_normal(a_hat, b_hat, omega_b, k_b)


def _camera_omega(a: np.ndarray, k_a: np.ndarray, omega_a_rad_s: float) -> np.ndarray:
    a_hat = a / float(np.linalg.norm(a))
    return omega_a_rad_s * (k_a - float(k_a @ a_hat) * a_hat)


# ------------------------------------------------------------------------------------- planners
class EscapePlanner(Protocol):
    """Camera angular velocity about the target [rad/s], shape (3,), component along a removed."""

    def __call__(
        self,
        a: np.ndarray,
        b: np.ndarray,
        omega_b_rad_s: float,
        k_b: np.ndarray,
        *,
        in_cone: bool,
        omega_a_rad_s: float = CAMERA_SPEED_RAD_S,
    ) -> np.ndarray: ...


def static_planner(
    a: np.ndarray,
    b: np.ndarray,
    omega_b_rad_s: float,
    k_b: np.ndarray,
    *,
    in_cone: bool,
    omega_a_rad_s: float = CAMERA_SPEED_RAD_S,
) -> np.ndarray:
    """Baseline: the camera never moves (the inputs are ignored)."""
    return np.zeros(3)


def paper_planner(
    a: np.ndarray,
    b: np.ndarray,
    omega_b_rad_s: float,
    k_b: np.ndarray,
    *,
    in_cone: bool,
    omega_a_rad_s: float = CAMERA_SPEED_RAD_S,
) -> np.ndarray:
    """Paper eq. 1-2 escape while ``in_cone``; zeros (inputs unused) otherwise."""
    if not in_cone:
        return np.zeros(3)
    k_a = paper_escape_axis(a, b, omega_b_rad_s, k_b, omega_a_rad_s)
    return _camera_omega(_as_vec3(a, "a"), k_a, float(omega_a_rad_s))


def greedy_planner(
    a: np.ndarray,
    b: np.ndarray,
    omega_b_rad_s: float,
    k_b: np.ndarray,
    *,
    in_cone: bool,
    omega_a_rad_s: float = CAMERA_SPEED_RAD_S,
) -> np.ndarray:
    """Steepest-descent escape (k_a = n_hat) while ``in_cone``; zeros (inputs unused) otherwise."""
    if not in_cone:
        return np.zeros(3)
    k_a = greedy_escape_axis(a, b, omega_b_rad_s, k_b, omega_a_rad_s)
    return _camera_omega(_as_vec3(a, "a"), k_a, float(omega_a_rad_s))


PLANNERS: dict[str, EscapePlanner] = {
    "greedy": greedy_planner,
    "paper": paper_planner,
    "static": static_planner,
}
PLANNER_NAMES: tuple[str, ...] = tuple(sorted(PLANNERS))


def get_planner(name: str) -> EscapePlanner:
    """The planner registered under ``name`` (one of ``PLANNER_NAMES``)."""
    try:
        return PLANNERS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown planner '{name}'; allowed: {', '.join(PLANNER_NAMES)}") from None
