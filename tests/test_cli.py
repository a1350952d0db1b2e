"""The command line: recordings, --json, exit codes and one-line errors for bad input."""

import json
import os
import subprocess
import sys
from pathlib import Path

import mujoco
import pytest
from conftest import REPO

from scenarios.cli import main
from scenarios.recording import summarize_rrd


def _run(argv, capsys):
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="module")
def scene_run(tmp_path_factory):
    """One short headless `regassist scene` run, shared by the checks below."""
    out = tmp_path_factory.mktemp("scene")
    rrd = out / "scene.rrd"
    proc = subprocess.run(
        [sys.executable, "-m", "scenarios", "scene", "--duration", "1.0", "--resolution",
         "320x240", "--save", str(rrd), "--json"],
        capture_output=True, text=True, cwd=out, timeout=300)
    return proc, rrd


@pytest.mark.slow
def test_scene_json_is_one_line_with_the_summary(scene_run):
    proc, rrd = scene_run
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert len(lines) == 1
    summary = json.loads(lines[0])
    assert summary["sim_time_s"] == pytest.approx(1.0)
    assert summary["frames_rendered"] == 31  # frames at 0.01 ... 1.00 s, see test_scene
    assert summary["real_time_factor"] > 0
    assert summary["rrd"] == str(rrd)


@pytest.mark.slow
def test_scene_recording_reads_back(scene_run):
    _, rrd = scene_run
    s = summarize_rrd(rrd)
    assert "Pinhole" in s["world/camera/image"]
    assert "DepthImage" in s["world/camera/image/depth"]
    assert "Points3D" in s["world/camera/points"]
    assert "Transform3D" in s["world/camera"]
    bodies = [p for p in s if p.startswith("world/bodies/")]
    assert any("iiwa14_link4" in p for p in bodies) and any("lwr4_link4" in p for p in bodies)
    assert any("Transform3D" in s[p] and "timeline:sim_time" in s[p] for p in bodies)
    assert any(p.startswith("plots/") for p in s)


@pytest.mark.slow
def test_headless_run_saves_by_default(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "scenarios", "scene", "--duration", "0.2", "--resolution",
         "320x240", "--json"], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "out" / "scene.rrd").stat().st_size > 0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["scene", "--duration", "0"], "argument --duration: 0 s must be a positive number"),
        (["scene", "--duration", "-2"], "argument --duration: -2 s must be a positive number"),
        (["scene", "--duration", "abc"], "argument --duration: 'abc' is not a number (s)"),
        (["scene", "--physics-hz", "0"], "argument --physics-hz: 0 Hz must be a positive number"),
        (["scene", "--depth-hz", "-30"], "argument --depth-hz: -30 Hz must be a positive number"),
        (["scene", "--frobnicate"], "unrecognized arguments: --frobnicate"),
        (["scene", "--resolution", "800x600"],
         "argument --resolution: unknown resolution '800x600'; allowed: 640x480, 320x240"),
        (["scene", "--bone-units", "cm"], "argument --bone-units: invalid choice: 'cm'"),
        (["teleport"], "argument SCENARIO: invalid choice: 'teleport'"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert message in err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--physics-hz", "250"], "physics rate 250.0 Hz is below the allowed 500 Hz"),
        (["--camera-distance-m", "2.0"], "camera distance 2.0 m is outside the allowed 1.0-1.2 m"),
        (["--bone", "missing.stl", "--bone-units", "mm"], "mesh file not found: missing.stl"),
        (["--bone", "x.stl"], "--bone x.stl needs --bone-units; allowed: m, mm"),
        (["--save", "run.txt"], "--save run.txt: the file must end in .rrd"),
    ],
)
def test_bad_values_exit_2_with_one_line(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = _run(["scene", "--duration", "0.1", *argv], capsys)
    assert code == 2
    assert out == ""
    assert err == f"regassist scene: error: {message}\n"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["scene", "--save", "afile/s.rrd"], "--save afile/s.rrd: afile is a file, not a folder"),
        (["paper-sim", "--csv", "afile/p.csv"], "--csv afile/p.csv: afile is a file, not a folder"),
        (["paper-sim", "--png", "afile/p.png"], "--png afile/p.png: afile is a file, not a folder"),
        (["register", "--csv", "afile/r.csv"], "--csv afile/r.csv: afile is a file, not a folder"),
        (["calibrate", "--out", "afile/h.json"],
         "--out afile/h.json: afile is a file, not a folder"),
        (["export-scene", "--out", "afile/s.xml"],
         "--out afile/s.xml: afile is a file, not a folder"),
        (["export-scene", "--out", "adir.xml"], "--out adir.xml: is a folder; give a file path"),
        (["reproduce", "--out", "afile"], "--out afile: is a file, not a folder"),
        (["sweep", "scene", "--seeds", "0", "--out", "afile/sw"],
         "--out afile/sw: afile is a file, not a folder"),
        (["scene", "--save", "ro/s.rrd"], "--save ro/s.rrd: the folder ro is not writable"),
    ],
)
def test_an_output_path_that_cannot_be_written_is_refused_first(argv, message, capsys, tmp_path,
                                                                 monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("")
    (tmp_path / "adir.xml").mkdir()
    (tmp_path / "ro").mkdir()
    real = os.access  # root may write anywhere: the read-only folder is simulated
    monkeypatch.setattr(os, "access", lambda p, mode: Path(p).name != "ro" and real(p, mode))
    code, out, err = _run(argv, capsys)
    assert code == 2 and out == ""
    assert err == f"regassist {argv[0]}: error: {message}\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir.xml", "afile", "ro"]


