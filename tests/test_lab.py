"""The lab experiment end to end (short), and its bad input."""

import json
import subprocess
import sys

import pytest

from scenarios.cli import main
from scenarios.recording import summarize_rrd


@pytest.mark.slow
def test_short_lab_run_writes_summary_figure_and_recording(tmp_path):
    rrd = tmp_path / "lab.rrd"
    proc = subprocess.run(
        [sys.executable, "-m", "scenarios", "lab", "--resolution", "320x240", "--obstacle-speed",
         "0.4", "--planners", "static,paper", "--handeye", str(tmp_path / "he.json"),
         "--calibration-poses", "6", "--save", str(rrd), "--json"],
        capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    runs = {r["planner"]: r for r in summary["runs"]}
    assert set(runs) == {"static", "paper"}
    from scenarios.lab import METRICS

    for r in runs.values():  # lab.METRICS (what sweep --metric allows) are the numbers of a run
        assert set(METRICS) == {k for k, v in r.items()
                                if k not in ("planner", "occlusion_lost")}
        assert r["arm_contacts"] == 0 and r["joint_limit_violations"] == 0
        assert r["registration_error_mm_median"] < 2.0
        assert r["los_tip_distance_mean_m"] is not None
        # The tip is a point of the tool's surface: the nearest one is never farther.
        assert 0.0 <= r["los_distance_mean_m"] <= r["los_tip_distance_mean_m"]
        assert r["los_distance_min_m"] <= r["los_tip_distance_min_m"]
    assert runs["static"]["los_distance_min_m"] == 0.0  # the tool cuts the still line of sight
    # The escape moves the camera: the obstacle never gets as close to the line of sight.
    assert runs["paper"]["angle_min_deg"] > runs["static"]["angle_min_deg"]
    assert (tmp_path / "he.json").exists()  # the start-up calibration was stored
    assert (tmp_path / "lab.png").stat().st_size > 10_000
    s = summarize_rrd(rrd)
    for path in ("world/camera/image", "world/camera/points", "world/bone/registered",
                 "world/cone", "world/line_of_sight"):
        assert path in s, path
    assert any(p.startswith("plots/paper") for p in s)
    assert any(p.startswith("plots/static") for p in s)


@pytest.mark.slow
def test_lab_escapes_with_the_mink_ik_too(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "scenarios", "lab", "--resolution", "320x240", "--obstacle-speed",
         "0.4", "--planners", "static,paper", "--ik", "mink", "--duration", "3.0",
         "--handeye", str(tmp_path / "he.json"), "--calibration-poses", "6",
         "--save", str(tmp_path / "mink.rrd"), "--json"],
        capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["ik"] == "mink"
    runs = {r["planner"]: r for r in summary["runs"]}
    for r in runs.values():
        assert r["arm_contacts"] == 0 and r["joint_limit_violations"] == 0
        assert r["registration_error_mm_median"] < 2.0
    assert runs["paper"]["angle_min_deg"] > runs["static"]["angle_min_deg"] + 1.0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--planners", "paper,teleport"], "unknown planner 'teleport'; allowed: greedy, paper"),
        (["--obstacle-speed", "0"], "argument --obstacle-speed: 0 m/s must be a positive"),
        (["--ik", "magic"], "argument --ik: invalid choice: 'magic'"),
    ],
)
def test_lab_bad_input(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["lab", *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--obstacle-speed", "5"], "--obstacle-speed 5 m/s is outside the allowed (0, 1]"),
        (["--crossing-height-m", "1.1"],
         "--crossing-height-m 1.1 must be in (0, --camera-distance-m 1.1): the tip crosses the "
         "line of sight between the bone and the camera"),
        (["--bone", "missing.stl", "--bone-units", "mm"], "--bone missing.stl: no such file"),
        (["--bone", "missing.stl"], "--bone missing.stl needs --bone-units; allowed: m, mm"),
        (["--handeye", "afile/he.json"], "--handeye afile/he.json: afile is a file, not a folder"),
        (["--figure", "afile/f.png"], "--figure afile/f.png: afile is a file, not a folder"),
        (["--series", "afile/s.npz"], "--series afile/s.npz: afile is a file, not a folder"),
        (["--series", "s.txt"], "--series s.txt: the file must end in .npz"),
        (["--save", "afile/a.rrd"], "--save afile/a.rrd: afile is a file, not a folder"),
        (["--save", "out"], "--save out: the file must end in .rrd"),
        (["--serve"], "--serve is not supported: a run ends when its loop does; use --spawn, "
                      "--connect [--url URL] or --save PATH.rrd"),
        (["--headless", "--spawn"], "--headless and --spawn contradict each other; give one"),
    ],
)
def test_lab_bad_values_stop_before_the_calibration(argv, message, capsys, tmp_path,
                                                     monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("")
    code = main(["lab", "--handeye", "he.json", *argv])
    err = capsys.readouterr().err
    assert code == 2
    assert err == f"regassist lab: error: {message}\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]  # nothing ran, nothing made


def test_lab_checks_its_default_outputs_and_the_figure_type_first(capsys, tmp_path,
                                                                  monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "out").write_text("")  # where the recording, figure and series go by default
    code = main(["lab", "--handeye", "he.json"])
    assert code == 2
    assert capsys.readouterr().err == ("regassist lab: error: the default --save out/lab.rrd: "
                                       "out is a file, not a folder\n")
    code = main(["lab", "--handeye", "he.json", "--spawn"])  # refused before any viewer starts
    assert code == 2
    assert capsys.readouterr().err == ("regassist lab: error: the default --figure out/lab.png: "
                                       "out is a file, not a folder\n")
    code = main(["lab", "--handeye", "he.json", "--save", "a.rrd", "--figure", "out/f.png"])
    assert code == 2
    assert capsys.readouterr().err == ("regassist lab: error: --figure out/f.png: out is a "
                                       "file, not a folder\n")
    code = main(["lab", "--handeye", "he.json", "--save", "a.rrd", "--series", "out/s.npz"])
    assert code == 2
    assert capsys.readouterr().err.endswith("--series out/s.npz: out is a file, not a folder\n")
    code = main(["lab", "--handeye", "he.json", "--figure", "f.txt"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("regassist lab: error: --figure f.txt: the file must end "
                                        "in one of ") and ".pdf" in err and ".png" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_lab_seed_and_max_points_name_their_option(capsys):
    for argv, message in ((["--seed", "-1"], "argument --seed: -1 must be an integer >= 0"),
                          (["--max-points", "0"],
                           "argument --max-points: 0 must be an integer >= 1")):
        with pytest.raises(SystemExit) as exc:
            main(["lab", *argv])
        assert exc.value.code == 2
        assert capsys.readouterr().err == f"regassist lab: error: {message}\n"


@pytest.mark.slow
def test_a_line_out_of_the_lwr4_reach_is_refused_before_the_run(tmp_path, capsys):
    rrd = tmp_path / "far.rrd"
    rrd.write_bytes(b"an earlier recording")  # not overwritten by a run that is refused
    code = main(["lab", "--resolution", "320x240", "--planners", "static", "--handeye",
                 str(tmp_path / "he.json"), "--calibration-poses", "6", "--crossing-offset-m",
                 "0.5", "--save", str(rrd), "--plan-cache", str(tmp_path / "plans")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("regassist lab: error: the LWR4+ cannot follow the crossing line of "
                          "--crossing-height-m 0.25 and --crossing-offset-m 0.5: its plan leaves "
                          "the line by up to ")
    assert err.endswith(" mm (allowed: 5 mm): the line is out of its reach\n")
    assert len(err.splitlines()) == 1
    assert (tmp_path / "he.json").exists()  # the calibration before it is kept for the next run
    assert rrd.read_bytes() == b"an earlier recording"


@pytest.mark.slow
def test_faults_trigger_loss_and_reacquisition(tmp_path):
    def lab(*extra):
        proc = subprocess.run(
            [sys.executable, "-m", "scenarios", "lab", "--resolution", "320x240",
             "--obstacle-speed", "0.4", "--planners", "static", "--handeye",
             str(tmp_path / "he.json"), "--calibration-poses", "6", "--duration", "3.5",
             "--save", str(tmp_path / "f.rrd"), "--json", *extra],
            capture_output=True, text=True, cwd=tmp_path, timeout=600)
        assert proc.returncode == 0, proc.stderr
        return json.loads(proc.stdout)["runs"][0]

    r = lab("--occlude-s", "1.0:2.0", "--frame-drop", "0.2")
    assert r["occlusion_lost"] is True
    assert r["occlusion_pose_frames"] == 0  # never a pose while the bone is hidden
    assert r["reacquire_after_occlusion_s"] is not None and r["reacquire_after_occlusion_s"] <= 1.0
    assert r["dropped_frames"] > 5
    assert r["registration_error_mm_max"] < 5.0  # what was reported as valid was right
    r = lab("--depth-dropout", "0.99")  # ~7 bone points a frame: no pose can be trusted
    assert r["frames_without_pose"] > 50  # most frames: too few points to trust a pose
    assert r["registration_error_mm_max"] is None or r["registration_error_mm_max"] < 5.0


def test_series_round_trip_and_an_old_file_is_refused(tmp_path):
    import numpy as np

    from scenarios.lab import Series, load_series, save_series

    s = Series(t_s=[0.0, 0.01], los_m=[0.0, 0.02], tip_m=[0.03, 0.05], angle_deg=[1.0, 2.0])
    save_series({"static": s}, tmp_path / "new.npz")
    back = load_series(tmp_path / "new.npz")["static"]
    assert (back.t_s, back.los_m, back.tip_m, back.angle_deg) == (s.t_s, s.los_m, s.tip_m,
                                                                  s.angle_deg)
    old = tmp_path / "old.npz"  # as written before tip_m existed: los_m was the tool tip
    np.savez_compressed(old, **{"paper/t_s": [0.0], "paper/los_m": [0.03],
                                "paper/angle_deg": [1.0]})
    with pytest.raises(ValueError) as err:
        load_series(old)
    assert str(err.value) == (f"{old} was written by an older regassist (its los_m is the tool "
                              "tip, and it has no tip_m for paper); run it again")


def test_a_run_that_fails_keeps_the_metrics_of_the_ticks_it_measured(tmp_path):
    """PlannerRun.finish runs when a tick raises: the series hold every tick measured so far,
    computed as a whole run's are."""
    import argparse

    import numpy as np

    from scenarios import lab

    parser = argparse.ArgumentParser()
    lab.add_arguments(parser)
    args = parser.parse_args(["--resolution", "320x240", "--handeye", str(tmp_path / "he.json")])
    run = lab.PlannerRun(args, "static", None)
    run.X = run.truth.T_flange_cam  # the true hand-eye: no calibration needed here
    calls = []

    def control():
        calls.append(1)
        if len(calls) > 40:
            raise RuntimeError("a tick failed")

    run.control = control
    with pytest.raises(RuntimeError, match="a tick failed"):
        run.run()
    s = run.series
    assert len(s.t_s) == 40 and len(s.reg_err_mm) == 40
    assert len(s.los_m) == len(s.tip_m) == len(s.angle_deg) == len(s.in_crossing) == 40
    assert np.all(np.isfinite(s.los_m)) and np.all(np.array(s.angle_deg) > 0.0)
    assert run.limit_violations == 0
    run.sim.close()


@pytest.mark.slow
def test_recording_a_run_does_not_change_it(tmp_path, monkeypatch):
    """The depth is drawn where it is read (sim.camera.LazyCleanDepth), to float rounding of
    the block drawn: the recording reads the whole image after perception has read its block,
    so perception sees the same floats, and the run is the same, with or without it. Open3D
    runs on one thread, as in `regassist reproduce`: with its pool the start-up registration's
    sums vary in their last bits from run to run (registration error 1e-13 mm apart)."""
    import argparse

    import numpy as np

    from scenarios import lab
    from scenarios.recording import Recorder
    from sim._open3d import THREADS_ENV, apply_thread_limit

    monkeypatch.setenv(THREADS_ENV, "1")
    apply_thread_limit()  # if Open3D is imported already; else o3d() applies it at import

    parser = argparse.ArgumentParser()
    lab.add_arguments(parser)
    args = parser.parse_args(["--resolution", "320x240", "--duration", "1.5",
                              "--handeye", str(tmp_path / "he.json")])
    out = []
    for record in (False, True):
        run = lab.PlannerRun(args, "paper", None)
        run.X = run.truth.T_flange_cam  # the true hand-eye: no calibration needed here
        rec = Recorder("test", save_path=tmp_path / "run.rrd") if record else None
        if rec is not None:
            run.log_static(rec)
        wall = run.run(rec, "paper/", world=record)
        if rec is not None:
            rec.close()
        summary = {k: v for k, v in run.summary(wall).items()
                   if k not in ("real_time_factor", "tracking_ms_median") and "wall" not in k}
        out.append((summary, run.series))
        run.sim.close()
    (plain, s_plain), (recorded, s_rec) = out
    assert plain == recorded
    for name in ("t_s", "reg_err_mm", "los_m", "tip_m", "angle_deg", "visible"):
        assert np.array_equal(getattr(s_plain, name), getattr(s_rec, name), equal_nan=True), name
    assert plain["frames_without_pose"] == 0 and len(s_plain.reg_err_mm) == 150
