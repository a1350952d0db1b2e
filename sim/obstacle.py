"""The scripted obstacle: the LWR4+ end-effector follows a Cartesian straight line.

The joint trajectory is planned once, up front, with mink (differential IK with joint and velocity
limits) at the control rate, like the lab's "planned trajectory" for the second arm (paper §3).
At run time :class:`LineFollower` feeds it to the LWR4+ servos with a velocity feed-forward that
cancels the position servo's ramp lag (e = k_v/k_p · q̇).

A plan is kept in the process for the next caller with the same inputs and, given a
``cache_dir``, on disk for other processes (a sweep's lanes share one folder).
"""

from __future__ import annotations

import copy
import functools
import hashlib
import importlib.metadata
import math
import os
import tempfile
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path

import mink
import mujoco
import numpy as np
from dm_control import mjcf

from sim.robots import LWR4
from sim.scene import LWR4_PREFIX, SceneConfig

MAX_SPEED_MPS = 1.0
"""The fastest obstacle line allowed [m/s]: 2.5x the paper's fastest crossing (0.4 m/s). Whether
the LWR4+ can follow a given line is its plan's to say (:data:`PLAN_TOLERANCE_M`)."""

PLAN_TOLERANCE_M = 0.005
"""The most a line plan's tip may leave its line [m] before the line counts as out of the
LWR4+'s reach (the lab's lines plan to within 0.4 mm; at the default height a line 0.25 m off
the line of sight missed by 32 mm, 0.5 m off by 257 mm)."""


@dataclass(frozen=True)
class LineMotion:
    """Straight-line motion of the obstacle tip in world [m], at ``speed_mps``.

    The tip waits ``start_delay_s`` at ``start_world_m``, travels to ``end_world_m`` with a
    trapezoidal speed profile (``accel_mps2``, so a real arm could follow it), and with
    ``ping_pong`` travels back and forth until the run ends.
    """

    start_world_m: tuple[float, float, float]
    end_world_m: tuple[float, float, float]
    speed_mps: float
    start_delay_s: float = 0.5
    ping_pong: bool = False
    accel_mps2: float = 2.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed_mps) and 0 < self.speed_mps <= MAX_SPEED_MPS):
            raise ValueError(f"obstacle speed {self.speed_mps} m/s is outside the allowed "
                             f"(0, {MAX_SPEED_MPS:g}]")
        if self.length_m < 1e-3:
            raise ValueError("obstacle line must be at least 1 mm long")
        if not (math.isfinite(self.start_delay_s) and self.start_delay_s >= 0):
            raise ValueError(f"start delay {self.start_delay_s} s must be >= 0")
        if not (math.isfinite(self.accel_mps2) and self.accel_mps2 > 0):
            raise ValueError(f"obstacle acceleration {self.accel_mps2} m/s^2 must be positive")

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.subtract(self.end_world_m, self.start_world_m)))

    @property
    def _peak_speed_mps(self) -> float:
        # A line too short to reach full speed gets a triangular profile.
        return min(self.speed_mps, math.sqrt(self.accel_mps2 * self.length_m))

    @property
    def travel_s(self) -> float:
        """Duration of one pass [s]."""
        v = self._peak_speed_mps
        return self.length_m / v + v / self.accel_mps2

    def _distance(self, t_s: float) -> float:
        """Distance along one pass after t seconds of it [m]."""
        v, a, T = self._peak_speed_mps, self.accel_mps2, self.travel_s
        t = min(max(t_s, 0.0), T)
        ta = v / a
        if t < ta:
            return 0.5 * a * t * t
        if t > T - ta:
            return self.length_m - 0.5 * a * (T - t) ** 2
        return 0.5 * a * ta * ta + v * (t - ta)

    def position(self, t_s: float) -> np.ndarray:
        """Where the tip should be at time t [s]."""
        a, b = np.asarray(self.start_world_m), np.asarray(self.end_world_m)
        t = max(0.0, t_s - self.start_delay_s)
        backwards = False
        if self.ping_pong:
            n = math.floor(t / self.travel_s)
            t -= n * self.travel_s
            backwards = n % 2 == 1
        else:
            t = min(t, self.travel_s)
        f = self._distance(t) / self.length_m
        return a + ((1.0 - f) if backwards else f) * (b - a)

    def distance_to_line_m(self, p: np.ndarray) -> float:
        a, b = np.asarray(self.start_world_m), np.asarray(self.end_world_m)
        d = (b - a) / np.linalg.norm(b - a)
        r = np.asarray(p) - a
        return float(np.linalg.norm(r - (r @ d) * d))


