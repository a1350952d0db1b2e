"""``regassist sweep SCENARIO``: run a scenario over a grid of its own parameters.

Each grid axis names one of the scenario's options and a list of values (comma list, or
``start:stop:step`` inclusive of stop). Runs go to local worker processes (``--jobs``) or to a Ray
cluster (``--backend ray``). Every run keeps its summary (``summary.json``) and recording
(``run.rrd``) under ``OUT/runs/<run id>/``; one row per result is appended to ``OUT/results.csv``
as each run finishes (and ``results.parquet`` is written when pyarrow is installed). Re-running
with the same ``--out`` skips runs that finished successfully, so an interrupted sweep resumes;
failed runs are recorded with their error, do not stop the others, and are retried on resume.
A run whose worker process dies (with ``--jobs`` >= 2) is retried once by a fresh worker, never
in the sweep's own process, whose crash would end the sweep. Scenarios with ``--plan-cache``
(the lab) keep their plans in ``OUT/plans``, where the other lanes and a resumed sweep find
them; runs that differ only in their seed go to different lanes in turn (:func:`spread_seeds`).
A row holds ``run_id``, ``status``, ``error``, ``run_wall_time_s`` [s], ``run_pid`` and
``run_started_unix_s`` [s since the epoch] (which process ran it, and when), then the swept
options and the run's summary (a lab run gives one row per planner).

Scenario options that are not swept follow ``--`` and apply to every run, e.g.

    regassist sweep paper-sim --seeds 0:4:1 --jobs 2 --out out/sweep -- --mode kinematic
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import hashlib
import io
import json
import math
import os
import queue
import sys
import threading
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path

NAME = "sweep"
HELP = "run a scenario over a grid of its parameters, in parallel, resumable"

# Grid shortcuts: sweep option -> the scenario option each value is passed to.
AXES = {
    "obstacle_speeds": "--obstacle-speed",
    "planners": "--planners",
    "crossing_offsets_m": "--crossing-offset-m",
    "seeds": "--seed",
}
# sim._open3d.THREADS_ENV, named here so that setting it needs no import of sim.
OPEN3D_THREADS_ENV = "REGASSIST_OPEN3D_THREADS"
# Under --out: plans the runs share across processes (the lab's LWR4+ lines, --plan-cache).
PLANS_DIR = "plans"
SWEEPABLE = ("lab", "lab-ideal", "paper-sim", "scene", "handguide", "register")
RESULT_FIELDS = ("run_id", "status", "error", "run_wall_time_s", "run_pid", "run_started_unix_s")


def parse_values(text: str, name: str) -> list[str]:
    """'0.1,0.2' or '0.1:0.4:0.1' (stop included) -> list of value strings."""
    text = text.strip()
    if not text:
        raise ValueError(f"--{name} is empty; give a comma list or start:stop:step")
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 3:
            raise ValueError(f"--{name} '{text}' must be start:stop:step")
        try:
            start, stop, step = (float(p) for p in parts)
        except ValueError:
            raise ValueError(f"--{name} '{text}' has a value that is not a number") from None
        if not (math.isfinite(step) and step > 0) or stop < start:
            raise ValueError(f"--{name} '{text}': step must be > 0 and stop >= start")
        n = int(math.floor((stop - start) / step + 1e-9)) + 1
        if n > 10_000:
            raise ValueError(f"--{name} '{text}' makes {n} values; at most 10000 are allowed")
        values = [start + i * step for i in range(n)]
        as_int = all(float(v).is_integer() for v in (start, step))
        return [str(int(round(v))) if as_int else f"{v:.10g}" for v in values]
    values = [v.strip() for v in text.split(",")]
    if any(not v for v in values):
        raise ValueError(f"--{name} '{text}' has an empty entry")
    return values


@dataclass(frozen=True)
class Run:
    """One point of the grid: the scenario's argv and a stable id derived from it."""

    scenario: str
    params: tuple[tuple[str, str], ...]  # (scenario option, value), in axis order
    fixed: tuple[str, ...]

    @property
    def argv(self) -> list[str]:
        out = [self.scenario]
        for opt, value in self.params:
            out += [opt, value]
        return out + list(self.fixed)

    @property
    def run_id(self) -> str:
        key = json.dumps([self.scenario, self.params, self.fixed])
        label = "_".join(f"{o.lstrip('-')}={v}" for o, v in self.params)
        digest = hashlib.sha1(key.encode()).hexdigest()[:8]
        safe = "".join(c if c.isalnum() or c in "=._-" else "-" for c in label)[:80]
        return f"{safe}_{digest}" if safe else digest


