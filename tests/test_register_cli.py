"""`regassist calibrate` and `regassist register`: summaries, files, and one-line errors."""

import csv
import json

import numpy as np
import pytest
from conftest import BONES_DIR

from perception.handeye import load_handeye
from scenarios.cli import main
from scenarios.recording import BONE_REGISTERED, summarize_rrd
from sim.meshes import TriMesh, load_mesh, write_stl
from sim.scene import PHANTOM_PARTS

SUMMARY_FIELDS = {"success_rate", "tre_mm_median", "tre_mm_p95", "rotation_deg_median",
                  "translation_mm_median", "false_accept_rate", "crop_ms_median",
                  "features_ms_median", "coarse_ms_median", "fine_ms_median"}


def _run(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse errors exit from parse_args
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="module")
def handeye(tmp_path_factory):
    """A quick calibration (6 poses, 320x240, no noise) shared by the register runs."""
    tmp = tmp_path_factory.mktemp("cal")
    path = tmp / "handeye.json"
    code = main(["calibrate", "--poses", "6", "--resolution", "320x240", "--noise", "none",
                 "--out", str(path), "--save", str(tmp / "cal.rrd"), "--json"])
    assert code == 0
    return path


def test_calibrate_saves_an_accurate_X(handeye):
    result = load_handeye(handeye)
    assert result.n_poses == 6
    meta = result.metadata
    # measured: 0.13 mm / 0.006 deg with 12 poses at 640x480; 6 poses at 320x240 stay well
    # inside the issue's 0.5 mm / 0.1 deg (noise-free) target
    assert meta["true_error_mm"] < 0.5 and meta["true_error_deg"] < 0.1
    assert "refinement" in meta and len(meta["closed_form_T_E_C"]) == 4


def test_calibrate_rejects_too_few_poses(capsys, tmp_path):
    code, out, err = _run(["calibrate", "--poses", "2", "--out", str(tmp_path / "x.json")],
                          capsys)
    assert code == 2 and out == ""
    assert err == ("regassist calibrate: error: argument --poses: --poses 2: hand-eye needs at "
                   "least 3 poses\n")


