"""``regassist handguide``: a scripted surgeon moves the camera by hand (issue 5, paper eq. 6-8).

The iiwa's joint torque sensors are calibrated hands-off for ``calibration_s``; then the push
profile runs (its times count from the end of the calibration) and the scenario holds
``--hold-s`` more after the last push. Each 100 Hz tick the admittance controller
(:mod:`controllers.admittance`) turns the encoders and the torque sensors into a joint velocity
command, sent with ``command_velocities``. Ground truth (hand forces, poses) is used only here, for
the metrics and the drawing, never by the controller.

Metrics (all from ground truth, over the whole run unless said):
- ``camera_rotation_deg``: largest rotation angle of the camera frame from its start pose; with F
  held on the target this is how far the camera turned about the target.
- ``camera_orbit_deg``: largest angle between the start and current target->camera directions.
- ``target_linear_speed_max_mmps``: speed of F's origin (the flange point that starts on the
  target), finite differences at the control rate; ``target_displacement_max_mm`` its offset.
- ``aim_error_deg_max``: optical axis against camera->target.
- ``target_pixel_drift_max_px``: the target's image point against its start [px].
- ``target_left_view``: the target's image point left the image (or went behind the camera).
- ``drift_after_release_deg``: largest camera rotation in the ``--hold-s`` after the last push
  has ramped out, from the pose at that moment.
- ``camera_speed_max_mmps``; ``joint_limit_violations``: joint-ticks beyond a joint limit.
- ``tau_ext_error_rms_nm``: filtered estimate against the hands' true ``J^T f`` while pushing.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from controllers.admittance import (
    DEFAULT_ADMITTANCE,
    MODES,
    AdmittanceConfig,
    AdmittanceController,
    ServoModel,
    validate_admittance,
)
from controllers.torque_estimate import ExternalTorqueEstimator, TorqueEstimatorConfig
from scenarios import common
from scenarios.recording import CameraStream, Recorder, grouped_plots_blueprint, hand_path
from sim.depth import Intrinsics
from sim.hands import ProfileError, PushProfile, SurgeonHands
from sim.kinematics import ArmModel
from sim.scene import CAMERA_NAME, build_scene
from sim.simulation import Simulation, TorqueSensorConfig
from sim.truth import GroundTruth

NAME = "handguide"
HELP = "surgeon pushes the iiwa by hand; torque-sensing admittance keeps the bone in view"
PROFILES_DIR = Path(__file__).resolve().parent / "profiles"
JOINTS = tuple(f"j{i}" for i in range(1, 8))
TAU_PLOTS = tuple(f"tau_ext_{j}_nm" for j in JOINTS)
QDOT_PLOTS = tuple(f"qdot_cmd_{j}_rad_s" for j in JOINTS)
METRIC_PLOTS = ("target_speed_mmps", "camera_speed_mmps", "aim_error_deg", "camera_rotation_deg")
ARROW_M_PER_N = 0.01
"""Drawn length of a hand's force arrow [m/N] (chosen: a 20 N push is drawn 0.2 m long)."""


# ----------------------------------------------------------------------------- inputs
def profile_names() -> list[str]:
    """Names of the push profiles shipped in ``scenarios/profiles``."""
    return sorted(p.stem for p in PROFILES_DIR.glob("*.json"))


def load_profile(spec: str) -> PushProfile:
    """A shipped profile by name, or a JSON file by path (``ProfileError`` names the problem)."""
    path = Path(spec)
    if path.suffix == ".json" or os.sep in spec or path.is_file():
        return PushProfile.load(path)
    if spec in profile_names():
        return PushProfile.load(PROFILES_DIR / f"{spec}.json")
    raise ProfileError(f"unknown push profile '{spec}'; allowed: {', '.join(profile_names())} "
                       f"or a path to a .json file")


