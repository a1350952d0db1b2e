"""``regassist calibrate``: eye-in-hand calibration of the iiwa's depth camera against the knee.

The iiwa moves through N poses around the knee (joint targets from IK on the robot's own model,
``sim.kinematics.ArmModel``), waits for its servos to settle, registers the bone in each view and
solves AX = XB for X = T_E_C (``perception.handeye``). The flange poses come from forward
kinematics of the measured joints; the bone poses from registration. The result is compared with
the simulator's true mount (a metric only) and saved with ``save_handeye``.

Before X is known the robot aims its views and places the region of interest with a nominal
mount, :data:`NOMINAL_T_E_C` (what a bracket drawing gives: the optical axis along the flange
axis, 60 mm out; the lens's sideways offset is left for the calibration to find), so the
region of interest is made larger by the nominal mount's possible error.

Also home to the lab helpers the registration study shares: the robot's camera estimate,
the region of interest a user would give, the table prior and moving the arm until it settles.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scenarios import common

NAME = "calibrate"
HELP = "hand-eye calibration: move the iiwa around the knee, register, solve AX = XB"

DEFAULT_OUT = common.DEFAULT_OUT_DIR / "handeye.json"
# The nominal mount: camera frame C (optical axis -z) turned 180 deg about the flange x axis, so
# the optical axis is the flange +z axis and image up is flange -y, 60 mm out of the flange
# (bracket 25 mm + housing 35 mm, assets/xtion/xtion.xml). Only used to aim and crop before X is
# known; its translation is 50 mm off the true lens position by design.
NOMINAL_T_E_C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0],
                          [0.0, 0.0, -1.0, 0.06], [0.0, 0.0, 0.0, 1.0]])
# Extra ROI half size [m] while only the nominal mount is known: its 50 mm translation error,
# plus 30 mm for the rotation the robot's views add to it at 1.1 m. Chosen.
NOMINAL_MOUNT_SLACK_M = 0.08
# How far the scenario's "user" misplaces the region of interest from the true knee, per axis
# [m] (issue 3: "perturbed from the true position by a few cm").
ROI_PERTURBATION_M = 0.03
# Margin of the ROI around the bone beyond the perturbation [m]. Chosen.
ROI_MARGIN_M = 0.02
# Largest sideways offset of a calibration view's aim point from the knee [m]: at 0.9 m the
# image's half height is 0.37 m (fovy 45°), so the knee (radius ~0.11 m) stays in view. Chosen.
AIM_OFFSET_M = 0.1
# Servo settling: joint error and speed below these [rad, rad/s]; give up after the timeout [s].
SETTLE_POSITION_RAD = 2e-4
SETTLE_SPEED_RAD_S = 2e-3
SETTLE_TIMEOUT_S = 8.0


# --------------------------------------------------------------------------------------------
# Shared lab helpers (also used by scenarios.register)


def camera_estimate(arm_model, q: np.ndarray, T_E_C: np.ndarray) -> np.ndarray:
    """The robot's own estimate of T_world_cam: flange FK of the measured joints × X."""
    return arm_model.flange(q).T_base_flange @ T_E_C


def user_roi(truth, model, rng: np.random.Generator, offset_m=(0.0, 0.0, 0.0),
             half_size_m: float | None = None, slack_m: float = 0.0):
    """The region of interest a user would place around the knee: the true bone centre moved by
    a random ±ROI_PERTURBATION_M per axis (plus ``offset_m``), half size from the model's
    radius unless given."""
    from perception.scene_prep import RegionOfInterest

    centre = truth.target_world_m + rng.uniform(-ROI_PERTURBATION_M, ROI_PERTURBATION_M, 3)
    centre = centre + np.asarray(offset_m, dtype=float)
    h = half_size_m or (model.radius_m + ROI_PERTURBATION_M + ROI_MARGIN_M)
    h = h + slack_m
    return RegionOfInterest(tuple(centre.tolist()), (h, h, h))