def build_grid(scenario: str, axes: list[tuple[str, list[str]]], fixed: list[str]) -> list[Run]:
    runs = [Run(scenario, (), tuple(fixed))]
    for opt, values in axes:
        runs = [Run(scenario, r.params + ((opt, v),), r.fixed) for r in runs for v in values]
    return runs


def spread_seeds(runs: list[Run], lanes: int) -> list[Run]:
    """The order ``lanes`` parallel lanes take ``runs`` in: runs that differ only in their
    ``--seed`` go out in turn across the lanes instead of one after another. The settings
    (every other parameter) go out in blocks of ``lanes``; a block's first seed of each
    setting, then its second of each, and so on.

    The lanes then start on different settings, so per-setting work that runs share through
    the sweep's folder (the lab's LWR4+ line plans) is done once instead of once per lane: in
    grid order both lanes began on the same speed with different seeds, and each planned every
    speed. Settings early in the grid stay early (the Figure 5 grid puts its longest runs
    first). With one lane, or no seeds swept, it is the grid order."""
    if lanes < 2 or not any(o == "--seed" for r in runs for o, _ in r.params):
        return list(runs)
    groups: dict[tuple, list[Run]] = {}
    for r in runs:
        groups.setdefault(tuple(p for p in r.params if p[0] != "--seed"), []).append(r)
    settings = list(groups.values())
    out: list[Run] = []
    for i in range(0, len(settings), lanes):
        block = settings[i:i + lanes]
        for k in range(max(len(g) for g in block)):
            out += [g[k] for g in block if k < len(g)]
    return out


def validate_grid(runs: list[Run]):
    """Parse every run's argv with the scenario's own parser, before anything starts, and run
    the scenario's ``validate(args)`` on it if it has one; return the scenario's module."""
    from scenarios.cli import build_parser

    parser = build_parser()
    module = None
    for run in runs:
        captured = io.StringIO()
        try:
            with contextlib.redirect_stderr(captured):
                args = parser.parse_args(run.argv)
        except SystemExit:
            why = captured.getvalue().strip().split(": error: ")[-1]
            raise ValueError(f"the scenario refused its options for run {run.run_id}: {why} "
                             f"({' '.join(run.argv)})") from None
        module = args._module
        check = getattr(module, "validate", None)
        if check is not None:
            check(args)
    return module


SWEEP_METRICS = ("run_wall_time_s",)
"""Numbers of a results row that the sweep itself adds (besides the scenario's)."""


def check_metric(metric: str | None, module, scenario: str) -> None:
    """Refuse a ``--metric`` the scenario does not report, before any run starts: where it
    lists them, its ``METRICS`` (per run) and ``SUMMARY_METRICS`` (its summary's), and the
    sweep's own :data:`SWEEP_METRICS`."""
    metrics = getattr(module, "METRICS", None)
    if metric is None or metrics is None:
        return
    allowed = (*metrics, *getattr(module, "SUMMARY_METRICS", ()), *SWEEP_METRICS)
    if metric not in allowed:
        raise ValueError(f"--metric {metric!r} is not a number of {scenario}'s results; "
                         f"allowed: {', '.join(allowed)}")


def _prepare(todo: list[Run]) -> None:
    """Once, before any worker starts: the scenario's ``prepare_sweep(args)`` for set-up the
    runs share (the lab's stored hand-eye calibration, which parallel workers would otherwise
    each compute and write at the same time)."""
    if not todo:
        return
    from scenarios.cli import build_parser

    args = build_parser().parse_args(todo[0].argv)
    prepare = getattr(args._module, "prepare_sweep", None)
    if prepare is not None:
        prepare(args)


