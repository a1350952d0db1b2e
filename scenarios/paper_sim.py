"""The paper's simulation (Figure 3): kinematic mode (the camera a point on a sphere, stepped
exactly) and robot mode (:class:`RobotStudy`: the camera carried by the simulated iiwa through
frame-F IK, the obstacle a rendered sphere found by the cone watch in the depth images).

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

Robot mode uses the same obstacle path about the real target (the registered bone centre),
in the frame whose z is the camera's initial line of sight and whose x is the camera's initial
image x (so the obstacle crosses the image horizontally, displaced toward image y); see
:class:`RobotStudy` for what the controller knows and where it comes from.

Metrics per case: minimum sampled angle(a, b); penetration = max(0, half-angle - minimum);
reduction = 1 - penetration / penetration(static, same ratio and offset), ``None`` (JSON null)
when the static camera is not penetrated (the ratio is undefined, 0/0); time in cone = number of
in-cone samples x step.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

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


def obstacle_schedule(
    config: PaperSimConfig, speed_ratio: float, offset_deg: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """``(steps, arc_rad, b_m, n_before)`` of the obstacle's path (module doc): step indices
    (0 at the closest approach), the arc from it [rad], the target->obstacle vectors (N, 3) [m]
    in the frame where the camera starts on +z, and the number of steps before the approach."""
    _check_speed_ratio(speed_ratio)
    _check_offset(offset_deg)
    omega_b = speed_ratio * math.radians(config.camera_speed_dps)
    step_arc_deg = math.degrees(omega_b * config.dt_s)
    # The 1e-9 guards against round-off turning an exact multiple into one extra step.
    n_before = math.ceil(config.arc_before_deg / step_arc_deg - 1e-9)
    n_after = math.ceil(config.arc_after_deg / step_arc_deg - 1e-9)
    steps = np.arange(-n_before, n_after + 1)
    arc_rad = omega_b * config.dt_s * steps
    c, _ = obstacle_path(offset_deg)
    x_axis = np.array([1.0, 0.0, 0.0])
    obstacle = config.obstacle_radius_m * (
        np.cos(arc_rad)[:, None] * c[None, :] + np.sin(arc_rad)[:, None] * x_axis[None, :]
    )
    return steps, arc_rad, obstacle, n_before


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
    steps, arc_rad, obstacle, n_before = obstacle_schedule(config, speed_ratio, offset_deg)
    _, k_b = obstacle_path(offset_deg)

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


def case_summary(res: CaseResult, static: CaseResult) -> dict:
    """One row of the summary: the case's metrics, its reduction against ``static``, and (robot
    mode) the robot metrics."""
    row = {
        "speed_ratio": res.speed_ratio,
        "offset_deg": res.offset_deg,
        "planner": res.planner,
        "min_angle_deg": res.min_angle_deg,
        "penetration_deg": res.penetration_deg,
        "reduction": reduction(res.penetration_deg, static.penetration_deg),
        "time_in_cone_s": res.time_in_cone_s,
    }
    extra = getattr(res, "robot_metrics", None)
    if extra is not None:
        row.update(extra())
    return row


def run_study(
    config: PaperSimConfig | None = None,
    *,
    mode: str = "kinematic",
    robot: RobotModeConfig | None = None,
    observer_for=None,
) -> tuple[dict, list[CaseResult]]:
    """Every (ratio, offset, planner) case in ``mode`` ("kinematic" or "robot").

    Returns ``(summary, results)``: the JSON-ready summary ``{"cases": [...], "config": {...},
    "mode": ...}`` and the listed cases' results in the same order.  The static camera is always
    simulated as the baseline of ``reduction`` (listed only if it is in ``config.planners``).
    Robot mode: ``robot`` configures it; ``observer_for(ratio, offset, planner)`` may return a
    callable that receives every :class:`RobotTick` of that case (for recording).
    """
    config = PaperSimConfig() if config is None else config
    if mode not in MODES:
        raise ValueError(f"unknown mode '{mode}'; allowed: {', '.join(MODES)}")
    study = RobotStudy(config, robot) if mode == "robot" else None

    def run(ratio: float, offset: float, planner: str) -> CaseResult:
        if study is None:
            return run_case(config, ratio, offset, planner)
        observer = observer_for(ratio, offset, planner) if observer_for is not None else None
        return study.run_case(ratio, offset, planner, observer=observer)

    cases, results = [], []
    try:
        for ratio in config.speed_ratios:
            for offset in config.offsets_deg:
                static = run(ratio, offset, "static")
                for planner in config.planners:
                    res = static if planner == "static" else run(ratio, offset, planner)
                    cases.append(case_summary(res, static))
                    results.append(res)
    finally:
        if study is not None:
            study.close()
    cfg = asdict(config)
    for key in ("speed_ratios", "offsets_deg", "planners"):
        cfg[key] = list(cfg[key])
    summary = {"cases": cases, "config": cfg}
    if study is not None:
        summary["mode"] = mode
        summary["robot"] = study.describe()
    return summary, results


def run_paper_sim(config: PaperSimConfig | None = None) -> dict:
    """Every (ratio, offset, planner) case in kinematic mode; JSON-ready summary
    ``{"cases": [...], "config"}`` (see :func:`run_study`).  Cases are ordered by ratio, then
    offset, then planner as configured."""
    return run_study(config)[0]


# ================================================================================ robot mode
MODES: tuple[str, ...] = ("kinematic", "robot")

ROBOT_RESOLUTIONS = ((640, 480), (320, 240))


@dataclass(frozen=True)
class RobotModeConfig:
    """Robot mode (DESIGN.md §4): the camera carried by the simulated iiwa through frame-F IK,
    the point obstacle a small rendered sphere detected by the cone watch from depth.

    Placement: the defaults put the bone 0.65 m in front of the iiwa and view it from 35 deg off
    vertical, not the lab's 1.10 m / 30 deg.  Measured (docs/paper_sim.md, "Why not the lab
    placement"): from the lab's home a 15 deg/s turn about the target in the arm's plane needs
    2.2x joint 4's speed limit, and the arc reachable at that speed is 0 deg in 6 of 8 directions
    (12 deg in the other two); from this placement it is 14-40 deg in every direction, 27.6 deg
    along image y where the escapes mostly go, enough for the 18.4 deg the non-head-on escapes
    need in kinematic mode.
    """

    ik: str = "pinv"
    """Frame-F IK variant: one of controllers.ik.IK_NAMES."""
    resolution: tuple[int, int] = (640, 480)
    """Depth image size [px] (the Xtion's modes)."""
    noise: bool = True
    """Xtion depth noise on (DESIGN.md §5)."""
    seed: int = 0
    depth_hz: float = 30.0
    """Depth frame rate [Hz] (Xtion: 30 at 640x480)."""
    obstacle_sphere_radius_m: float = 0.01
    """Radius of the rendered obstacle sphere [m].  The cone watch sees the sphere's surface,
    which enters the cone asin(r / 0.25 m) before the centre the metrics (and kinematic mode) use:
    2.3 deg at 1 cm, 4.6 deg at 2 cm; detection takes 40-90 ms (measured).  At 1 cm the two
    roughly cancel, and the sphere still covers ~145 px at 0.85 m (640x480); docs/paper_sim.md
    has the 2 cm and 0.5 cm numbers."""
    table_x_m: float = 0.65
    """Table centre in front of the iiwa [m] (see the class doc)."""
    view_tilt_deg: float = 35.0
    """Initial line of sight from vertical [deg] (see the class doc)."""
    target_gain_per_s: float = 5.0
    """Gain of the feedback keeping F's origin on the target [1/s] (controllers.camera_motion)."""
    cone_track: str = "nearest"
    """Point the cone watch tracks (perception.cone.TRACK_MODES)."""

    def __post_init__(self) -> None:
        from controllers.ik import IK_NAMES
        from perception.cone import TRACK_MODES

        if self.ik not in IK_NAMES:
            raise ValueError(f"unknown IK '{self.ik}'; allowed: {', '.join(IK_NAMES)}")
        if tuple(self.resolution) not in ROBOT_RESOLUTIONS:
            raise ValueError(
                f"resolution {self.resolution} is not an Xtion mode; allowed: 640x480, 320x240"
            )
        object.__setattr__(self, "resolution", tuple(self.resolution))
        if not 0.005 <= self.obstacle_sphere_radius_m <= 0.05:
            raise ValueError(
                f"obstacle sphere radius {self.obstacle_sphere_radius_m} m is outside 0.005-0.05 m"
            )
        if not (math.isfinite(self.depth_hz) and self.depth_hz > 0.0):
            raise ValueError(f"depth_hz must be > 0, got {self.depth_hz}")
        if not (math.isfinite(self.target_gain_per_s) and self.target_gain_per_s >= 0.0):
            raise ValueError(f"target_gain_per_s must be >= 0, got {self.target_gain_per_s}")
        if self.cone_track not in TRACK_MODES:
            raise ValueError(f"unknown track mode '{self.cone_track}'; allowed: "
                             f"{', '.join(TRACK_MODES)}")


@dataclass(frozen=True)
class RobotCaseResult(CaseResult):
    """A robot-mode case: the kinematic fields (from ground truth, ``angle_deg`` uses the sphere's
    centre, as the kinematic mode's point) plus what the robot and the cone watch did."""

    aim_error_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """(N,) angle between the optical axis and camera->target [deg]."""
    distance_error_mm: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """(N,) |camera - target| - camera radius [mm]."""
    reacting: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    """(N,) the planner was reacting (cone watch: obstacle present and predicted in the cone)."""
    watch_present: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    """(N,) the cone watch's hysteresis state at that tick."""
    watch_angle_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """(N,) angle(a, b) the planner saw (estimated a, predicted b) [deg], NaN without a track."""
    joint_limit_violations: int = 0
    """Ticks with a joint outside its range."""
    min_joint_margin_deg: float = 0.0
    """Smallest distance of any joint to its limit over the case [deg]."""
    arm_contact_ticks: int = 0
    """Ticks with a contact between the iiwa and anything else (sim.truth.arm_contacts)."""
    self_contact_ticks: int = 0
    """Ticks with a contact between two iiwa bodies (camera included)."""
    frames: int = 0
    ik_failures: int = 0
    """IK steps that returned zero velocity because the QP had no solution (mink only)."""
    first_entry_s: float | None = None
    """First tick the sphere's surface is inside the cone (truth) [s]."""
    first_detection_s: float | None = None
    """First tick the cone watch reports the obstacle present [s]."""
    max_camera_arc_deg: float = 0.0
    """Largest angle between a and its initial direction [deg]."""
    false_detections: int = 0
    """Frames with a detection (>= min_points obstacle points) while no part of the sphere was in
    the cone (truth)."""

    def robot_metrics(self) -> dict:
        latency = None
        if self.first_entry_s is not None and self.first_detection_s is not None:
            latency = self.first_detection_s - self.first_entry_s
        return {
            "aim_error_max_deg": float(np.max(self.aim_error_deg)),
            "distance_error_max_mm": float(np.max(np.abs(self.distance_error_mm))),
            "joint_limit_violations": self.joint_limit_violations,
            "min_joint_margin_deg": self.min_joint_margin_deg,
            "arm_contacts": self.arm_contact_ticks,
            "self_contacts": self.self_contact_ticks,
            "ik_failures": self.ik_failures,
            "frames": self.frames,
            "detection_latency_s": latency,
            "false_detections": self.false_detections,
            "max_camera_arc_deg": self.max_camera_arc_deg,
        }


@dataclass(frozen=True)
class RobotTick:
    """What one control tick of a robot-mode case did (handed to an observer for recording)."""

    time_s: float
    sim: object
    """The Simulation (ground truth for drawing goes through sim.truth.GroundTruth)."""
    T_world_cam: np.ndarray
    """True camera pose."""
    target_m: np.ndarray
    obstacle_m: np.ndarray
    """True sphere centre."""
    frame: object | None
    """The depth frame of this tick (None between frames)."""
    observation: object | None
    """The latest cone-watch observation (perception.cone.ConeObservation)."""
    omega_rad_s: np.ndarray
    """The planner's camera angular velocity about the target."""
    angle_deg: float
    aim_error_deg: float
    distance_error_mm: float


def nominal_hand_eye(arm_model) -> np.ndarray:
    """``X = T_E_C`` of the camera mount in the robot's own model (the CAD value a user enters on
    the controller; issue 3's calibration estimates it)."""
    import mujoco

    m, d = arm_model.model, arm_model.data
    d.qpos[:] = 0.0
    mujoco.mj_kinematics(m, d)
    mujoco.mj_camlight(m, d)
    cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "xtion/depth")
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "flange")
    if cam < 0 or site < 0:
        raise ValueError("the arm model has no camera 'xtion/depth' or site 'flange'")
    T_bc, T_be = np.eye(4), np.eye(4)
    T_bc[:3, :3], T_bc[:3, 3] = d.cam_xmat[cam].reshape(3, 3), d.cam_xpos[cam]
    T_be[:3, :3], T_be[:3, 3] = d.site_xmat[site].reshape(3, 3), d.site_xpos[site]
    return np.linalg.inv(T_be) @ T_bc