def table_height_m(scene) -> float:
    """Height of the table top in the world [m], as the set-up (a tape measure) gives it: the
    scene rests the bone's lowest point 1 mm above the table (sim/scene.py)."""
    T = np.eye(4)
    import mujoco

    m = scene.model
    bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "bone")
    T[:3, 3] = m.body_pos[bid]
    q = m.body_quat[bid]
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, q)
    T[:3, :3] = R.reshape(3, 3)
    v = scene.bone_mesh.vertices_m @ T[:3, :3].T + T[:3, 3]
    return float(v[:, 2].min() - 0.001)


def settle(sim, q_target: np.ndarray, timeout_s: float = SETTLE_TIMEOUT_S) -> bool:
    """Command ``q_target`` every control period until the joints stop there (True) or the
    timeout passes (False)."""
    t_end = sim.time_s + timeout_s
    q_target = np.asarray(q_target, dtype=float)
    while sim.time_s < t_end:
        sim.command_positions("iiwa", q_target)
        sim.step()
        err = np.abs(sim.joint_positions("iiwa") - q_target).max()
        if err < SETTLE_POSITION_RAD and np.abs(sim.joint_velocities("iiwa")).max() < \
                SETTLE_SPEED_RAD_S:
            return True
    return False


def next_frame(sim):
    """Step the simulation until the camera clock delivers a frame."""
    while True:
        sim.step()
        frame = sim.poll_depth()
        if frame is not None:
            return frame


# --------------------------------------------------------------------------------------------
# Views and IK


def look_at(camera_world: np.ndarray, target_world: np.ndarray, roll_rad: float) -> np.ndarray:
    """T_world_cam of a camera at ``camera_world`` looking at ``target_world`` (optical axis −z),
    image up as near world −y as possible (as in the lab's home view, sim/scene.py), then rolled
    about the optical axis by ``roll_rad``."""
    z_c = camera_world - target_world
    z_c = z_c / np.linalg.norm(z_c)
    x_c = np.cross([0.0, -1.0, 0.0], z_c)
    if np.linalg.norm(x_c) < 1e-6:
        x_c = np.cross([1.0, 0.0, 0.0], z_c)
    x_c /= np.linalg.norm(x_c)
    y_c = np.cross(z_c, x_c)
    c, s = math.cos(roll_rad), math.sin(roll_rad)
    x_r, y_r = c * x_c + s * y_c, -s * x_c + c * y_c
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x_r, y_r, z_c])
    T[:3, 3] = camera_world
    return T


def candidate_views(target_world: np.ndarray, n: int, rng: np.random.Generator):
    """Camera poses around the knee: 0.9-1.15 m away, 15-45° off vertical toward the iiwa,
    ±35° of azimuth and ±30° of roll about the optical axis, so the flange turns about many
    different axes between views (hand-eye needs that, perception/handeye.py). Each view aims
    at a point up to AIM_OFFSET_M beside the knee, so the knee appears at different places in
    the image: with the knee always on the optical axis a rotation of X about an axis across
    the optical axis and a translation of X cannot be told apart (only the knee's registered
    orientation would separate them)."""
    views = []
    for i in range(n):
        d = rng.uniform(0.9, 1.15)
        aim = target_world + np.r_[rng.uniform(-AIM_OFFSET_M, AIM_OFFSET_M, 2), 0.0]
        tilt = math.radians(rng.uniform(15.0, 45.0))
        az = math.pi + math.radians(rng.uniform(-35.0, 35.0))  # the iiwa side (−x of the bone)
        roll = math.radians(rng.uniform(-30.0, 30.0)) if i else 0.0
        u = np.array([math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az),
                      math.cos(tilt)])
        views.append(look_at(aim + d * u, aim, roll))
    return views