def _flatten(summary: dict) -> list[dict]:
    """One row per result: a summary with a list of per-planner 'runs' or per-case 'cases'
    becomes one row each, with the run-level scalars repeated."""
    scalars = {k: v for k, v in summary.items() if isinstance(v, (int, float, str, bool))
               or v is None}
    for key in ("runs", "cases"):
        items = summary.get(key)
        if isinstance(items, list) and items and all(isinstance(i, dict) for i in items):
            return [{**scalars, **{k: v for k, v in item.items()
                                   if isinstance(v, (int, float, str, bool)) or v is None}}
                    for item in items]
    return [scalars]


def _failed(error: str, pid: int | None = None, wall_time_s: float = 0.0,
            started_unix_s: float | None = None) -> dict:
    """The result of a run that did not finish (what ``run_one`` returns on an error)."""
    return {"status": "failed", "summary": {}, "error": error, "wall_time_s": wall_time_s,
            "pid": pid, "started_unix_s": started_unix_s}


def run_one(argv: list[str], run_dir: str, cache_dir: str | None = None) -> dict:
    """Run one scenario in this process; never raises (errors come back in the result).

    A scenario with ``--save`` records to ``run_dir/run.rrd`` unless the grid says otherwise;
    one with ``--plan-cache`` keeps its plans in ``cache_dir`` (shared by the sweep's runs)."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    import sim  # noqa: F401  (GL backend first)
    from scenarios.cli import build_parser

    run_dir_p = Path(run_dir)
    run_dir_p.mkdir(parents=True, exist_ok=True)
    started = time.time()  # [s since the epoch]: with the pid, the sweep's lanes over time
    t0 = time.perf_counter()
    try:
        full = list(argv)
        parser = build_parser()
        ns = parser.parse_args(full)
        extra = []
        if hasattr(ns, "save") and not getattr(ns, "save", None):
            extra += ["--save", str(run_dir_p / "run.rrd")]
        if cache_dir is not None and hasattr(ns, "plan_cache") and ns.plan_cache is None:
            extra += ["--plan-cache", cache_dir]
        if extra:
            full += extra
            ns = parser.parse_args(full)
        summary = ns._module.run(ns)
        (run_dir_p / "summary.json").write_text(json.dumps(summary, default=str))
        return {"status": "ok", "summary": summary, "error": "",
                "wall_time_s": time.perf_counter() - t0, "pid": os.getpid(),
                "started_unix_s": started}
    except BaseException as err:  # noqa: BLE001 - a failed run must not stop the sweep
        if isinstance(err, KeyboardInterrupt):
            raise
        msg = f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"
        (run_dir_p / "error.txt").write_text(traceback.format_exc())
        return _failed(msg, os.getpid(), time.perf_counter() - t0, started)


class ResultsTable:
    """``results.csv``: appended and flushed row by row, so an interrupted sweep keeps every
    finished result. The header grows when later runs add fields (the file is rewritten)."""

    def __init__(self, path: Path, param_fields: list[str]) -> None:
        self.path = path
        self.rows: list[dict] = []
        self.fields = list(RESULT_FIELDS) + param_fields
        if path.exists():
            with path.open(newline="") as f:
                reader = csv.DictReader(f)
                self.rows = list(reader)
                for name in reader.fieldnames or []:
                    if name not in self.fields:
                        self.fields.append(name)

    def finished_ids(self) -> set[str]:
        return {r["run_id"] for r in self.rows if r.get("status") == "ok"}

    def add(self, rows: list[dict]) -> None:
        new_fields = [k for r in rows for k in r if k not in self.fields]
        for k in dict.fromkeys(new_fields):
            self.fields.append(k)
        done_ids = {r["run_id"] for r in rows}
        # A retried run replaces its earlier failure.
        kept = [r for r in self.rows if r["run_id"] not in done_ids]
        replaced = len(kept) != len(self.rows)
        self.rows = kept + rows
        if new_fields or replaced:
            self._rewrite()
        else:
            exists = self.path.exists()
            with self.path.open("a", newline="") as f:
                w = csv.DictWriter(f, fieldnames=self.fields, extrasaction="ignore")
                if not exists:
                    w.writeheader()
                w.writerows(rows)
                f.flush()
                os.fsync(f.fileno())

    def _rewrite(self) -> None:
        tmp = self.path.with_suffix(".csv.tmp")
        with tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.fields, extrasaction="ignore")
            w.writeheader()
            w.writerows(self.rows)
        tmp.replace(self.path)

    def write_parquet(self) -> Path | None:
        """``results.parquet`` beside the CSV, of the same rows (None without pyarrow, or
        before the first row, as there is no CSV either)."""
        if not self.rows:
            return None
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            return None
        cols = {k: [_typed(r.get(k)) for r in self.rows] for k in self.fields}
        table = pa.table({k: pa.array([None if v == "" else v for v in vals])
                          if _uniform(vals) else pa.array([str(v) for v in vals])
                          for k, vals in cols.items()})
        path = self.path.with_suffix(".parquet")
        pq.write_table(table, path)
        return path


def _rounded(t: float | None) -> float | None:
    return None if t is None else round(t, 3)


def _typed(v):
    if not isinstance(v, str):
        return v
    try:
        return int(v)
    except ValueError:
        pass
    try:
        return float(v)
    except ValueError:
        return v


def _uniform(vals: list) -> bool:
    kinds = {type(v) for v in vals if v not in ("", None)}
    return len(kinds) <= 1 or kinds <= {int, float}


class Progress:
    """A one-line progress bar on stderr (stdout is reserved for --json)."""

    def __init__(self, total: int, skipped: int) -> None:
        self.total, self.done, self.failed = total, skipped, 0
        self.t0 = time.perf_counter()
        self.started = skipped
        self._draw()

    def update(self, failed: bool) -> None:
        self.done += 1
        self.failed += int(failed)
        self._draw()

    def _draw(self) -> None:
        frac = self.done / self.total if self.total else 1.0
        n = int(30 * frac)
        ran = self.done - self.started
        eta = ""
        if ran:
            rate = (time.perf_counter() - self.t0) / ran
            eta = f" eta {rate * (self.total - self.done):5.0f}s"
        sys.stderr.write(f"\r[{'#' * n}{'.' * (30 - n)}] {self.done}/{self.total}"
                         f" failed {self.failed}{eta}  ")
        sys.stderr.flush()

    def close(self) -> None:
        sys.stderr.write("\n")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("target", metavar="SCENARIO", choices=SWEEPABLE,
                   help=f"scenario to sweep: {', '.join(SWEEPABLE)}")
    p.add_argument("--out", type=Path, required=True, help="output folder (resumable)")
    p.add_argument("--obstacle-speeds", help="values for --obstacle-speed [m/s]")
    p.add_argument("--planners", help="values for --planners (one planner per run)")
    p.add_argument("--crossing-offsets-m", help="values for --crossing-offset-m [m]")
    p.add_argument("--seeds", help="values for --seed")
    p.add_argument("--grid", action="append", default=[], metavar="OPTION=VALUES",
                   help="any other scenario option, e.g. --grid speed-ratios=1.2,1.5")
    p.add_argument("--jobs", type=int, default=1, help="local worker processes (default 1)")
    p.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="local worker processes, or a Ray cluster (default local)")
    p.add_argument("--ray-address", default=None,
                   help="Ray cluster address (default: start a local Ray instance)")
    p.add_argument("--metric", default=None,
                   help="metric plotted against obstacle speed (default: the scenario's main one)")
    p.add_argument("--json", action="store_true", help="print the sweep summary as one JSON line")


def _axes(args: argparse.Namespace) -> list[tuple[str, list[str]]]:
    axes = []
    for attr, opt in AXES.items():
        text = getattr(args, attr)
        if text is not None:
            axes.append((opt, parse_values(text, attr.replace("_", "-"))))
    for g in args.grid:
        if "=" not in g:
            raise ValueError(f"--grid '{g}' must be OPTION=VALUES")
        name, text = g.split("=", 1)
        opt = "--" + name.lstrip("-")
        axes.append((opt, parse_values(text, name.lstrip("-"))))
    seen = [o for o, _ in axes]
    dup = {o for o in seen if seen.count(o) > 1}
    if dup:
        raise ValueError(f"option {sorted(dup)[0]} is swept twice")
    return axes


def run(args: argparse.Namespace) -> dict:
    from sim import _open3d

    if args.jobs < 1:
        raise ValueError(f"--jobs {args.jobs} must be >= 1")
    _open3d.threads_from_env()  # a bad REGASSIST_OPEN3D_THREADS stops here, not in every run
    fixed = list(getattr(args, "rest", []))
    runs = build_grid(args.target, _axes(args), fixed)
    check_metric(args.metric, validate_grid(runs), args.target)
    out: Path = args.out
    from scenarios.common import check_output_path

    check_output_path("--out", out, folder=True)
    out.mkdir(parents=True, exist_ok=True)
    table = ResultsTable(out / "results.csv", [o.lstrip("-") for o, _ in runs[0].params])
    done = table.finished_ids()
    todo = [r for r in runs if r.run_id not in done]
    (out / "grid.json").write_text(json.dumps(
        {"scenario": args.target, "runs": [{"run_id": r.run_id, "argv": r.argv} for r in runs]},
        indent=1))
    pools: list[ProcessPoolExecutor] = []  # the current one last (a broken pool is replaced)
    n_workers = min(args.jobs - 1, len(todo) - 1)
    early = _EARLY.pop() if _EARLY else None
    if args.backend == "local" and n_workers > 0:
        if early is not None and early[1] == n_workers:
            pools.append(early[0])
            early = None
        else:
            set_one_thread_per_lane()
            pools.append(_start_workers(n_workers))  # they warm up during _prepare
    if early is not None:  # more workers than runs left to give them
        _terminate(early[0])
    progress = Progress(len(runs), len(runs) - len(todo))
    t0 = time.perf_counter()
    interrupted = completed = False
    failure: BaseException | None = None  # an error other than Ctrl-C, on its way out
    closer = None
    own = OwnLane()  # this process's own lane (with --jobs >= 2)
    recorded_now: set[str] = set()  # run ids written by this sweep (not an older grid's rows)

    def record(r: Run, result: dict) -> None:
        params = {o.lstrip("-"): v for o, v in r.params}
        base = {"run_id": r.run_id, "status": result["status"], "error": result["error"],
                "run_wall_time_s": round(result["wall_time_s"], 3),
                "run_pid": result.get("pid"),
                "run_started_unix_s": _rounded(result.get("started_unix_s")), **params}
        rows = [{**base, **row} for row in _flatten(result["summary"])] or [base]
        table.add(rows)
        recorded_now.add(r.run_id)
        progress.update(result["status"] != "ok")

    try:
        _prepare(todo)
        for r, result in _execute(todo, out, args, pools, n_workers, own):
            record(r, result)
        completed = True
    except KeyboardInterrupt:
        interrupted = True
    except BaseException as err:
        failure = err
        raise
    finally:
        if completed and pools:
            # The workers' exit (0.3-0.5 s each: GL, Open3D and interpreter teardown) runs on a
            # thread while the tables and the report are written; joined below.
            closer = threading.Thread(target=_shutdown_all, args=(pools,))
            closer.start()
        else:  # interrupted or failed: a worker's run in flight must not hold up the exit
            for pool in pools:
                _terminate(pool)
            _wait_for_own_lane(own, failure)
            if interrupted:  # (after another error, writing again could hide it)
                for r, result in own.finished:  # the ones not yet written are kept
                    if r.run_id not in recorded_now and result["error"] != "KeyboardInterrupt":
                        record(r, result)
        progress.close()
    try:
        parquet = table.write_parquet()
        ids = {r.run_id for r in runs}  # results.csv may hold rows of an older grid
        failed = sorted({r["run_id"] for r in table.rows
                         if r.get("status") != "ok" and r["run_id"] in ids})
        figure = None
        if not interrupted:
            from scenarios import sweep_report

            figure = sweep_report.write(out, table.rows, args.target, args.metric,
                                        swept=[o.lstrip("-") for o, _ in runs[0].params])
    finally:
        if closer is not None:
            closer.join()
    summary = {
        "scenario": args.target, "runs_total": len(runs), "runs_skipped": len(runs) - len(todo),
        "runs_failed": len(failed), "failed": failed, "interrupted": interrupted,
        "wall_time_s": time.perf_counter() - t0, "results_csv": str(out / "results.csv"),
        "results_parquet": str(parquet) if parquet else None,
        "figure": str(figure) if figure else None, "jobs": args.jobs, "backend": args.backend,
    }
    if interrupted:
        raise KeyboardInterrupt
    return summary


# Workers started by start_workers_early() and not yet taken by run(): (pool, workers).
_EARLY: list[tuple[ProcessPoolExecutor, int]] = []


def start_workers_early(argv: list[str]) -> None:
    """Spawn ``--jobs N``'s N − 1 local workers now, from the sweep's raw options (the CLI
    calls this before it imports the scenarios). A worker needs ~2 s to import everything,
    and so the worker lanes used to start ~1.5 s after this process's lane (measured), the
    last to finish. Options this cannot read start nothing: the real parser reports them.
    A sweep that refuses its options discards the workers (:func:`discard_early_workers`)."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--jobs", default="1")
    pre.add_argument("--backend", default="local")
    try:
        known, _ = pre.parse_known_args(argv)
        jobs = int(known.jobs)
    except (SystemExit, ValueError):
        return
    if jobs < 2 or known.backend != "local" or _EARLY:
        return
    set_one_thread_per_lane()
    _EARLY.append((_start_workers(jobs - 1), jobs - 1))