class RobotStudy:
    """The robot-mode world, built once and reset for every case (see RobotModeConfig).

    What the controller side gets, and from where:
    - joint encoders (``Simulation.joint_positions``) and the robot's own model
      (``sim.kinematics.ArmModel``) for forward kinematics;
    - the hand-eye transform: the mount's CAD value (:func:`nominal_hand_eye`);
    - the registered target and bone pose: the true ones (registration is issue 2's; the issue
      allows a known target until it lands); the cone watch and the IK take them as estimates;
    - the table plane: its known height (measured once when the cell is set up);
    - the depth frames at ``depth_hz``.
    Ground truth is used for the obstacle's scripted motion and for the metrics only.
    """

    def __init__(self, config: PaperSimConfig, robot: RobotModeConfig | None = None) -> None:
        import mujoco

        import sim  # noqa: F401  (OpenGL backend before mujoco renders)
        from controllers.camera_motion import OrbitConfig, TargetOrbit
        from controllers.ik import make_ik
        from perception.cone import ConeWatch, ConeWatchConfig
        from sim.depth import XtionNoise
        from sim.kinematics import ArmModel
        from sim.scene import SceneConfig, build_scene
        from sim.simulation import SimConfig, Simulation
        from sim.truth import GroundTruth

        self._mujoco = mujoco
        self.config = config
        self.robot = robot = robot or RobotModeConfig()
        self.scene = build_scene(SceneConfig(
            camera_distance_m=config.camera_radius_m, view_tilt_deg=robot.view_tilt_deg,
            table_x_m=robot.table_x_m, with_lwr4=False,
            obstacle_sphere_radius_m=robot.obstacle_sphere_radius_m,
            offscreen_size=robot.resolution))
        control_hz = config.rate_hz
        physics_hz = control_hz * math.ceil(500.0 / control_hz - 1e-9)
        self.sim = Simulation(self.scene, SimConfig(
            physics_hz=physics_hz, control_hz=control_hz,
            depth_hz=min(robot.depth_hz, control_hz), resolution=robot.resolution,
            seed=robot.seed, depth_noise=XtionNoise(enabled=robot.noise)))
        self.truth = GroundTruth(self.sim)
        self.arm = ArmModel()
        self.hand_eye = nominal_hand_eye(self.arm)
        self._mocap = int(self.sim.model.body_mocapid[
            mujoco.mj_name2id(self.sim.model, mujoco.mjtObj.mjOBJ_BODY, "obstacle")])
        self.T_world_bone = self.truth.T_world_bone
        self.target_m = self.truth.target_world_m
        top = mujoco.mj_name2id(self.sim.model, mujoco.mjtObj.mjOBJ_SITE, "table/bone_mount")
        table_z = float(self.sim.data.site_xpos[top][2])
        self.table_plane = (np.array([0.0, 0.0, 1.0]), -table_z)
        self.cone_config = ConeWatchConfig(apex_deg=config.cone_apex_deg, track=robot.cone_track)
        self.cone = ConeWatch(self.cone_config, bone_points_m=self.scene.bone_mesh.vertices_m,
                              table_plane_world=self.table_plane)
        self.ik = make_ik(robot.ik, rest_q=self.scene.home_qpos) if robot.ik == "mink" \
            else make_ik(robot.ik)
        self.orbit = TargetOrbit(self._flange, self.ik, q_min=self.arm.q_min,
                                 q_max=self.arm.q_max, qdot_max=self.arm.qdot_max,
                                 config=OrbitConfig(target_gain_per_s=robot.target_gain_per_s))
        self._iiwa_bodies = {
            b for b in range(self.sim.model.nbody)
            if (mujoco.mj_id2name(self.sim.model, mujoco.mjtObj.mjOBJ_BODY, b) or "")
            .startswith("iiwa14/")
        }

    def _flange(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f = self.arm.flange(q)
        return f.T_base_flange, f.J_flange

    def describe(self) -> dict:
        r = self.robot
        return {
            "ik": r.ik,
            "resolution": f"{r.resolution[0]}x{r.resolution[1]}",
            "noise": "xtion" if r.noise else "none",
            "seed": r.seed,
            "depth_hz": self.sim.config.depth_hz,
            "physics_hz": self.sim.config.physics_hz,
            "obstacle_sphere_radius_m": r.obstacle_sphere_radius_m,
            "table_x_m": r.table_x_m,
            "view_tilt_deg": r.view_tilt_deg,
            "cone_track": r.cone_track,
            "home_qpos_deg": np.degrees(self.scene.home_qpos).round(3).tolist(),
        }

    def close(self) -> None:
        self.sim.close()

    def _self_contact(self) -> bool:
        m, d = self.sim.model, self.sim.data
        bodies = self._iiwa_bodies
        for c in d.contact[: d.ncon]:
            if int(m.geom_bodyid[c.geom1]) in bodies and int(m.geom_bodyid[c.geom2]) in bodies:
                return True
        return False

    def run_case(
        self, speed_ratio: float, offset_deg: float, planner: str, *, observer=None
    ) -> RobotCaseResult:
        """One case on the robot (see the class doc and DESIGN.md §4)."""
        mujoco = self._mujoco
        config = self.config
        plan = get_planner(planner)
        steps, arc_rad, b_local, n_before = obstacle_schedule(config, speed_ratio, offset_deg)
        s, truth, cone = self.sim, self.truth, self.cone
        s.reset()
        cone.reset()
        if hasattr(self.ik, "set_rest_posture"):
            self.ik.set_rest_posture(self.scene.home_qpos)
        half = config.half_angle_deg
        omega_a = math.radians(config.camera_speed_dps)
        radius = config.camera_radius_m
        target = self.target_m
        # the cone frame: z = initial line of sight, x = the camera's image x (module doc)
        T0 = truth.T_world_cam
        z_l = T0[:3, 3] - target
        z_l /= np.linalg.norm(z_l)
        x_l = T0[:3, 0] - float(T0[:3, 0] @ z_l) * z_l
        x_l /= np.linalg.norm(x_l)
        R_l = np.column_stack([x_l, np.cross(z_l, x_l), z_l])
        obstacle = target[None, :] + b_local @ R_l.T
        a0_hat = z_l.copy()
        sphere_r = self.robot.obstacle_sphere_radius_m

        q0 = s.joint_positions("iiwa")
        self.orbit.lock(q0, target)
        lim = s.arms["iiwa"].limits
        n = len(steps)
        camera = np.zeros((n, 3))
        angle = np.zeros(n)
        in_cone = np.zeros(n, dtype=bool)
        aim = np.zeros(n)
        dist_err = np.zeros(n)
        reacting = np.zeros(n, dtype=bool)
        present = np.zeros(n, dtype=bool)
        watch_angle = np.full(n, np.nan)
        violations = arm_contacts = self_contacts = frames = false_det = 0
        min_margin = math.inf
        first_entry = first_det = None
        failures0 = getattr(self.ik, "failures", 0)
        obs = None
        entry_pad = math.asin(min(1.0, sphere_r / config.obstacle_radius_m))
        for j in range(n):
            t = j * config.dt_s
            s.data.mocap_pos[self._mocap] = obstacle[j]
            mujoco.mj_kinematics(s.model, s.data)
            mujoco.mj_camlight(s.model, s.data)
            # ---- truth (metrics)
            T_wc = truth.T_world_cam
            a = T_wc[:3, 3] - target
            b = obstacle[j] - target
            camera[j] = a
            angle[j] = angle_between_deg(a, b)
            in_cone[j] = bool(angle[j] < half and np.linalg.norm(b) < np.linalg.norm(a))
            surface_in = angle[j] < half + math.degrees(entry_pad)
            if surface_in and first_entry is None:
                first_entry = t
            aim[j] = angle_between_deg(-T_wc[:3, 2], -a)
            dist_err[j] = 1e3 * (float(np.linalg.norm(a)) - radius)
            q = s.joint_positions("iiwa")
            margin = float(np.min(np.minimum(q - lim[:, 0], lim[:, 1] - q)))
            min_margin = min(min_margin, margin)
            violations += int(margin < 0.0)
            arm_contacts += int(bool(truth.arm_contacts()))
            self_contacts += int(self._self_contact())
            # ---- the controller: encoders, depth, cone watch, planner, IK
            T_wf, _ = self._flange(q)
            T_wc_est = T_wf @ self.hand_eye
            frame = s.poll_depth()
            if frame is not None:
                frames += 1
                T_cw = np.linalg.inv(T_wc_est)
                target_cam = T_cw[:3, :3] @ target + T_cw[:3, 3]
                obs = cone.update(frame.time_s, frame.depth, frame.rays, frame.intrinsics,
                                  target_cam, T_world_cam=T_wc_est,
                                  T_cam_bone=T_cw @ self.T_world_bone)
                if obs.detected and not surface_in:
                    false_det += 1
            omega = np.zeros(3)
            if obs is not None and obs.present:
                present[j] = True
                if first_det is None:
                    first_det = t
                a_est = T_wc_est[:3, 3] - target
                b_pred = obs.predict_b(t)
                if b_pred is not None and np.any(b_pred):
                    watch_angle[j] = angle_between_deg(a_est, b_pred)
                    react = bool(watch_angle[j] < half
                                 and np.linalg.norm(b_pred) < np.linalg.norm(a_est))
                    reacting[j] = react
                    omega = plan(a_est, b_pred, obs.omega_b_rad_s, obs.k_b, in_cone=react,
                                 omega_a_rad_s=omega_a)
            cmd = self.orbit.command(q, omega, target)
            s.command_velocities("iiwa", cmd.qdot_rad_s)
            if observer is not None:
                observer(RobotTick(t, s, T_wc, target, obstacle[j].copy(), frame, obs, omega,
                                   float(angle[j]), float(aim[j]), float(dist_err[j])))
            if j + 1 < n:
                s.step()

        t_s = (steps + n_before) * config.dt_s
        arc_deg = np.degrees(arc_rad)
        arrays = (t_s, angle, camera, obstacle - target, in_cone, arc_deg, aim, dist_err,
                  reacting, present, watch_angle)
        for arr in arrays:
            arr.setflags(write=False)
        min_angle = float(angle.min())
        max_arc = max(angle_between_deg(a0_hat, c) for c in camera)
        return RobotCaseResult(
            speed_ratio=float(speed_ratio),
            offset_deg=float(offset_deg),
            planner=planner,
            min_angle_deg=min_angle,
            penetration_deg=max(0.0, half - min_angle),
            time_in_cone_s=float(np.count_nonzero(in_cone)) * config.dt_s,
            t_s=t_s,
            angle_deg=angle,
            camera_m=camera,
            obstacle_m=arrays[3],
            obstacle_arc_deg=arc_deg,
            in_cone=in_cone,
            aim_error_deg=aim,
            distance_error_mm=dist_err,
            reacting=reacting,
            watch_present=present,
            watch_angle_deg=watch_angle,
            joint_limit_violations=violations,
            min_joint_margin_deg=math.degrees(min_margin),
            arm_contact_ticks=arm_contacts,
            self_contact_ticks=self_contacts,
            frames=frames,
            ik_failures=getattr(self.ik, "failures", 0) - failures0,
            first_entry_s=first_entry,
            first_detection_s=first_det,
            max_camera_arc_deg=max_arc,
            false_detections=false_det,
        )


__all__ = [
    "MODES",
    "CaseResult",
    "PaperSimConfig",
    "RobotCaseResult",
    "RobotModeConfig",
    "RobotStudy",
    "RobotTick",
    "case_summary",
    "nominal_hand_eye",
    "obstacle_schedule",
    "run_study",
    "obstacle_path",
    "reduction",
    "run_case",
    "run_paper_sim",
]