def solve_ik(arm_model, T_world_flange_des: np.ndarray, q0: np.ndarray,
             iterations: int = 300) -> np.ndarray | None:
    """Damped least-squares IK on the robot's model; None if 0.5 mm / 0.05° is not reached."""
    from perception.transforms import R_to_rotvec

    q = np.array(q0, dtype=float)
    lo, hi = arm_model.q_min + 0.05, arm_model.q_max - 0.05
    for _ in range(iterations):
        fl = arm_model.flange(q)
        e_p = T_world_flange_des[:3, 3] - fl.T_base_flange[:3, 3]
        e_r = R_to_rotvec(T_world_flange_des[:3, :3] @ fl.T_base_flange[:3, :3].T)
        if np.linalg.norm(e_p) < 5e-4 and np.linalg.norm(e_r) < math.radians(0.05):
            return q
        J = fl.J_flange
        e = np.concatenate([e_p, e_r])
        JJt = J @ J.T + 1e-4 * np.eye(6)
        J_pinv = J.T @ np.linalg.solve(JJt, np.eye(6))
        dq = J_pinv @ e + (np.eye(len(q)) - J_pinv @ J) @ (0.05 * (q0 - q))
        step = np.linalg.norm(dq)
        if step > 0.2:
            dq *= 0.2 / step
        q = np.clip(q + dq, lo, hi)
    return None


# --------------------------------------------------------------------------------------------
# Calibration


@dataclass
class CalibrationRun:
    result: object  # perception.handeye.HandEyeResult of the refined X
    closed_form: object  # the AX = XB solution it started from
    T_B_E: list
    T_C_O: list
    views_tried: int
    registrations_rejected: int
    wall_time_s: float


def calibrate_handeye(sim, scene, model, truth, n_poses: int, rng: np.random.Generator,
                      reg_cfg=None, method: str = "park_martin", frames_per_pose: int = 1,
                      on_view=None) -> CalibrationRun:
    """Move through ``n_poses`` accepted views, register in each, solve X. ``truth`` only places
    the user's region of interest (scripting) — the solve never reads it. ``on_view(frame,
    result, T_world_cam_est)`` is called for each view (recording). Raises ValueError if too
    few views could be reached and registered."""
    from perception.handeye import solve_handeye
    from perception.handeye_refine import refine_handeye
    from perception.registration import register
    from perception.scene_prep import TablePrior
    from sim.kinematics import ArmModel

    t0 = time.perf_counter()
    arm = ArmModel()
    roi = user_roi(truth, model, rng, slack_m=NOMINAL_MOUNT_SLACK_M)
    table = TablePrior(height_m=table_height_m(scene), height_tol_m=0.05)
    target = np.asarray(roi.centre_world_m)
    q_home = sim.joint_positions("iiwa")
    T_B_E, T_C_O = [], []
    tried = rejected = 0
    for T_wc_des in candidate_views(target, 4 * n_poses, rng):
        if len(T_B_E) >= n_poses:
            break
        tried += 1
        q = solve_ik(arm, T_wc_des @ np.linalg.inv(NOMINAL_T_E_C), q_home)
        if q is None:
            continue
        settle(sim, q)
        q_meas = sim.joint_positions("iiwa")
        T_wc_est = camera_estimate(arm, q_meas, NOMINAL_T_E_C)
        poses = []
        for _ in range(frames_per_pose):
            frame = next_frame(sim)
            res = register(frame.depth_m, frame.intrinsics, model, roi, T_wc_est, table,
                           reg_cfg)
            if on_view is not None:
                on_view(frame, res, T_wc_est)
            if res.accepted:
                poses.append(res.T_cam_bone)
        if len(poses) < frames_per_pose:
            rejected += 1
            continue
        T_B_E.append(arm.flange(q_meas).T_base_flange)
        T_C_O.append(_mean_pose(poses))
    settle(sim, q_home)
    if len(T_B_E) < max(3, n_poses):
        raise ValueError(
            f"hand-eye calibration reached and registered only {len(T_B_E)} of {n_poses} poses "
            f"({tried} tried, {rejected} registrations rejected)")
    closed = solve_handeye(T_B_E, T_C_O, method)
    X, _, per_view = refine_handeye(T_B_E, T_C_O, closed.T_E_C, model.box_corners_m())
    result = with_refined_X(closed, X, T_B_E, T_C_O, per_view)
    return CalibrationRun(result, closed, T_B_E, T_C_O, tried, rejected,
                          time.perf_counter() - t0)


