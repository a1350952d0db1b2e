"""``regassist paper-sim``: the paper's simulation study (Figure 3), kinematic or on the robot.

Every speed ratio x offset x planner case of DESIGN.md §4 is run; the static camera is the
baseline of each case's reduction.  Outputs: the summary (``--json``: ``{"cases": [...], ...}``),
a CSV of the cases, a PNG laid out like the paper's Figure 3, and an ``.rrd`` with the camera,
the cone, the obstacle and the angle(a, b) plots of every case (the 3-D scene of one case,
``--record-case``).
"""

from __future__ import annotations

import argparse
import csv
import math
import time
from pathlib import Path

import numpy as np

from controllers.escape import PLANNER_NAMES
from controllers.ik import IK_NAMES
from scenarios import common
from scenarios.paper_sim import MODES, PaperSimConfig, RobotModeConfig, run_study

NAME = "paper-sim"
HELP = "the paper's Figure 3 study: escape planners vs a static camera (kinematic or robot)"
DEFAULT_CSV = common.DEFAULT_OUT_DIR / "paper-sim.csv"
DEFAULT_PNG = common.DEFAULT_OUT_DIR / "paper-sim.png"
RECORD_FOVY_DEG = 45.0
"""Vertical FOV [deg] of the camera drawn in kinematic mode (the Xtion's, DESIGN.md §5)."""
CONE_DRAW_LINES = 12
"""Generator lines drawn on the cone surface (chosen: readable, cheap)."""


# ---------------------------------------------------------------------------- argument types
def _float_list(kind: str, check):
    def parse(text: str) -> tuple[float, ...]:
        values = []
        for part in text.split(","):
            try:
                v = float(part)
            except ValueError:
                raise argparse.ArgumentTypeError(
                    f"'{part}' is not a number; give a comma list of {kind}") from None
            try:
                check(v)
            except ValueError as err:
                raise argparse.ArgumentTypeError(str(err)) from None
            values.append(v)
        return tuple(values)

    return parse


def _check_ratio(v: float) -> None:
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"speed ratio must be > 0, got {v:g}")


def _check_offset(v: float) -> None:
    if not (math.isfinite(v) and 0.0 <= v < 90.0):
        raise ValueError(f"offset must be in [0, 90) deg, got {v:g}")


def _apex(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number (deg)") from None
    if not (math.isfinite(v) and 0.0 < v < 180.0):
        raise argparse.ArgumentTypeError(f"cone apex angle must be in (0, 180) deg, got {v:g}")
    return v


def _planners(text: str) -> tuple[str, ...]:
    names = tuple(p.strip() for p in text.split(","))
    for p in names:
        if p not in PLANNER_NAMES:
            raise argparse.ArgumentTypeError(
                f"unknown planner '{p}'; allowed: {', '.join(PLANNER_NAMES)}")
    return names


def _record_case(text: str) -> tuple[float, float, str]:
    parts = text.split(",")
    try:
        if len(parts) != 3:
            raise ValueError
        return float(parts[0]), float(parts[1]), parts[2].strip()
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"'{text}' is not RATIO,OFFSET_DEG,PLANNER (e.g. 1.5,5,paper)") from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("study (DESIGN.md §4; defaults are the paper's)")
    g.add_argument("--speed-ratios", type=_float_list("ratios > 0", _check_ratio),
                   default=(1.2, 1.5, 2.0, 3.0),
                   help="obstacle/camera angular speed ratios (default 1.2,1.5,2,3)")
    g.add_argument("--offsets-deg", type=_float_list("offsets in [0, 90) deg", _check_offset),
                   default=(0.0, 5.0, 10.0),
                   help="closest angular distance of the obstacle to the axis (default 0,5,10)")
    g.add_argument("--cone-apex-deg", type=_apex, default=30.0,
                   help="full apex angle of the cone, in (0, 180) (default 30)")
    g.add_argument("--camera-speed-dps", type=common.positive_float("deg/s"), default=15.0,
                   help="camera angular speed about the target (default 15)")
    g.add_argument("--planners", type=_planners, default=("static", "paper", "greedy"),
                   help=f"comma list of {', '.join(PLANNER_NAMES)} (default static,paper,greedy)")
    g.add_argument("--rate-hz", type=common.positive_float("Hz"), default=100.0,
                   help="update (control) rate (default 100)")
    g.add_argument("--mode", choices=MODES, default="kinematic",
                   help="kinematic: camera point on the sphere; robot: the iiwa carries it")
    r = p.add_argument_group("robot mode")
    r.add_argument("--ik", choices=IK_NAMES, default="pinv",
                   help="frame-F IK variant (default pinv)")
    r.add_argument("--resolution", type=common.resolution, default=(640, 480),
                   help="depth mode: 640x480 or 320x240 (default 640x480)")
    r.add_argument("--noise", choices=["none", "xtion"], default="xtion",
                   help="depth noise model (default xtion)")
    r.add_argument("--seed", type=common.int_at_least(0), default=0,
                   help="seed of the depth noise, an integer >= 0 (default 0)")
    r.add_argument("--obstacle-radius-m", type=common.positive_float("m"),
                   default=RobotModeConfig.obstacle_sphere_radius_m,
                   help="radius of the rendered obstacle sphere, 0.005-0.05 (default "
                        f"{RobotModeConfig.obstacle_sphere_radius_m:g})")
    o = p.add_argument_group("outputs")
    o.add_argument("--csv", type=Path, default=DEFAULT_CSV, help=f"(default {DEFAULT_CSV})")
    o.add_argument("--png", type=Path, default=DEFAULT_PNG, help=f"(default {DEFAULT_PNG})")
    o.add_argument("--record-case", type=_record_case, default=None,
                   help="RATIO,OFFSET_DEG,PLANNER whose 3-D scene goes into the .rrd "
                        "(default: first ratio, first offset > 0, first moving planner)")
    common.add_recording_args(p)


