"""`regassist paper-sim`: outputs, bad input, determinism, and a robot-mode subset."""

from __future__ import annotations

import contextlib
import csv
import io
import json

import numpy as np
import pytest

from scenarios.cli import main
from scenarios.paper_sim import (
    PaperSimConfig,
    RobotModeConfig,
    RobotStudy,
    reduction,
    run_case,
    run_paper_sim,
)
from scenarios.recording import summarize_rrd


def _run(argv, capsys):
    """main()'s exit code, stdout, stderr (argparse errors exit through SystemExit)."""
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def _outputs(tmp_path, name):
    return ["--save", str(tmp_path / f"{name}.rrd"), "--csv", str(tmp_path / f"{name}.csv"),
            "--png", str(tmp_path / f"{name}.png")]


@pytest.fixture(scope="module")
def kinematic_run(tmp_path_factory):
    """One default `regassist paper-sim --json` run (the paper's full grid), shared below."""
    tmp = tmp_path_factory.mktemp("paper_sim")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["paper-sim", "--json", *_outputs(tmp, "k")])
    return code, tmp, buf.getvalue()


def test_kinematic_summary_lists_every_case_with_its_reduction(kinematic_run):
    code, tmp, out = kinematic_run
    assert code == 0
    lines = out.splitlines()
    assert len(lines) == 1
    summary = json.loads(lines[0])
    assert summary["mode"] == "kinematic"
    cases = summary["cases"]
    assert len(cases) == 4 * 3 * 3
    assert {"speed_ratio", "offset_deg", "planner", "min_angle_deg", "penetration_deg",
            "reduction"} <= set(cases[0])
    assert cases == run_paper_sim()["cases"]  # the CLI is the library
    for c in cases:
        if c["planner"] == "static":
            assert c["reduction"] == 0.0
    by = {(c["speed_ratio"], c["offset_deg"], c["planner"]): c for c in cases}
    # the paper's claims: > 2/3 reduction at 1.2x and 1.5x (non-head-on), smaller at 2x and 3x
    for ratio in (1.2, 1.5):
        for offset in (5.0, 10.0):
            assert by[(ratio, offset, "paper")]["reduction"] > 2 / 3
    for offset in (0.0, 5.0, 10.0):
        assert by[(3.0, offset, "paper")]["reduction"] < by[(1.2, offset, "paper")]["reduction"]
    assert summary["csv"] == str(tmp / "k.csv") and summary["png"] == str(tmp / "k.png")
    assert summary["rrd"] == str(tmp / "k.rrd")


def test_kinematic_outputs_csv_png_and_rrd(kinematic_run):
    code, tmp, _ = kinematic_run
    assert code == 0
    with (tmp / "k.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 36
    assert rows[0]["planner"] == "static" and float(rows[1]["reduction"]) > 0.8
    png = (tmp / "k.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    s = summarize_rrd(tmp / "k.rrd")
    assert "Transform3D" in s["world/camera"] and "Pinhole" in s["world/camera/image"]
    assert "LineStrips3D" in s["world/cone"] and "LineStrips3D" in s["world/line_of_sight"]
    assert "Points3D" in s["world/obstacle/point"]
    assert "Arrows3D" in s["world/escape/command"]
    angles = [p for p in s if p.startswith("plots/angle_")]
    assert len(angles) == 36 and all("Scalars" in s[p] for p in angles)


def test_kinematic_cli_runs_are_deterministic(tmp_path, capsys):
    argv = ["paper-sim", "--json", "--speed-ratios", "2", "--offsets-deg", "5"]
    first = json.loads(_run([*argv, *_outputs(tmp_path, "a")], capsys)[1])
    second = json.loads(_run([*argv, *_outputs(tmp_path, "b")], capsys)[1])
    assert first["cases"] == second["cases"]
    assert (tmp_path / "a.csv").read_text() == (tmp_path / "b.csv").read_text()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--speed-ratios", "1.2,0"], "argument --speed-ratios: speed ratio must be > 0, got 0"),
        (["--speed-ratios", "-1"], "argument --speed-ratios: speed ratio must be > 0, got -1"),
        (["--cone-apex-deg", "180"],
         "argument --cone-apex-deg: cone apex angle must be in (0, 180) deg, got 180"),
        (["--cone-apex-deg", "0"],
         "argument --cone-apex-deg: cone apex angle must be in (0, 180) deg, got 0"),
        (["--planners", "paper,fast"],
         "argument --planners: unknown planner 'fast'; allowed: greedy, paper, static"),
        (["--mode", "fast"],
         "argument --mode: invalid choice: 'fast' (choose from "),
        (["--ik", "qp"], "argument --ik: invalid choice: 'qp' (choose from "),
        (["--record-case", "9,5,paper"], "--record-case 9,5,paper is not one of the cases run"),
        (["--mode", "robot", "--obstacle-radius-m", "0.2"],
         "obstacle sphere radius 0.2 m is outside 0.005-0.05 m"),
    ],
)
def test_bad_input_is_one_line_naming_what_is_allowed_exit_2(args, message, tmp_path, capsys):
    code, out, err = _run(["paper-sim", *args, *_outputs(tmp_path, "x")], capsys)
    assert code == 2
    assert len(err.strip().splitlines()) == 1
    assert message in err
    if "--mode" in message:  # argparse lists the choices (quoted or not, by Python version)
        assert "kinematic" in err and "robot" in err
    if "--ik" in message:
        assert "mink" in err and "pinv" in err
    assert out == ""