def with_refined_X(closed, X: np.ndarray, T_B_E, T_C_O, per_view_m: np.ndarray):
    """A HandEyeResult holding the refined X, with AX = XB residuals recomputed for it over the
    closed form's pose pairs."""
    from perception.handeye import HandEyeResult
    from perception.transforms import inv_T, rotation_angle_deg

    rot, trans = [], []
    for i, j in closed.pairs:
        A = inv_T(T_B_E[i]) @ T_B_E[j]
        B = T_C_O[i] @ inv_T(T_C_O[j])
        AX, XB = A @ X, X @ B
        rot.append(rotation_angle_deg(AX[:3, :3].T @ XB[:3, :3]))
        trans.append(float(np.linalg.norm(AX[:3, 3] - XB[:3, 3])))
    return HandEyeResult(
        T_E_C=X, rotation_residual_deg=np.array(rot), translation_residual_m=np.array(trans),
        method=closed.method, n_poses=closed.n_poses, pairs=closed.pairs,
        metadata={"refinement": "object-point least squares (perception/handeye_refine.py)",
                  "closed_form_T_E_C": closed.T_E_C.tolist(),
                  "point_residual_rms_mm_per_view": (np.asarray(per_view_m) * 1e3).tolist()})


def _mean_pose(poses: list[np.ndarray]) -> np.ndarray:
    """Mean of nearby poses: mean translation, rotation nearest to the mean matrix."""
    if len(poses) == 1:
        return poses[0]
    P = np.stack(poses)
    U, _, Vt = np.linalg.svd(P[:, :3, :3].sum(axis=0))
    d = np.sign(np.linalg.det(U @ Vt))
    T = np.eye(4)
    T[:3, :3] = U @ np.diag([1.0, 1.0, d]) @ Vt
    T[:3, 3] = P[:, :3, 3].mean(axis=0)
    return T


# --------------------------------------------------------------------------------------------
# CLI


def _poses(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not an integer") from None
    if n < 3:
        raise argparse.ArgumentTypeError(f"--poses {n}: hand-eye needs at least 3 poses")
    return n


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--poses", type=_poses, default=12, help="calibration poses (default 12)")
    p.add_argument("--frames-per-pose", type=common.int_at_least(1),
                   default=1,
                   help="depth frames registered and averaged per pose (default 1)")
    p.add_argument("--method", choices=["park_martin", "tsai_lenz"], default="park_martin")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT,
                   help=f"where to save X (default {DEFAULT_OUT})")
    p.add_argument("--voxel-mm", type=common.positive_float("mm"), default=5.0,
                   help="registration voxel size [mm] (default 5)")
    p.add_argument("--parts", default="femur,tibia",
                   help="phantom parts in the scene and the model (default femur,tibia)")
    common.add_sim_args(p)
    common.add_recording_args(p)


def build_lab(args, parts: tuple[str, ...] | None = None):
    """(scene, sim, truth, model) for ``args`` (phantom parts or ``--bone``)."""
    from perception.model import load_bone_model
    from sim.scene import PHANTOM_PARTS, BoneConfig, build_scene
    from sim.simulation import Simulation
    from sim.truth import GroundTruth

    if getattr(args, "bone", None) is not None:
        if args.bone_units is None:
            raise common.UsageError(f"--bone {args.bone} needs --bone-units; allowed: m, mm")
        model = load_bone_model(args.bone, args.bone_units)
        cfg = common.scene_config(args)
    else:
        parts = parts or parse_parts(args.parts)
        model = load_bone_model([PHANTOM_PARTS[p] for p in parts])
        w, h = args.resolution
        from sim.scene import SceneConfig

        cfg = SceneConfig(camera_distance_m=args.camera_distance_m, offscreen_size=(w, h),
                          bone=BoneConfig(parts=parts))
    scene = build_scene(cfg)
    sim = Simulation(scene, common.sim_config(args))
    return scene, sim, GroundTruth(sim), model