def _showcase(config: PaperSimConfig, chosen) -> tuple[float, float, str]:
    if chosen is not None:
        ratio, offset, planner = chosen
        if ratio not in config.speed_ratios or offset not in config.offsets_deg \
                or planner not in config.planners:
            raise common.UsageError(
                f"--record-case {ratio:g},{offset:g},{planner} is not one of the cases run")
        return ratio, offset, planner
    offset = next((o for o in config.offsets_deg if o > 0.0), config.offsets_deg[0])
    planner = next((p for p in config.planners if p != "static"), config.planners[0])
    return config.speed_ratios[0], offset, planner


def angle_plot_name(ratio: float, offset: float, planner: str) -> str:
    """Plot name of one case's angle(a, b) series."""
    return f"angle_k{ratio:g}_off{offset:g}_{planner}"


# ------------------------------------------------------------------------------- drawing math
def cone_strips(target: np.ndarray, a: np.ndarray, half_angle_deg: float) -> list[np.ndarray]:
    """Line strips drawing the cone (apex at the target, axis a, length |a|): generator lines and
    the rim circle at the camera's distance."""
    length = float(np.linalg.norm(a))
    a_hat = a / length
    e = np.eye(3)[int(np.argmin(np.abs(a_hat)))]
    u = np.cross(a_hat, e)
    u /= np.linalg.norm(u)
    v = np.cross(a_hat, u)
    h = math.radians(half_angle_deg)
    ang = np.linspace(0.0, 2.0 * math.pi, 49)
    rim = target + length * (math.cos(h) * a_hat[None, :] + math.sin(h) * (
        np.cos(ang)[:, None] * u[None, :] + np.sin(ang)[:, None] * v[None, :]))
    step = (len(ang) - 1) // CONE_DRAW_LINES
    lines = [np.stack([target, rim[i]]) for i in range(0, len(ang) - 1, step)]
    return [rim, *lines]


def look_at(camera: np.ndarray, target: np.ndarray) -> np.ndarray:
    """T_world_cam of a camera at ``camera`` looking at ``target`` (MuJoCo convention: -z)."""
    z = camera - target
    z = z / np.linalg.norm(z)
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = ref - float(ref @ z) * z
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = camera
    return T


# ---------------------------------------------------------------------------------- recording
def _log_geometry(rec, t: float, target: np.ndarray, a: np.ndarray, b: np.ndarray,
                  half_angle_deg: float, camera_velocity: np.ndarray | None,
                  obstacle_velocity: np.ndarray | None) -> None:
    from scenarios import recording as R

    rec.log_line_strips(R.CONE, cone_strips(target, a, half_angle_deg), colors=[90, 160, 255],
                        radii=0.002, sim_time_s=t)
    rec.log_line_strips(R.LINE_OF_SIGHT, [np.stack([target, target + a])], colors=[255, 220, 0],
                        radii=0.003, sim_time_s=t)
    rec.log_points(R.OBSTACLE_POINT, (target + b)[None, :], colors=[230, 40, 40], radii=0.015,
                   sim_time_s=t)
    if obstacle_velocity is not None:
        rec.log_arrows(R.OBSTACLE_VELOCITY, (target + b)[None, :], obstacle_velocity[None, :],
                       colors=[230, 40, 40], sim_time_s=t)
    if camera_velocity is not None:
        rec.log_arrows(R.ESCAPE_COMMAND, (target + a)[None, :], camera_velocity[None, :],
                       colors=[40, 200, 80], sim_time_s=t)