def discard_early_workers() -> None:
    """Stop the early workers if no sweep took them (bad options, --help, an error)."""
    while _EARLY:
        _terminate(_EARLY.pop()[0])


def lane_thread_env() -> dict[str, str]:
    """The environment of a lane (:func:`set_one_thread_per_lane`): one Mesa rasterizer thread
    and one Open3D thread, unless this process's environment already says otherwise."""
    return {"LP_NUM_THREADS": os.environ.get("LP_NUM_THREADS", "0"),
            OPEN3D_THREADS_ENV: os.environ.get(OPEN3D_THREADS_ENV, "1")}


def set_one_thread_per_lane() -> None:
    """One lane per core, one thread per lane (also used by ``reproduce``):
    - Mesa's llvmpipe would start a rasterizer thread per CPU in every lane, and they contend;
      without them a 320x240 lab run in a 2-lane sweep was 7 % faster (measured: 56.0 against
      60.3 s for the same 8 runs).
    - Open3D's oneTBB pool has a thread per CPU in every lane too. With one each, 2-lane lab
      sweeps of the Figure 5 grid took 28.4-38.1 s against 30.6-39.7 s (six alternated pairs,
      five faster, every one with less CPU time: 0.1-15 %).
    Set before any GL context exists in this process and before the workers are spawned: they
    inherit it (an explicit ``LP_NUM_THREADS`` or ``REGASSIST_OPEN3D_THREADS`` is kept).
    Called before the CLI's imports, so it does not import ``sim`` (0.4 s) itself."""
    for name, value in lane_thread_env().items():
        os.environ.setdefault(name, value)
    loaded = sys.modules.get("sim._open3d")
    if loaded is not None:  # Open3D may be imported already: the limit applies from now on
        loaded.apply_thread_limit()