# ------------------------------------------------------------------------------- robot mode
@pytest.mark.slow
def test_robot_mode_subset_meets_the_targets(tmp_path, capsys):
    """One non-head-on case on the simulated iiwa at 320x240 (the full grid is the benchmark's):
    reduction within 0.1 of kinematic mode, aim <= 0.5 deg, distance <= 5 mm, no violations."""
    code, out, err = _run(["paper-sim", "--mode", "robot", "--json", "--speed-ratios", "1.5",
                           "--offsets-deg", "5", "--planners", "static,paper",
                           "--resolution", "320x240", *_outputs(tmp_path, "r")], capsys)
    assert code == 0, err
    summary = json.loads(out)
    assert summary["mode"] == "robot" and summary["robot"]["resolution"] == "320x240"
    static, paper = summary["cases"]
    kin = PaperSimConfig()
    kin_red = reduction(run_case(kin, 1.5, 5.0, "paper").penetration_deg,
                        run_case(kin, 1.5, 5.0, "static").penetration_deg)
    assert static["min_angle_deg"] == pytest.approx(5.0, abs=0.05)  # the camera held still
    assert paper["reduction"] == pytest.approx(kin_red, abs=0.1)
    for c in (static, paper):
        assert c["aim_error_max_deg"] <= 0.5
        assert c["distance_error_max_mm"] <= 5.0
        assert c["joint_limit_violations"] == 0 and c["arm_contacts"] == 0
        assert c["false_detections"] == 0
        assert 0.0 < c["detection_latency_s"] < 0.2
    s = summarize_rrd(tmp_path / "r.rrd")
    assert "DepthImage" in s["world/camera/image/depth"]
    assert "LineStrips3D" in s["world/cone"] and "Points3D" in s["world/obstacle/point"]
    assert "Points3D" in s["world/obstacle/detected"]  # what the cone watch found
    assert any(p.startswith("world/bodies/") for p in s)
    assert "Scalars" in s["plots/aim_error_deg"]


@pytest.mark.slow
def test_robot_mode_is_deterministic_and_the_mink_variant_runs_it():
    config = PaperSimConfig(speed_ratios=(3.0,), offsets_deg=(10.0,))
    study = RobotStudy(config, RobotModeConfig(resolution=(320, 240)))
    try:
        r1 = study.run_case(3.0, 10.0, "paper")
        r2 = study.run_case(3.0, 10.0, "paper")
    finally:
        study.close()
    np.testing.assert_array_equal(r1.angle_deg, r2.angle_deg)
    np.testing.assert_array_equal(r1.camera_m, r2.camera_m)
    assert r1.robot_metrics() == r2.robot_metrics()
    mink = RobotStudy(config, RobotModeConfig(resolution=(320, 240), ik="mink"))
    try:
        m = mink.run_case(3.0, 10.0, "paper")
    finally:
        mink.close()
    assert m.ik_failures == 0 and m.joint_limit_violations == 0
    assert float(np.max(m.aim_error_deg)) <= 0.5
    assert m.min_angle_deg == pytest.approx(r1.min_angle_deg, abs=0.5)