def _write_stl_cube(path: Path, size: float) -> None:
    import numpy as np

    from sim.meshes import TriMesh, write_stl

    v = np.array([[x, y, z] for x in (0, size) for y in (0, size) for z in (0, size)], float)
    f = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
    write_stl(TriMesh(v, f, "cube"), path)


def test_corrupt_and_wrongly_scaled_meshes_exit_2(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "corrupt.stl").write_bytes(b"\x00" * 90)
    code, _, err = _run(["scene", "--bone", "corrupt.stl", "--bone-units", "m"], capsys)
    assert code == 2 and "cannot read mesh corrupt.stl" in err
    _write_stl_cube(tmp_path / "cube80.stl", 80.0)  # an 80 mm object written in millimetres
    code, _, err = _run(["scene", "--bone", "cube80.stl", "--bone-units", "m"], capsys)
    assert code == 2 and "--bone-units mm" in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_no_opengl_backend_exits_3(tmp_path):
    env = dict(os.environ, MUJOCO_GL="disabled")
    proc = subprocess.run(
        [sys.executable, "-m", "scenarios", "scene", "--duration", "0.1", "--json"],
        capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300)
    assert proc.returncode == 3
    assert proc.stdout == ""
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "no OpenGL backend for offscreen rendering" in proc.stderr
    assert "libegl1" in proc.stderr


@pytest.mark.parametrize("value", ["foo", "EGL", "glx"])
def test_a_bad_mujoco_gl_exits_3_with_one_line(value, tmp_path):
    env = dict(os.environ, MUJOCO_GL=value)
    proc = subprocess.run([sys.executable, "-m", "scenarios", "--help"], capture_output=True,
                          text=True, cwd=tmp_path, env=env, timeout=120)
    assert proc.returncode == 3 and proc.stdout == ""
    assert proc.stderr == (f"regassist: error: MUJOCO_GL={value!r} is not a rendering backend "
                           "both MuJoCo and dm_control accept; allowed: egl, osmesa, glfw or "
                           "disabled (or leave it unset to pick one)\n")


@pytest.mark.slow
def test_nan_stops_run_with_message_and_keeps_recording(tmp_path):
    rrd = tmp_path / "fail.rrd"
    proc = subprocess.run(
        [sys.executable, "-m", "scenarios", "scene", "--duration", "2", "--resolution",
         "320x240", "--save", str(rrd), "--inject-fault-at-s", "0.5", "--json"],
        capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert proc.returncode == 1
    assert proc.stdout == ""
    assert "physics diverged at t=0.500 s" in proc.stderr
    assert "recording so far kept" in proc.stderr
    s = summarize_rrd(rrd)
    assert "DepthImage" in s["world/camera/image/depth"]
    from scenarios.recording import rrd_times

    t = rrd_times(rrd, "world/camera/image/depth")
    assert 0.3 < t.max() <= 0.5


@pytest.mark.slow
def test_export_scene_is_self_contained(tmp_path, capsys):
    out = tmp_path / "export" / "scene.xml"
    code, stdout, err = _run(["export-scene", "--out", str(out), "--json"], capsys)
    assert code == 0, err
    summary = json.loads(stdout)
    assert summary["nmesh"] >= 2
    moved = tmp_path / "moved"
    (tmp_path / "export").rename(moved)  # nothing may point back into the repo
    model = mujoco.MjModel.from_xml_path(str(moved / "scene.xml"))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY,
                                                                "home"))
    for _ in range(500):
        mujoco.mj_step(model, data)
    assert all(w.number == 0 for w in data.warning)


def test_python_m_scenarios_is_the_same_command():
    proc = subprocess.run([sys.executable, "-m", "scenarios", "--help"], capture_output=True,
                          text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 0
    assert "scene" in proc.stdout and "export-scene" in proc.stdout


def test_readable_summary_prints_per_run_rows_as_a_table(capsys):
    from scenarios.common import emit_summary

    emit_summary({"scenario": "lab", "rtf": 1.23456,
                  "runs": [{"planner": "static", "los_m": 0.0123456, "latency_ms": None},
                           {"planner": "paper", "los_m": 0.25}]}, as_json=False)
    assert capsys.readouterr().out.splitlines() == [
        "scenario  lab",
        "rtf       1.235",
        "",
        "runs:",
        "  planner      static    paper",
        "  los_m       0.01235     0.25",
        "  latency_ms     None     None",
    ]


def test_set_up_objects_are_frozen_inside_and_handed_back_after_an_error():
    import gc

    from scenarios.common import set_up_objects_frozen

    # Python 3.12 starts with objects of its own frozen: there only the second half can run.
    clean = gc.get_freeze_count() == 0
    if clean:
        with pytest.raises(RuntimeError, match="inside"):
            with set_up_objects_frozen():
                assert gc.get_freeze_count() > 0
                raise RuntimeError("inside")
        assert gc.get_freeze_count() == 0
        gc.freeze()  # frozen by someone else: left frozen
    try:
        n = gc.get_freeze_count()
        with set_up_objects_frozen():
            assert gc.get_freeze_count() == n  # nothing more frozen
        assert gc.get_freeze_count() == n
    finally:
        if clean:
            gc.unfreeze()