def _warm_up() -> None:
    """Worker initializer: the imports every run needs, done while the parent prepares. Never
    raises: a broken set-up shows up in the first run's own error instead."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    with contextlib.suppress(Exception):
        import sim  # noqa: F401  (GL backend first)
        from scenarios import heap
        from scenarios.cli import build_parser
        from sim._open3d import o3d

        build_parser()  # imports every scenario module
        o3d()
        heap.freeze_imports()


def _start_workers(n: int) -> ProcessPoolExecutor:
    """``n`` spawned workers (fresh interpreters: no inherited GL contexts or threads), started
    now so that their start-up overlaps the parent's preparation."""
    pool = ProcessPoolExecutor(max_workers=n, mp_context=get_context("spawn"),
                               initializer=_warm_up)
    for _ in range(n):
        pool.submit(int)  # a no-op each: workers are spawned on submit
    return pool


def _shutdown_all(pools: list[ProcessPoolExecutor]) -> None:
    for pool in pools:
        pool.shutdown(wait=True, cancel_futures=True)


def _terminate(pool: ProcessPoolExecutor) -> None:
    """Stop ``pool``'s workers now, runs in flight included (shutdown alone waits for them)."""
    stop = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    if stop is not None:
        stop()
        return
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        with contextlib.suppress(Exception):
            proc.terminate()
    pool.shutdown(wait=True, cancel_futures=True)