@pytest.fixture(scope="module")
def study(handeye, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("study")
    rrd = tmp / "register.rrd"
    import io
    from contextlib import redirect_stdout

    buf = io.StringIO()
    with redirect_stdout(buf):
        code = main(["register", "--trials", "6", "--decoys", "3", "--resolution", "320x240",
                     "--handeye", str(handeye), "--save", str(rrd), "--json"])
    return code, buf.getvalue(), rrd


def test_register_summary_has_the_issue_fields(study):
    code, out, rrd = study
    assert code == 0
    lines = out.splitlines()
    assert len(lines) == 1
    s = json.loads(lines[0])
    assert SUMMARY_FIELDS <= set(s)
    assert s["trials"] == 6 and s["decoys"] == 3
    assert s["success_rate"] == 1.0
    assert s["false_accept_rate"] == 0.0 and s["decoy_rejection_rate"] == 1.0
    assert s["tre_mm_median"] < 1.0 and s["tre_mm_p95"] < 1.5
    assert s["rotation_deg_median"] < 1.5
    assert s["error_frame"].startswith("camera")


def test_register_writes_the_trial_csv_and_recording(study):
    _, out, rrd = study
    s = json.loads(out)
    with open(s["csv"], newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["kind"] for r in rows] == ["bone"] * 6 + ["sphere", "box", "removed"]
    assert all(r["verdict"] == "accepted" for r in rows[:6])
    assert all(r["verdict"] == "rejected" for r in rows[6:])
    assert all(float(r["tre_mm"]) < 1.5 for r in rows[:6])
    ents = summarize_rrd(rrd)
    assert "Mesh3D" in ents[BONE_REGISTERED] and "Transform3D" in ents[BONE_REGISTERED]
    assert "Points3D" in ents["world/camera/points"]
    assert any(p.startswith("plots/tre_mm") for p in ents)


# --------------------------------------------------------------------------------------------
# Bad input: one line on stderr, exit 2


def _meshes(tmp):
    femur = load_mesh(PHANTOM_PARTS["femur"], "m")
    (tmp / "empty.stl").write_bytes(b"")
    (tmp / "garbage.stl").write_bytes(bytes(range(256)) + b"x" * 44)
    write_stl(TriMesh(femur.vertices_m, femur.faces[:-10], "open"), tmp / "open.stl")
    write_stl(TriMesh(femur.vertices_m * 1000.0, femur.faces, "mm"), tmp / "femur_mm.stl")
    (tmp / "bad_he.json").write_text('{"format": 1}')


BAD = [
    (["--trials", "0"], "argument --trials: 0 must be an integer >= 1"),
    (["--bone", "{tmp}/nope.stl", "--bone-units", "m"], "mesh file not found: {tmp}/nope.stl"),
    (["--bone", "{tmp}/empty.stl", "--bone-units", "m"],
     "cannot read mesh {tmp}/empty.stl: file too short for a binary STL (0 bytes, need at least "
     "84)"),
    (["--bone", "{tmp}/garbage.stl", "--bone-units", "m"], "cannot read mesh {tmp}/garbage.stl:"),
    (["--bone", "{tmp}/open.stl", "--bone-units", "m"],
     "mesh {tmp}/open.stl is not a closed manifold surface (16 open or non-manifold edges); "
     "repair it (e.g. fill holes) before use"),
    (["--bone", "{tmp}/femur_mm.stl", "--bone-units", "m"],
     "mesh {tmp}/femur_mm.stl is 111.5 m across in units 'm'; a bone must be 0.02-0.6 m across; "
     "did you mean --bone-units mm?"),
    (["--bone", "{tmp}/femur_mm.stl"],
     "--bone {tmp}/femur_mm.stl needs --bone-units; allowed: m, mm"),
    (["--roi-offset-m", "0", "0", "0.5"], "the region of interest (centre "),
    (["--roi-half-size-m", "0.03"],
     "only 2 points remain in the region of interest after removing the table (need at least "
     "100); enlarge the region or check the bone is in view"),
    (["--handeye", "{tmp}/bad_he.json"],
     "hand-eye file '{tmp}/bad_he.json': field 'format' must be 'regassist.handeye/1', got 1"),
    (["--yaw-range-deg", "200"], "argument --yaw-range-deg: --yaw-range-deg 200: allowed 0-180 "
                                 "deg"),
    (["--parts", "femur,knee"],
     "--parts 'femur,knee': allowed parts are femur, tibia (comma-separated, each once)"),
    (["--csv", "{tmp}/x.txt"], "--csv {tmp}/x.txt: the file must end in .csv"),
]


@pytest.mark.parametrize("extra,message", BAD, ids=[str(i) for i in range(len(BAD))])
def test_bad_input_is_one_line_and_exit_2(extra, message, handeye, tmp_path, capsys):
    _meshes(tmp_path)
    extra = [a.replace("{tmp}", str(tmp_path)) for a in extra]
    message = message.replace("{tmp}", str(tmp_path))
    he = [] if "--handeye" in extra else ["--handeye", str(handeye)]
    code, out, err = _run(["register", "--trials", "1", "--resolution", "320x240", *he,
                           "--save", str(tmp_path / "r.rrd"), *extra], capsys)
    assert code == 2 and out == ""
    assert err.count("\n") == 1
    assert err.startswith(f"regassist register: error: {message}")
    if not message.endswith((":", "(centre ")):
        assert err == f"regassist register: error: {message}\n"


@pytest.mark.slow
def test_register_calibrates_at_start_up_without_a_handeye_file(tmp_path, capsys):
    code, out, _ = _run(["register", "--trials", "1", "--decoys", "0", "--resolution",
                         "320x240", "--handeye", str(tmp_path / "none.json"),
                         "--save", str(tmp_path / "r.rrd"), "--json"], capsys)
    assert code == 0
    s = json.loads(out)
    assert s["handeye"] == "calibrated at start-up (12 poses)" and s["success_rate"] == 1.0


@pytest.mark.slow
@pytest.mark.skipif(not BONES_DIR.is_dir(), reason=f"no real bone meshes in {BONES_DIR}")
def test_register_study_on_the_real_femur(handeye, tmp_path, capsys):
    code, out, _ = _run(["register", "--trials", "5", "--decoys", "2", "--bone",
                         str(BONES_DIR / "lenhart2015_R_distal_femur.ply"), "--bone-units", "m",
                         "--handeye", str(handeye), "--save", str(tmp_path / "r.rrd"),
                         "--json"], capsys)
    assert code == 0
    s = json.loads(out)
    assert s["success_rate"] == 1.0 and s["false_accept_rate"] == 0.0
    assert s["tre_mm_median"] < 0.5  # the phantom's median is 0.2-0.3 mm (docs/registration.md)
    assert np.isfinite(s["total_ms_median"])
