"""Sweeps: grid parsing, validation before any run, resume, failures, parallel workers."""

import csv
import importlib.util
import json
import sys
from pathlib import Path

import pytest

from scenarios.cli import main
from scenarios.sweep import ResultsTable, build_grid, parse_values

SCENE = ["--", "--duration", "0.2", "--resolution", "320x240"]


def test_parse_values():
    assert parse_values("0.1,0.2, 0.4", "x") == ["0.1", "0.2", "0.4"]
    assert parse_values("0.1:0.4:0.1", "x") == ["0.1", "0.2", "0.3", "0.4"]
    assert parse_values("0:6:2", "x") == ["0", "2", "4", "6"]
    for bad, msg in [("", "--x is empty"), ("1:2", "must be start:stop:step"),
                     ("1:a:1", "not a number"), ("2:1:1", "stop >= start"),
                     ("1,,2", "empty entry"), ("0:1:0", "step must be > 0")]:
        with pytest.raises(ValueError, match=msg):
            parse_values(bad, "x")


def test_grid_ids_are_stable_and_distinct():
    a = build_grid("scene", [("--seed", ["0", "1"]), ("--obstacle-speed", ["0.1"])], ["-q"])
    b = build_grid("scene", [("--seed", ["0", "1"]), ("--obstacle-speed", ["0.1"])], ["-q"])
    assert [r.run_id for r in a] == [r.run_id for r in b]
    assert len({r.run_id for r in a}) == 2
    assert a[0].argv == ["scene", "--seed", "0", "--obstacle-speed", "0.1", "-q"]


def test_lanes_start_on_different_settings_and_share_their_seeds():
    from scenarios.sweep import spread_seeds

    runs = build_grid("lab", [("--obstacle-speed", ["0.1", "0.2", "0.3", "0.4", "0.5"]),
                              ("--seed", ["0", "1"])], [])
    label = lambda rs: [" ".join(v for _, v in r.params) for r in rs]  # noqa: E731
    assert label(spread_seeds(runs, 1)) == label(runs)  # one lane: the grid order
    assert label(spread_seeds(runs, 2)) == [
        "0.1 0", "0.2 0", "0.1 1", "0.2 1", "0.3 0", "0.4 0", "0.3 1", "0.4 1", "0.5 0", "0.5 1"]
    assert label(spread_seeds(runs, 3)) == [
        "0.1 0", "0.2 0", "0.3 0", "0.1 1", "0.2 1", "0.3 1", "0.4 0", "0.5 0", "0.4 1", "0.5 1"]
    resumed = [r for r in runs if label([r]) not in (["0.1 0"], ["0.3 1"])]
    assert label(spread_seeds(resumed, 2)) == [
        "0.1 1", "0.2 0", "0.2 1", "0.3 0", "0.4 0", "0.4 1", "0.5 0", "0.5 1"]
    one_axis = build_grid("lab", [("--seed", ["0", "1", "2"])], [])
    assert spread_seeds(one_axis, 2) == one_axis
    no_seeds = build_grid("lab", [("--obstacle-speed", ["0.1", "0.2"]),
                                  ("--crossing-height-m", ["0.2", "0.3"])], [])
    assert spread_seeds(no_seeds, 2) == no_seeds
    # The seeds spread wherever their axis is: here the heights (which change the plan) last.
    seeds_first = build_grid("lab", [("--seed", ["0", "1"]),
                                     ("--crossing-height-m", ["0.2", "0.3"])], [])
    assert label(spread_seeds(seeds_first, 2)) == ["0 0.2", "0 0.3", "1 0.2", "1 0.3"]