@dataclass
class OwnLane:
    """This process's lane in a ``--jobs N`` sweep: the thread of its current run, and the
    results it finished, which the coordinator takes as it goes."""

    thread: threading.Thread | None = None
    results: queue.Queue = field(default_factory=queue.Queue)
    # every result finished (this lane's and the workers'), noted before it is handed on: what
    # the sweep may not have written yet when Ctrl-C comes (it tells them by their run ids)
    finished: list = field(default_factory=list)

    def finish(self, item: tuple[Run, dict]) -> None:
        """This lane's run finished (called on its thread): noted, then handed on."""
        self.finished.append(item)
        self.results.put(item)

    def take(self, timeout_s: float) -> tuple[Run, dict]:
        """This lane's next finished result (``queue.Empty`` after ``timeout_s``)."""
        return self.results.get(timeout=timeout_s) if timeout_s > 0 else \
            self.results.get_nowait()


def _wait_for_own_lane(own: OwnLane, failure: BaseException | None = None) -> None:
    """A run in this process's lane cannot be stopped from outside, and leaving it running
    while the interpreter exits crashes it (native GL/MuJoCo code on a dying thread): wait for
    it, unless the user presses Ctrl-C again. After an error other than Ctrl-C (``failure``)
    the run is not kept, and a second Ctrl-C still shows that error."""
    if own.thread is None or not own.thread.is_alive():
        return
    why = "to keep it" if failure is None else "before stopping on the error"
    print(f"regassist sweep: waiting for the run in this process to finish, {why} "
          "(Ctrl-C again to stop at once, without it)", file=sys.stderr, flush=True)
    try:
        own.thread.join()
    except KeyboardInterrupt:
        if failure is not None:
            traceback.print_exception(failure)
        sys.stderr.flush()
        os._exit(130)  # skip finalisation: the lane's native code would crash it


