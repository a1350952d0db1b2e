"""``regassist register``: the registration accuracy study (issue 3).

Each trial puts the bone (a mocap body) at a random pose on the table — position ±5 cm, yaw
uniform in ±``--yaw-range-deg``, roll and pitch within ±10° — renders one depth frame and
registers the preoperative model to it. The camera stays at ``home``. The robot places the
region of interest and the table prior with its own camera estimate: forward kinematics of the
measured joints × the hand-eye X from ``--handeye`` (written by ``regassist calibrate``), or from
a calibration run at start-up when that file does not exist.

Errors are measured in the camera frame against the true T_cam_bone = T_world_cam⁻¹ T_world_bone
(ground truth, metrics only). That isolates registration from hand-eye error, which only moves
the region of interest and the table prior.

- TRE: mean distance over the model's vertices between the estimated and the true pose.
- translation error: at the model's bounding-box centre (the registration target), so a mesh
  whose origin is far from the bone reports the same number as one centred on it.
- success: accepted and TRE < 3 mm; false accept: accepted and TRE ≥ 3 mm, or any accepted
  decoy.

Decoy trials (``--decoys``, cycling through the three kinds) must be rejected:
``sphere`` and ``box`` put an object of the bone's size in its place (the model stays the
bone), ``removed`` moves the bone 5 m below the floor. ``false_accept_rate`` is over all trials.
"""

from __future__ import annotations

import argparse
import csv
import math
import tempfile
from pathlib import Path

import numpy as np

from scenarios import calibrate as lab
from scenarios import common

NAME = "register"
HELP = "registration accuracy study: random bone poses on the table, decoys, TRE"
DECOY_KINDS = ("sphere", "box", "removed")
SUCCESS_TRE_M = 0.003  # issue 3
POSITION_JITTER_M = 0.05  # issue 3: "position jitter ±5 cm"
TILT_RANGE_DEG = 10.0  # issue 3: "roll and pitch within ±10°"
REMOVED_DROP_M = 5.0  # the removed bone goes this far down (out of every view)
STAGES = ("crop", "features", "coarse", "fine", "verify", "total")
PLOTS = ["tre_mm", "rotation_deg", "accepted", "total_ms"]


def _yaw_range(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number (deg)") from None
    if not 0.0 <= v <= 180.0:
        raise argparse.ArgumentTypeError(f"--yaw-range-deg {text}: allowed 0-180 deg")
    return v


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trials", type=common.int_at_least(1), default=100,
                   help="bone trials (default 100)")
    p.add_argument("--decoys", type=common.int_at_least(0), default=None,
                   help="extra decoy trials: sphere, box, removed in turn (default trials/5)")
    p.add_argument("--yaw-range-deg", type=_yaw_range, default=180.0,
                   help="yaw uniform in ±this [deg] (default 180: any yaw)")
    p.add_argument("--voxel-mm", type=common.positive_float("mm"), default=5.0,
                   help="registration voxel size [mm] (default 5)")
    p.add_argument("--method", choices=["ransac", "fgr"], default="ransac",
                   help="coarse registration (default ransac)")
    p.add_argument("--icp", choices=["plane", "point"], default="plane",
                   help="ICP variant (default plane)")
    p.add_argument("--parts", default="femur,tibia",
                   help="phantom parts in the scene and the model (default femur,tibia)")
    p.add_argument("--handeye", type=Path, default=lab.DEFAULT_OUT,
                   help=f"hand-eye file from `regassist calibrate` (default {lab.DEFAULT_OUT}; "
                        "calibrates at start-up if it does not exist)")
    p.add_argument("--roi-offset-m", type=float, nargs=3, default=(0.0, 0.0, 0.0),
                   metavar=("DX", "DY", "DZ"),
                   help="move the region of interest from the expected knee [m]")
    p.add_argument("--roi-half-size-m", type=common.positive_float("m"), default=None,
                   help="half size of the region of interest [m] (default: bone radius + 5 cm)")
    p.add_argument("--csv", type=Path, default=None,
                   help="trial table (default: next to the recording, or out/register.csv)")
    common.add_sim_args(p)
    common.add_recording_args(p)


# --------------------------------------------------------------------------------------------
# Trial poses


