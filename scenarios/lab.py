"""``regassist lab``: the paper's lab experiment (Figures 4–5) end to end, from depth alone.

Per planner, on the same seed and the same obstacle trajectory:

1. start-up: a hand-eye calibration (``--handeye FILE``, or calibrate now and store it there),
   then the initial registration of the bone from depth;
2. crossing: the LWR4+ tip crosses the line of sight ``--crossing-height-m`` above the bone at
   ``--obstacle-speed`` while the bone is tracked at 30 Hz;
3. detection and escape: the cone watch finds the obstacle in the depth image, the planner turns
   it into an angular velocity about the registered target, the frame-F IK into joint velocities.

The controller knows only what a real system knows: joint encoders, its kinematic model, the
hand-eye estimate and the depth frames. Ground truth (``sim.truth``) is read for the metrics and
for drawing only.

Metric definitions (DESIGN.md §4):

- the obstacle's distance to the line of sight (``los_distance_*``) is that of the LWR4+
  end-effector's nearest point (its collision geometry; 0 while the tool cuts the line of
  sight), as the issue, DESIGN.md and the paper define it (the paper: "the point on the
  end-effector that was closest to the LOS" was the obstacle, and its distance to the LOS is
  Figure 5). ``los_tip_distance_*`` measure one fixed point, the tool tip, instead; angle(a, b)
  points b at the tip. The line of sight runs from the true bone centre to the true camera;
- "during the crossing" is while the tip is inside the cone of the camera's start pose (within
  one cone radius of the crossing point along its line);
- the visible fraction compares the bone pixels seen with those of an unobstructed view;
- the registration error is the mean vertex distance (over an evenly strided subset of at most
  2000 model vertices) between the tracked pose (mapped to the world through the hand-eye
  estimate) and the true pose;
- the detection latency runs from the first tick any LWR4+ collision geom is inside the true
  cone to the cone watch reporting an obstacle.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controllers.escape import angle_between_deg, angles_between_deg
from scenarios import common
from sim.truth import segment_distance_m, segment_distances_m

NAME = "lab"
HELP = "the paper's lab experiment: register, track, watch the cone, escape the LWR4+"
PLOTS = ["los_distance_m", "angle_ab_deg", "visible_fraction", "registration_error_mm",
         "obstacle_detected"]
# Plots shown in another's view: the tool tip's distance beside the nearest point's;
# the cone watch's detection (0/1) beside the truth (any LWR4+ geom in the cone) and tracking.
PLOTS_WITH = {"los_distance_m": ("los_tip_distance_m",),
              "obstacle_detected": ("obstacle_in_cone_truth", "tracking")}
DEFAULT_HANDEYE = common.DEFAULT_OUT_DIR / "handeye.json"
# Each planner's numbers in the summary's "runs" (what `regassist sweep lab --metric` plots).
METRICS = ("los_distance_mean_m", "los_distance_min_m", "los_tip_distance_mean_m",
           "los_tip_distance_min_m", "angle_min_deg", "visible_fraction_min",
           "visible_fraction_mean", "registration_error_mm_median", "registration_error_mm_max",
           "tracking_lost_frames", "frames_without_pose", "tracking_ms_median",
           "detection_latency_ms", "dropped_frames", "occlusion_pose_frames",
           "reacquire_after_occlusion_s", "arm_contacts", "joint_limit_violations",
           "sim_time_s", "real_time_factor")
# The summary's own numbers, repeated on each planner's row of a sweep.
# (Not the hand-eye error: a sweep calibrates once, before its runs, which then load it.)
SUMMARY_METRICS = ("obstacle_speed_mps", "crossing_height_m", "crossing_offset_m",
                   "setup_and_run_wall_s")
TRE_VERTICES = 2000


def validate(args: argparse.Namespace) -> None:
    """Raise :class:`common.UsageError` naming a bad value, before anything runs (``regassist
    lab`` and, before any of its runs, ``regassist sweep lab``). What only a plan can tell, a
    line out of the LWR4+'s reach, is refused when the first planner's run is set up."""
    from sim.obstacle import MAX_SPEED_MPS

    if args.obstacle_speed > MAX_SPEED_MPS:
        raise common.UsageError(f"--obstacle-speed {args.obstacle_speed:g} m/s is outside the "
                                f"allowed (0, {MAX_SPEED_MPS:g}]")
    if not args.crossing_height_m < args.camera_distance_m:
        raise common.UsageError(
            f"--crossing-height-m {args.crossing_height_m:g} must be in (0, "
            f"--camera-distance-m {args.camera_distance_m:g}): the tip crosses the line of "
            "sight between the bone and the camera")
    if args.bone is not None:
        if args.bone_units is None:
            raise common.UsageError(f"--bone {args.bone} needs --bone-units; allowed: m, mm")
        if not Path(args.bone).is_file():
            raise common.UsageError(f"--bone {args.bone}: no such file")
    outputs = [("--figure", args.figure), ("--series", args.series), ("--save", args.save)]
    if not Path(args.handeye).exists():  # calibrated now and stored there
        outputs.append(("--handeye", args.handeye))
    for option, path in outputs:
        common.check_output_path(option, path)
    if args.figure is not None:
        from matplotlib.backend_bases import FigureCanvasBase

        kinds = sorted(FigureCanvasBase.get_supported_filetypes())
        if Path(args.figure).suffix.lstrip(".").lower() not in kinds:
            raise common.UsageError(f"--figure {args.figure}: the file must end in one of "
                                    f"{', '.join('.' + k for k in kinds)}")
    if args.series is not None and Path(args.series).suffix != ".npz":
        raise common.UsageError(f"--series {args.series}: the file must end in .npz")


def planners_list(text: str) -> tuple[str, ...]:
    from controllers.escape import PLANNER_NAMES

    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in PLANNER_NAMES]
    if not names or bad:
        raise argparse.ArgumentTypeError(
            f"unknown planner '{bad[0] if bad else text}'; allowed: {', '.join(PLANNER_NAMES)}")
    return names


def add_arguments(p: argparse.ArgumentParser) -> None:
    common.add_obstacle_args(p, offset=True)
    p.add_argument("--camera-speed-dps", type=common.positive_float("deg/s"), default=15.0,
                   help="camera angular speed about the target [deg/s] (paper: 15)")
    p.add_argument("--planners", type=planners_list, default=("static", "paper"),
                   help="comma list of planners, each run on the same trajectory "
                        "(default static,paper)")
    p.add_argument("--ik", choices=["pinv", "mink"], default="pinv",
                   help="frame-F IK variant (default pinv)")
    p.add_argument("--duration", type=common.positive_float("s"), default=None,
                   help="simulated time per planner [s] (default: the crossing plus 1.5 s)")
    p.add_argument("--handeye", type=Path, default=DEFAULT_HANDEYE,
                   help=f"stored hand-eye calibration; calibrated and saved there if missing "
                        f"(default {DEFAULT_HANDEYE})")
    p.add_argument("--calibration-poses", type=common.int_at_least(3),
                   default=8,
                   help="poses of a start-up calibration (default 8)")
    p.add_argument("--plan-cache", type=Path, default=None, metavar="DIR",
                   help="keep the LWR4+ line plans in DIR and reuse them from there (a sweep "
                        "gives its runs OUT/plans, so its lanes plan each crossing once)")
    p.add_argument("--figure", type=Path, default=None,
                   help="PNG like the paper's Figure 5 (default: beside the recording)")
    p.add_argument("--series", type=Path, default=None,
                   help="time series of every planner as .npz (default: beside the figure)")
    f = p.add_argument_group("faults (sensor-side, injected before perception sees a frame)")
    f.add_argument("--depth-dropout", type=_fraction, default=0.0,
                   help="fraction of depth pixels randomly invalid in every frame (0-1)")
    f.add_argument("--frame-drop", type=_fraction, default=0.0,
                   help="fraction of depth frames randomly lost (0-1)")
    f.add_argument("--occlude-s", type=_interval, default=None, metavar="START:END",
                   help="the bone fully hidden (its pixels invalid) from START to END [s]")
    common.add_sim_args(p)
    common.add_recording_args(p)


def _fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
    if not 0.0 <= v < 1.0:
        raise argparse.ArgumentTypeError(f"{text} must be a fraction in [0, 1)")
    return v


def _interval(text: str) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' must be START:END in seconds") from None
    if not (0.0 <= a < b and math.isfinite(b)):
        raise argparse.ArgumentTypeError(f"'{text}' needs 0 <= START < END [s]")
    return a, b


@dataclass
class Series:
    """Per-tick metrics of one planner's run (truth-derived, for the summary and the figure)."""

    t_s: list[float] = field(default_factory=list)
    los_m: list[float] = field(default_factory=list)  # end-effector's nearest point [m]
    tip_m: list[float] = field(default_factory=list)  # the tool tip's distance [m]
    angle_deg: list[float] = field(default_factory=list)
    in_crossing: list[bool] = field(default_factory=list)
    visible: list[float] = field(default_factory=list)
    reg_err_mm: list[float] = field(default_factory=list)