def _execute(todo: list[Run], out: Path, args: argparse.Namespace,
             pools: list[ProcessPoolExecutor] | None = None, n_workers: int = 0,
             own: OwnLane | None = None):
    """Yield (run, result) as runs finish: in this process (``--jobs 1``), from this process
    (its lane ``own``) and the local worker ``pools`` together, or from Ray."""
    if not todo:
        return
    if args.backend == "ray":
        yield from _execute_ray(todo, out, args)
        return
    if not pools:
        for r in todo:
            yield r, run_one(r.argv, str(out / "runs" / r.run_id), str(out / PLANS_DIR))
        return
    yield from _execute_local(todo, out, pools, n_workers, own)


WORKER_DIED = ("BrokenProcessPool: a worker process died in both attempts at this run "
               "(killed, out of memory or a crash in native code); re-run the sweep with the "
               "same --out to retry it")
# Fresh pools that may break in a row, before any of their workers returns a run, until the
# runs waiting for a retry are given up (they are never retried in this process).
MAX_FRESH_POOL_BREAKS = 3
WORKERS_DO_NOT_START = (
    f"BrokenProcessPool: the sweep's worker processes died {MAX_FRESH_POOL_BREAKS} times in a "
    "row before running anything, so this run's retry (after its worker died) could not "
    "start; re-run the sweep with the same --out to retry it")


