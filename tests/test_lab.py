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
    for r in runs.values():
        assert r["arm_contacts"] == 0 and r["joint_limit_violations"] == 0
        assert r["registration_error_mm_median"] < 2.0
        assert r["los_distance_mean_m"] is not None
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
