"""Speed of the paper-sim pieces, and (optionally) the robot-mode study as a markdown table.

    python benchmarks/paper_sim.py [--repeat 3] [--reach] [--robot] [--ik pinv,mink]
        [--resolution 640x480]

Prints, measured in this run on one core (the process pins itself to CPU 0 where it can):
- the default kinematic study (4 ratios x 3 offsets x 3 planners, static included): target <= 2 s;
- one frame-F IK step: the solve (``VelocityIK.solve``) and the whole control step of the 100 Hz
  loop (forward kinematics + target feedback + solve), for the pinv variant (target <= 0.2 ms)
  and the mink variant (target <= 0.5 ms), mink without and with the LWR4+ collision pairs;
- the cone watch per depth frame at 640x480 and 320x240 (target <= ~3 ms at 640x480), on the
  rendered robot-mode lab with the obstacle sphere in the cone and Xtion noise on.
With ``--reach`` it measures how far the camera can turn about the target from the lab's
placement and from robot mode's (docs/paper_sim.md, "Why not the lab placement").
With ``--robot`` it also runs the full robot-mode grid for each ``--ik`` and prints the table
of docs/paper_sim.md (robot vs kinematic reductions, aim and distance errors, violations).
The machine is shared: compare numbers measured together, not across runs; the IK lines also
give CPU time (``time.process_time``), which other jobs on the machine disturb less.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from _pin import pin_to_cpu0  # noqa: E402

import sim  # noqa: E402,F401  (selects the GL backend before anything imports mujoco)
from controllers.camera_motion import TargetOrbit  # noqa: E402
from controllers.ik import make_ik  # noqa: E402
from perception.cone import ConeWatch  # noqa: E402
from scenarios.paper_sim import (  # noqa: E402
    PaperSimConfig,
    RobotModeConfig,
    nominal_hand_eye,
    run_paper_sim,
    run_study,
)
from sim.camera import parse_resolution  # noqa: E402
from sim.kinematics import ArmModel  # noqa: E402


def bench_kinematic(repeat: int) -> list[float]:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        run_paper_sim()
        times.append(time.perf_counter() - t0)
    return times


def _lab_scene(resolution=(640, 480)):
    from sim.scene import SceneConfig, build_scene

    r = RobotModeConfig()
    return build_scene(SceneConfig(with_lwr4=False, table_x_m=r.table_x_m,
                                   view_tilt_deg=r.view_tilt_deg,
                                   obstacle_sphere_radius_m=r.obstacle_sphere_radius_m,
                                   offscreen_size=resolution))


def bench_ik(n: int) -> dict[str, float]:
    """Mean time [ms] of one TargetOrbit.command (FK + feedback + IK) at the robot-mode home."""
    from controllers.ik_mink import MinkFrameFIK, build_controller_model
    from sim.scene import SceneConfig

    scene = _lab_scene()
    arm = ArmModel()

    def flange(q):
        f = arm.flange(q)
        return f.T_base_flange, f.J_flange

    cfg = SceneConfig()
    yaw = math.radians(cfg.lwr4_base_yaw_deg)
    T_lwr = np.eye(4)
    T_lwr[:3, :3] = [[math.cos(yaw), -math.sin(yaw), 0.0], [math.sin(yaw), math.cos(yaw), 0.0],
                     [0.0, 0.0, 1.0]]
    T_lwr[:3, 3] = cfg.lwr4_base_m
    with_lwr = MinkFrameFIK(build_controller_model(T_lwr), rest_q=scene.home_qpos)
    with_lwr.set_obstacle_arm_q(np.radians([0, 45, 0, -45, 0, 90, 0]))
    variants = {
        "pinv": make_ik("pinv"),
        "mink (iiwa only)": make_ik("mink", rest_q=scene.home_qpos),
        f"mink (+ LWR4+, {with_lwr.collision_pairs} collision pairs)": with_lwr,
    }
    q0 = scene.home_qpos
    omega = np.radians([0.0, 10.0, 8.0])
    out = {}
    for name, ik in variants.items():
        orbit = TargetOrbit(flange, ik, q_min=arm.q_min, q_max=arm.q_max, qdot_max=arm.qdot_max)
        orbit.lock(q0, scene.target_world_m)
        T, J_e = flange(q0)
        p = T[:3, :3] @ orbit.p_flange_f_m
        kw = dict(q_min=arm.q_min, q_max=arm.q_max, qdot_max=arm.qdot_max)
        for _ in range(20):  # warm-up
            orbit.command(q0, omega, scene.target_world_m)
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(n):
            ik.solve(q0, J_e, p, np.zeros(3), omega, **kw)
        solve = ((time.perf_counter() - t0) / n * 1e3, (time.process_time() - c0) / n * 1e3)
        q = q0.copy()
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(n):
            cmd = orbit.command(q, omega, scene.target_world_m)
            q = q + 1e-4 * cmd.qdot_rad_s  # stay near home, but not at one cached pose
        step = ((time.perf_counter() - t0) / n * 1e3, (time.process_time() - c0) / n * 1e3)
        out[name] = (solve, step)
    return out


def bench_cone(resolution: tuple[int, int], frames: int) -> float:
    """Median cone-watch time [ms] per frame, obstacle sphere in the cone, Xtion noise on."""
    import mujoco

    from sim.simulation import SimConfig, Simulation
    from sim.truth import GroundTruth

    scene = _lab_scene(resolution)
    s = Simulation(scene, SimConfig(resolution=resolution))
    truth = GroundTruth(s)
    target = truth.target_world_m
    T_wc = truth.T_world_cam
    a = T_wc[:3, 3] - target
    mocap = int(s.model.body_mocapid[s.model.body("obstacle").id])
    s.data.mocap_pos[mocap] = target + 0.25 * a / np.linalg.norm(a)
    mujoco.mj_kinematics(s.model, s.data)
    mujoco.mj_camlight(s.model, s.data)
    T_cw = np.linalg.inv(T_wc)
    target_cam = T_cw[:3, :3] @ target + T_cw[:3, 3]
    watch = ConeWatch(bone_points_m=scene.bone_mesh.vertices_m,
                      table_plane_world=(np.array([0.0, 0.0, 1.0]), 0.2))
    depth_frames = [s.camera.render(s.data) for _ in range(5)]
    times = []
    for i in range(frames):
        f = depth_frames[i % len(depth_frames)]
        t0 = time.perf_counter()
        obs = watch.update(i / 30.0, f.depth, f.rays, f.intrinsics, target_cam, T_world_cam=T_wc,
                           T_cam_bone=T_cw @ truth.T_world_bone)
        times.append(time.perf_counter() - t0)
        assert obs.detected
    s.close()
    return statistics.median(times[5:]) * 1e3


def reach_arcs(table_x_m: float | None, view_tilt_deg: float, directions_deg) -> list[float]:
    """Arc [deg] the camera turns about the target at 15 deg/s, from the scene's home, before the
    pinv IK falls below 95 % of that speed (joint speed limits, locked joints, singularity) or
    F's origin leaves the target by 2 mm; per direction in the image plane (0 = image x, 90 =
    image y).  Kinematic integration of the commanded joint velocities at 100 Hz, up to 40 deg."""
    from controllers.frame_f import frame_f_jacobian
    from sim.scene import SceneConfig, build_scene

    scene = build_scene(SceneConfig(with_lwr4=False, table_x_m=table_x_m,
                                    view_tilt_deg=view_tilt_deg))
    arm = ArmModel()

    def flange(q):
        f = arm.flange(q)
        return f.T_base_flange, f.J_flange

    target = scene.target_world_m
    speed = math.radians(15.0)
    out = []
    for d in directions_deg:
        orbit = TargetOrbit(flange, make_ik("pinv"), q_min=arm.q_min, q_max=arm.q_max,
                            qdot_max=arm.qdot_max)
        q = scene.home_qpos.copy()
        orbit.lock(q, target)
        T, _ = flange(q)
        T_cam = T @ nominal_hand_eye(arm)
        a0 = T_cam[:3, 3] - target
        move = math.cos(math.radians(d)) * T_cam[:3, 0] + math.sin(math.radians(d)) * T_cam[:3, 1]
        k = np.cross(a0, move)
        omega = speed * k / np.linalg.norm(k)
        arc = 0.0
        while arc < 40.0:
            cmd = orbit.command(q, omega, target)
            twist = frame_f_jacobian(flange(q)[1], cmd.p_m) @ cmd.qdot_rad_s
            q = q + 0.01 * cmd.qdot_rad_s
            if np.linalg.norm(twist[3:]) < 0.95 * speed or \
                    np.linalg.norm(orbit.f_origin(q) - target) > 2e-3:
                break
            arc += math.degrees(speed * 0.01)
        out.append(arc)
    return out


def robot_table(ik_names: list[str], resolution: tuple[int, int]) -> str:
    """Markdown table: kinematic vs robot mode for every case, one robot column set per IK."""
    config = PaperSimConfig()
    kin = {(c["speed_ratio"], c["offset_deg"], c["planner"]): c
           for c in run_paper_sim(config)["cases"]}
    runs = {}
    for name in ik_names:
        t0 = time.perf_counter()
        summary, _ = run_study(config, mode="robot",
                               robot=RobotModeConfig(ik=name, resolution=resolution))
        runs[name] = ({(c["speed_ratio"], c["offset_deg"], c["planner"]): c
                       for c in summary["cases"]}, time.perf_counter() - t0)
        print(f"robot-mode grid, {name} IK: {runs[name][1]:.1f} s", flush=True)

    def red(c):
        return "-" if c["reduction"] is None else f"{c['reduction']:.3f}"

    head = "| ratio | offset [deg] | planner | kinematic min angle [deg] | kinematic reduction |"
    rule = "|---|---|---|---|---|"
    for name in ik_names:
        head += (f" {name}: min angle [deg] | {name}: reduction | {name}: Δ | "
                 f"{name}: aim max [deg] | {name}: dist max [mm] | {name}: viol./contacts |")
        rule += "---|---|---|---|---|---|"
    lines = [head, rule]
    for key, k in kin.items():
        row = f"| {key[0]:g} | {key[1]:g} | {key[2]} | {k['min_angle_deg']:.2f} | {red(k)} |"
        for name in ik_names:
            c = runs[name][0][key]
            delta = "-" if c["reduction"] is None or k["reduction"] is None \
                else f"{c['reduction'] - k['reduction']:+.3f}"
            row += (f" {c['min_angle_deg']:.2f} | {red(c)} | {delta} | "
                    f"{c['aim_error_max_deg']:.2f} | {c['distance_error_max_mm']:.2f} | "
                    f"{c['joint_limit_violations']}/{c['arm_contacts']} |")
        lines.append(row)
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=3, help="kinematic study repetitions")
    p.add_argument("--ik-steps", type=int, default=2000, help="IK steps timed per variant")
    p.add_argument("--cone-frames", type=int, default=200, help="cone-watch frames timed")
    p.add_argument("--robot", action="store_true", help="also run the robot-mode grid")
    p.add_argument("--reach", action="store_true",
                   help="also measure the camera's reachable arc from the lab's and robot "
                        "mode's placements")
    p.add_argument("--ik", default="pinv,mink", help="IK variants for --robot")
    p.add_argument("--resolution", type=parse_resolution, default=(640, 480),
                   help="depth mode for --robot")
    args = p.parse_args()
    pin_to_cpu0()

    k = bench_kinematic(args.repeat)
    print(f"kinematic study, default grid (36 cases): best {min(k):.3f} s, "
          f"median {statistics.median(k):.3f} s of {len(k)} (target <= 2 s)")
    for name, (solve, step) in bench_ik(args.ik_steps).items():
        target = 0.2 if name == "pinv" else 0.5
        print(f"IK step {name}: solve {solve[0]:.3f} ms wall, {solve[1]:.3f} ms CPU (target <= "
              f"{target} ms); with forward kinematics and target feedback {step[0]:.3f} ms "
              f"wall, {step[1]:.3f} ms CPU")
    for res in ((640, 480), (320, 240)):
        ms = bench_cone(res, args.cone_frames)
        print(f"cone watch {res[0]}x{res[1]}: {ms:.2f} ms per frame (median; target <= 3 ms at "
              f"640x480)")
    if args.reach:
        dirs = list(range(0, 360, 45))
        print("reachable arc [deg] at 15 deg/s per direction in the image plane "
              f"({', '.join(str(d) for d in dirs)} deg from image x toward image y):")
        r = RobotModeConfig()
        for label, tx, tilt in (("lab (table 1.10 m, tilt 30 deg)", None, 30.0),
                                (f"robot mode (table {r.table_x_m} m, tilt {r.view_tilt_deg} "
                                 "deg)", r.table_x_m, r.view_tilt_deg)):
            arcs = reach_arcs(tx, tilt, dirs)
            print(f"  {label}: " + ", ".join(f"{a:.1f}" for a in arcs))
    if args.robot:
        print(robot_table([n.strip() for n in args.ik.split(",")], args.resolution))


if __name__ == "__main__":
    main()