def _execute_local(todo: list[Run], out: Path, pools: list[ProcessPoolExecutor],
                   n_workers: int, own: OwnLane | None = None):
    """``--jobs N``: N − 1 spawned workers and this process (on a thread) each take the next
    run when they are free. This process needs no start-up of its own, so its lane begins
    while the workers are still importing (measured: ~2 s per spawned worker, a quarter of a
    320x240 lab run).

    A worker that dies breaks its whole pool: every run then in flight comes back with
    BrokenProcessPool (the culprit and its innocent neighbours alike). Those runs are queued
    again for the workers only (if the culprit crashed in this process, the sweep would die
    with it) and a fresh pool takes over; a run caught in two breaks is recorded as failed."""
    order = list(reversed(spread_seeds(todo, n_workers + 1)))  # pop() from the end
    retry: list[Run] = []  # runs of a broken pool: for a worker, never this process's lane
    own = OwnLane() if own is None else own  # this process's lane, seen by the caller
    futures: dict = {}
    lane_busy = False
    breaks: dict[str, int] = {}  # run_id -> pools it was in flight in when they broke

    def run_here(r: Run) -> None:
        try:
            result = run_one(r.argv, str(out / "runs" / r.run_id), str(out / PLANS_DIR))
        except BaseException as err:  # noqa: BLE001 - run_one catches all but KeyboardInterrupt
            result = _failed(type(err).__name__, os.getpid())
        own.finish((r, result))  # always: the coordinator waits for this lane

    def requeue_or_fail(r: Run):
        breaks[r.run_id] = breaks.get(r.run_id, 0) + 1
        if breaks[r.run_id] < 2:
            retry.append(r)
            return None
        return _failed(WORKER_DIED)

    def hand_out() -> bool:
        """Give every free worker and this process's lane its next run; True if the pool
        turned out broken."""
        nonlocal lane_busy
        broken = False
        while (retry or order) and len(futures) < n_workers:
            source = retry if retry else order  # retries first
            r = source.pop()
            try:
                futures[pools[-1].submit(run_one, r.argv, str(out / "runs" / r.run_id),
                                         str(out / PLANS_DIR))] = r
            except BrokenProcessPool:  # broke while idle or warming up: r never started
                source.append(r)
                broken = True
                break
        if order and not lane_busy:
            thread = threading.Thread(target=run_here, args=(order.pop(),), daemon=True)
            own.thread = thread  # first: a Ctrl-C right after start() must find it to wait
            thread.start()
            lane_busy = True
        return broken

    fresh_breaks = 0  # pools replaced since a worker last returned a run
    try:
        while order or retry or futures or lane_busy:
            broken = hand_out()
            finished = []
            if futures:
                done, _ = wait(futures, timeout=0.1, return_when=FIRST_COMPLETED)
                for fut in done:
                    r = futures[fut]  # popped once its result is noted
                    try:
                        result = fut.result()
                        fresh_breaks = 0
                    except BrokenProcessPool:
                        broken = True
                        result = requeue_or_fail(r)
                    if result is not None:
                        own.finished.append((r, result))  # noted before it is handed on
                        finished.append((r, result))
                    del futures[fut]
            if broken and not futures:  # every run of the broken pool is back: replace it
                pools[-1].shutdown(wait=False, cancel_futures=True)
                fresh_breaks += 1
                if fresh_breaks > MAX_FRESH_POOL_BREAKS:  # the workers die on their own
                    finished += [(r, _failed(WORKERS_DO_NOT_START)) for r in reversed(retry)]
                    retry.clear()
                    n_workers = 0  # the rest of the grid runs in this process's lane
                else:
                    pools.append(_start_workers(n_workers))
            try:
                finished.append(own.take(0.0 if futures or finished else 0.1))
                lane_busy = False
            except queue.Empty:
                pass
            if finished:
                # The freed lanes start their next runs before the caller writes these rows:
                # done the other way round, a worker idled ~0.1 s per run while this process's
                # lane thread held the GIL against the writing. (A broken pool found here is
                # found again, and replaced, on the next pass.)
                hand_out()
            yield from finished
    except KeyboardInterrupt:
        for fut in futures:
            fut.cancel()
        raise


def _execute_ray(todo: list[Run], out: Path, args: argparse.Namespace):
    try:
        import ray
    except ImportError:
        raise ValueError("--backend ray needs Ray: pip install 'regassist[ray]'") from None
    started = False
    if not ray.is_initialized():
        ray.init(address=args.ray_address, num_cpus=None if args.ray_address else args.jobs,
                 include_dashboard=False, log_to_driver=False)
        started = True
    try:
        # No retries: a run whose worker dies is a failed row (Ray would retry it 3 times).
        # One CPU per task, so one thread per task, as the local lanes have.
        remote = ray.remote(num_cpus=1, max_retries=0,
                            runtime_env={"env_vars": lane_thread_env()})(run_one)
        # Submitted in the local lanes' order: Ray starts them about in that order.
        refs = {remote.remote(r.argv, str((out / "runs" / r.run_id).resolve()),
                              str((out / PLANS_DIR).resolve())): r
                for r in spread_seeds(todo, max(args.jobs, 2))}
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            for ref in ready:
                r = refs.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayError as err:  # the task's worker died, or Ray did
                    result = _failed(f"{type(err).__name__}: "
                                     f"{(str(err).splitlines() or [''])[0]}")
                yield r, result
    finally:
        if started:
            ray.shutdown()
