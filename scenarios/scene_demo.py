"""``regassist scene``: the iiwa in ``home`` watching the knee while the LWR4+ sweeps a line back
and forth through the line of sight. The demo of the testbed itself: physics, clocks, depth,
recording. Its summary reports the real-time factor."""

from __future__ import annotations

import argparse
import time

import numpy as np

from scenarios import common
from scenarios.recording import CameraStream, Recorder, default_blueprint
from sim.obstacle import LineFollower, LineMotion, crossing_line
from sim.scene import build_scene
from sim.simulation import Simulation
from sim.truth import GroundTruth

NAME = "scene"
HELP = "two-arm lab: iiwa in home, LWR4+ sweeping through the line of sight"
PLOTS = ["obstacle_los_distance_m", "obstacle_line_error_mm", "valid_depth_fraction"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=common.positive_float("s"), default=6.0,
                   help="simulated time [s] (default 6)")
    common.add_obstacle_args(p)
    p.add_argument("--inject-fault-at-s", type=common.positive_float("s"), default=None,
                   help=argparse.SUPPRESS)  # testing aid: NaN the physics at this time
    common.add_sim_args(p)
    common.add_recording_args(p)


def run(args: argparse.Namespace) -> dict:
    target = common.recording_target(args, NAME)
    t_setup = time.perf_counter()
    scene = build_scene(common.scene_config(args))
    sim = Simulation(scene, common.sim_config(args))
    truth = GroundTruth(sim)
    start, end = crossing_line(truth.target_world_m, truth.T_world_cam[:3, 3],
                               args.crossing_height_m)
    motion = LineMotion(tuple(start), tuple(end), args.obstacle_speed, ping_pong=True)
    follower = LineFollower(sim, motion, args.duration)
    sim.add_agent(follower)
    if args.inject_fault_at_s is not None:
        sim.inject_fault(args.inject_fault_at_s)
    cam = sim.camera
    setup_s = time.perf_counter() - t_setup
    line_err_max = 0.0
    with Recorder("regassist_scene", **target) as rec:
        target_w = truth.target_world_m
        rec.send_blueprint(default_blueprint(
            plots=PLOTS, eye_position_m=target_w + [-1.2, -1.6, 1.0], look_target_m=target_w))
        rec.log_model_static(sim.model)
        stream = CameraStream(rec, args.record_hz, args.max_points)
        t0 = time.perf_counter()
        while sim.time_s < args.duration - 1e-9:
            sim.step()
            tip = truth.obstacle_tip_world_m
            err = motion.distance_to_line_m(tip)
            line_err_max = max(line_err_max, err)
            frame = sim.poll_depth()
            if frame is None:
                continue
            t = sim.time_s
            a = truth.T_world_cam[:3, 3] - truth.target_world_m
            b = tip - truth.target_world_m
            los = float(np.linalg.norm(np.cross(a / np.linalg.norm(a), b)))
            rec.log_body_poses(sim.model, sim.data, t)
            stream.maybe_log(t, truth.T_world_cam, frame)
            rec.log_scalars(t, obstacle_los_distance_m=los, obstacle_line_error_mm=err * 1e3,
                            valid_depth_fraction=float(np.count_nonzero(frame.depth_m))
                            / frame.depth_m.size)
        wall = time.perf_counter() - t0
    sim.close()
    return {
        "scenario": NAME,
        "sim_time_s": round(sim.time_s, 6),
        "wall_time_s": wall,
        "setup_time_s": setup_s,
        "real_time_factor": sim.time_s / wall,
        "frames_rendered": sim.frames_rendered,
        "resolution": f"{cam.width}x{cam.height}",
        "obstacle_speed_mps": args.obstacle_speed,
        "obstacle_line_error_max_mm": line_err_max * 1e3,
        "camera_distance_m": float(np.linalg.norm(a)) if sim.frames_rendered else None,
        "rrd": str(target["save_path"]) if target["save_path"] else None,
    }