def _log_kinematic_case(rec, res, half_angle_deg: float, dt_s: float) -> None:
    from scenarios import recording as R

    target = np.zeros(3)
    rec.log_points(R.TARGET, target[None, :], colors=[255, 255, 255], radii=0.01, static=True)
    n = len(res.t_s)
    for j in range(n):
        t = float(res.t_s[j])
        a, b = res.camera_m[j], res.obstacle_m[j]
        v_cam = (res.camera_m[j + 1] - a) / dt_s if j + 1 < n else np.zeros(3)
        v_obs = (res.obstacle_m[j + 1] - b) / dt_s if j + 1 < n else np.zeros(3)
        rec.log_camera(t, look_at(target + a, target), 640, 480, RECORD_FOVY_DEG)
        _log_geometry(rec, t, target, a, b, half_angle_deg, v_cam, v_obs)


DEPTH_LOG_EVERY = 3
"""The recorded case logs the depth image and cloud every this many frames (10 Hz at 30 Hz;
chosen: a 640x480 float image is 1.2 MB, every frame would make a ~150 MB file per case)."""


class _RobotCaseLogger:
    """Observer of one robot-mode case: scene, camera, cone watch and command at each frame."""

    def __init__(self, rec, half_angle_deg: float) -> None:
        self.rec = rec
        self.half = half_angle_deg
        self._static_done = False
        self._frames = 0

    def __call__(self, tick) -> None:
        from scenarios import recording as R

        rec = self.rec
        s = tick.sim
        if not self._static_done:
            rec.log_model_static(s.model)
            rec.log_points(R.TARGET, tick.target_m[None, :], colors=[255, 255, 255], radii=0.01,
                           static=True)
            self._static_done = True
        t = tick.time_s
        obs = tick.observation
        rec.log_scalars(t, aim_error_deg=tick.aim_error_deg,
                        distance_error_mm=tick.distance_error_mm)
        if tick.frame is None:
            return
        cam = s.camera
        f = tick.frame
        rec.log_body_poses(s.model, s.data, t)
        full = self._frames % DEPTH_LOG_EVERY == 0
        self._frames += 1
        rec.log_camera(t, tick.T_world_cam, cam.width, cam.height, cam.intrinsics.fovy_deg,
                       f.depth_m if full else None, f.points_cam() if full else None,
                       max_points=20_000)
        a = tick.T_world_cam[:3, 3] - tick.target_m
        b = tick.obstacle_m - tick.target_m
        v_cam = np.cross(tick.omega_rad_s, a)
        _log_geometry(rec, t, tick.target_m, a, b, self.half, v_cam, None)
        if obs is not None:
            if len(obs.obstacle_points_m):
                rec.log_points(R.OBSTACLE_DETECTED, obs.obstacle_points_m,
                               colors=[255, 120, 0], radii=0.002, sim_time_s=t)
            else:
                rec.clear(R.OBSTACLE_DETECTED, t)
            if obs.position_m is not None and obs.velocity_mps is not None:
                rec.log_arrows(R.OBSTACLE_VELOCITY, obs.position_m[None, :],
                               obs.velocity_mps[None, :], colors=[255, 120, 0], sim_time_s=t)
            rec.log_scalars(t, cone_points=float(obs.n_points),
                            cone_present=float(obs.present),
                            nearest_los_distance_m=(obs.nearest_distance_m
                                                    if obs.nearest_distance_m is not None
                                                    else math.nan),
                            hole_fraction=obs.hole_fraction)


def _log_angle_series(rec, results) -> None:
    """Every case's angle(a, b) on the shared time grid (one log call per time step)."""
    longest = max(len(r.t_s) for r in results)
    names = [angle_plot_name(r.speed_ratio, r.offset_deg, r.planner) for r in results]
    for j in range(longest):
        values = {n: float(r.angle_deg[j]) for n, r in zip(names, results, strict=True)
                  if j < len(r.t_s)}
        t = next(float(r.t_s[j]) for r in results if j < len(r.t_s))
        rec.log_scalars(t, **values)