def admittance_arg(text: str) -> tuple[float, ...]:
    """``--admittance``: 7 comma-separated values [rad/(N·m·s)]."""
    parts = [p.strip() for p in text.split(",")]
    vals = []
    for i, p in enumerate(parts):
        try:
            vals.append(float(p))
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"admittance[{i}] = '{p}' is not a number (rad/(N*m*s))") from None
    try:
        return validate_admittance(vals)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--profile", default="default",
                   help=f"push profile: {', '.join(profile_names())} or a JSON file "
                        "(default: default)")
    p.add_argument("--mode", choices=MODES, default="projected",
                   help="projected: eq. 8, the target stays put (default); free: eq. 6 alone")
    p.add_argument("--admittance", type=admittance_arg, default=None,
                   help="7 comma-separated joint admittances [rad/(N*m*s)] (default "
                        + ",".join(f"{v:g}" for v in DEFAULT_ADMITTANCE) + ")")
    p.add_argument("--sensor-noise", type=common.nonneg_float("N*m"), default=None,
                   help="torque sensor noise std [N*m] (default: the simulator's, 0.1)")
    p.add_argument("--sensor-bias", type=common.nonneg_float("N*m"), default=None,
                   help="torque sensor bias bound [N*m], drawn per joint (default: 0.5)")
    p.add_argument("--hold-s", type=common.positive_float("s"), default=2.0,
                   help="how long to run after the last push ends [s] (default 2)")
    p.add_argument("--calibration-s", type=common.positive_float("s"), default=1.0,
                   help="hands-off torque bias calibration at start-up [s] (default 1)")
    p.add_argument("--no-render", action="store_true",
                   help="no depth rendering (metrics only; the recording has no camera image)")
    common.add_sim_args(p)
    common.add_recording_args(p)


# ----------------------------------------------------------------------------- metrics helpers
def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle [deg] of the rotation taking orientation ``R_a`` to ``R_b``."""
    c = (float(np.trace(R_a.T @ R_b)) - 1.0) / 2.0
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def angle_deg(u: np.ndarray, v: np.ndarray) -> float:
    c = float(u @ v) / (float(np.linalg.norm(u)) * float(np.linalg.norm(v)))
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def shifted(profile: PushProfile, offset_s: float) -> PushProfile:
    """The profile with every push delayed by ``offset_s`` (profile time 0 = end of calibration)."""
    return PushProfile(profile.name, tuple(dataclasses.replace(p, start_s=p.start_s + offset_s)
                                           for p in profile.pushes))


def hands_joint_torque(sim: Simulation, hands: SurgeonHands) -> np.ndarray:
    """Ground truth ``J^T f`` [N·m] of the hands' current forces on the iiwa joints."""
    dofs = sim.arms["iiwa"].dof_adr
    out = np.zeros(len(dofs))
    jacp = np.zeros((3, sim.model.nv))
    for bid, point, f in hands.current_wrenches:
        mujoco.mj_jac(sim.model, sim.data, jacp, None, point, bid)
        out += jacp[:, dofs].T @ f
    return out


# ----------------------------------------------------------------------------- the loop
@dataclass
class Trace:
    """Per-tick record of one run (ground truth and the controller's outputs), time after the
    tick [s]. Angles [deg], speeds [m/s], torques [N·m], joint velocities [rad/s]."""

    t: list = field(default_factory=list)
    target_speed: list = field(default_factory=list)  # F's origin, truth
    target_offset: list = field(default_factory=list)  # |F's origin - target|, truth [m]
    camera_speed: list = field(default_factory=list)
    camera_rotation: list = field(default_factory=list)  # from the start pose
    camera_orbit: list = field(default_factory=list)  # angle(a(0), a(t))
    aim_error: list = field(default_factory=list)
    pixel: list = field(default_factory=list)  # (u, v) of the target, NaN behind the camera
    in_view: list = field(default_factory=list)
    R_cam: list = field(default_factory=list)  # (3, 3) camera orientation in W
    q: list = field(default_factory=list)  # true joint positions [rad]
    qdot_cmd: list = field(default_factory=list)  # sent to the servos
    qdot_motion: list = field(default_factory=list)  # the admittance's motion command
    qdot_hands: list = field(default_factory=list)  # Y * tau_ext, before projection
    tau_filtered: list = field(default_factory=list)
    tau_ext: list = field(default_factory=list)  # after the deadband (drives the admittance)
    tau_true: list = field(default_factory=list)  # J^T f of the hands, truth
    locked: list = field(default_factory=list)
    speed_scaled: list = field(default_factory=list)
    calibrated: list = field(default_factory=list)
    step_cost_s: list = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in dataclasses.asdict(self).items()}