def save_series(series: dict[str, Series], path: Path) -> None:
    """``<planner>/<field>`` arrays in one .npz (read back by :func:`load_series`)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **{f"{p}/{k}": np.asarray(getattr(s, k), dtype=float)
                                 for p, s in series.items()
                                 for k in ("t_s", "los_m", "tip_m", "angle_deg")})


def load_series(path: Path) -> dict[str, Series]:
    out: dict[str, Series] = {}
    with np.load(path) as z:
        for key in z.files:
            planner, name = key.split("/")
            setattr(out.setdefault(planner, Series()), name, z[key].tolist())
    old = [p for p, s in out.items() if not s.tip_m and s.t_s]
    if old:  # before the nearest point became los_m, los_m held the tool tip
        raise ValueError(f"{path} was written by an older regassist (its los_m is the tool "
                         f"tip, and it has no tip_m for {', '.join(old)}); run it again")
    return out


def _tre_mm(vertices_T: np.ndarray, T_a: np.ndarray, T_b: np.ndarray) -> float:
    """Mean distance [mm] between the (3, N) vertices [m] placed by T_a and by T_b: the
    difference (R_a − R_b) v + (t_a − t_b) in one product (a fifth of two placements' cost)."""
    d = (T_a[:3, :3] - T_b[:3, :3]) @ vertices_T
    d += (T_a[:3, 3] - T_b[:3, 3])[:, None]
    d *= d
    return float(np.sqrt(d.sum(axis=0)).mean() * 1e3)


def handeye_estimate(args) -> tuple[np.ndarray, dict]:
    """Load the stored hand-eye X, or calibrate now (and store it)."""
    from perception.handeye import load_handeye, save_handeye
    from scenarios.calibrate import build_lab, calibrate_handeye

    path: Path = args.handeye
    if path.exists():
        result = load_handeye(path)
        return result.T_E_C, {"handeye_source": str(path)}
    ns = argparse.Namespace(**vars(args))
    ns.parts = "femur,tibia"
    scene, sim, truth, model = build_lab(ns)
    run = calibrate_handeye(sim, scene, model, truth, args.calibration_poses,
                            np.random.default_rng(args.seed))
    from perception.transforms import pose_error

    err_m, err_deg = pose_error(run.result.T_E_C, truth.T_flange_cam)
    sim.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    save_handeye(run.result, path, metadata={"true_error_mm": err_m * 1e3,
                                             "true_error_deg": err_deg, "seed": args.seed})
    return run.result.T_E_C, {"handeye_source": f"calibrated now ({path})",
                              "handeye_error_mm": err_m * 1e3, "handeye_error_deg": err_deg}


def prepare_sweep(args) -> None:
    """``regassist sweep lab``: calibrate the hand-eye once (if ``--handeye`` is missing) before
    the workers start, so they all load the same stored calibration."""
    handeye_estimate(args)


class PlannerRun:
    """One planner's run of the lab experiment."""

    def __init__(self, args, planner: str, T_E_C: np.ndarray) -> None:
        from controllers.camera_motion import TargetOrbit
        from controllers.escape import get_planner
        from perception.cone import ConeWatch, ConeWatchConfig
        from perception.model import load_bone_model
        from perception.scene_prep import TablePrior
        from perception.tracking import Tracker
        from scenarios.calibrate import table_height_m, user_roi
        from sim.kinematics import ArmModel
        from sim.obstacle import PLAN_TOLERANCE_M, LineFollower, LineMotion, crossing_line
        from sim.scene import PHANTOM_PARTS, build_scene
        from sim.simulation import Simulation
        from sim.truth import GroundTruth

        self.args, self.planner_name = args, planner
        self.planner = get_planner(planner)
        self.omega_a = math.radians(args.camera_speed_dps)
        self.scene = build_scene(common.scene_config(args))
        self.sim = Simulation(self.scene, common.sim_config(args, interpolate_commands=True))
        self.truth = GroundTruth(self.sim)
        if args.bone is not None:
            self.model = load_bone_model(args.bone, args.bone_units)
        else:
            self.model = load_bone_model([PHANTOM_PARTS[p] for p in self.scene.config.bone.parts])
        self.arm = ArmModel()
        self._fk_cache = None
        self._states: list[np.ndarray] = []  # GroundTruth.metric_state() of every tick
        self._q: list[np.ndarray] = []  # the iiwa's joint positions of every tick [rad]
        self.X = T_E_C
        # The registration error's vertices: an evenly strided subset of at most TRE_VERTICES
        # of the model's. On the knee phantom (23k vertices) its mean differed from the full
        # mean by at most 0.5 % over 200 random 1 mm / 0.5° pose errors (measured), at a
        # tenth of the cost.
        step = -(-len(self.model.vertices_m) // TRE_VERTICES)
        self.tre_vertices_T_m = np.ascontiguousarray(self.model.vertices_m[::step].T)  # (3, N)
        rng = np.random.default_rng(args.seed)
        self.roi = user_roi(self.truth, self.model, rng)
        table_z = table_height_m(self.scene)
        self.table = TablePrior(height_m=table_z, height_tol_m=0.05)
        self.tracker = Tracker(self.model, self.roi, self.table)
        # One frame of >= min_points obstacle points is enough here: the empty cone gives 0
        # speckle points per frame (ConeWatchConfig.min_points), and the 2-frame default costs
        # 33 ms, 5 mm of a 0.15 m/s obstacle, of a ~0.9 s crossing (measured: 60 -> 20 ms
        # latency, no early detection with --depth-dropout 0.05, --frame-drop 0.2, --occlude-s).
        self.cone = ConeWatch(ConeWatchConfig(enter_frames=1), bone_points_m=self.model.points_m,
                              table_plane_world=(np.array([0.0, 0.0, 1.0]), -table_z))
        self.orbit = TargetOrbit(self._flange, _make_ik(args.ik, self.scene),
                                 q_min=self.arm.q_min, q_max=self.arm.q_max,
                                 qdot_max=self.arm.qdot_max)
        # The obstacle's line, scripted from the true set-up (the experimenter places it).
        target0 = self.truth.target_world_m
        cam0 = self.truth.T_world_cam[:3, 3]
        start, end = crossing_line(target0, cam0, args.crossing_height_m,
                                   args.crossing_offset_m)
        self.motion = LineMotion(tuple(start), tuple(end), args.obstacle_speed,
                                 start_delay_s=1.0)
        self.crossing_centre = 0.5 * (start + end)
        # "The crossing": while the tip is inside the cone of the camera's start pose.
        self.crossing_radius = args.crossing_height_m * math.tan(math.radians(15.0))
        self.duration = args.duration or (self.motion.start_delay_s + self.motion.travel_s + 1.5)
        follower = LineFollower(self.sim, self.motion, self.duration,
                                plan_cache_dir=args.plan_cache)
        if follower.plan_error_m > PLAN_TOLERANCE_M:
            self.sim.close()
            raise common.UsageError(
                f"the LWR4+ cannot follow the crossing line of --crossing-height-m "
                f"{args.crossing_height_m:g} and --crossing-offset-m {args.crossing_offset_m:g}:"
                f" its plan leaves the line by up to {follower.plan_error_m * 1e3:.0f} mm "
                f"(allowed: {PLAN_TOLERANCE_M * 1e3:g} mm): the line is out of its reach")
        self.sim.add_agent(follower)
        self.series = Series()
        self.logged = _Logged()
        self.target_est: np.ndarray | None = None
        self.T_cb: np.ndarray | None = None
        self.lost_frames = 0
        self.registered = False
        self.detect_time_s: float | None = None
        self.enter_time_s: float | None = None
        self.contacts = 0
        self.limit_violations = 0
        self.last_obs = None
        self.last_cmd = np.zeros(3)
        self.tracking_ms: list[float] = []
        self.fault_rng = np.random.default_rng(args.seed + 7919)
        self.dropped_frames = 0
        self.frames_without_pose = 0
        self.lost_during_occlusion = False
        self.reacquire_s: float | None = None
        self.wrong_pose_frames = 0

    def inject_faults(self, frame):
        """The sensor faults of the options: None for a dropped frame, else the frame with
        invalid pixels. The occlusion uses the true segmentation (it is the simulated world
        hiding the bone, like a drape), perception only sees the resulting depth."""
        from dataclasses import replace

        a = self.args
        if a.frame_drop and self.fault_rng.random() < a.frame_drop:
            self.dropped_frames += 1
            return None
        depth = None  # a whole-image copy, made only when a fault changes pixels
        if a.depth_dropout:
            depth = frame.depth_m.copy()
            depth[self.fault_rng.random(depth.shape) < a.depth_dropout] = 0.0
        if a.occlude_s is not None and a.occlude_s[0] <= frame.time_s < a.occlude_s[1]:
            depth = frame.depth_m.copy() if depth is None else depth
            depth[np.isin(self.truth.segmentation(), self.truth.bone_geom_ids())] = 0.0
        return frame if depth is None else replace(frame, depth=depth)

    def _fk(self, q: np.ndarray):
        """The flange state at ``q`` from the robot's own model; the last one is kept, since
        perception, control, the orbit's IK, the metrics and the recording of one tick all
        ask for the same ``q``."""
        key = q.tobytes()
        if self._fk_cache is None or self._fk_cache[0] != key:
            self._fk_cache = (key, self.arm.flange(q))
        return self._fk_cache[1]

    def _flange(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        st = self._fk(q)
        return st.T_base_flange, st.J_flange

    def perceive(self, frame) -> None:
        """Tracking and cone watch on one depth frame (robot knowledge only)."""
        q = self.sim.joint_positions("iiwa")
        T_wc = self._fk(q).T_base_flange @ self.X
        res = self.tracker.update(frame.depth, frame.intrinsics, T_wc)
        self.tracking_ms.append(res.latency_s * 1e3)
        occ = self.args.occlude_s
        hidden = occ is not None and occ[0] <= frame.time_s < occ[1]
        if hidden and res.tracking:
            self.wrong_pose_frames += 1  # a pose reported while the bone cannot be seen
        if hidden and not res.tracking:
            self.lost_during_occlusion = True
        if (occ is not None and frame.time_s >= occ[1] and res.tracking
                and self.reacquire_s is None):
            self.reacquire_s = frame.time_s - occ[1]
        if res.tracking and res.pose is not None:
            self.T_cb = res.pose
            c = self.model.centre_m
            self.target_est = (T_wc @ self.T_cb)[:3, :3] @ c + (T_wc @ self.T_cb)[:3, 3]
            self.registered = True
            if not self.orbit.locked:
                self.orbit.lock(q, self.target_est)
        else:
            self.T_cb = None
            self.frames_without_pose += 1
            if self.registered:
                self.lost_frames += 1
        if self.target_est is None:
            return
        target_cam = np.linalg.inv(T_wc) @ np.append(self.target_est, 1.0)
        self.last_obs = self.cone.update(frame.time_s, frame.depth, frame.rays,
                                         frame.intrinsics, target_cam[:3], T_world_cam=T_wc,
                                         T_cam_bone=self.T_cb)
        if self.last_obs.present and self.detect_time_s is None:
            self.detect_time_s = frame.time_s

    def control(self) -> None:
        """Escape command for this control period (joint velocities to the iiwa)."""
        obs = self.last_obs
        q = self.sim.joint_positions("iiwa")
        if obs is None or not self.orbit.locked or self.target_est is None:
            self.sim.command_velocities("iiwa", np.zeros(7))
            self.last_cmd = np.zeros(3)
            return
        cam = (self._fk(q).T_base_flange @ self.X)[:3, 3]
        a = cam - self.target_est
        b = obs.predict_b(self.sim.time_s) if obs.present else None
        omega = np.zeros(3)
        if b is not None and np.linalg.norm(b) > 1e-6:
            omega = self.planner(a, b, obs.omega_b_rad_s, obs.k_b, in_cone=obs.present,
                                 omega_a_rad_s=self.omega_a)
        self.last_cmd = omega
        if not np.any(omega):
            self.sim.command_velocities("iiwa", np.zeros(7))
            return
        cmd = self.orbit.command(q, omega, self.target_est)
        self.sim.command_velocities("iiwa", cmd.qdot_rad_s)

    def measure(self, frame_tick: bool) -> None:
        """This tick's truth: its state is kept for the metrics :meth:`finish` computes over
        all ticks at once (vectorised: per tick in Python they took ~0.3 ms, 1 ms a 320x240
        depth frame); the registration error on camera ticks, contacts every tick."""
        tr, s = self.truth, self.series
        s.t_s.append(self.sim.time_s)
        self._states.append(tr.metric_state())
        q = self.sim.joint_positions("iiwa")
        self._q.append(q)
        if not frame_tick:
            s.reg_err_mm.append(s.reg_err_mm[-1] if s.reg_err_mm else float("nan"))
        elif self.T_cb is not None:
            T_wb_est = self._fk(q).T_base_flange @ self.X @ self.T_cb
            s.reg_err_mm.append(_tre_mm(self.tre_vertices_T_m, T_wb_est, tr.T_world_bone))
        else:
            s.reg_err_mm.append(float("nan"))
        if tr.arm_contacts():
            self.contacts += 1

    def finish(self) -> None:
        """The per-tick metrics of every tick measured so far, into :attr:`series`: distances
        to the line of sight, angle(a, b), the crossing, when the obstacle first entered the
        true cone, and the ticks outside the joint limits."""
        s = self.series
        if not self._states:
            return
        m = self.truth.metrics(np.array(self._states))
        s.los_m = m.clearance_m.tolist()
        tip = segment_distances_m(m.tip_m, m.tip_m, m.target_m, m.camera_m)  # tip as a point
        angle = angles_between_deg(m.camera_m - m.target_m, m.tip_m - m.target_m)  # a, b
        bad = np.flatnonzero(np.isnan(angle))
        if len(bad):  # the per-tick code raised there too: angle(a, b) is undefined
            raise ValueError(f"angle(a, b) is undefined at t={s.t_s[bad[0]]:.3f} s: the tool tip "
                             "or the camera is at the bone centre")
        s.tip_m, s.angle_deg = tip.tolist(), angle.tolist()
        d = m.tip_m - self.crossing_centre
        s.in_crossing = (np.sqrt(np.sum(d * d, axis=1)) <= self.crossing_radius).tolist()
        entered = np.flatnonzero(m.in_cone)
        self.enter_time_s = s.t_s[entered[0]] if len(entered) else None
        q = np.array(self._q)
        self.limit_violations = int(np.count_nonzero(
            np.any(q < self.arm.q_min, axis=1) | np.any(q > self.arm.q_max, axis=1)))

    def log_static(self, rec) -> None:
        """The geometry the 3D view needs once: the lab and the registered model's mesh."""
        from scenarios import recording as R

        rec.log_model_static(self.sim.model)
        rec.log_mesh(R.BONE_REGISTERED, self.model.vertices_m, self.model.faces,
                     color=[120, 200, 120, 160])

    def run(self, rec=None, prefix: str = "", world: bool = False) -> float:
        """The whole run; returns its wall time [s]. ``rec``: a Recorder for the plots
        (under ``prefix``) and, with ``world``, the 3D scene and the camera; None records
        nothing (benchmarks/lab.py times it both ways)."""
        from scenarios import recording as R

        stream = None
        if rec is not None and world:
            stream = R.CameraStream(rec, self.args.record_hz, self.args.max_points)
        # Set-up, like the scene build: the camera's GL context and renderer (~0.1 s) are made
        # on first use, which would otherwise land inside the timed loop's first frame.
        _ = self.sim.camera
        with common.set_up_objects_frozen():
            return self._loop(rec, prefix, stream)

    def _loop(self, rec, prefix: str, stream) -> float:
        """The timed loop of :meth:`run`; returns its wall time [s]."""
        t0 = time.perf_counter()
        try:
            self._ticks(rec, prefix, stream)
        finally:
            self.finish()  # what was measured so far, also when a tick failed
        return time.perf_counter() - t0

    def _ticks(self, rec, prefix: str, stream) -> None:
        n_vis = 0
        while self.sim.time_s < self.duration - 1e-9:
            self.sim.step()
            frame = self.sim.poll_depth()
            seen = self.inject_faults(frame) if frame is not None else None
            if seen is not None:
                self.perceive(seen)
            self.control()
            self.measure(frame is not None)
            if frame is None:
                continue
            n_vis += 1
            if n_vis % 3 == 1:  # 10 Hz: a bone-only depth render each
                self.series.visible.append(self.truth.visible_bone_fraction())
            if rec is not None:
                _record_plots(rec, self, prefix)
                if stream is not None:
                    _record_world(rec, stream, self, frame)

    def summary(self, wall_s: float) -> dict:
        s = self.series
        los = np.array(s.los_m, dtype=float)
        tip = np.array(s.tip_m)
        crossing = np.array(s.in_crossing)
        ang = np.array(s.angle_deg)
        vis = np.array(s.visible) if s.visible else np.array([np.nan])
        err = np.array(s.reg_err_mm)
        err = err[np.isfinite(err)]
        latency = None
        if self.detect_time_s is not None and self.enter_time_s is not None:
            latency = (self.detect_time_s - self.enter_time_s) * 1e3
        return {
            "planner": self.planner_name,
            "los_distance_mean_m": float(los[crossing].mean()) if crossing.any() else None,
            "los_distance_min_m": float(los[crossing].min()) if crossing.any() else None,
            "los_tip_distance_mean_m": float(tip[crossing].mean()) if crossing.any() else None,
            "los_tip_distance_min_m": float(tip[crossing].min()) if crossing.any() else None,
            "angle_min_deg": float(ang.min()),
            "visible_fraction_min": float(np.nanmin(vis)),
            "visible_fraction_mean": float(np.nanmean(vis)),
            "registration_error_mm_median": float(np.median(err)) if err.size else None,
            "registration_error_mm_max": float(err.max()) if err.size else None,
            "tracking_lost_frames": self.lost_frames,
            "frames_without_pose": self.frames_without_pose,
            "tracking_ms_median": float(np.median(self.tracking_ms)) if self.tracking_ms
            else None,
            "detection_latency_ms": latency,
            "dropped_frames": self.dropped_frames,
            "occlusion_lost": self.lost_during_occlusion if self.args.occlude_s else None,
            "occlusion_pose_frames": self.wrong_pose_frames if self.args.occlude_s else None,
            "reacquire_after_occlusion_s": self.reacquire_s,
            "arm_contacts": self.contacts,
            "joint_limit_violations": self.limit_violations,
            "sim_time_s": round(self.sim.time_s, 6),
            "real_time_factor": self.sim.time_s / wall_s,
        }


def _make_ik(kind: str, scene):
    """The frame-F IK of ``--ik``, configured as in paper-sim's robot mode. The mink variant
    gets the iiwa's own model only: the controller does not know where the LWR4+ is (it sees
    it in the depth image, as the paper's system did)."""
    from controllers.ik import make_ik

    if kind == "mink":
        return make_ik(kind, rest_q=scene.home_qpos)
    return make_ik(kind)


def _record_plots(rec, run: PlannerRun, prefix: str) -> None:
    # This tick's metrics, one instant with the plain-float functions (the series gets the
    # same values from finish's vectorised pass over all ticks: tests hold them equal to
    # ~1e-15 m, and in five lab configurations every plotted value was the series' float).
    s, tr = run.series, run.truth
    target, cam, tip = tr.target_world_m, tr.T_world_cam[:3, 3], tr.obstacle_tip_world_m
    values = {f"{prefix}los_distance_m": tr.end_effector_clearance_m(target, cam),
              f"{prefix}los_tip_distance_m": segment_distance_m(tip, tip, target, cam),
              f"{prefix}angle_ab_deg": angle_between_deg(cam - target, tip - target),
              f"{prefix}registration_error_mm": s.reg_err_mm[-1]}
    if s.visible:
        values[f"{prefix}visible_fraction"] = s.visible[-1]
    obs = run.last_obs
    values[f"{prefix}obstacle_detected"] = float(obs is not None and obs.present)
    values[f"{prefix}obstacle_in_cone_truth"] = float(tr.obstacle_in_cone(target, cam))
    values[f"{prefix}tracking"] = float(run.T_cb is not None)
    rec.log_scalars(run.sim.time_s, **{k: v for k, v in values.items() if math.isfinite(v)})


@dataclass
class _Logged:
    """What the recording shows now, so that unchanged overlays are not logged again (Rerun
    keeps showing an entity's latest value): measured, re-logging the cone, line of sight and
    clears at 30 Hz was a third of the recording's cost."""

    sight_m: np.ndarray | None = None  # (target, camera) of the drawn cone and line of sight
    T_bone: np.ndarray | None = None
    obstacle: bool = False
    escape: bool = False


_SIGHT_TOL_M = 0.5e-3  # redraw the cone once its apex or the camera moved this far [m]
_BONE_TOL_M = 0.1e-3  # relog the registered model once it moved this far [m] (or 0.01 deg)


def _record_world(rec, stream, run: PlannerRun, frame) -> None:
    from perception.transforms import pose_error
    from scenarios import recording as R

    t = run.sim.time_s
    tr, shown = run.truth, run.logged
    rec.log_body_poses(run.sim.model, run.sim.data, t)
    stream.maybe_log(t, tr.T_world_cam, frame)
    target, cam = tr.target_world_m, tr.T_world_cam[:3, 3]
    sight = np.stack([target, cam])
    if shown.sight_m is None or np.abs(sight - shown.sight_m).max() > _SIGHT_TOL_M:
        rec.log_line_strips(R.LINE_OF_SIGHT, [sight], colors=[[80, 200, 255]], sim_time_s=t)
        rec.log_line_strips(R.CONE, _cone_rays(target, cam, 15.0), colors=[[255, 220, 80]],
                            sim_time_s=t)
        shown.sight_m = sight
    if run.T_cb is not None:
        q = run.sim.joint_positions("iiwa")
        T = run._fk(q).T_base_flange @ run.X @ run.T_cb
        moved = shown.T_bone is None or any(
            e > tol for e, tol in zip(pose_error(T, shown.T_bone), (_BONE_TOL_M, 0.01),
                                      strict=True))
        if moved:
            rec.log_transform(R.BONE_REGISTERED, T, sim_time_s=t, buffered=True)
            shown.T_bone = T
    obs = run.last_obs
    if obs is not None and obs.present and obs.position_m is not None:
        rec.log_points(R.OBSTACLE_POINT, obs.position_m[None], colors=[[255, 60, 60]],
                       radii=[0.015], sim_time_s=t)
        if obs.velocity_mps is not None:
            rec.log_arrows(R.OBSTACLE_VELOCITY, obs.position_m[None],
                           obs.velocity_mps[None] * 0.5, sim_time_s=t)
        shown.obstacle = True
    elif shown.obstacle:
        rec.clear(R.OBSTACLE_POINT, t)
        rec.clear(R.OBSTACLE_VELOCITY, t)
        shown.obstacle = False
    if np.any(run.last_cmd):
        rec.log_arrows(R.ESCAPE_COMMAND, cam[None], np.cross(run.last_cmd, cam - target)[None],
                       colors=[[120, 255, 120]], sim_time_s=t)
        shown.escape = True
    elif shown.escape:
        rec.clear(R.ESCAPE_COMMAND, t)
        shown.escape = False


def _cone_rays(target: np.ndarray, cam: np.ndarray, half_deg: float, n: int = 12) -> list:
    a = cam - target
    length = np.linalg.norm(a)
    a_hat = a / length
    u = np.cross(a_hat, [1.0, 0.0, 0.0])
    if np.linalg.norm(u) < 1e-6:
        u = np.cross(a_hat, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(a_hat, u)
    r = length * math.tan(math.radians(half_deg))
    rim = [cam + r * (math.cos(t) * u + math.sin(t) * v)
           for t in np.linspace(0, 2 * math.pi, n + 1)]
    return [np.stack([target, p]) for p in rim[:-1]] + [np.stack(rim)]


def run(args: argparse.Namespace) -> dict:
    from scenarios import recording as R

    validate(args)
    target = common.recording_target(args, NAME)
    figure = args.figure or (Path(target["save_path"]).with_suffix(".png")
                             if target["save_path"] else common.DEFAULT_OUT_DIR / "lab.png")
    series_path = args.series or figure.with_suffix(".npz")
    for option, given, path in (("--figure", args.figure, figure),
                                ("--series", args.series, series_path)):
        if given is None:  # validate() checked the ones given
            common.check_output_path(f"the default {option}", path)
    t_setup = time.perf_counter()
    X, handeye_info = handeye_estimate(args)
    runs_out = []
    series = {}
    # The 3D world and the depth of one planner's run are recorded (runs share the timeline,
    # so two arms' worth of poses would overwrite each other); every planner's metrics are.
    shown = next((p for p in args.planners if p != "static"), args.planners[0])
    # The first run is set up before the recording opens: it refuses a line the LWR4+ cannot
    # follow (every planner's run has the same line), and a refusal must not overwrite an
    # earlier recording at --save.
    first = PlannerRun(args, args.planners[0], X)
    try:
        recorder = R.Recorder("regassist_lab", **target)
    except BaseException:
        first.sim.close()
        raise
    with recorder as rec:
        for i, planner in enumerate(args.planners):
            run_ = first if i == 0 else PlannerRun(args, planner, X)
            try:  # its simulation is closed however the run ends
                prefix = f"{planner}/"
                if planner == shown:
                    tw = run_.truth.target_world_m
                    rec.send_blueprint(R.grouped_plots_blueprint(
                        {m: [f"{p}/{n}" for p in args.planners for n in (m, *PLOTS_WITH.get(m, ()))]
                         for m in PLOTS},
                        eye_position_m=tw + [-1.0, -1.4, 0.9], look_target_m=tw + [-0.3, 0, 0.3]))
                    run_.log_static(rec)
                    rec.log_text("world/info", f"3D view: planner '{shown}', obstacle "
                                 f"{args.obstacle_speed:g} m/s; plots: {', '.join(args.planners)}",
                                 static=True)
                wall = run_.run(rec, prefix, world=planner == shown)
            finally:
                run_.sim.close()
            runs_out.append(run_.summary(wall))
            series[planner] = run_.series
    from scenarios.figures_lab import plot_figure5

    plot_figure5(series, args.obstacle_speed, figure)
    save_series(series, series_path)
    return {
        "scenario": NAME,
        "obstacle_speed_mps": args.obstacle_speed,
        "crossing_height_m": args.crossing_height_m,
        "crossing_offset_m": args.crossing_offset_m,
        "resolution": f"{args.resolution[0]}x{args.resolution[1]}",
        "ik": args.ik,
        **handeye_info,
        "runs": runs_out,
        "setup_and_run_wall_s": time.perf_counter() - t_setup,
        "figure": str(figure),
        "series": str(series_path),
        "rrd": str(target["save_path"]) if target["save_path"] else None,
    }