def crossing_line(target_world_m: np.ndarray, camera_world_m: np.ndarray, height_m: float,
                  offset_m: float = 0.0, half_length_m: float = 0.30,
                  direction_world: tuple[float, float, float] = (0.0, 1.0, 0.0)
                  ) -> tuple[np.ndarray, np.ndarray]:
    """A line crossing the line of sight ``height_m`` from the target, ``offset_m`` away from it at
    its closest, along ``direction_world`` made perpendicular to the line of sight."""
    a = np.asarray(camera_world_m) - np.asarray(target_world_m)
    a_hat = a / np.linalg.norm(a)
    d = np.asarray(direction_world, dtype=float)
    d = d - (d @ a_hat) * a_hat
    d /= np.linalg.norm(d)
    side = np.cross(a_hat, d)
    centre = np.asarray(target_world_m) + height_m * a_hat + offset_m * side
    return centre - half_length_m * d, centre + half_length_m * d


@functools.lru_cache(maxsize=4)
def _lwr_model(scene_cfg: SceneConfig) -> mujoco.MjModel:
    """The LWR4+ alone on its base, for the line planner; compiled once per configuration
    (0.11 s through PyMJCF, measured: a sweep lane plans a line per obstacle speed)."""
    root = mjcf.RootElement(model="lwr4_planner")
    frame = root.worldbody.attach(mjcf.from_path(str(LWR4.asset_path)))
    frame.pos = scene_cfg.lwr4_base_m.tolist()
    h = math.radians(scene_cfg.lwr4_base_yaw_deg) / 2
    frame.quat = [math.cos(h), 0, 0, math.sin(h)]
    return mujoco.MjModel.from_xml_string(root.to_xml_string(), root.get_assets())


def plan_line(motion: LineMotion, scene_cfg: SceneConfig, duration_s: float, dt_s: float,
              q_home: np.ndarray | None = None, cache_dir: Path | str | None = None
              ) -> tuple[np.ndarray, float]:
    """Joint trajectory (K, 7) [rad] sampled every ``dt_s`` for ``duration_s`` (read-only), and
    the worst tip deviation from the commanded line point in the plan [m].

    The plan is a pure function of its inputs and is kept for the next call with the same ones:
    the lab runs each planner on the same crossing, and planning the 0.2 m/s one (5.5 s, about
    2,700 mink solves) took 0.36 s, against 35 µs for the kept plan (measured).

    With ``cache_dir`` it is also kept there as ``lwr4_line_<key>.npz``, for other processes
    (a sweep's lanes run the same crossing with other seeds). The key digests every input, the
    LWR4+ MJCF, this module's source and the mink and MuJoCo versions, so a change to any of
    them plans anew. A file that cannot be read as this plan is planned over; one that cannot
    be written is a warning, not an error (the run has its plan)."""
    q0 = tuple(float(v) for v in (q_home if q_home is not None else LWR4.home_qpos_rad))
    return _plan_line(motion, scene_cfg, float(duration_s), float(dt_s), q0,
                      None if cache_dir is None else str(cache_dir))


@functools.lru_cache(maxsize=4)
def _plan_line(motion: LineMotion, scene_cfg: SceneConfig, duration_s: float, dt_s: float,
               q_home: tuple[float, ...], cache_dir: str | None) -> tuple[np.ndarray, float]:
    n = int(round(duration_s / dt_s)) + 1
    path = None
    if cache_dir is not None:
        key = _plan_key(motion, scene_cfg, duration_s, dt_s, q_home)
        path = Path(cache_dir) / f"lwr4_line_{key}.npz"
        kept = _load_plan(path, (n, len(q_home)))
        if kept is not None:
            return kept
    traj, worst = _solve_plan(motion, scene_cfg, n, dt_s, q_home)
    traj.flags.writeable = False  # shared by every caller with the same inputs
    if path is not None:
        _store_plan(path, traj, worst)
    return traj, worst


# The libraries a plan's numbers come from: mink's IK, its QP layer and solver, PyMJCF's model.
_PLAN_LIBRARIES = ("mink", "qpsolvers", "daqp", "dm-control", "mujoco", "numpy")


@functools.cache
def _library_versions() -> tuple[str, ...]:
    def version(name: str) -> str:
        try:
            return importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:  # a checkout on the path, say
            return "unknown"

    return tuple(f"{n}=={version(n)}" for n in _PLAN_LIBRARIES)


def _plan_key(motion: LineMotion, scene_cfg: SceneConfig, duration_s: float, dt_s: float,
              q_home: tuple[float, ...]) -> str:
    """Digest of everything a plan depends on (floats by repr, which round-trips exactly)."""
    h = hashlib.blake2b(digest_size=12)
    inputs = (motion, scene_cfg.lwr4_base_m.tolist(), scene_cfg.lwr4_base_yaw_deg, duration_s,
              dt_s, q_home, LWR4.joint_names, LWR4.max_speed_rad_s, _library_versions())
    h.update(repr(inputs).encode())
    h.update(LWR4.asset_path.read_bytes())
    h.update(Path(__file__).read_bytes())
    return h.hexdigest()


