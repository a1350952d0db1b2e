"""``regassist reproduce``: regenerate every figure of the paper with one command.

1. Figure 3 (simulation study): ``paper-sim`` in kinematic mode on the paper's parameters
   (``--robot`` adds the robot-mode study, about 1.5 min more at 320x240 on 2 cores).
2. Figures 4–5 (lab experiment): a hand-eye calibration, stored once, then ``lab`` with the
   static and paper planners at 0.1, 0.2, 0.3 and 0.4 m/s, run ``--jobs`` at a time, and a
   four-panel figure like Figure 5; ``--extra-speeds`` (0.15 m/s, where the issue sets its
   doubling target) are run too, for the tables, not the figure.
3. The lab crossing with an ideal camera (:mod:`scenarios.lab_kinematic`) at the same speeds,
   for reaction delays of 0-100 ms: what the planner itself gives, without the arm.

Everything goes under ``--out``: the figures, each run's summary and recording, and
``REPORT.md`` with the numbers these runs produced and, for each of the paper's claims and the
issue's lab targets, whether it holds (:mod:`scenarios.claims`).

Every process of the command runs Open3D on one thread and Mesa's rasterizer on one thread, as
a sweep's lanes do (:func:`scenarios.sweep.set_one_thread_per_lane`; an explicit
``REGASSIST_OPEN3D_THREADS`` or ``LP_NUM_THREADS`` is kept). With Open3D's pool the report's
last digits varied from run to run (its parallel sums run in a varying order: 1.33 or 1.34 mm,
say); with one thread two runs write the same report, and the two lab runs at a time no longer
oversubscribe the two cores (measured: 62.0 and 55.9 s against 65.9 and 64.9 s, alternated).
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

from scenarios import common
from scenarios.claims import PAPER_SPEEDS_MPS

NAME = "reproduce"
HELP = "regenerate the paper's figures (3 and 5) and a report of their numbers"
SPEEDS_MPS = PAPER_SPEEDS_MPS
EXTRA_SPEEDS_MPS = (0.15,)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=common.DEFAULT_OUT_DIR / "reproduce",
                   help="folder of the figures, tables and REPORT.md (default out/reproduce)")
    p.add_argument("--jobs", type=int, default=2, help="lab runs in parallel (default 2)")
    p.add_argument("--speeds", default=",".join(map(str, SPEEDS_MPS)),
                   help="obstacle speeds of the lab runs and Figure 5 [m/s] "
                        "(default 0.1,0.2,0.3,0.4)")
    p.add_argument("--extra-speeds", default=",".join(map(str, EXTRA_SPEEDS_MPS)),
                   help="more lab speeds for the tables and claims, not the figure [m/s] "
                        "(default 0.15; '' for none)")
    p.add_argument("--resolution", type=common.resolution, default=(320, 240),
                   help="depth mode of the lab runs (default 320x240)")
    p.add_argument("--robot", action="store_true", help="also run paper-sim in robot mode")
    p.add_argument("--seed", type=common.int_at_least(0), default=0,
                   help="seed of every run, an integer >= 0 (default 0)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON line")


def _speeds(text: str, option: str = "--speeds", allow_empty: bool = False) -> list[float]:
    try:
        speeds = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise common.UsageError(f"{option} '{text}' must be a comma list of numbers") from None
    if (not speeds and not allow_empty) or any(not 0 < v <= 1.0 for v in speeds):
        raise common.UsageError(f"{option} '{text}': each speed must be in (0, 1] m/s")
    return speeds


def _run_cli(argv: list[str]) -> dict:
    """One scenario in this (worker) process; returns its summary."""
    import sim  # noqa: F401
    from scenarios.cli import build_parser

    ns = build_parser().parse_args(argv)
    ns.rest = []
    return ns._module.run(ns)


def run(args: argparse.Namespace) -> dict:
    if args.jobs < 1:
        raise common.UsageError(f"--jobs {args.jobs} must be >= 1")
    speeds = _speeds(args.speeds)
    extra = [v for v in _speeds(args.extra_speeds, "--extra-speeds", allow_empty=True)
             if v not in speeds]
    out: Path = args.out
    common.check_output_path("--out", out, folder=True)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    from scenarios.sweep import set_one_thread_per_lane
    from sim._open3d import threads_from_env

    threads_from_env()  # a bad REGASSIST_OPEN3D_THREADS stops here, with its one-line error
    set_one_thread_per_lane()  # before any run: the spawned workers inherit it
    res = f"{args.resolution[0]}x{args.resolution[1]}"
    fig3 = _run_cli(["paper-sim", "--json", "--mode", "kinematic",
                     "--csv", str(out / "figure3.csv"), "--png", str(out / "figure3.png"),
                     "--save", str(out / "figure3.rrd")])
    robot = None
    if args.robot:
        robot = _run_cli(["paper-sim", "--json", "--mode", "robot", "--resolution", res,
                          "--csv", str(out / "figure3_robot.csv"),
                          "--png", str(out / "figure3_robot.png"),
                          "--save", str(out / "figure3_robot.rrd")])
    # One calibration, stored, shared by every lab run.
    handeye = out / "handeye.json"
    lab_common = ["--resolution", res, "--seed", str(args.seed), "--handeye", str(handeye),
                  "--planners", "static,paper"]
    if not handeye.exists():
        from scenarios.lab import handeye_estimate

        ns = build_lab_namespace(lab_common)
        handeye_estimate(ns)
    argvs = [["lab", "--obstacle-speed", str(v), *lab_common,
              "--save", str(out / f"lab_{v:g}mps.rrd"), "--figure", str(out / f"lab_{v:g}mps.png")]
             for v in [*speeds, *extra]]
    if args.jobs == 1:
        labs = [_run_cli(a) for a in argvs]
    else:
        with ProcessPoolExecutor(args.jobs, mp_context=get_context("spawn")) as pool:
            labs = list(pool.map(_run_cli, argvs))
    from scenarios.figures_lab import plot_figure5_grid
    from scenarios.lab import load_series

    fig5 = plot_figure5_grid({s["obstacle_speed_mps"]: load_series(Path(s["series"]))
                              for s in labs if s["obstacle_speed_mps"] in speeds},
                             out / "figure5.png")
    for s in labs:
        (out / f"lab_{s['obstacle_speed_mps']:g}mps.json").write_text(json.dumps(s, default=str))
    from scenarios.lab_kinematic import REACTION_DELAYS_S, paper_ratio_ranges

    ideal = {s["obstacle_speed_mps"]: paper_ratio_ranges(s["obstacle_speed_mps"]) for s in labs}
    report = write_report(out, fig3, robot, labs, ideal, REACTION_DELAYS_S)
    return {"scenario": NAME, "out": str(out), "figure3": str(out / "figure3.png"),
            "figure5": str(fig5), "report": str(report), "lab_runs": len(labs),
            "wall_time_s": time.perf_counter() - t0}


def build_lab_namespace(lab_argv: list[str]) -> argparse.Namespace:
    from scenarios.cli import build_parser

    ns = build_parser().parse_args(["lab", *lab_argv])
    return ns


def _num(v: float | None) -> str:
    return "" if v is None else f"{v:.2f}"


def write_report(out: Path, fig3: dict, robot: dict | None, labs: list[dict],
                 ideal: dict[float, dict[str, tuple[float, float]]] | None = None,
                 ideal_delays_s: tuple[float, ...] = ()) -> Path:
    from scenarios import claims

    labs = sorted(labs, key=lambda s: s["obstacle_speed_mps"])
    lines = ["# regassist: the paper's figures, regenerated", "",
             "Numbers computed by `regassist reproduce` in this run.", "",
             "## The paper's claims and the issue's lab targets", "",
             *claims.markdown(claims.figure3_claims(fig3["cases"])
                              + claims.figure5_claims(labs, ideal)), "",
             "## Figure 3: simulation study (kinematic mode)", "",
             "| speed ratio | offset [deg] | planner | min angle [deg] | penetration [deg] | "
             "reduction |", "|---|---|---|---|---|---|"]
    for c in fig3["cases"]:
        red = "" if c["reduction"] is None else f"{c['reduction']:.3f}"
        lines.append(f"| {c['speed_ratio']:g} | {c['offset_deg']:g} | {c['planner']} | "
                     f"{c['min_angle_deg']:.2f} | {c['penetration_deg']:.2f} | {red} |")
    if robot is not None:
        lines += ["", "## Figure 3, robot mode", "", "| speed ratio | offset [deg] | planner | "
                  "reduction |", "|---|---|---|---|"]
        for c in robot["cases"]:
            red = "" if c["reduction"] is None else f"{c['reduction']:.3f}"
            lines.append(f"| {c['speed_ratio']:g} | {c['offset_deg']:g} | {c['planner']} | "
                         f"{red} |")
    lines += ["", "## Figure 5: lab experiment", "",
              "Nearest: the LWR4+ end-effector's nearest point to the line of sight (0 while "
              "the tool cuts the line; `los_distance_mean_m`, the issue's and the paper's "
              "definition); tip: the tool tip's distance (`los_tip_distance_mean_m`). Means "
              "over the crossing.", "",
              "| speed [m/s] | planner | nearest [mm] | tip [mm] | min angle [deg] | "
              "visible min | reg. error median / max [mm] | contacts |",
              "|---|---|---|---|---|---|---|---|"]
    # Per reading, in the columns' order: the nearest point, then the tip.
    ratios = {metric: claims.lab_ratios(labs, metric) for metric in claims.DISTANCE_METRICS}
    for s in labs:
        v = s["obstacle_speed_mps"]
        for r in s["runs"]:
            near, tip = r["los_distance_mean_m"], r.get("los_tip_distance_mean_m")
            lines.append(
                f"| {v:g} | {r['planner']} | "
                f"{'' if near is None else f'{near * 1e3:.1f}'} | "
                f"{'' if tip is None else f'{tip * 1e3:.1f}'} | {r['angle_min_deg']:.2f} | "
                f"{r['visible_fraction_min']:.2f} | {_num(r['registration_error_mm_median'])} / "
                f"{_num(r['registration_error_mm_max'])} | {r['arm_contacts']} |")
        if any(v in d for d in ratios.values()):
            cells = [f"{d[v]:.2f}x" if v in d else "" for d in ratios.values()]
            lines.append(f"|  | paper / static | {cells[0]} | {cells[1]} | | | | |")
    if ideal:
        delays = (f"{min(ideal_delays_s) * 1e3:.0f}-{max(ideal_delays_s) * 1e3:.0f} ms "
                  f"({len(ideal_delays_s)} values)") if ideal_delays_s else "one delay"
        lines += ["", "## The same crossing with an ideal camera", "",
                  "`scenarios.lab_kinematic`: the lab's geometry and planner, the exact tool "
                  "point, the camera turning at exactly its speed, no arm; range over reaction "
                  f"delays of {delays}: what the planner's rule gives in this geometry with "
                  "perfect knowledge and motion (not a bound: the outcome depends on when it "
                  "first reacts). Where the lab's measured ratio falls below it, perception, "
                  "the IK and the arm cost the difference.", "",
                  "| speed [m/s] | lab (nearest) | ideal camera (nearest) | lab (tip) | "
                  "ideal camera (tip) |", "|---|---|---|---|---|"]
        for v, ranges in sorted(ideal.items()):
            cells = []
            for metric, measured in ratios.items():
                cells.append(f"{measured[v]:.2f}x" if v in measured else "")
                lo, hi = ranges[metric]
                cells.append(f"{lo:.2f}-{hi:.2f}x")
            lines.append(f"| {v:g} | " + " | ".join(cells) + " |")
    path = out / "REPORT.md"
    path.write_text("\n".join(lines) + "\n")
    return path
