"""Real-time factor of the lab experiment and the size of its default recording (issue 6).

    python benchmarks/lab.py [--resolutions 320x240,640x480] [--planners static,paper]
                             [--repeat 3] [--size-duration 20] [--detail]

Runs on one core (the process pins itself to CPU 0 where the OS allows it). For each resolution
and planner it runs the lab experiment's loop (physics, 30 Hz depth with the Xtion noise,
tracking, cone watch, escape planner and IK, and the truth metrics of the summary) twice on the
same seed: without recording, and recording to an `.rrd` as `regassist lab` does. It prints the
real-time factor (simulated s / wall s of the loop; the hand-eye calibration, scene build and
obstacle plan before it are not counted, the initial registration in the first frame is) and
the cost of each stage per depth frame. The render and the noise model run on the pixels a
stage reads, when it reads them (``sim.camera.LazyCleanDepth``, ``sim.depth.NoisyDepth``), so
their cost is inside the stage that reads first: tracking its region (drawn together with the
cone watch's, predicted from the last frame), recording the pixels it logs (every other row and
column at 640x480: the rest of the image drawn) at its rate; "render" holds the frame's random
draws. Each set-up
runs ``--repeat`` times (3), round-robin over the set-ups; it prints the best run's factor and
stages and every run's factor: repeated runs of the same code on this shared machine moved by
10-25 %.

In the same rounds it times what the issue gives as the bound: render plus physics alone
(benchmarks/realtime.py's "+ depth render (clean)" set-up: both arms, 30 Hz clean depth, nothing
else), "near 3x and 9x" at 640x480 and 320x240 on the machine the targets were set on. It
prints each lab factor as a share of that bound beside the targets' share (3/9 and 1.5/3),
the best lab run over the best bound run and, with ``--repeat`` > 1, each round's lab run over
that round's bound (the bound moved from 4.7x to 7.1x between rounds of one run on 2026-12-21):
this machine's speed moved by a third between days, and the share tells the code's cost from
the machine's. Since 2026-12-22 the lab draws only the image blocks that are read (~8 % of the
image without recording), so the whole-image render in that bound is no longer a bound on the
lab: the share is kept as the yardstick of the machine's speed that it was, and can exceed 1.
With ``--detail`` it also times the parts of the stages where the loop calls them (GL render,
noise, the tracker's crop, ICP and verification, global registration, physics, the truth
metrics) and prints them for each planner's best run without recording.
Then it runs `regassist lab --duration S` with the default options (640x480, static and
paper) and prints the size of the recording.

All numbers come from this one run: the machine is shared, so compare ratios measured together
rather than absolute figures across runs.

Targets (issue 6): without recording >= 3x at 320x240 and >= 1.5x at 640x480; with recording
>= 2.5x and >= 1.2x; the default 20 s recording <= 150 MB.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _pin import pin_to_cpu0  # noqa: E402
from realtime import SETUPS as REALTIME_SETUPS  # noqa: E402
from realtime import run as render_physics_run  # noqa: E402

import sim  # noqa: E402,F401  (selects the GL backend first)
from scenarios import lab  # noqa: E402
from scenarios.recording import Recorder  # noqa: E402

# The issue's "render plus physics alone bound it near 3x and 9x", and the targets without and
# with recording: the share of the bound each target asks for is the ratio of the two.
ISSUE_BOUND = {"320x240": 9.0, "640x480": 3.0}
TARGETS = {"320x240": (3.0, 2.5), "640x480": (1.5, 1.2)}  # (without, with recording)
BOUND_SETUP = REALTIME_SETUPS["+ depth render (clean)"]  # render plus physics alone

STAGES = ("render", "tracking", "cone watch", "control", "truth metrics", "recording")

# --detail: what the stages are made of, timed where the loop calls them (nested in the stages
# above; indented labels are parts of the label above them): (module, class or None,
# attribute, label).
DETAIL = (
    ("sim.camera", "_DepthRenderer", "render", "GL render + read-back (incl. the 10 Hz bone-only)"),
    ("sim.depth", "NoiseModel", "frame", "Xtion noise: the frame's draws"),
    ("sim.depth", "NoisyDepth", "_fill", "Xtion noise: the regions read (and their render)"),
    ("sim.depth", None, "_sigma_block", "  the noise model's sigma and validity alone"),
    ("perception.tracking", "Tracker", "_crop", "tracking crop (and the frame's render, noise)"),
    ("perception.icp", "IcpTarget", "align", "tracking ICP"),
    ("perception.tracking", None, "verify", "tracking verification"),
    ("perception.registration", None, "scene_distances", "  scene distances (all verifications)"),
    ("perception.registration", None, "depth_agreement", "  free-space test (all verifications)"),
    ("perception.registration", None, "tre_sigma", "  predicted TRE (all verifications)"),
    ("perception.tracking", None, "register", "global registration (start-up, re-acquiring)"),
    ("sim.simulation", "Simulation", "step", "physics step (100 Hz)"),
    ("scenarios.lab", "PlannerRun", "measure", "per-tick truth: states kept (100 Hz)"),
    ("scenarios.lab", "PlannerRun", "finish", "truth metrics of all ticks (once, at the end)"),
    ("sim.truth", "GroundTruth", "visible_bone_fraction", "visible fraction (10 Hz)"),
)


def _timed(totals: dict, stage: str, fn):
    """``fn`` wrapped to add its wall time to ``totals[stage]``. A plain function, so it also
    works as a method when set on a class."""

    def timed(*a, **kw):
        t0 = time.perf_counter()
        try:
            return fn(*a, **kw)
        finally:
            totals[stage] += time.perf_counter() - t0

    return timed


def _instrument(run: lab.PlannerRun, totals: dict) -> None:
    cam = run.sim.camera
    cam.render = _timed(totals, "render", cam.render)
    run.tracker.update = _timed(totals, "tracking", run.tracker.update)
    run.cone.update = _timed(totals, "cone watch", run.cone.update)
    run.control = _timed(totals, "control", run.control)
    run.measure = _timed(totals, "truth metrics", run.measure)
    run.finish = _timed(totals, "truth metrics", run.finish)
    run.truth.visible_bone_fraction = _timed(totals, "truth metrics",
                                             run.truth.visible_bone_fraction)


def round_shares(lab_rtfs: list[float], bound_rtfs: list[float]) -> list[float]:
    """Each round's lab factor over the same round's bound: the two ran minutes apart, so a
    fast or slow spell of the machine moves both (the best lab run over the best bound run,
    printed first, can pair different spells)."""
    if len(lab_rtfs) != len(bound_rtfs):
        raise ValueError(f"{len(lab_rtfs)} lab runs against {len(bound_rtfs)} bound runs")
    return [x / b for x, b in zip(lab_rtfs, bound_rtfs, strict=True)]


def _detail_patches() -> list[tuple[object, str, str]]:
    """DETAIL as (owner, attribute, label)."""
    import importlib

    out = []
    for module, cls, attr, label in DETAIL:
        owner = importlib.import_module(module)
        out.append((getattr(owner, cls) if cls is not None else owner, attr, label))
    return out


@contextlib.contextmanager
def _timing(totals: dict, patches: list[tuple[object, str, str]]):
    """Inside, each ``owner.attr`` adds its wall time to ``totals[label]``; the originals are
    back afterwards, whatever happened (also if a patch itself failed)."""
    saved = []
    try:
        for owner, attr, label in patches:
            totals.setdefault(label, 0.0)
            fn = getattr(owner, attr)
            setattr(owner, attr, _timed(totals, label, fn))
            saved.append((owner, attr, fn))
        yield
    finally:
        for owner, attr, fn in reversed(saved):
            setattr(owner, attr, fn)


def one_run(args: argparse.Namespace, planner: str, X, record_dir: Path | None,
            detail: bool = False) -> dict:
    totals = dict.fromkeys(STAGES, 0.0)
    with _timing(totals, _detail_patches() if detail else []):
        return _one_run(args, planner, X, record_dir, totals)


def _one_run(args, planner: str, X, record_dir: Path | None, totals: dict) -> dict:
    run = lab.PlannerRun(args, planner, X)
    _instrument(run, totals)
    rec = None
    if record_dir is not None:
        rec = Recorder("bench_lab", save_path=record_dir / f"{planner}.rrd")
        run.log_static(rec)
    recording = [] if rec is None else [(lab, name, "recording")
                                         for name in ("_record_plots", "_record_world")]
    wall = 0.0
    try:
        with _timing(totals, recording):
            wall = run.run(rec, f"{planner}/", world=True)
    finally:
        if rec is not None:
            t0 = time.perf_counter()
            rec.close()
            totals["recording"] += time.perf_counter() - t0
            wall += time.perf_counter() - t0
        run.sim.close()
    summary = run.summary(wall)
    return {"rtf": summary["real_time_factor"], "frames": run.sim.frames_rendered,
            "sim_s": summary["sim_time_s"],
            "stages": totals, "lost": summary["tracking_lost_frames"]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--resolutions", default="320x240,640x480")
    p.add_argument("--planners", default="static,paper")
    p.add_argument("--repeat", type=int, default=3,
                   help="runs of each set-up, round-robin; the best is reported with all RTFs")
    p.add_argument("--size-duration", type=float, default=20.0,
                   help="simulated seconds of the recording-size run (0: skip it)")
    p.add_argument("--detail", action="store_true",
                   help="also time the parts of each stage where the loop calls them (ICP, "
                        "verification, noise, physics, ...) and print them for the best run "
                        "without recording; every factor printed then includes the timers' "
                        "own small cost")
    a = p.parse_args()
    if a.repeat < 1:
        p.error(f"--repeat {a.repeat} must be >= 1")
    pinned = pin_to_cpu0()
    tmp = Path(tempfile.mkdtemp(prefix="bench_lab_"))
    parser = argparse.ArgumentParser()
    lab.add_arguments(parser)
    print(f"regassist lab benchmark ({pinned}, MUJOCO_GL={os.environ.get('MUJOCO_GL')})")
    for res in a.resolutions.split(","):
        args = parser.parse_args(["--resolution", res, "--handeye", str(tmp / "handeye.json")])
        X, _ = lab.handeye_estimate(args)  # calibrated once, outside the timing
        print(f"\n{res} (obstacle {args.obstacle_speed:g} m/s, {args.noise} noise)")
        print(f"  {'planner':8s} {'recording':9s} {'RTF':>6s}  " +
              " ".join(f"{s:>13s}" for s in STAGES) + "  (ms per depth frame)")
        configs = [(p, rec) for p in a.planners.split(",") for rec in (False, True)]
        runs: dict = {c: [] for c in configs}
        bound: list[float] = []
        for _ in range(a.repeat):  # round-robin, so a noisy spell hits every set-up alike
            for planner, record in configs:
                runs[(planner, record)].append(one_run(args, planner, X,
                                                       tmp if record else None, a.detail))
            sim_s = max(r["sim_s"] for rs in runs.values() for r in rs)
            bound.append(render_physics_run(args.resolution, sim_s, **BOUND_SETUP)["rtf"])
        best = {c: max(rs, key=lambda x: x["rtf"]) for c, rs in runs.items()}  # and its stages
        for (planner, record), rs in runs.items():
            r = best[(planner, record)]
            n = max(r["frames"], 1)
            every = ", ".join(f"{x['rtf']:.2f}" for x in rs)
            print(f"  {planner:8s} {'yes' if record else 'no':9s} {r['rtf']:6.2f}x  " +
                  " ".join(f"{1e3 * r['stages'][s] / n:13.2f}" for s in STAGES) +
                  (f"  (runs: {every})" if len(rs) > 1 else ""))
        planners = a.planners.split(",")
        if a.detail:
            print(f"  {'parts, best run without recording':50s} " +
                  " ".join(f"{p:>8s}" for p in planners) + "  (ms per depth frame)")
            plain = [best[(p, False)] for p in planners]
            for *_, label in DETAIL:
                print(f"    {label:48s} " + " ".join(
                    f"{1e3 * r['stages'][label] / max(r['frames'], 1):8.2f}" for r in plain))
        b = max(bound)
        print(f"  render + physics alone (the bound): {b:.2f}x (runs: "
              f"{', '.join(f'{x:.2f}' for x in bound)}; the issue's machine: near "
              f"{ISSUE_BOUND.get(res, float('nan')):g}x)")
        if res in TARGETS:
            for record, target in zip((False, True), TARGETS[res], strict=True):
                got = ", ".join(f"{p} {best[(p, record)]['rtf'] / b:.2f}" for p in planners)
                print(f"  share of the bound {'with' if record else 'without'} recording: "
                      f"{got}; the target's: {target / ISSUE_BOUND[res]:.2f} "
                      f"({target:g}x of {ISSUE_BOUND[res]:g}x)")
                if a.repeat > 1:
                    per = "; ".join(
                        f"{p} {statistics.median(sh):.2f} ({', '.join(f'{x:.2f}' for x in sh)})"
                        for p in planners
                        for sh in [round_shares([r["rtf"] for r in runs[(p, record)]], bound)])
                    print(f"    per round, against that round's bound (median): {per}")
    print("\ntargets: " + "; ".join(f">= {plain:g}x ({r}) without recording, >= {rec:g}x with"
                                   for r, (plain, rec) in TARGETS.items()))
    if a.size_duration > 0:
        from scenarios.cli import main as cli

        rrd = tmp / "lab20.rrd"
        argv = ["lab", "--duration", f"{a.size_duration:g}", "--save", str(rrd), "--handeye",
                str(tmp / "handeye.json"), "--json"]
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):
            code = cli(argv)
        wall = time.perf_counter() - t0
        size_mb = rrd.stat().st_size / 1e6 if rrd.exists() else float("nan")
        print(f"\ndefault recording of `regassist {' '.join(argv[:3])}` (640x480, static and "
              f"paper): {size_mb:.1f} MB in {wall:.0f} s wall (exit {code}); target <= 150 MB")


if __name__ == "__main__":
    main()