def _rot(axis: int, deg: float) -> np.ndarray:
    from perception.transforms import rotvec_to_R

    v = np.zeros(3)
    v[axis] = math.radians(deg)
    return rotvec_to_R(v)


class Placer:
    """Puts one scene's bone (mocap) at poses on the table, resting on it."""

    def __init__(self, scene, truth, table_z_m: float) -> None:
        self.truth = truth
        self.T0 = truth.T_world_bone.copy()
        self.vertices = scene.bone_mesh.vertices_m
        self.centre_local = scene.bone_centre_local_m
        self.table_z = table_z_m

    def place(self, dx: float, dy: float, yaw_deg: float, roll_deg: float,
              pitch_deg: float) -> np.ndarray:
        """Move the bone by (dx, dy) on the table and turn it about its centre (yaw about the
        vertical, then pitch/roll about world y/x); its lowest point 1 mm above the table."""
        R = _rot(2, yaw_deg) @ _rot(1, pitch_deg) @ _rot(0, roll_deg) @ self.T0[:3, :3]
        c = self.T0[:3, :3] @ self.centre_local + self.T0[:3, 3] + np.array([dx, dy, 0.0])
        p = c - R @ self.centre_local
        lowest = (self.vertices @ R.T + p)[:, 2].min()
        p[2] += self.table_z + 0.001 - lowest
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, p
        self.truth.set_bone_pose(T)
        return T

    def remove(self) -> None:
        T = self.T0.copy()
        T[2, 3] -= REMOVED_DROP_M
        self.truth.set_bone_pose(T)


def random_pose(rng: np.random.Generator, yaw_range_deg: float) -> tuple[float, ...]:
    j, t = POSITION_JITTER_M, TILT_RANGE_DEG
    return (rng.uniform(-j, j), rng.uniform(-j, j), rng.uniform(-yaw_range_deg, yaw_range_deg),
            rng.uniform(-t, t), rng.uniform(-t, t))


def decoy_mesh_file(kind: str, extent_m: np.ndarray, folder: Path) -> Path:
    """An STL of a sphere (diameter = the bone's median extent) or a box (the bone's bounding
    box) in ``folder``: the wrong objects of the study."""
    from perception._open3d import o3d
    from sim.meshes import TriMesh, write_stl

    lib = o3d()
    if kind == "sphere":
        m = lib.geometry.TriangleMesh.create_sphere(radius=float(np.median(extent_m)) / 2,
                                                    resolution=30)
    else:
        m = lib.geometry.TriangleMesh.create_box(*[float(e) for e in extent_m])
    m.remove_duplicated_vertices()
    path = folder / f"{kind}.stl"
    write_stl(TriMesh(np.asarray(m.vertices), np.asarray(m.triangles), f"decoy {kind}"), path)
    return path


def tre_m(vertices_m: np.ndarray, T_a: np.ndarray, T_b: np.ndarray) -> float:
    """Mean distance [m] between the vertices placed by T_a and by T_b."""
    pa = vertices_m @ T_a[:3, :3].T + T_a[:3, 3]
    pb = vertices_m @ T_b[:3, :3].T + T_b[:3, 3]
    return float(np.linalg.norm(pa - pb, axis=1).mean())


# --------------------------------------------------------------------------------------------
# The study


class _World:
    """One scene (the bone, or a decoy in its place) with its simulation and placer."""

    def __init__(self, scene, sim, truth, table_z: float) -> None:
        self.scene, self.sim, self.truth = scene, sim, truth
        self.placer = Placer(scene, truth, table_z)

    @classmethod
    def build(cls, scene, sim_cfg, table_z: float) -> _World:
        from sim.simulation import Simulation
        from sim.truth import GroundTruth

        sim = Simulation(scene, sim_cfg)
        return cls(scene, sim, GroundTruth(sim), table_z)


def _handeye(args, world: _World, model, reg_cfg, rng) -> tuple[np.ndarray, str]:
    from perception.handeye import load_handeye

    path = Path(args.handeye)
    if path.exists():
        return load_handeye(path).T_E_C, str(path)
    cal = lab.calibrate_handeye(world.sim, world.scene, model, world.truth, 12, rng, reg_cfg)
    return cal.result.T_E_C, "calibrated at start-up (12 poses)"


