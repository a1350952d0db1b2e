"""Speed and accuracy of registration, tracking and hand-eye calibration (issue 3 targets).

    python benchmarks/registration.py [--quick] [--trials 30] [--frames 150]

Prints, from this one run (the machine is shared, so compare numbers measured together):

1. hand-eye calibration (12 poses, no noise and Xtion noise): error of X against the true
   mount, for the closed form (Park-Martin) and after the object-point refinement;
2. initial registration (the ``regassist register`` study): success, TRE, rotation, false
   accepts and the median time of each stage, for the knee and the femur at 640×480 and
   320×240, RANSAC and FGR, point-to-plane and point-to-point ICP;
3. tracking while the bone moves 5 mm and 2° between frames (a smooth path and a random walk):
   per-frame latency and TRE;
4. tracking under 30 % and 60 % occlusion by a sphere between the camera and the bone (fraction
   measured with the segmentation render): TRE while tracked, frames lost, and the largest TRE
   ever reported as valid.

Targets (issue 3): initial registration <= 200 ms median; tracking <= 10 ms per frame with
TRE <= 1 mm; occlusion 30 % -> TRE <= 2 mm, 60 % -> <= 3 mm or loss; hand-eye <= 0.5 mm / 0.1 deg
without noise and <= 2 mm / 0.5 deg with Xtion noise.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

import sim  # noqa: E402,F401  (selects the GL backend first)
from perception.handeye import load_handeye  # noqa: E402
from perception.model import load_bone_model  # noqa: E402
from perception.scene_prep import TablePrior  # noqa: E402
from perception.tracking import Tracker, TrackingConfig  # noqa: E402
from perception.transforms import inv_T  # noqa: E402
from scenarios import calibrate as lab  # noqa: E402
from scenarios.cli import build_parser  # noqa: E402
from scenarios.register import Placer, tre_m  # noqa: E402
from scenarios.register import run as run_study  # noqa: E402
from sim.kinematics import ArmModel  # noqa: E402
from sim.scene import PHANTOM_PARTS, BoneConfig, SceneConfig, build_scene  # noqa: E402
from sim.simulation import SimConfig, Simulation  # noqa: E402
from sim.truth import GroundTruth  # noqa: E402


def _args(argv: list[str]):
    return build_parser().parse_args(argv)


def calibrations(tmp: Path, seeds: list[int]) -> Path:
    print("\n1. hand-eye calibration, 12 poses, 640x480 (error of X against the true mount)")
    print(f"   {'noise':6s} {'seed':>4s}  {'closed form mm/deg':>20s}  {'refined mm/deg':>16s}"
          f"  {'wall s':>6s}")
    out = tmp / "handeye.json"
    for noise in ("none", "xtion"):
        for seed in seeds:
            path = tmp / f"he_{noise}_{seed}.json"
            s = lab.run(_args(["calibrate", "--noise", noise, "--seed", str(seed), "--out",
                               str(path), "--save", str(tmp / "cal.rrd")]))
            print(f"   {noise:6s} {seed:4d}  {s['closed_form_error_mm']:9.3f} / "
                  f"{s['closed_form_error_deg']:6.3f}   {s['handeye_error_mm']:7.3f} / "
                  f"{s['handeye_error_deg']:6.3f}  {s['wall_time_s']:6.1f}")
            if noise == "xtion" and seed == seeds[0]:
                out.write_bytes(path.read_bytes())
    return out


STUDY_ROWS = [
    ("knee", "femur,tibia", "640x480", "ransac", "plane"),
    ("femur", "femur", "640x480", "ransac", "plane"),
    ("knee", "femur,tibia", "320x240", "ransac", "plane"),
    ("femur", "femur", "320x240", "ransac", "plane"),
    ("knee", "femur,tibia", "640x480", "fgr", "plane"),
    ("knee", "femur,tibia", "640x480", "ransac", "point"),
]


def studies(tmp: Path, handeye: Path, trials: int, rows=STUDY_ROWS) -> None:
    print(f"\n2. initial registration: {trials} random poses (any yaw) + {trials // 5} decoys, "
          "Xtion noise")
    print(f"   {'model':6s} {'res':8s} {'coarse':6s} {'icp':5s} {'success':>7s} {'TRE med':>7s} "
          f"{'p95':>6s} {'rot med':>7s} {'FA':>3s}  {'crop':>5s} {'feat':>5s} {'coarse':>6s} "
          f"{'fine':>5s} {'verif':>5s} {'total':>6s} {'p95':>6s} ms")
    for name, parts, res, method, icp in rows:
        s = run_study(_args(["register", "--trials", str(trials), "--parts", parts,
                             "--resolution", res, "--method", method, "--icp", icp,
                             "--handeye", str(handeye), "--save", str(tmp / "reg.rrd")]))
        print(f"   {name:6s} {res:8s} {method:6s} {icp:5s} {s['success_rate']:7.1%} "
              f"{_f(s['tre_mm_median'])} {_f(s['tre_mm_p95'], 6)} "
              f"{_f(s['rotation_deg_median'])} {s['false_accepts']:3d}  "
              f"{s['crop_ms_median']:5.1f} {s['features_ms_median']:5.1f} "
              f"{s['coarse_ms_median']:6.1f} {s['fine_ms_median']:5.1f} "
              f"{s['verify_ms_median']:5.1f} {s['total_ms_median']:6.1f} "
              f"{s['total_ms_p95']:6.1f}")


def _f(v, w: int = 7) -> str:
    return f"{v:{w}.3f}" if v is not None else f"{'-':>{w}s}"


# --------------------------------------------------------------------------------------------
# Tracking


class Lab:
    """A femur (or knee) scene with an occluding sphere, the robot's camera estimate, a tracker."""

    def __init__(self, parts, res, handeye: Path, seed: int = 0, sphere_radius_m: float = 0.04):
        self.scene = build_scene(SceneConfig(bone=BoneConfig(parts=parts), offscreen_size=res,
                                             obstacle_sphere_radius_m=sphere_radius_m))
        self.sim = Simulation(self.scene, SimConfig(resolution=res, seed=seed))
        self.truth = GroundTruth(self.sim)
        self.model = load_bone_model([PHANTOM_PARTS[p] for p in parts])
        self.X = load_handeye(handeye).T_E_C
        self.arm = ArmModel()
        self.table_z = lab.table_height_m(self.scene)
        self.placer = Placer(self.scene, self.truth, self.table_z)
        m = self.sim.model
        import mujoco

        self._obs = int(m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY,
                                                         "obstacle")])
        self.park_occluder()

    def T_wc_est(self) -> np.ndarray:
        return lab.camera_estimate(self.arm, self.sim.joint_positions("iiwa"), self.X)

    def tracker(self, rng, cfg: TrackingConfig | None = None) -> Tracker:
        roi = lab.user_roi(self.truth, self.model, rng)
        return Tracker(self.model, roi, TablePrior(height_m=self.table_z), cfg)

    def park_occluder(self) -> None:
        import mujoco

        self.sim.data.mocap_pos[self._obs] = [0.0, 0.0, -5.0]
        mujoco.mj_kinematics(self.sim.model, self.sim.data)

    def occlude(self, offset_m: float, before_m: float = 0.25) -> None:
        """Put the sphere ``before_m`` in front of the bone centre on the camera's line of sight,
        moved ``offset_m`` sideways (camera x) — the fraction hidden grows as offset shrinks."""
        import mujoco

        T_wc = self.truth.T_world_cam
        c = self.truth.target_world_m
        ray = T_wc[:3, 3] - c
        ray /= np.linalg.norm(ray)
        self.sim.data.mocap_pos[self._obs] = c + before_m * ray + offset_m * T_wc[:3, 0]
        mujoco.mj_kinematics(self.sim.model, self.sim.data)

    def visible_fraction(self) -> float:
        """Bone pixels seen now / bone pixels without the occluder (ground truth)."""
        import mujoco

        ids = self.truth.bone_geom_ids()
        seen = np.isin(self.truth.segmentation(), ids).sum()
        pos = self.sim.data.mocap_pos[self._obs].copy()
        self.park_occluder()
        full = np.isin(self.truth.segmentation(), ids).sum()
        self.sim.data.mocap_pos[self._obs] = pos
        mujoco.mj_kinematics(self.sim.model, self.sim.data)
        return float(seen / max(full, 1))

    def offset_for(self, hidden: float) -> float:
        """Sideways offset [m] of the sphere that hides ``hidden`` of the bone (bisection)."""
        lo, hi = 0.0, 0.15
        for _ in range(14):
            mid = 0.5 * (lo + hi)
            self.occlude(mid)
            if 1.0 - self.visible_fraction() > hidden:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)