@dataclass(frozen=True)
class Run:
    """What :func:`simulate` needs besides the scene: the scripted hands and the controller."""

    profile: PushProfile
    admittance: AdmittanceConfig
    calibration_s: float = 1.0
    hold_s: float = 2.0
    estimator: TorqueEstimatorConfig = field(default_factory=TorqueEstimatorConfig)
    """Filter and deadband; its ``control_dt_s`` and ``calibration_s`` are set from the run."""
    friction_feedforward: bool = True

    @property
    def release_s(self) -> float:
        """Sim time when the last push has ramped out [s]."""
        return self.calibration_s + self.profile.end_s


def make_controller(sim: Simulation, arm: ArmModel, config: AdmittanceConfig,
                    estimator_config: TorqueEstimatorConfig,
                    use_servo_model: bool = True) -> AdmittanceController:
    """The admittance controller on the robot's own model (nothing from the simulated world)."""
    dt = sim.config.control_dt_s
    estimator = ExternalTorqueEstimator(
        lambda q, qd, qdd: arm.inverse_dynamics(q, qd, qdd) - arm.passive_torques(qd),
        config=dataclasses.replace(estimator_config, control_dt_s=dt))
    cam_id = mujoco.mj_name2id(arm.model, mujoco.mjtObj.mjOBJ_CAMERA, "xtion/depth")
    T_B_E = arm.flange(np.asarray(arm.spec.home_qpos_rad)).T_base_flange  # sets arm.data too
    mujoco.mj_camlight(arm.model, arm.data)  # camera poses are not part of mj_kinematics
    T_B_C = np.eye(4)
    T_B_C[:3, :3] = arm.data.cam_xmat[cam_id].reshape(3, 3)
    T_B_C[:3, 3] = arm.data.cam_xpos[cam_id]
    p_flange_cam = (np.linalg.inv(T_B_E) @ T_B_C)[:3, 3]  # the tool's CAD hand-eye position

    def flange(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        fs = arm.flange(q)
        return fs.T_base_flange, fs.J_flange

    # The joint servos' stiffness (the robot controller's own position gains) and the joints'
    # Coulomb friction, from the robot's model, for the friction feed-forward.
    servo = ServoModel(tuple(arm.model.actuator_gainprm[: arm.n, 0]),
                       tuple(arm.model.dof_frictionloss[: arm.n]))
    return AdmittanceController(
        dataclasses.replace(config, control_dt_s=dt), flange, estimator,
        q_min=arm.q_min, q_max=arm.q_max, qdot_max=arm.qdot_max, p_flange_cam_m=p_flange_cam,
        servo=servo if use_servo_model else None)


def simulate(sim: Simulation, run_cfg: Run, on_tick=None) -> Trace:
    """Run the hands and the admittance loop on ``sim`` (fresh, at home) until ``release_s +
    hold_s``. ``on_tick(sim, hands, cmd, trace)`` is called after every tick (recording)."""
    truth = GroundTruth(sim)
    hands = SurgeonHands(sim, shifted(run_cfg.profile, run_cfg.calibration_s))  # checks links
    sim.add_agent(hands)
    ctrl = make_controller(sim, ArmModel(), run_cfg.admittance, dataclasses.replace(
        run_cfg.estimator, calibration_s=run_cfg.calibration_s), run_cfg.friction_feedforward)
    target_estimate = np.asarray(sim.scene.target_world_m, dtype=float)  # the scene's target

    w, h = sim.config.resolution
    cam_id = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)
    intr = Intrinsics.from_fovy(float(sim.model.cam_fovy[cam_id]), w, h)
    tgt = truth.target_world_m
    T_WE0, T_WC0 = truth.T_world_flange, truth.T_world_cam
    p_E_F = (np.linalg.inv(T_WE0) @ np.r_[tgt, 1.0])[:3]  # F's origin, fixed in the flange
    a0 = T_WC0[:3, 3] - tgt
    F_prev, c_prev = T_WE0[:3, :3] @ p_E_F + T_WE0[:3, 3], T_WC0[:3, 3]
    dt = sim.config.control_dt_s
    t_end = run_cfg.release_s + run_cfg.hold_s
    tr = Trace()
    while sim.time_s < t_end - 1e-9:
        t0 = time.perf_counter()
        cmd = ctrl.step(sim.joint_positions("iiwa"), sim.joint_velocities("iiwa"),
                        sim.measured_joint_torques("iiwa"), target_estimate)
        tr.step_cost_s.append(time.perf_counter() - t0)
        sim.command_velocities("iiwa", cmd.qdot)
        sim.step()
        T_WE, T_WC = truth.T_world_flange, truth.T_world_cam
        F_now = T_WE[:3, :3] @ p_E_F + T_WE[:3, 3]
        c_now = T_WC[:3, 3]
        p_c = (np.linalg.inv(T_WC) @ np.r_[tgt, 1.0])[:3]
        uv = intr.project(p_c)[0] if p_c[2] < 0.0 else np.array([np.nan, np.nan])
        tr.t.append(sim.time_s)
        tr.target_speed.append(float(np.linalg.norm(F_now - F_prev)) / dt)
        tr.target_offset.append(float(np.linalg.norm(F_now - tgt)))
        tr.camera_speed.append(float(np.linalg.norm(c_now - c_prev)) / dt)
        tr.camera_rotation.append(rotation_angle_deg(T_WC0[:3, :3], T_WC[:3, :3]))
        tr.camera_orbit.append(angle_deg(a0, c_now - tgt))
        tr.aim_error.append(angle_deg(-T_WC[:3, 2], tgt - c_now))
        tr.pixel.append(uv)
        tr.in_view.append(bool(np.all(np.isfinite(uv)) and 0.0 <= uv[0] < w
                               and 0.0 <= uv[1] < h))
        tr.R_cam.append(T_WC[:3, :3].copy())
        tr.q.append(sim.data.qpos[sim.arms["iiwa"].qpos_adr].copy())
        tr.qdot_cmd.append(cmd.qdot)
        tr.qdot_motion.append(cmd.qdot_motion)
        tr.qdot_hands.append(cmd.qdot_hands)
        tr.tau_filtered.append(cmd.tau_ext.filtered)
        tr.tau_ext.append(cmd.tau_ext.value)
        tr.tau_true.append(hands_joint_torque(sim, hands))
        tr.locked.append(cmd.locked)
        tr.speed_scaled.append(min(cmd.joint_speed_scale, cmd.camera_speed_scale) < 1.0)
        tr.calibrated.append(cmd.tau_ext.calibrated)
        F_prev, c_prev = F_now, c_now
        if on_tick is not None:
            on_tick(sim, hands, cmd, tr)
    return tr