def test_a_run_that_plans_gets_the_sweeps_plan_folder(tmp_path, monkeypatch):
    import scenarios.lab as lab
    from scenarios.sweep import run_one

    seen = []
    monkeypatch.setattr(lab, "run", lambda ns: seen.append((ns.plan_cache, Path(ns.save))) or {})
    run_one(["lab", "--seed", "1"], str(tmp_path / "a"), str(tmp_path / "plans"))
    run_one(["lab", "--plan-cache", "mine"], str(tmp_path / "b"), str(tmp_path / "plans"))
    run_one(["lab"], str(tmp_path / "c"))
    assert seen == [(tmp_path / "plans", tmp_path / "a" / "run.rrd"),
                    (Path("mine"), tmp_path / "b" / "run.rrd"), (None, tmp_path / "c" / "run.rrd")]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--obstacle-speeds=-0.1,0.2"], "argument --obstacle-speed: -0.1 m/s must be a positive"),
        (["--obstacle-speeds", ""], "--obstacle-speeds is empty"),
        (["--planners", "paper"], "unrecognized arguments: --planners paper"),
        (["--seeds", "0:3"], "must be start:stop:step"),
        (["--jobs", "0"], "--jobs 0 must be >= 1"),
        # --jobs 2 spawns its worker before the options are checked; a refusal stops it.
        (["--jobs", "2", "--seeds", "0:3"], "must be start:stop:step"),
        (["--jobs", "2", "--planners", "paper"], "unrecognized arguments: --planners paper"),
    ],
)
def test_bad_grids_fail_before_any_run(argv, message, tmp_path, capsys):
    import multiprocessing

    from scenarios import sweep

    out = tmp_path / "sweep"
    code = main(["sweep", "scene", "--out", str(out), *argv, *SCENE])
    err = capsys.readouterr().err
    assert code == 2
    assert message in err
    assert len(err.strip().splitlines()) == 1
    assert not (out / "results.csv").exists()
    assert not sweep._EARLY and not multiprocessing.active_children()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--obstacle-speeds", "0.2,5"], "--obstacle-speed 5 m/s is outside the allowed (0, 1]"),
        (["--obstacle-speeds", "0.2", "--metric", "nope"],
         "--metric 'nope' is not a number of lab's results; allowed: los_distance_mean_m, "),
        (["--obstacle-speeds", "-0.2,0.2"], "argument --obstacle-speeds: expected one argument "
                                            "(if the value starts with '-', write "
                                            "--obstacle-speeds=VALUE)"),
        (["--obstacle-speeds=-0.2,0.2"], "-0.2 m/s must be a positive number"),
    ],
)
def test_bad_lab_grids_fail_before_any_run(argv, message, tmp_path, capsys):
    out = tmp_path / "sweep"
    try:
        code = main(["sweep", "lab", "--out", str(out), *argv])
    except SystemExit as exc:  # argparse's own refusals
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert message in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_a_bad_open3d_thread_count_stops_the_sweep_before_any_run(tmp_path, capsys,
                                                                   monkeypatch):
    monkeypatch.setenv("REGASSIST_OPEN3D_THREADS", "-1")
    out = tmp_path / "sweep"
    assert main(["sweep", "scene", "--out", str(out), "--seeds", "0,1", *SCENE]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("regassist sweep: error: REGASSIST_OPEN3D_THREADS='-1' must be a positive "
                   "integer (threads Open3D may use), or unset for Open3D's default")
    assert not (out / "results.csv").exists()


def test_lanes_get_one_rasterizer_and_one_open3d_thread(monkeypatch):
    import os

    from scenarios import sweep
    from sim import _open3d

    assert sweep.OPEN3D_THREADS_ENV == _open3d.THREADS_ENV
    for name in ("LP_NUM_THREADS", "REGASSIST_OPEN3D_THREADS"):
        monkeypatch.delenv(name, raising=False)
    lib = _open3d.o3d()  # imported before the lanes are set up: the limit applies at once
    assert lib.utility.get_max_threads() == len(os.sched_getaffinity(0))
    sweep.set_one_thread_per_lane()
    assert os.environ["LP_NUM_THREADS"] == "0" and os.environ["REGASSIST_OPEN3D_THREADS"] == "1"
    assert lib.utility.get_max_threads() == 1
    monkeypatch.setenv("REGASSIST_OPEN3D_THREADS", "2")  # the user's own choice is kept
    sweep.set_one_thread_per_lane()
    assert lib.utility.get_max_threads() == 2


def test_early_workers_are_stopped_when_there_is_no_run_for_them(tmp_path, capsys,
                                                                  monkeypatch):
    import multiprocessing
    import os

    monkeypatch.chdir(tmp_path)
    out = tmp_path / "sweep"
    argv = ["sweep", "scene", "--out", str(out), "--seeds", "0", "--jobs", "2", *SCENE]
    assert main(argv) == 0  # one run: this process runs it and the early worker is stopped
    assert [r["run_pid"] for r in _rows(out / "results.csv")] == [str(os.getpid())]
    assert not multiprocessing.active_children()
    assert main(argv) == 0  # resumed with nothing to do
    assert not multiprocessing.active_children()


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_sweep_records_failures_resumes_and_runs_in_parallel(tmp_path, capsys, monkeypatch):
    from scenarios import sweep

    monkeypatch.chdir(tmp_path)
    calls = []  # worker pools started (their sizes), and when the CLI's early start ran
    real_early, real_start = sweep.start_workers_early, sweep._start_workers

    def early(argv):
        calls.append("early:")
        real_early(argv)
        calls.append(":early")

    monkeypatch.setattr(sweep, "start_workers_early", early)
    monkeypatch.setattr(sweep, "_start_workers", lambda n: calls.append(n) or real_start(n))
    out = tmp_path / "sweep"
    # 5 m/s passes the parser but the obstacle refuses it at run time: a failed run.
    argv = ["sweep", "scene", "--out", str(out), "--seeds", "0,1", "--obstacle-speeds",
            "0.1,5", "--jobs", "2", "--json", *SCENE]
    assert main(argv) == 1  # some runs failed (their rows say why)
    assert calls == ["early:", 1, ":early"]  # one pool, started early and taken by the sweep
    summary = json.loads(capsys.readouterr().out)
    assert summary["runs_total"] == 4 and summary["runs_failed"] == 2
    rows = _rows(out / "results.csv")
    assert sorted(r["status"] for r in rows) == ["failed", "failed", "ok", "ok"]
    assert len({r["run_pid"] for r in rows}) == 2  # this process and one spawned worker
    failed = [r for r in rows if r["status"] == "failed"]
    assert all("obstacle speed 5.0 m/s is outside the allowed" in r["error"] for r in failed)
    ok = [r for r in rows if r["status"] == "ok"]
    for r in ok:
        run_dir = out / "runs" / r["run_id"]
        assert (run_dir / "run.rrd").stat().st_size > 0
        assert json.loads((run_dir / "summary.json").read_text())["sim_time_s"] == 0.2
    assert (out / "summary.txt").exists()
    # Resume: the finished runs are skipped, the failed ones retried (and fail again).
    assert main(argv) == 1
    again = json.loads(capsys.readouterr().out)
    assert again["runs_skipped"] == 2
    assert len(_rows(out / "results.csv")) == 4
    # A smaller grid in the same folder: its runs are all finished; the older grid's failed
    # rows stay in results.csv but do not fail this sweep.
    assert main([a if a != "0.1,5" else "0.1" for a in argv]) == 0
    third = json.loads(capsys.readouterr().out)
    assert (third["runs_total"], third["runs_skipped"], third["runs_failed"]) == (2, 2, 0)


def test_metric_may_be_a_summary_number_or_the_sweeps_own():
    from scenarios import lab, sweep

    for metric in ("angle_min_deg", "setup_and_run_wall_s", "run_wall_time_s", None):
        sweep.check_metric(metric, lab, "lab")
    for metric in ("obstacle_speed", "handeye_error_mm"):  # the latter: not in a sweep's runs
        with pytest.raises(ValueError, match=f"^--metric '{metric}' is not a number of lab's "
                                             "results; allowed: los_distance_mean_m, "):
            sweep.check_metric(metric, lab, "lab")


@pytest.mark.slow
def test_a_result_handed_over_but_not_yet_written_at_ctrl_c_is_kept(tmp_path, capsys,
                                                                     monkeypatch):
    monkeypatch.chdir(tmp_path)
    real_add, calls = ResultsTable.add, []

    def add(self, rows):  # Ctrl-C lands while the first finished run's row is being written
        calls.append(rows[0]["run_id"])
        if len(calls) == 1:
            raise KeyboardInterrupt
        real_add(self, rows)

    monkeypatch.setattr(ResultsTable, "add", add)
    out = tmp_path / "sweep"
    assert main(["sweep", "scene", "--out", str(out), "--seeds", "0,1,2", "--jobs", "2",
                 *SCENE]) == 130
    rows = _rows(out / "results.csv")
    assert calls[0] in {r["run_id"] for r in rows}  # written after all, so a resume skips it
    assert all(r["status"] == "ok" for r in rows)


def test_parquet_holds_the_csv_rows_and_is_not_written_before_the_first(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    t = ResultsTable(tmp_path / "results.csv", ["seed"])
    assert t.write_parquet() is None and not (tmp_path / "results.parquet").exists()
    t.add([{"run_id": "a", "status": "ok", "error": "", "seed": "0", "rtf": 1.5},
           {"run_id": "b", "status": "failed", "error": "boom", "seed": "1"}])
    table = pq.read_table(t.write_parquet()).to_pylist()
    assert [(r["run_id"], r["seed"], r["rtf"]) for r in table] == [("a", 0, 1.5), ("b", 1, None)]


def test_results_table_replaces_retried_failures(tmp_path):
    t = ResultsTable(tmp_path / "r.csv", ["seed"])
    t.add([{"run_id": "a", "status": "failed", "error": "boom", "seed": "0"}])
    t.add([{"run_id": "b", "status": "ok", "error": "", "seed": "1", "x": 1.0}])
    t.add([{"run_id": "a", "status": "ok", "error": "", "seed": "0", "x": 2.0}])
    rows = _rows(tmp_path / "r.csv")
    assert [(r["run_id"], r["status"]) for r in rows] == [("b", "ok"), ("a", "ok")]
    assert ResultsTable(tmp_path / "r.csv", ["seed"]).finished_ids() == {"a", "b"}


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray not installed")
def test_ray_backend_on_a_local_instance(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "ray"
    code = main(["sweep", "scene", "--out", str(out), "--seeds", "0,1", "--backend", "ray",
                 "--jobs", "2", "--json", *SCENE])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["runs_failed"] == 0 and summary["backend"] == "ray"
    assert len(_rows(out / "results.csv")) == 2


def test_ray_tasks_run_with_one_thread_each_in_the_lanes_order(tmp_path, monkeypatch):
    import argparse
    import types

    from scenarios import sweep

    decorated, submitted = [], []

    class Ref:
        def __init__(self, value):
            self.value = value

    def remote(**options):
        decorated.append(options)

        def wrap(fn):
            def submit(argv, run_dir, cache_dir):
                submitted.append((" ".join(argv[2:]), cache_dir))
                return Ref({"status": "ok", "summary": {}, "error": "", "wall_time_s": 0.0})
            return types.SimpleNamespace(remote=submit)
        return wrap

    fake = types.SimpleNamespace(
        is_initialized=lambda: True, remote=remote, get=lambda ref: ref.value,
        wait=lambda refs, num_returns: (refs[:num_returns], refs[num_returns:]),
        exceptions=types.SimpleNamespace(RayError=RuntimeError))
    monkeypatch.setitem(sys.modules, "ray", fake)
    monkeypatch.delenv("LP_NUM_THREADS", raising=False)
    monkeypatch.delenv("REGASSIST_OPEN3D_THREADS", raising=False)
    runs = build_grid("lab", [("--obstacle-speed", ["0.1", "0.2"]), ("--seed", ["0", "1"])],
                      [])
    args = argparse.Namespace(jobs=2, ray_address=None)
    assert len(list(sweep._execute_ray(runs, tmp_path, args))) == 4
    assert decorated == [{"num_cpus": 1, "max_retries": 0, "runtime_env": {"env_vars": {
        "LP_NUM_THREADS": "0", "REGASSIST_OPEN3D_THREADS": "1"}}}]
    plans = str((tmp_path / "plans").resolve())
    assert submitted == [("0.1 --seed 0", plans), ("0.2 --seed 0", plans),
                         ("0.1 --seed 1", plans), ("0.2 --seed 1", plans)]


def test_lab_sweep_calibrates_the_hand_eye_once_before_the_workers(monkeypatch, tmp_path):
    import scenarios.lab as lab
    from scenarios.sweep import _prepare, build_grid

    calls = []
    monkeypatch.setattr(lab, "handeye_estimate", lambda args: calls.append(args.handeye))
    runs = build_grid("lab", [("--seed", ["0", "1", "2"])],
                      ["--handeye", str(tmp_path / "he.json")])
    _prepare(runs)
    assert calls == [tmp_path / "he.json"]
    _prepare(build_grid("scene", [("--seed", ["0", "1"])], []))  # no such step: nothing runs
    assert len(calls) == 1


@pytest.mark.slow
@pytest.mark.parametrize("jobs", ["1", "2"])
def test_ctrl_c_keeps_finished_rows_and_the_sweep_resumes(tmp_path, jobs):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "sweep"
    argv = [sys.executable, "-m", "scenarios", "sweep", "scene", "--out", str(out), "--seeds",
            "0:5:1", "--jobs", jobs, "--json", "--", "--duration", "1.0", "--resolution",
            "320x240"]
    proc = _popen_for_ctrl_c(argv, tmp_path)
    csv_path = out / "results.csv"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if csv_path.exists() and len(_rows(csv_path)) >= 1:
            break
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    done = _rows(csv_path)
    assert 1 <= len(done) < 6 and all(r["status"] == "ok" for r in done)
    finished = subprocess.run(argv, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert finished.returncode == 0, finished.stderr
    summary = json.loads(finished.stdout)
    assert summary["runs_skipped"] == len(done)
    assert sorted(r["seed"] for r in _rows(csv_path)) == [str(i) for i in range(6)]


def _default_sigint() -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _popen_for_ctrl_c(argv, cwd):
    """The sweep as a subprocess that Ctrl-C (SIGINT) interrupts. A process started from a
    shell's background job inherits SIGINT ignored, and Python then installs no
    KeyboardInterrupt handler, so the default is restored in the child first."""
    import subprocess

    return subprocess.Popen(argv, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=_default_sigint)


def _spawned_workers(pid: int) -> list[int]:
    """Child processes of ``pid`` that are multiprocessing workers (not its resource tracker)."""
    from pathlib import Path

    kids = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        for child in (task / "children").read_text().split():
            cmd = Path(f"/proc/{child}/cmdline").read_bytes().replace(b"\0", b" ")
            if b"spawn_main" in cmd and b"resource_tracker" not in cmd:
                kids.append(int(child))
    return kids


def _start_with_both_lanes_busy(argv, out, cwd):
    """Start a sweep subprocess; return (process, its worker pids) once both lanes run: two run
    folders exist and a spawned worker is alive."""
    import time

    proc = _popen_for_ctrl_c(argv, cwd)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        runs = list((out / "runs").glob("*")) if (out / "runs").exists() else []
        workers = _spawned_workers(proc.pid) if proc.poll() is None else []
        if len(runs) >= 2 and workers:
            return proc, workers
        time.sleep(0.05)
    proc.kill()
    pytest.fail("the sweep never had both lanes busy")


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_killed_worker_costs_a_retry_not_the_sweep(tmp_path):
    import os
    import signal

    out = tmp_path / "sweep"
    argv = [sys.executable, "-m", "scenarios", "sweep", "scene", "--out", str(out), "--seeds",
            "0,1,2,3", "--jobs", "2", "--json", "--", "--duration", "20", "--resolution",
            "320x240"]
    proc, workers = _start_with_both_lanes_busy(argv, out, tmp_path)
    try:
        killed = workers[0]
        os.kill(killed, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=600)
    finally:
        proc.kill()
    assert proc.returncode == 0, stderr
    summary = json.loads(stdout)
    rows = _rows(out / "results.csv")
    # The killed run was queued again and finished elsewhere (a fresh worker or this process).
    assert summary["runs_failed"] == 0
    assert sorted(r["status"] for r in rows) == ["ok"] * 4
    assert str(killed) not in {r["run_pid"] for r in rows}


class _FakePool:
    """A stand-in executor: runs ``fn`` at once, except that the runs named in ``breaks``
    come back broken (as from a worker that died) while their count lasts."""

    def __init__(self, breaks: dict):
        self.breaks = breaks

    def submit(self, fn, argv, run_dir, cache_dir=None):
        from concurrent.futures import Future
        from concurrent.futures.process import BrokenProcessPool

        fut = Future()
        key = next((k for k in self.breaks if k in " ".join(argv)), None)
        if key is not None and self.breaks[key] > 0:
            self.breaks[key] -= 1
            fut.set_exception(BrokenProcessPool("a worker died"))
        else:
            fut.set_result(fn(argv, run_dir))
        return fut

    def shutdown(self, wait=True, cancel_futures=False):
        pass


def _ideal_runs(speeds):
    return build_grid("lab-ideal", [("--obstacle-speed", [str(v) for v in speeds])], [])


@pytest.mark.parametrize(("breaks", "expected"), [
    (1, "ok"),  # broken once (an innocent neighbour, or a one-off kill): retried, fine
    (2, "failed"),  # broken in both attempts: recorded as failed, the sweep goes on
])
def test_runs_caught_in_a_broken_pool_are_retried_once(tmp_path, monkeypatch, breaks, expected):
    from scenarios import sweep

    budget = {"--obstacle-speed 0.2": breaks}
    monkeypatch.setattr(sweep, "_start_workers", lambda n: _FakePool(budget))
    pools = [_FakePool(budget)]
    results = dict((r.run_id, res) for r, res in sweep._execute_local(
        _ideal_runs([0.2]), tmp_path, pools, n_workers=1))
    (status,) = [res["status"] for res in results.values()]
    assert status == expected
    assert len(pools) == 1 + breaks  # a fresh pool after each break
    if expected == "failed":
        assert next(iter(results.values()))["error"] == sweep.WORKER_DIED


class _RecordingPool(_FakePool):
    """A :class:`_FakePool` that notes the runs it was given."""

    def __init__(self):
        super().__init__({})
        self.submitted: list[str] = []

    def submit(self, fn, argv, run_dir, cache_dir=None):
        self.submitted.append(" ".join(argv))
        return super().submit(fn, argv, run_dir)


def test_the_lanes_share_the_plan_folder_and_start_on_different_speeds(tmp_path, monkeypatch):
    import threading

    from scenarios import sweep

    given = []  # (lane, run, cache_dir) as handed out

    class Pool(_FakePool):
        def submit(self, fn, argv, run_dir, cache_dir=None):
            given.append(("worker", " ".join(argv[2:]), cache_dir))
            return super().submit(fn, argv, run_dir)

    def fake_run_one(argv, run_dir, cache_dir=None):
        if threading.current_thread() is not threading.main_thread():
            given.append(("here", " ".join(argv[2:]), cache_dir))
        return {"status": "ok", "summary": {}, "error": "", "wall_time_s": 0.0}

    monkeypatch.setattr(sweep, "run_one", fake_run_one)
    runs = build_grid("lab", [("--obstacle-speed", ["0.1", "0.2"]), ("--seed", ["0", "1"])],
                      [])
    done = list(sweep._execute_local(runs, tmp_path, [Pool({})], n_workers=1))
    assert len(done) == 4
    assert given[:2] == [("worker", "0.1 --seed 0", str(tmp_path / "plans")),
                         ("here", "0.2 --seed 0", str(tmp_path / "plans"))]
    assert {c for *_, c in given} == {str(tmp_path / "plans")}


def test_a_free_worker_gets_its_next_run_before_the_finished_one_is_handed_back(tmp_path):
    from scenarios import sweep

    pool = _RecordingPool()
    runs = _ideal_runs([0.1, 0.2, 0.3, 0.4])
    gen = sweep._execute_local(runs, tmp_path, [pool], n_workers=1)
    first, _ = next(gen)
    # The worker's first run is done; its second was submitted before the first came back
    # (the caller's row writing would otherwise keep the worker idle).
    assert first.run_id in {r.run_id for r in runs}
    assert len(pool.submitted) == 2, pool.submitted
    assert len(list(gen)) == len(runs) - 1


class _BreakingPool:
    """Two workers' pool: the first run's worker dies after 0.05 s, and the second run comes
    back from the break at ``late_s``; once broken, submitting to it raises, as it does to a
    real broken pool."""

    def __init__(self, late_s: float):
        self.late_s, self.broken, self.n = late_s, False, 0

    def _die(self, fut):
        from concurrent.futures.process import BrokenProcessPool

        self.broken = True
        fut.set_exception(BrokenProcessPool("a worker died"))

    def submit(self, fn, argv, run_dir, cache_dir=None):
        import threading
        from concurrent.futures import Future
        from concurrent.futures.process import BrokenProcessPool

        if self.broken:
            raise BrokenProcessPool("broken")
        self.n += 1
        fut = Future()
        threading.Timer(0.05 if self.n == 1 else self.late_s, self._die, (fut,)).start()
        return fut

    def shutdown(self, wait=True, cancel_futures=False):
        pass


def test_a_broken_pools_runs_are_retried_by_workers_not_by_this_process(tmp_path, monkeypatch):
    import threading

    from scenarios import sweep

    ran_here = []

    def fake_run_one(argv, run_dir, cache_dir=None):
        if threading.current_thread() is not threading.main_thread():  # this process's lane
            ran_here.append(" ".join(argv))
        return {"status": "ok", "summary": {}, "error": "", "wall_time_s": 0.0}

    monkeypatch.setattr(sweep, "run_one", fake_run_one)
    monkeypatch.setattr(sweep, "_start_workers", lambda n: _FakePool({}))
    runs = _ideal_runs([0.1, 0.2, 0.3, 0.4])
    results = list(sweep._execute_local(runs, tmp_path, [_BreakingPool(0.5)], n_workers=2))
    assert sorted(r.run_id for r, _ in results) == sorted(r.run_id for r in runs)
    assert all(res["status"] == "ok" for _, res in results)
    # 0.1 and 0.2 were in the broken pool: retried by the fresh pool's workers. This process's
    # lane, free while the pool was broken, took 0.3 and then 0.4, not the retry of 0.1.
    assert ran_here == [" ".join(r.argv) for r in runs[2:]]


class _DeadPool:
    """A pool whose workers died while starting: every submit raises."""

    def submit(self, fn, argv, run_dir, cache_dir=None):
        from concurrent.futures.process import BrokenProcessPool

        raise BrokenProcessPool("a worker died while starting")

    def shutdown(self, wait=True, cancel_futures=False):
        pass


def test_workers_that_keep_dying_at_start_fail_the_retry_and_the_rest_runs_here(tmp_path,
                                                                                monkeypatch):
    from scenarios import sweep

    started = []
    monkeypatch.setattr(sweep, "_start_workers", lambda n: started.append(n) or _DeadPool())
    runs = _ideal_runs([0.1, 0.2, 0.3])
    results = dict((r.run_id, res) for r, res in sweep._execute_local(
        runs, tmp_path, [_FakePool({"--obstacle-speed 0.1": 1})], n_workers=1))
    assert len(started) == sweep.MAX_FRESH_POOL_BREAKS  # then it stops replacing pools
    assert results[runs[0].run_id]["error"] == sweep.WORKERS_DO_NOT_START
    assert [results[r.run_id]["status"] for r in runs[1:]] == ["ok", "ok"]  # in the lane


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_ctrl_c_does_not_wait_for_a_workers_long_run(tmp_path):
    import os
    import signal
    import time

    out = tmp_path / "sweep"
    # The first run goes to the worker: 600 s simulated (75-200 s of wall time on this
    # machine, whose speed varied 3x between days), far longer than the exit may take; this
    # process's own run (10 s simulated, 1-9 s) is waited for. With 120 s and an 8 s limit the
    # test failed on the slowest day (9.3 s) while the code did what it should.
    argv = [sys.executable, "-m", "scenarios", "sweep", "scene", "--out", str(out), "--grid",
            "duration=600,10", "--jobs", "2", "--json", "--", "--resolution", "320x240"]
    # A resume: both runs failed in an earlier sweep, whose rows must not hide the new result.
    out.mkdir()
    ResultsTable(out / "results.csv", ["duration"]).add(
        [{"run_id": r.run_id, "status": "failed", "error": "an earlier failure",
          "duration": r.params[0][1]}
         for r in build_grid("scene", [("--duration", ["600", "10"])], ["--resolution",
                                                                         "320x240"])])
    proc, workers = _start_with_both_lanes_busy(argv, out, tmp_path)
    try:
        time.sleep(1.0)  # both runs well under way
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)  # to the sweep only, not to its worker
        _, err = proc.communicate(timeout=120)
        waited = time.monotonic() - t0
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert waited < 30.0, f"the sweep took {waited:.1f} s to stop"
    assert "waiting for the run in this process to finish, to keep it" in err
    # that run finished and is kept (a resume skips it); the worker's is not
    rows = _rows(out / "results.csv")
    assert [(r["duration"], r["status"]) for r in rows] == [("600", "failed"), ("10", "ok")]
    for pid in workers:
        assert not os.path.exists(f"/proc/{pid}") or \
            open(f"/proc/{pid}/stat").read().split()[2] == "Z"  # gone (or a zombie)