def run(args: argparse.Namespace) -> dict:
    from perception.registration import RegistrationConfig, register
    from perception.scene_prep import TablePrior, prepare_scene
    from perception.transforms import inv_T, pose_error
    from scenarios.recording import BONE_REGISTERED, Recorder, default_blueprint
    from sim.kinematics import ArmModel
    from sim.scene import BoneConfig, SceneConfig, build_scene

    common.check_output_path("--csv", args.csv)  # before the recording makes its folder
    target = common.recording_target(args, NAME)
    decoys = args.trials // 5 if args.decoys is None else args.decoys
    csv_path = Path(args.csv) if args.csv else (
        target["save_path"].with_suffix(".csv") if target["save_path"]
        else common.DEFAULT_OUT_DIR / f"{NAME}.csv")
    if csv_path.suffix != ".csv":
        raise common.UsageError(f"--csv {csv_path}: the file must end in .csv")
    common.check_output_path("--csv" if args.csv else "the default --csv", csv_path)
    reg_cfg = RegistrationConfig(voxel_m=args.voxel_mm * 1e-3, method=args.method,
                                 icp=args.icp, seed=args.seed)
    rng = np.random.default_rng(args.seed)
    scene, sim, truth, model = lab.build_lab(args)
    table_z = lab.table_height_m(scene)
    bone = _World(scene, sim, truth, table_z)
    arm = ArmModel()
    X, handeye_source = _handeye(args, bone, model, reg_cfg, rng)
    table = TablePrior(height_m=table_z)

    # The user's region of interest must hold the bone: checked once, on the untouched scene.
    roi_rng = np.random.default_rng(args.seed + 1)
    frame = lab.next_frame(sim)
    roi = lab.user_roi(truth, model, roi_rng, args.roi_offset_m, args.roi_half_size_m)
    prepare_scene(frame.depth_m, frame.intrinsics, roi,
                  lab.camera_estimate(arm, sim.joint_positions("iiwa"), X), table)

    worlds = {"bone": bone, "removed": bone}
    tmp = tempfile.TemporaryDirectory(prefix="regassist_decoys_")
    kinds = ["bone"] * args.trials + [DECOY_KINDS[i % 3] for i in range(decoys)]
    w, h = args.resolution
    for kind in ("sphere", "box"):
        if kind in kinds:
            cfg = SceneConfig(camera_distance_m=args.camera_distance_m, offscreen_size=(w, h),
                              bone=BoneConfig(path=decoy_mesh_file(kind, model.extent_m,
                                                                   Path(tmp.name))))
            worlds[kind] = _World.build(build_scene(cfg), sim.config, table_z)

    rows = []
    with Recorder("regassist_register", **target) as rec:
        rec.send_blueprint(default_blueprint(plots=PLOTS))
        rec.log_model_static(sim.model)
        rec.log_mesh(BONE_REGISTERED, model.vertices_m, model.faces, color=[80, 200, 120])
        for i, kind in enumerate(kinds):
            wd = worlds[kind]
            pose = random_pose(rng, args.yaw_range_deg)
            wd.placer.place(*pose)
            # the user puts the region around where the knee is (or, removed, would be)
            roi = lab.user_roi(wd.truth, model, roi_rng, args.roi_offset_m,
                               args.roi_half_size_m)
            if kind == "removed":
                wd.placer.remove()
            frame = lab.next_frame(wd.sim)
            T_wc_est = lab.camera_estimate(arm, wd.sim.joint_positions("iiwa"), X)
            res = register(frame.depth_m, frame.intrinsics, model, roi, T_wc_est, table,
                           reg_cfg)
            T_wc_true = wd.truth.T_world_cam
            row = {"trial": i, "kind": kind, "dx_m": pose[0], "dy_m": pose[1],
                   "yaw_deg": pose[2], "roll_deg": pose[3], "pitch_deg": pose[4],
                   "verdict": res.verdict, "reason": res.reason,
                   "tre_mm": math.nan, "rotation_deg": math.nan, "translation_mm": math.nan,
                   "fitness": res.fitness, "local_fitness": res.verification.local_fitness,
                   "inlier_rmse_mm": res.inlier_rmse_m * 1e3,
                   "correspondences": res.correspondences,
                   "free_space_violation": res.verification.free_space_violation,
                   "support": res.verification.support, "hypotheses": res.hypotheses,
                   "scene_points": res.n_scene_points}
            row.update({f"{s}_ms": res.times_s.get(s, 0.0) * 1e3 for s in STAGES})
            if kind == "bone":
                T_true = inv_T(T_wc_true) @ wd.truth.T_world_bone
                if res.accepted:
                    row["tre_mm"] = tre_m(model.vertices_m, res.T_cam_bone, T_true) * 1e3
                    row["rotation_deg"] = pose_error(res.T_cam_bone, T_true)[1]
                    c = np.append(model.centre_m, 1.0)
                    row["translation_mm"] = float(np.linalg.norm(
                        (res.T_cam_bone @ c - T_true @ c)[:3])) * 1e3
            rows.append(row)
            t = wd.sim.time_s + i  # one second of the timeline per trial, across the scenes
            pts = res.scene_points_cam if res.scene_points_cam is not None else np.zeros((0, 3))
            rec.log_camera(t, T_wc_true, frame.intrinsics.width, frame.intrinsics.height,
                           frame.intrinsics.fovy_deg, None, pts)
            if res.accepted:
                rec.log_transform(BONE_REGISTERED, T_wc_true @ res.T_cam_bone, sim_time_s=t)
            else:
                rec.log_transform(BONE_REGISTERED, _far_away(), sim_time_s=t)
            rec.log_scalars(t, tre_mm=row["tre_mm"], rotation_deg=row["rotation_deg"],
                            accepted=float(res.accepted), total_ms=row["total_ms"])
            if kind == "bone":
                rec.log_body_poses(sim.model, sim.data, t)
    for wd in {id(v): v for v in worlds.values()}.values():
        wd.sim.close()
    tmp.cleanup()
    _write_csv(csv_path, rows)
    summary = summarize(rows)
    summary.update({
        "scenario": NAME, "trials": args.trials, "decoys": decoys,
        "model": model.name, "resolution": f"{w}x{h}", "noise": args.noise,
        "voxel_mm": args.voxel_mm, "method": args.method, "icp": args.icp,
        "yaw_range_deg": args.yaw_range_deg, "handeye": handeye_source,
        "error_frame": "camera (vs true T_cam_bone; hand-eye error excluded)",
        "csv": str(csv_path),
        "rrd": str(target["save_path"]) if target["save_path"] else None,
    })
    return summary