def parse_parts(text: str) -> tuple[str, ...]:
    parts = tuple(p.strip() for p in text.split(",") if p.strip())
    bad = [p for p in parts if p not in ("femur", "tibia")]
    if bad or not parts or len(set(parts)) != len(parts):
        raise common.UsageError(f"--parts {text!r}: allowed parts are femur, tibia "
                                "(comma-separated, each once)")
    return parts


def run(args: argparse.Namespace) -> dict:
    from perception.handeye import save_handeye
    from perception.registration import RegistrationConfig
    from perception.transforms import pose_error
    from scenarios.recording import BONE_REGISTERED, Recorder, default_blueprint

    out = Path(args.out)
    if out.suffix != ".json":
        raise common.UsageError(f"--out {out}: the file must end in .json")
    common.check_output_path("--out", out)
    target = common.recording_target(args, NAME)
    reg_cfg = RegistrationConfig(voxel_m=args.voxel_mm * 1e-3, seed=args.seed)
    scene, sim, truth, model = build_lab(args)
    rng = np.random.default_rng(args.seed)
    with Recorder("regassist_calibrate", **target) as rec:
        rec.send_blueprint(default_blueprint(plots=["view_fitness", "view_accepted"]))
        rec.log_model_static(sim.model)
        rec.log_mesh(BONE_REGISTERED, model.vertices_m, model.faces, color=[80, 200, 120])

        def on_view(frame, res, T_wc_est):
            t = sim.time_s
            rec.log_body_poses(sim.model, sim.data, t)
            cam = sim.camera
            rec.log_camera(t, truth.T_world_cam, cam.width, cam.height,
                           cam.intrinsics.fovy_deg, None, frame.points_cam()[::8])
            if res.accepted:
                rec.log_transform(BONE_REGISTERED, truth.T_world_cam @ res.T_cam_bone,
                                  sim_time_s=t)
            rec.log_scalars(t, view_fitness=res.fitness, view_accepted=float(res.accepted))

        cal = calibrate_handeye(sim, scene, model, truth, args.poses, rng, reg_cfg,
                                args.method, args.frames_per_pose, on_view)
    X = cal.result.T_E_C
    X_true = truth.T_flange_cam
    err_m, err_deg = pose_error(X, X_true)
    closed_m, closed_deg = pose_error(cal.closed_form.T_E_C, X_true)
    nominal_m, nominal_deg = pose_error(NOMINAL_T_E_C, X_true)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_handeye(cal.result, out, metadata={
        "scenario": NAME, "poses": args.poses, "frames_per_pose": args.frames_per_pose,
        "noise": args.noise, "resolution": f"{args.resolution[0]}x{args.resolution[1]}",
        "seed": args.seed,
        "true_error_mm": err_m * 1e3, "true_error_deg": err_deg,  # metric only (ground truth)
    })
    sim.close()
    res = cal.result
    return {
        "scenario": NAME,
        "poses": args.poses,
        "views_tried": cal.views_tried,
        "registrations_rejected": cal.registrations_rejected,
        "method": res.method,
        "handeye_error_mm": err_m * 1e3,
        "handeye_error_deg": err_deg,
        "closed_form_error_mm": closed_m * 1e3,
        "closed_form_error_deg": closed_deg,
        "nominal_mount_error_mm": nominal_m * 1e3,
        "nominal_mount_error_deg": nominal_deg,
        "residual_rotation_rms_deg": res.rotation_rms_deg,
        "residual_translation_rms_mm": res.translation_rms_m * 1e3,
        "noise": args.noise,
        "resolution": f"{args.resolution[0]}x{args.resolution[1]}",
        "wall_time_s": cal.wall_time_s,
        "out": str(out),
        "rrd": str(target["save_path"]) if target["save_path"] else None,
    }