def trajectory(kind: str, n: int, step_m: float, step_deg: float, rng) -> list[tuple]:
    """Bone poses (dx, dy, yaw, roll, pitch) with ``step_m`` / ``step_deg`` between frames:
    ``smooth``: a circle of radius 40 mm at constant speed, yaw a sine whose peak rate is
    step_deg per frame; ``random``: every frame a random direction and a random yaw sign."""
    poses, x, y, yaw = [], 0.0, 0.0, 0.0
    for i in range(n):
        if kind == "smooth":
            a = i * step_m / 0.04
            x, y = 0.04 * math.cos(a) - 0.04, 0.04 * math.sin(a)
            yaw = 20.0 * math.sin(i * step_deg / 20.0)
        else:
            d = rng.normal(size=2)
            d /= np.linalg.norm(d)
            x = float(np.clip(x + step_m * d[0], -0.05, 0.05))
            y = float(np.clip(y + step_m * d[1], -0.05, 0.05))
            yaw += step_deg * rng.choice([-1.0, 1.0])
        poses.append((x, y, yaw, 0.0, 0.0))
    return poses


def track(lab_: Lab, poses, rng, hidden: float | None = None) -> dict:
    """Run the tracker along ``poses``; returns latency and TRE statistics."""
    trk = lab_.tracker(rng)
    lab_.placer.place(*poses[0])
    frame = lab.next_frame(lab_.sim)
    first = trk.update(frame.depth, frame.intrinsics, lab_.T_wc_est())
    offset = lab_.offset_for(hidden) if hidden else None
    lat, tre, vis, lost, wrong = [], [], [], 0, 0
    for p in poses[1:]:
        lab_.placer.place(*p)
        if offset is not None:
            lab_.occlude(offset)
            vis.append(lab_.visible_fraction())
        frame = lab.next_frame(lab_.sim)
        r = trk.update(frame.depth, frame.intrinsics, lab_.T_wc_est())
        if not r.reacquired:
            lat.append(r.latency_s)
        if r.tracking:
            T_true = inv_T(lab_.truth.T_world_cam) @ lab_.truth.T_world_bone
            e = tre_m(lab_.model.vertices_m, r.T_cam_bone, T_true)
            tre.append(e)
            wrong += e >= 0.003
        else:
            lost += 1
    lab_.park_occluder()
    lat_ms, tre_mm = np.array(lat) * 1e3, np.array(tre) * 1e3
    return {"first": first.state, "latency_med": float(np.median(lat_ms)),
            "latency_p95": float(np.percentile(lat_ms, 95)),
            "tre_med": float(np.median(tre_mm)) if len(tre) else math.nan,
            "tre_p95": float(np.percentile(tre_mm, 95)) if len(tre) else math.nan,
            "tre_max": float(tre_mm.max()) if len(tre) else math.nan,
            "lost": lost, "frames": len(poses) - 1, "wrong": wrong,
            "hidden": 1.0 - float(np.mean(vis)) if vis else 0.0}


