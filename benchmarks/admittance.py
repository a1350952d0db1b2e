"""Cost of one admittance step, and the admittance tuning experiment (issue 5).

    python benchmarks/admittance.py                 # cost per step (target <= 0.2 ms)
    python benchmarks/admittance.py --tuning        # the Y sweep recorded in docs/admittance.md

Cost: the controller's whole tick (torque estimate with the robot model's inverse dynamics,
flange kinematics, projection, limits, caps, friction feed-forward) on recorded inputs from a
handguide run, timed over many repetitions on one core; reports mean, median and p95 [ms].
Tuning: runs the default push profile without rendering for a grid of admittance vectors, in
both modes and several seeds, and prints the metrics of docs/admittance.md as a table.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from _pin import pin_to_cpu0  # noqa: E402

import sim  # noqa: E402,F401  (selects the GL backend first)
from controllers.admittance import DEFAULT_ADMITTANCE, AdmittanceConfig  # noqa: E402
from controllers.torque_estimate import TorqueEstimatorConfig  # noqa: E402
from scenarios import handguide as hg  # noqa: E402
from sim.kinematics import ArmModel  # noqa: E402
from sim.scene import SceneConfig, build_scene  # noqa: E402
from sim.simulation import SimConfig, Simulation  # noqa: E402

PROXIMAL = (0.016, 0.016, 0.029, 0.029)  # 1/tau_max shape of joints 1-4, scale 1 [rad/(N*m*s)]
WRIST = (0.047, 0.128, 0.128)  # 1/tau_max shape of joints 5-7, scale 1


def cost(repeats: int) -> dict:
    scene = build_scene(SceneConfig(with_lwr4=False))
    s = Simulation(scene, SimConfig(render=False, interpolate_commands=True))
    run_cfg = hg.Run(hg.load_profile("default"), AdmittanceConfig(), hold_s=0.5)
    inputs = []

    def record(sim_, hands, cmd, tr):
        inputs.append((sim_.joint_positions("iiwa"), sim_.joint_velocities("iiwa"),
                       sim_.measured_joint_torques("iiwa")))

    hg.simulate(s, run_cfg, on_tick=record)
    ctrl = hg.make_controller(s, ArmModel(), AdmittanceConfig(),
                              TorqueEstimatorConfig(calibration_s=0.1))
    target = np.asarray(scene.target_world_m)
    for q, qd, tau in inputs[:20]:  # calibrate and warm up
        ctrl.step(q, qd, tau, target)
    times = []
    for _ in range(repeats):
        for q, qd, tau in inputs[20:]:
            t0 = time.perf_counter()
            ctrl.step(q, qd, tau, target)
            times.append(time.perf_counter() - t0)
    ms = np.asarray(times) * 1e3
    return {"steps": len(ms), "mean_ms": float(ms.mean()), "median_ms": float(np.median(ms)),
            "p95_ms": float(np.percentile(ms, 95))}


def tuning(seeds: list[int]) -> None:
    scene = build_scene(SceneConfig(with_lwr4=False))
    grid = [(p, w) for p in (1.0, 2.0, 3.0, 4.0) for w in (0.5, 1.0, 2.0)]
    print("| proximal x | wrist x | mode | rotation deg | orbit deg | F speed max mm/s (seeds) "
          "| aim max deg | drift deg | camera mm/s | target left view |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for p, w in grid:
        Y = tuple(np.r_[np.asarray(PROXIMAL) * p, np.asarray(WRIST) * w])
        for mode in ("projected", "free"):
            rows = []
            for seed in seeds if mode == "projected" else seeds[:1]:
                s = Simulation(scene, SimConfig(render=False, interpolate_commands=True,
                                                seed=seed))
                rc = hg.Run(hg.load_profile("default"), AdmittanceConfig(admittance=Y, mode=mode))
                rows.append(hg.summarize(hg.simulate(s, rc), rc, s.arms["iiwa"].limits))
            vf = "/".join(f"{r['target_linear_speed_max_mmps']:.1f}" for r in rows)
            rot = statistics.mean(r["camera_rotation_deg"] for r in rows)
            print(f"| {p:g} | {w:g} | {mode} | {rot:.1f} "
                  f"| {statistics.mean(r['camera_orbit_deg'] for r in rows):.1f} | {vf} "
                  f"| {max(r['aim_error_deg_max'] for r in rows):.2f} "
                  f"| {max(r['drift_after_release_deg'] for r in rows):.3f} "
                  f"| {max(r['camera_speed_max_mmps'] for r in rows):.0f} "
                  f"| {any(r['target_left_view'] for r in rows)} |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tuning", action="store_true", help="run the Y sweep instead")
    ap.add_argument("--repeats", type=int, default=20, help="passes over the recorded inputs")
    ap.add_argument("--seeds", default="0,1,2,3", help="seeds of the tuning runs")
    args = ap.parse_args()
    pin_to_cpu0()
    if args.tuning:
        tuning([int(x) for x in args.seeds.split(",")])
        return
    r = cost(args.repeats)
    print(f"admittance step: {r['steps']} steps, mean {r['mean_ms']:.3f} ms, median "
          f"{r['median_ms']:.3f} ms, p95 {r['p95_ms']:.3f} ms (target <= 0.2 ms); "
          f"default Y = {DEFAULT_ADMITTANCE}")


if __name__ == "__main__":
    main()
