"""Real-time factor of the two-arm lab with 30 Hz depth, and where the time goes.

    python benchmarks/realtime.py [--duration 5] [--resolutions 320x240,640x480]

Runs on one core (the process pins itself to CPU 0 where the OS allows it). For each resolution
it runs the same scene (iiwa in home, LWR4+ sweeping through the line of sight at 0.2 m/s) in
four set-ups and prints the real-time factor (simulated s / wall s) of each, plus the mean cost
of every stage. All numbers come from this one run: the machine is shared, so compare ratios
measured together rather than absolute figures across runs.

Targets (issue 2): >= 6x real time at 320x240 and >= 2.5x at 640x480 without recording.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _pin import pin_to_cpu0  # noqa: E402

import sim  # noqa: E402,F401  (selects the GL backend first)
from scenarios.recording import Recorder  # noqa: E402
from sim.camera import parse_resolution  # noqa: E402
from sim.depth import XtionNoise, backproject  # noqa: E402
from sim.obstacle import LineFollower, LineMotion, crossing_line  # noqa: E402
from sim.scene import SceneConfig, build_scene  # noqa: E402
from sim.simulation import SimConfig, Simulation  # noqa: E402
from sim.truth import GroundTruth  # noqa: E402

SETUPS = {
    "physics only": dict(render=False, noise=False, do_backproject=False, record=False),
    "+ depth render (clean)": dict(render=True, noise=False, do_backproject=False, record=False),
    "+ back-projection (noise off)": dict(render=True, noise=False, do_backproject=True,
                                          record=False),
    "+ Xtion noise + back-projection": dict(render=True, noise=True, do_backproject=True,
                                            record=False),
    "+ recording (.rrd)": dict(render=True, noise=True, do_backproject=True, record=True),
}


def run(resolution: tuple[int, int], duration_s: float, render: bool, noise: bool,
        do_backproject: bool, record: bool) -> dict:
    scene = build_scene(SceneConfig(offscreen_size=resolution))
    cfg = SimConfig(resolution=resolution, render=render,
                    depth_noise=XtionNoise(enabled=noise))
    s = Simulation(scene, cfg)
    truth = GroundTruth(s)
    a, b = crossing_line(truth.target_world_m, truth.T_world_cam[:3, 3], 0.25)
    s.add_agent(LineFollower(s, LineMotion(tuple(a), tuple(b), 0.2, ping_pong=True), duration_s))
    if render:
        s.camera  # create the GL context outside the timed loop  # noqa: B018
    stages = {"physics+control": 0.0, "render": 0.0, "noise": 0.0, "back-projection": 0.0,
              "recording": 0.0}
    tmp = tempfile.TemporaryDirectory()
    rec = Recorder("bench", save_path=Path(tmp.name) / "b.rrd") if record else None
    if rec is not None:
        rec.log_model_static(s.model)
    frames = 0
    t_start = time.perf_counter()
    while s.time_s < duration_s - 1e-9:
        t0 = time.perf_counter()
        s.step()
        t1 = time.perf_counter()
        stages["physics+control"] += t1 - t0
        if not s.tick_depth_clock():
            continue
        frames += 1
        cam = s.camera
        depth = cam.render_clean(s.data)
        t2 = time.perf_counter()
        stages["render"] += t2 - t1
        if noise:
            depth = cam.noise.apply(depth, cam.intrinsics)
        t3 = time.perf_counter()
        stages["noise"] += t3 - t2
        pts = backproject(depth, cam.rays) if do_backproject else None
        t4 = time.perf_counter()
        stages["back-projection"] += t4 - t3
        if rec is not None:
            rec.log_body_poses(s.model, s.data, s.time_s)
            rec.log_camera(s.time_s, truth.T_world_cam, cam.width, cam.height,
                           cam.intrinsics.fovy_deg, depth, pts)
        stages["recording"] += time.perf_counter() - t4
    wall = time.perf_counter() - t_start
    if rec is not None:
        rec.close()
    s.close()
    tmp.cleanup()
    return {"rtf": s.time_s / wall, "wall_s": wall, "frames": frames,
            "steps": int(round(s.time_s * cfg.control_hz)), "stages": stages}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=5.0, help="simulated seconds per set-up")
    p.add_argument("--resolutions", default="320x240,640x480")
    args = p.parse_args()
    pinned = pin_to_cpu0()
    print(f"regassist real-time benchmark ({pinned}, {args.duration:g} s simulated per set-up, "
          f"MUJOCO_GL={os.environ.get('MUJOCO_GL')})")
    for res_text in args.resolutions.split(","):
        res = parse_resolution(res_text)
        print(f"\n{res_text}")
        print(f"  {'set-up':34s} {'RTF':>6s}  {'phys ms/step':>12s} {'render ms':>9s} "
              f"{'noise ms':>8s} {'bproj ms':>8s} {'rec ms':>7s}  (per depth frame)")
        for name, kw in SETUPS.items():
            r = run(res, args.duration, **kw)
            st, n = r["stages"], max(r["frames"], 1)
            print(f"  {name:34s} {r['rtf']:6.2f}x {1e3 * st['physics+control'] / r['steps']:12.3f} "
                  f"{1e3 * st['render'] / n:9.2f} {1e3 * st['noise'] / n:8.2f} "
                  f"{1e3 * st['back-projection'] / n:8.2f} {1e3 * st['recording'] / n:7.2f}")
    print("\ntargets without recording: >= 6x at 320x240, >= 2.5x at 640x480")


if __name__ == "__main__":
    main()