def _far_away() -> np.ndarray:
    """Where a rejected registration's model is drawn: out of sight (no pose to show)."""
    T = np.eye(4)
    T[2, 3] = -REMOVED_DROP_M
    return T


def _write_csv(path: Path, rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def _median(values) -> float | None:
    v = [x for x in values if not math.isnan(x)]
    return float(np.median(v)) if v else None


def summarize(rows: list[dict]) -> dict:
    """The study's summary (issue 3 names the fields)."""
    bone = [r for r in rows if r["kind"] == "bone"]
    acc = [r for r in bone if r["verdict"] == "accepted"]
    tre = np.array([r["tre_mm"] for r in acc])
    ok = [r for r in acc if r["tre_mm"] < SUCCESS_TRE_M * 1e3]
    false = [r for r in rows if r["verdict"] == "accepted"
             and (r["kind"] != "bone" or r["tre_mm"] >= SUCCESS_TRE_M * 1e3)]
    decoys = [r for r in rows if r["kind"] != "bone"]
    out = {
        "success_rate": len(ok) / len(bone) if bone else None,
        "tre_mm_median": float(np.median(tre)) if len(tre) else None,
        "tre_mm_p95": float(np.percentile(tre, 95)) if len(tre) else None,
        "rotation_deg_median": _median(r["rotation_deg"] for r in acc),
        "translation_mm_median": _median(r["translation_mm"] for r in acc),
        "false_accept_rate": len(false) / len(rows),
        "false_accepts": len(false),
        "accepted_bone_trials": len(acc),
        "decoy_rejection_rate": (sum(r["verdict"] == "rejected" for r in decoys) / len(decoys)
                                 if decoys else None),
    }
    for s in STAGES:
        out[f"{s}_ms_median"] = _median(r[f"{s}_ms"] for r in bone)
    out["total_ms_p95"] = float(np.percentile([r["total_ms"] for r in bone], 95))
    return out


__all__ = ["Placer", "decoy_mesh_file", "random_pose", "run", "summarize", "tre_m"]
