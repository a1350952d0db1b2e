"""Why a `regassist sweep --jobs 2` is not twice as fast: the machine's own pairing penalty
against what a lab run takes from the second core, measured in one run.

    python benchmarks/pairing.py [--rounds 3] [--resolution 320x240] [--planner paper]

Each round runs the lab experiment's loop (as `benchmarks/lab.py` does, without recording) in
fresh processes, four ways, one after the other:

- **pinned alone**: one process pinned to CPU 0;
- **pinned pair**: two at once, pinned to CPU 0 and CPU 1. They share no core and no thread
  pool, so whatever makes them slower than *pinned alone* is the machine: its caches, memory
  bandwidth and whatever else the host runs;
- **alone**: one process on both cores, as in `--jobs 1` (Open3D's thread pool uses the
  second core);
- **pair**: two at once on both cores, as the two lanes of `--jobs 2` (each with one Mesa
  rasterizer thread, as the sweep sets for its lanes; the pinned pair too).

It prints each way's real-time factor (simulated s / wall s of the loop) per round and, from
the medians over the rounds: the machine's pairing penalty (pinned pair against pinned alone),
the second core's help to one run (alone against pinned alone), the slowdown of a sweep's lanes
(pair against alone) and the speed-up two such lanes can give at most, 2 x pair / alone, before
any time outside the runs. Pinning needs Linux; elsewhere it says so and stops.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

WAYS = ("pinned alone", "pinned pair", "alone", "pair")


def child(args: argparse.Namespace) -> None:
    """One process: optionally pinned, one warm-up run, then one timed run; prints JSON."""
    if args.cpu >= 0:
        os.sched_setaffinity(0, {args.cpu})
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import lab as bench  # benchmarks/lab.py: the instrumented loop

    import sim  # noqa: F401  (selects the GL backend first)
    from scenarios import lab

    parser = argparse.ArgumentParser()
    lab.add_arguments(parser)
    ns = parser.parse_args(["--resolution", args.resolution, "--handeye", args.handeye])
    X, _ = lab.handeye_estimate(ns)
    bench.one_run(ns, args.planner, X, None)  # imports, caches and Open3D's pool warmed up
    r = bench.one_run(ns, args.planner, X, None)
    print(json.dumps({"rtf": r["rtf"]}))


def _start(args: argparse.Namespace, cpu: int, paired: bool = False) -> subprocess.Popen:
    """One lab-loop process on ``cpu`` (-1: unpinned). ``paired``: with one Mesa rasterizer
    thread, as `regassist sweep` runs its lanes (``LP_NUM_THREADS=0``, scenarios/sweep.py)."""
    cmd = [sys.executable, __file__, "--child-cpu", str(cpu), "--resolution", args.resolution,
           "--planner", args.planner, "--handeye", args.handeye]
    env = {**os.environ, "LP_NUM_THREADS": "0"} if paired else None
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env=env)


def _rtfs(procs: list[subprocess.Popen]) -> list[float]:
    out = []
    for p in procs:
        stdout, _ = p.communicate()
        if p.returncode != 0:
            raise SystemExit(f"a lab run exited with {p.returncode}; run benchmarks/lab.py to "
                             "see why")
        out.append(json.loads(stdout.strip().splitlines()[-1])["rtf"])
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=3, help="rounds of the four ways")
    p.add_argument("--resolution", default="320x240")
    p.add_argument("--planner", default="paper")
    p.add_argument("--handeye", default=None, help=argparse.SUPPRESS)
    p.add_argument("--child-cpu", dest="cpu", type=int, default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.cpu is not None:
        child(args)
        return
    if args.rounds < 1:
        p.error(f"--rounds {args.rounds} must be >= 1")
    if not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2:
        raise SystemExit("pairing.py needs Linux and at least two CPUs to pin to")
    with tempfile.TemporaryDirectory() as tmp:
        args.handeye = str(Path(tmp) / "handeye.json")
        subprocess.run([sys.executable, "-m", "scenarios", "calibrate", "--out", args.handeye,
                        "--save", str(Path(tmp) / "calibrate.rrd"), "--json"], check=True,
                       capture_output=True, cwd=Path(__file__).resolve().parents[1])
        rtf: dict[str, list[float]] = {w: [] for w in WAYS}
        print(f"lab loop at {args.resolution}, planner {args.planner}: real-time factor "
              "per round (pairs: both processes)")
        for k in range(args.rounds):
            this = {"pinned alone": _rtfs([_start(args, 0)]),
                    "pinned pair": _rtfs([_start(args, 0, True), _start(args, 1, True)]),
                    "alone": _rtfs([_start(args, -1)]),
                    "pair": _rtfs([_start(args, -1, True), _start(args, -1, True)])}
            for w, v in this.items():
                rtf[w] += v
            print(f"  round {k + 1}: " + "; ".join(
                f"{w} " + ", ".join(f"{x:.2f}" for x in v) for w, v in this.items()),
                flush=True)
    med = {w: statistics.median(v) for w, v in rtf.items()}
    print("medians: " + ", ".join(f"{w} {med[w]:.2f}x" for w in WAYS))
    print(f"  the machine's pairing penalty (pinned pair against pinned alone): each run "
          f"{(med['pinned alone'] / med['pinned pair'] - 1) * 100:+.0f} % slower")
    print(f"  the second core's help to one run (alone against pinned alone): "
          f"{(med['alone'] / med['pinned alone'] - 1) * 100:+.0f} % faster")
    print(f"  a sweep lane's slowdown (pair against alone): "
          f"{(med['alone'] / med['pair'] - 1) * 100:+.0f} %")
    print(f"  so --jobs 2 can give at most {2 * med['pair'] / med['alone']:.2f}x over --jobs 1 "
          "before any time outside the runs (target >= 1.8x)")


if __name__ == "__main__":
    main()