def tracking(handeye: Path, frames: int, seeds: list[int]) -> None:
    print(f"\n3. tracking, {frames} frames, bone moving 5 mm and 2 deg between frames, Xtion noise")
    print(f"   {'model':12s} {'res':8s} {'path':7s} {'seed':>4s} {'lat med':>7s} {'p95':>6s} ms"
          f"  {'TRE med':>7s} {'p95':>6s} {'max':>6s} mm  lost")
    for parts, res in ((("femur",), (640, 480)), (("femur",), (320, 240)),
                       (("femur", "tibia"), (640, 480))):
        for kind in ("smooth", "random"):
            for seed in seeds:
                rng = np.random.default_rng(seed)
                lab_ = Lab(parts, res, handeye, seed)
                r = track(lab_, trajectory(kind, frames, 0.005, 2.0, rng), rng)
                lab_.sim.close()
                print(f"   {'+'.join(parts):12s} {res[0]}x{res[1]:<4d} {kind:7s} {seed:4d} "
                      f"{r['latency_med']:7.2f} {r['latency_p95']:6.2f}     "
                      f"{r['tre_med']:7.3f} {r['tre_p95']:6.3f} {r['tre_max']:6.3f}     "
                      f"{r['lost']}")


def occlusion(handeye: Path, frames: int, seeds: list[int]) -> None:
    print(f"\n4. tracking under occlusion (sphere r = 40 mm, 0.25 m in front of the bone), "
          f"{frames} frames, bone moving 2 mm and 1 deg between frames")
    print(f"   {'model':6s} {'res':8s} {'target':>6s} {'hidden':>6s} {'seed':>4s}  "
          f"{'TRE med':>7s} {'p95':>6s} {'max':>6s} mm  {'lost':>4s} {'valid >= 3 mm':>13s}")
    for parts, res in ((("femur",), (640, 480)), (("femur",), (320, 240))):
        for hidden in (0.3, 0.6):
            for seed in seeds:
                rng = np.random.default_rng(seed)
                lab_ = Lab(parts, res, handeye, seed)
                r = track(lab_, trajectory("smooth", frames, 0.002, 1.0, rng), rng, hidden)
                lab_.sim.close()
                print(f"   {'+'.join(parts):6s} {res[0]}x{res[1]:<4d} {hidden:6.0%} "
                      f"{r['hidden']:6.1%} {seed:4d}  {r['tre_med']:7.3f} {r['tre_p95']:6.3f} "
                      f"{r['tre_max']:6.3f}     {r['lost']:4d} {r['wrong']:13d}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=30, help="registration trials per study row")
    p.add_argument("--frames", type=int, default=150, help="frames per tracking run")
    p.add_argument("--seeds", default="0,1,2", help="seeds of the repeated runs")
    p.add_argument("--quick", action="store_true", help="fewer rows, trials, frames and seeds")
    p.add_argument("--only", default="1,2,3,4", help="sections to run (default all)")
    args = p.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    only = {int(s) for s in args.only.split(",")}
    trials, frames, rows = args.trials, args.frames, STUDY_ROWS
    if args.quick:
        trials, frames, seeds, rows = 10, 60, seeds[:1], STUDY_ROWS[:2]
    print(f"regassist registration benchmark (OPENBLAS_NUM_THREADS="
          f"{os.environ.get('OPENBLAS_NUM_THREADS')}, {os.cpu_count()} CPUs)")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        handeye = calibrations(tmp, seeds) if 1 in only else None
        if handeye is None:
            handeye = tmp / "handeye.json"
            lab.run(_args(["calibrate", "--out", str(handeye), "--save",
                           str(tmp / "cal.rrd")]))
        if 2 in only:
            studies(tmp, handeye, trials, rows)
        if 3 in only:
            tracking(handeye, frames, seeds)
        if 4 in only:
            occlusion(handeye, frames, seeds)
    print(f"\n(total {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