def summarize(trace: Trace, run_cfg: Run, limits_rad: np.ndarray) -> dict:
    """The issue's summary fields from a :class:`Trace` (see the module docstring)."""
    a = trace.arrays()
    t = a["t"]
    after = t >= run_cfg.release_s - 1e-9
    drift = 0.0
    if after.any():
        R_rel = a["R_cam"][np.argmax(after)]
        drift = max(rotation_angle_deg(R_rel, R) for R in a["R_cam"][after])
    px = a["pixel"]
    inside = a["in_view"]
    px_drift = np.linalg.norm(px[inside] - px[0], axis=1) if inside[0] else np.zeros(0)
    q = a["q"]
    violations = int(np.count_nonzero((q < limits_rad[:, 0]) | (q > limits_rad[:, 1])))
    pushing = np.any(a["tau_true"] != 0.0, axis=1) & a["calibrated"]
    err = a["tau_filtered"][pushing] - a["tau_true"][pushing]
    left = ~inside
    return {
        "camera_rotation_deg": float(a["camera_rotation"].max()),
        "camera_rotation_final_deg": float(a["camera_rotation"][-1]),
        "camera_orbit_deg": float(a["camera_orbit"].max()),
        "target_linear_speed_max_mmps": float(a["target_speed"].max()) * 1e3,
        "target_displacement_max_mm": float(a["target_offset"].max()) * 1e3,
        "aim_error_deg_max": float(a["aim_error"].max()),
        "target_pixel_drift_max_px": float(px_drift.max()) if px_drift.size else 0.0,
        "target_left_view": bool(left.any()),
        "target_left_view_at_s": float(t[np.argmax(left)]) if left.any() else None,
        "drift_after_release_deg": drift,
        "camera_speed_max_mmps": float(a["camera_speed"].max()) * 1e3,
        "joint_limit_violations": violations,
        "joint_locked_ticks": int(np.count_nonzero(a["locked"].any(axis=1))),
        "speed_scaled_ticks": int(np.count_nonzero(a["speed_scaled"])),
        "tau_ext_error_rms_nm": float(np.sqrt(np.mean(err**2))) if err.size else 0.0,
        "admittance_step_ms_mean": float(a["step_cost_s"].mean()) * 1e3,
    }


