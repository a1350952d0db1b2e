"""`regassist reproduce` at reduced size produces its files."""

import json
import subprocess
import sys

import pytest


@pytest.mark.slow
def test_reproduce_reduced(tmp_path):
    out = tmp_path / "repro"
    proc = subprocess.run(
        [sys.executable, "-m", "scenarios", "reproduce", "--out", str(out), "--speeds", "0.4",
         "--jobs", "1", "--json"], capture_output=True, text=True, cwd=tmp_path, timeout=900)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)  # one JSON line, nothing else on stdout
    assert summary["lab_runs"] == 1
    for name in ("figure3.png", "figure3.csv", "figure5.png", "REPORT.md", "handeye.json",
                 "lab_0.4mps.rrd", "lab_0.4mps.json"):
        assert (out / name).stat().st_size > 0, name
    report = (out / "REPORT.md").read_text()
    assert "| 1.2 | 0 | paper |" in report and "| 0.4 | paper |" in report


def test_reproduce_bad_speeds(capsys):
    from scenarios.cli import main

    assert main(["reproduce", "--speeds", "0.1,2"]) == 2
    assert "--speeds '0.1,2': each speed must be in (0, 1] m/s" in capsys.readouterr().err
