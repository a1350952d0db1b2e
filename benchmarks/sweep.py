"""Speed-up of ``regassist sweep --jobs 2`` over ``--jobs 1`` on the same grid (issue 6 target:
>= 1.8x on 2 cores), measured in one run.

    python benchmarks/sweep.py [--scenario scene] [--runs 4]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def timed_sweep(out: Path, jobs: int, scenario: str, runs: int, duration_s: float) -> float:
    seeds = ",".join(str(i) for i in range(runs))
    cmd = [sys.executable, "-m", "scenarios", "sweep", scenario, "--out", str(out), "--seeds",
           seeds, "--jobs", str(jobs), "--json", "--", "--duration", str(duration_s),
           "--resolution", "320x240"]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="scene")
    p.add_argument("--runs", type=int, default=4)
    p.add_argument("--duration", type=float, default=8.0, help="simulated s per run")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        t1 = timed_sweep(Path(tmp) / "j1", 1, args.scenario, args.runs, args.duration)
        t2 = timed_sweep(Path(tmp) / "j2", 2, args.scenario, args.runs, args.duration)
    print(f"sweep of {args.runs} '{args.scenario}' runs: --jobs 1 {t1:.1f} s, --jobs 2 {t2:.1f} s,"
          f" speed-up {t1 / t2:.2f}x (target >= 1.8x)")


if __name__ == "__main__":
    main()