def _load_plan(path: Path, shape: tuple[int, int]) -> tuple[np.ndarray, float] | None:
    """The plan kept at ``path``, or None if there is none that fits."""
    try:
        with np.load(path, allow_pickle=False) as z:
            traj, worst = z["trajectory_rad"], float(z["worst_tip_error_m"])
    except (OSError, ValueError, KeyError, TypeError, AttributeError, EOFError,
            zipfile.BadZipFile):  # missing, cut short or not a plan (a .npy: AttributeError)
        return None
    if traj.shape != shape or traj.dtype != np.float64 or not np.isfinite(traj).all():
        return None
    traj.flags.writeable = False
    return traj, worst


def _store_plan(path: Path, traj: np.ndarray, worst: float) -> None:
    """Write atomically (a temporary file, then a rename): a reader in another process finds
    the whole plan or none."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".lwr4_line_", suffix=".npz")
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, trajectory_rad=traj, worst_tip_error_m=np.float64(worst))
            os.chmod(tmp, 0o644)  # mkstemp's 0600 would hide it from others sharing the folder
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError as err:
        warnings.warn(f"could not keep the LWR4+ line plan in {path.parent}: {err}",
                      stacklevel=4)  # plan_line's caller (_plan_line's cache adds no frame)


def _solve_plan(motion: LineMotion, scene_cfg: SceneConfig, n: int, dt_s: float,
                q_home: tuple[float, ...]) -> tuple[np.ndarray, float]:
    """The mink plan itself: ``n`` samples ``dt_s`` apart [rad], and the worst tip error [m]."""
    model = copy.copy(_lwr_model(scene_cfg))  # the plan's own copy of the kept model
    cfg = mink.Configuration(model)
    q0 = np.asarray(q_home, dtype=float)
    cfg.update(q0)
    tip = f"{LWR4_PREFIX}/ee"
    frame = mink.FrameTask(tip, "site", position_cost=1.0, orientation_cost=1e-3, lm_damping=1e-4)
    posture = mink.PostureTask(model, cost=1e-5)
    posture.set_target(q0)
    speeds = {f"{LWR4_PREFIX}/{n}": v
              for n, v in zip(LWR4.joint_names, LWR4.max_speed_rad_s, strict=True)}
    limits = [mink.ConfigurationLimit(model), mink.VelocityLimit(model, speeds)]
    # Hold the tip pointing down (toward the table) — any fixed orientation would do.
    R_down = mink.SO3.from_matrix(np.diag([1.0, -1.0, -1.0]))

    def solve_to(p: np.ndarray, iters: int, dt: float) -> None:
        frame.set_target(mink.SE3.from_rotation_and_translation(R_down, p))
        for _ in range(iters):
            v = mink.solve_ik(cfg, [frame, posture], dt, "daqp", damping=1e-6, limits=limits)
            cfg.integrate_inplace(v, dt)

    solve_to(motion.position(0.0), 400, 0.05)  # settle onto the line start from home
    traj = np.empty((n, model.nq))
    worst = 0.0
    for k in range(n):
        p = motion.position(k * dt_s)
        solve_to(p, 4, dt_s)
        traj[k] = cfg.q
        worst = max(worst, float(np.linalg.norm(cfg.get_transform_frame_to_world(tip, "site")
                                                .translation() - p)))
    return traj, worst


class LineFollower:
    """Agent that drives the LWR4+ along a planned line (see :func:`plan_line`)."""

    def __init__(self, sim, motion: LineMotion, duration_s: float,
                 plan_cache_dir: Path | str | None = None) -> None:
        self.motion = motion
        self.dt_s = sim.config.control_dt_s
        self.trajectory, self.plan_error_m = plan_line(
            motion, sim.scene.config, duration_s + 2 * self.dt_s, self.dt_s,
            cache_dir=plan_cache_dir)
        arm = sim.arms["lwr4"]
        m = sim.model
        kp = m.actuator_gainprm[arm.actuator_ids, 0]
        kv = -m.actuator_biasprm[arm.actuator_ids, 2]
        self._lead_s = kv / kp  # ramp lag of a PD position servo
        # Start the run with the arm already at the line start.
        sim.data.qpos[arm.qpos_adr] = self.trajectory[0]
        sim.data.ctrl[arm.actuator_ids] = self.trajectory[0]
        arm.target_q = self.trajectory[0].copy()
        mujoco.mj_forward(m, sim.data)

    def reference(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(q, q̇) of the plan at time t, linearly interpolated."""
        x = t_s / self.dt_s
        k = int(min(max(math.floor(x), 0), len(self.trajectory) - 2))
        f = min(max(x - k, 0.0), 1.0)
        q = (1 - f) * self.trajectory[k] + f * self.trajectory[k + 1]
        qd = (self.trajectory[k + 1] - self.trajectory[k]) / self.dt_s
        return q, qd

    def apply(self, sim) -> None:
        q, qd = self.reference(sim.time_s + self.dt_s)
        arm = sim.arms["lwr4"]
        arm.target_q = q  # the plan already respects the limits and speeds
        sim.data.ctrl[arm.actuator_ids] = q + self._lead_s * qd
