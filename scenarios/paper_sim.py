"""The paper's simulation (Figure 3), kinematic mode: the camera is a point on a sphere.

Geometry (DESIGN.md §4; the orientation of the great circle is our choice):
- Target at the origin; camera at ``camera_radius_m`` on +z at t = 0.
- The obstacle is a point at ``obstacle_radius_m`` moving on the great circle
  ``b(s) = r (cos(s) c + sin(s) x)``, with ``c = (0, sin(offset), cos(offset))`` its point of
  closest approach to +z (the angle from +z is exactly ``offset``) and ``x`` the world x axis: it
  crosses the camera axis along +x, displaced toward +y.  Its angular velocity about the target is
  ``omega_b k_b`` with ``k_b = c x x = (0, cos(offset), -sin(offset))`` and ``omega_b = ratio *
  omega_a``; in kinematic mode the planner receives it exactly.
- Time grid: steps of ``1 / rate_hz`` anchored so that one sample falls exactly on the closest
  approach (s = 0).  The obstacle starts ``ceil(arc_before / step_arc)`` steps before it and stops
  ``ceil(arc_after / step_arc)`` steps after, i.e. at the configured arc rounded *outward* to the
  grid (at most one step, <= 0.45 deg for the default grid).  The camera holds outside the cone, so
  the rounding changes only the length of the series; the anchoring makes the static camera's
  minimum angle exactly the offset (penetration 15 deg at offset 0).
- At each sample: ``in_cone = angle(a, b) < half-angle and |b| < |a|``; the planner's angular
  velocity (held for one step) rotates the camera point exactly (Rodrigues) about the target.

Metrics per case: minimum sampled angle(a, b); penetration = max(0, half-angle - minimum);
reduction = 1 - penetration / penetration(static, same ratio and offset), ``None`` (JSON null)
when the static camera is not penetrated (the ratio is undefined, 0/0); time in cone = number of
in-cone samples x step.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from controllers.escape import CameraSphereState, angle_between_deg, get_planner


@dataclass(frozen=True)
class PaperSimConfig:
    """Parameters of the Figure 3 simulation; defaults are the paper's (§3) and DESIGN.md §4."""

    speed_ratios: tuple[float, ...] = (1.2, 1.5, 2.0, 3.0)
    """Obstacle angular speed / camera angular speed [-] (paper: 1.2, 1.5, 2, 3)."""
    offsets_deg: tuple[float, ...] = (0.0, 5.0, 10.0)
    """Closest angular distance of the obstacle's great circle to the initial camera axis [deg]."""
    cone_apex_deg: float = 30.0
    """Full apex angle of the line-of-sight cone [deg] (paper: 30); the half-angle is used."""
    camera_speed_dps: float = 15.0
    """Camera angular speed about the target [deg/s] (paper: 15)."""
    planners: tuple[str, ...] = ("static", "paper", "greedy")
    rate_hz: float = 100.0
    """Update rate [Hz] (paper: 100)."""
    camera_radius_m: float = 1.1
    """Camera distance from the target [m] (DESIGN.md §4)."""
    obstacle_radius_m: float = 0.25
    """Obstacle distance from the target [m] (DESIGN.md §4)."""
    arc_before_deg: float = 40.0
    """Arc the obstacle travels before its closest approach [deg] (DESIGN.md §4)."""
    arc_after_deg: float = 40.0
    """Arc the obstacle travels after its closest approach [deg] (DESIGN.md §4)."""

    def __post_init__(self) -> None:
        for name in ("speed_ratios", "offsets_deg", "planners"):
            value = tuple(getattr(self, name))
            if not value:
                raise ValueError(f"{name} must not be empty")
            object.__setattr__(self, name, value)
        for ratio in self.speed_ratios:
            _check_speed_ratio(ratio)
        for offset in self.offsets_deg:
            _check_offset(offset)
        for planner in self.planners:
            get_planner(planner)
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0.0):
            raise ValueError(f"rate_hz must be > 0, got {self.rate_hz}")
        if not 0.0 < self.cone_apex_deg < 180.0:
            raise ValueError(f"cone_apex_deg must be in (0, 180), got {self.cone_apex_deg}")
        for name in (
            "camera_speed_dps",
            "camera_radius_m",
            "obstacle_radius_m",
            "arc_before_deg",
            "arc_after_deg",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be > 0, got {value}")

    @property
    def half_angle_deg(self) -> float:
        """Cone half-angle [deg]."""
        return 0.5 * self.cone_apex_deg

    @property
    def dt_s(self) -> float:
        """Step [s]."""
        return 1.0 / self.rate_hz


def _check_speed_ratio(ratio: float) -> None:
    if not (math.isfinite(ratio) and ratio > 0.0):
        raise ValueError(f"speed ratio must be > 0, got {ratio}")


def _check_offset(offset_deg: float) -> None:
    if not (math.isfinite(offset_deg) and 0.0 <= offset_deg < 90.0):
        raise ValueError(f"offset_deg must be in [0, 90), got {offset_deg}")


@dataclass(frozen=True)
class CaseResult:
    """One (speed ratio, offset, planner) run; arrays are read-only, one row per sample."""

    speed_ratio: float
    offset_deg: float
    planner: str
    min_angle_deg: float
    penetration_deg: float
    time_in_cone_s: float
    t_s: np.ndarray
    """(N,) time since the obstacle started [s]."""
    angle_deg: np.ndarray
    """(N,) angle(a, b) [deg]."""
    camera_m: np.ndarray
    """(N, 3) target->camera vector a [m], world."""
    obstacle_m: np.ndarray
    """(N, 3) target->obstacle vector b [m], world."""
    obstacle_arc_deg: np.ndarray
    """(N,) obstacle's arc from its closest approach [deg] (negative before)."""
    in_cone: np.ndarray
    """(N,) obstacle inside the cone at that sample."""


def obstacle_path(offset_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """``(c, k_b)``: unit closest-approach direction and unit rotation axis of the great circle."""
    off = math.radians(offset_deg)
    c = np.array([0.0, math.sin(off), math.cos(off)])
    k_b = np.cross(c, np.array([1.0, 0.0, 0.0]))
    return c, k_b


def run_case(
    config: PaperSimConfig, speed_ratio: float, offset_deg: float, planner: str
) -> CaseResult:
    """Simulate one case of the kinematic paper simulation (see the module doc)."""
    _check_speed_ratio(speed_ratio)
    _check_offset(offset_deg)
    plan = get_planner(planner)
    dt = config.dt_s
    half = config.half_angle_deg
    omega_a = math.radians(config.camera_speed_dps)
    omega_b = speed_ratio * omega_a
    step_arc_deg = math.degrees(omega_b * dt)
    # The 1e-9 guards against round-off turning an exact multiple into one extra step.
    n_before = math.ceil(config.arc_before_deg / step_arc_deg - 1e-9)
    n_after = math.ceil(config.arc_after_deg / step_arc_deg - 1e-9)
    steps = np.arange(-n_before, n_after + 1)
    arc_rad = omega_b * dt * steps
    c, k_b = obstacle_path(offset_deg)
    x_axis = np.array([1.0, 0.0, 0.0])
    obstacle = config.obstacle_radius_m * (
        np.cos(arc_rad)[:, None] * c[None, :] + np.sin(arc_rad)[:, None] * x_axis[None, :]
    )

    n = steps.shape[0]
    camera = np.zeros((n, 3))
    angle = np.zeros(n)
    in_cone = np.zeros(n, dtype=bool)
    state = CameraSphereState(np.array([0.0, 0.0, config.camera_radius_m]))
    for j in range(n):
        a = state.a_m
        b = obstacle[j]
        camera[j] = a
        angle[j] = angle_between_deg(a, b)
        in_cone[j] = bool(angle[j] < half and np.linalg.norm(b) < state.radius_m)
        if j + 1 < n:
            omega = plan(a, b, omega_b, k_b, in_cone=bool(in_cone[j]), omega_a_rad_s=omega_a)
            state = state.stepped(omega, dt)

    t_s = (steps + n_before) * dt
    for arr in (t_s, angle, camera, obstacle, in_cone):
        arr.setflags(write=False)
    arc_deg = np.degrees(arc_rad)
    arc_deg.setflags(write=False)
    min_angle = float(angle.min())
    return CaseResult(
        speed_ratio=float(speed_ratio),
        offset_deg=float(offset_deg),
        planner=planner,
        min_angle_deg=min_angle,
        penetration_deg=max(0.0, half - min_angle),
        time_in_cone_s=float(np.count_nonzero(in_cone)) * dt,
        t_s=t_s,
        angle_deg=angle,
        camera_m=camera,
        obstacle_m=obstacle,
        obstacle_arc_deg=arc_deg,
        in_cone=in_cone,
    )


def reduction(penetration_deg: float, static_penetration_deg: float) -> float | None:
    """``1 - penetration / static penetration``; ``None`` if the static one is 0 (0/0)."""
    if static_penetration_deg <= 0.0:
        return None
    return 1.0 - penetration_deg / static_penetration_deg


def run_paper_sim(config: PaperSimConfig | None = None) -> dict:
    """Run every (ratio, offset, planner) case; JSON-ready summary ``{"cases": [...], "config"}``.

    The static camera is always simulated as the baseline of ``reduction`` (listed only if it is
    in ``config.planners``).  Cases are ordered by ratio, then offset, then planner as configured.
    """
    config = PaperSimConfig() if config is None else config
    cases = []
    for ratio in config.speed_ratios:
        for offset in config.offsets_deg:
            static = run_case(config, ratio, offset, "static")
            for planner in config.planners:
                res = static if planner == "static" else run_case(config, ratio, offset, planner)
                cases.append(
                    {
                        "speed_ratio": res.speed_ratio,
                        "offset_deg": res.offset_deg,
                        "planner": res.planner,
                        "min_angle_deg": res.min_angle_deg,
                        "penetration_deg": res.penetration_deg,
                        "reduction": reduction(res.penetration_deg, static.penetration_deg),
                        "time_in_cone_s": res.time_in_cone_s,
                    }
                )
    cfg = asdict(config)
    for key in ("speed_ratios", "offsets_deg", "planners"):
        cfg[key] = list(cfg[key])
    return {"cases": cases, "config": cfg}


__all__ = [
    "CaseResult",
    "PaperSimConfig",
    "obstacle_path",
    "reduction",
    "run_case",
    "run_paper_sim",
]