# ------------------------------------------------------------------------------------ outputs
def write_csv(cases: list[dict], path: Path) -> Path:
    """The cases as CSV (one row each; None written as an empty field)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fields: list[str] = []
    for c in cases:
        fields += [k for k in c if k not in fields]
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for c in cases:
            w.writerow({k: ("" if v is None else v) for k, v in c.items()})
    return path


def format_table(cases: list[dict], robot: bool) -> str:
    head = f"{'ratio':>5} {'offset':>6} {'planner':<7} {'min angle':>9} {'penetr.':>8} " \
           f"{'reduction':>9}"
    if robot:
        head += f" {'aim max[deg]':>12} {'dist max[mm]':>12} {'viol.':>5} {'contacts':>8}"
    lines = [head]
    for c in cases:
        red = "-" if c["reduction"] is None else f"{c['reduction']:.3f}"
        line = f"{c['speed_ratio']:>5g} {c['offset_deg']:>6g} {c['planner']:<7} " \
               f"{c['min_angle_deg']:>9.3f} {c['penetration_deg']:>8.3f} {red:>9}"
        if robot:
            line += f" {c['aim_error_max_deg']:>12.3f} {c['distance_error_max_mm']:>12.2f}" \
                    f" {c['joint_limit_violations']:>5d} {c['arm_contacts']:>8d}"
        lines.append(line)
    return "\n".join(lines)


def run(args: argparse.Namespace) -> dict:
    from scenarios.figures import figure3
    from scenarios.recording import Recorder, paper_sim_blueprint

    config = PaperSimConfig(
        speed_ratios=args.speed_ratios, offsets_deg=args.offsets_deg,
        cone_apex_deg=args.cone_apex_deg, camera_speed_dps=args.camera_speed_dps,
        planners=args.planners, rate_hz=args.rate_hz)
    robot = None
    if args.mode == "robot":
        robot = RobotModeConfig(ik=args.ik, resolution=args.resolution,
                                noise=args.noise == "xtion", seed=args.seed,
                                obstacle_sphere_radius_m=args.obstacle_radius_m)
    show = _showcase(config, args.record_case)
    if args.png.suffix.lower() != ".png":
        raise common.UsageError(f"--png {args.png}: the file must end in .png")
    common.check_output_path("--csv", args.csv)
    common.check_output_path("--png", args.png)
    target = common.recording_target(args, NAME)
    t0 = time.perf_counter()
    angle_views = [
        (f"angle(a, b), ratio {r:g} [deg]",
         [angle_plot_name(r, o, p) for o in config.offsets_deg for p in config.planners])
        for r in config.speed_ratios
    ]
    extra = ["aim_error_deg", "distance_error_mm", "cone_points"] if robot else []
    with Recorder(f"regassist_{NAME.replace('-', '_')}", **target) as rec:
        rec.send_blueprint(paper_sim_blueprint(angle_views, extra_plots=extra,
                                               with_depth=robot is not None))

        def observer_for(ratio, offset, planner):
            if (ratio, offset, planner) == show:
                return _RobotCaseLogger(rec, config.half_angle_deg)
            return None

        summary, results = run_study(config, mode=args.mode, robot=robot,
                                     observer_for=observer_for)
        if robot is None:
            chosen = next(r for r in results
                          if (r.speed_ratio, r.offset_deg, r.planner) == show)
            _log_kinematic_case(rec, chosen, config.half_angle_deg, config.dt_s)
        _log_angle_series(rec, results)
    wall = time.perf_counter() - t0
    csv_path = write_csv(summary["cases"], args.csv)
    png_path = figure3(results, config.half_angle_deg, args.png,
                       title=f"paper-sim, {args.mode} mode"
                             + (f" ({robot.ik} IK, {args.resolution[0]}x{args.resolution[1]})"
                                if robot else ""))
    if not args.json:
        print(format_table(summary["cases"], robot is not None))
    out = {"scenario": NAME, "mode": args.mode}
    out.update(summary)
    out.update({
        "csv": str(csv_path), "png": str(png_path),
        "rrd": str(target["save_path"]) if target["save_path"] else None,
        "recorded_case": {"speed_ratio": show[0], "offset_deg": show[1], "planner": show[2]},
        "wall_time_s": wall,
    })
    return out