# ----------------------------------------------------------------------------- the command
def run(args: argparse.Namespace) -> dict:
    profile = load_profile(args.profile)
    admittance = args.admittance if args.admittance is not None else DEFAULT_ADMITTANCE
    run_cfg = Run(profile, AdmittanceConfig(admittance=admittance, mode=args.mode),
                  calibration_s=args.calibration_s, hold_s=args.hold_s)
    target = common.recording_target(args, NAME)
    sensor_defaults = TorqueSensorConfig()
    sensor = TorqueSensorConfig(
        noise_std_nm=sensor_defaults.noise_std_nm if args.sensor_noise is None
        else args.sensor_noise,
        bias_max_nm=sensor_defaults.bias_max_nm if args.sensor_bias is None else args.sensor_bias)
    scene = build_scene(common.scene_config(args))
    cfg = common.sim_config(args, torque_sensor=sensor, interpolate_commands=True,
                            render=not args.no_render)
    sim = Simulation(scene, cfg)
    cam = sim.camera if cfg.render else None
    t_wall0 = time.perf_counter()
    with Recorder("regassist_handguide", **target) as rec:
        target_w = scene.target_world_m
        rec.send_blueprint(grouped_plots_blueprint({
            "tau_ext [N*m]": TAU_PLOTS, "commanded qdot [rad/s]": QDOT_PLOTS,
            "speeds [mm/s]": METRIC_PLOTS[:2], "angles [deg]": METRIC_PLOTS[2:]},
            eye_position_m=target_w + [-1.6, -1.3, 1.0], look_target_m=target_w + [-0.5, 0, 0.4]))
        rec.log_model_static(sim.model)
        stream = CameraStream(rec, args.record_hz, args.max_points)

        def record(sim: Simulation, hands: SurgeonHands, cmd, tr: Trace) -> None:
            t = tr.t[-1]
            rec.log_scalars(t, **dict(zip(TAU_PLOTS, cmd.tau_ext.filtered.tolist(), strict=True)),
                            **dict(zip(QDOT_PLOTS, cmd.qdot.tolist(), strict=True)),
                            target_speed_mmps=tr.target_speed[-1] * 1e3,
                            camera_speed_mmps=tr.camera_speed[-1] * 1e3,
                            aim_error_deg=tr.aim_error[-1],
                            camera_rotation_deg=tr.camera_rotation[-1])
            frame = sim.poll_depth() if cam is not None else None
            if frame is None and not (cam is None and len(tr.t) % 3 == 0):
                return
            rec.log_body_poses(sim.model, sim.data, t)
            pts = np.array([p for _, p, _ in hands.current_wrenches]).reshape(-1, 3)
            fs = np.array([f for _, _, f in hands.current_wrenches]).reshape(-1, 3)
            rec.log_arrows(hand_path("forces"), pts, fs * ARROW_M_PER_N, colors=[255, 80, 40],
                           sim_time_s=t)
            if frame is not None:
                stream.maybe_log(t, GroundTruth(sim).T_world_cam, frame)

        trace = simulate(sim, run_cfg, on_tick=record)
        wall = time.perf_counter() - t_wall0
    sim.close()
    w, h = cfg.resolution
    return {
        "scenario": NAME,
        "profile": profile.name,
        "mode": args.mode,
        "admittance": list(admittance),
        "sim_time_s": round(sim.time_s, 6),
        "release_time_s": round(run_cfg.release_s, 6),
        **summarize(trace, run_cfg, sim.arms["iiwa"].limits),
        "wall_time_s": wall,
        "real_time_factor": sim.time_s / wall,
        "frames_rendered": sim.frames_rendered,
        "resolution": f"{w}x{h}",
        "rrd": str(target["save_path"]) if target["save_path"] else None,
    }
