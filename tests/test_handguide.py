"""`regassist handguide` (issue 5): the scripted surgeon, the targets, the recording, bad input.

Runs without rendering where the test does not need depth (about 1-2 s each); the recording test
renders at 320x240 with a short profile.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from controllers.admittance import LIMIT_MARGIN_RAD, AdmittanceConfig
from scenarios import handguide as hg
from scenarios.cli import main
from scenarios.recording import summarize_rrd
from sim.scene import SceneConfig, build_scene
from sim.simulation import SimConfig, Simulation

SUMMARY_FIELDS = ("camera_rotation_deg", "target_linear_speed_max_mmps", "aim_error_deg_max",
                  "target_pixel_drift_max_px", "drift_after_release_deg",
                  "camera_speed_max_mmps", "joint_limit_violations")


def _cli(argv, capsys):
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def _summary(argv, capsys, tmp_path):
    code, out, err = _cli(["handguide", "--no-render", "--json", "--save",
                           str(tmp_path / "run.rrd"), *argv], capsys)
    assert code == 0, err
    return json.loads(out)


@pytest.fixture(scope="module")
def lab():
    return build_scene(SceneConfig(with_lwr4=False))


@pytest.fixture(scope="module")
def projected_trace(lab):
    sim = Simulation(lab, SimConfig(render=False, interpolate_commands=True))
    run = hg.Run(hg.load_profile("default"), AdmittanceConfig())
    return hg.simulate(sim, run).arrays(), run


# ----------------------------------------------------------------------------- targets
@pytest.mark.slow
def test_projected_default_profile_meets_the_targets(capsys, tmp_path):
    s = _summary([], capsys, tmp_path)
    for k in SUMMARY_FIELDS:
        assert k in s
    assert s["mode"] == "projected" and s["profile"] == "default"
    assert s["camera_rotation_deg"] >= 10.0
    assert s["target_linear_speed_max_mmps"] <= 5.0
    assert s["aim_error_deg_max"] <= 1.0
    assert s["drift_after_release_deg"] <= 0.1
    assert s["camera_speed_max_mmps"] <= 250.0
    assert s["joint_limit_violations"] == 0
    assert not s["target_left_view"]


@pytest.mark.slow
def test_free_mode_loses_the_target_for_the_same_push(capsys, tmp_path):
    s = _summary(["--mode", "free"], capsys, tmp_path)
    assert s["target_left_view"]
    assert s["target_displacement_max_mm"] > 100.0  # F is carried away with the camera
    assert s["aim_error_deg_max"] > 20.0


@pytest.mark.slow
def test_hands_off_with_default_noise_and_bias_does_not_move(capsys, tmp_path):
    s = _summary(["--profile", "hands_off", "--hold-s", "10"], capsys, tmp_path)
    assert s["sim_time_s"] == pytest.approx(11.0)
    assert s["camera_rotation_deg"] <= 0.05
    assert s["drift_after_release_deg"] <= 0.05  # the 10 s after the calibration


def test_projected_f_is_still_while_pushing(projected_trace):
    tr, run = projected_trace
    pushing = np.any(tr["tau_true"] != 0.0, axis=1)
    moving = pushing & (np.linalg.norm(tr["qdot_motion"], axis=1) > 0.05)
    assert moving.sum() > 100  # the camera really turns
    assert np.median(tr["target_speed"][moving]) < 0.5e-3  # [m/s]
    assert tr["target_speed"].max() < 5e-3
    assert tr["target_offset"].max() < 1e-3


def test_release_stops_the_motion_within_one_tick(projected_trace):
    tr, run = projected_trace
    force = np.any(tr["tau_true"] != 0.0, axis=1)
    last = np.flatnonzero(force)[-1]  # the last tick with a force on the arm
    # tick last+1 has no force; its command was made before it, from sensors that still saw
    # the force; from tick last+2 on (sensors after a force-free tick) the hands command nothing
    assert np.any(tr["qdot_hands"][: last + 1])
    assert not np.any(tr["qdot_hands"][last + 2:])
    # what is left is the F-hold feedback pulling F's origin (<= 0.25 mm off) back: tiny
    assert np.abs(tr["qdot_motion"][last + 2:]).max() < 2e-3  # [rad/s]
    after = tr["t"] > tr["t"][last] + 0.1
    assert tr["camera_speed"][after].max() < 1e-3  # [m/s]: the camera has stopped


@pytest.mark.slow
def test_a_push_toward_a_joint_limit_stops_at_it(lab):
    sim = Simulation(lab, SimConfig(render=False, interpolate_commands=True))
    run = hg.Run(hg.load_profile("wrist_to_limit"), AdmittanceConfig(mode="free"), hold_s=0.5)
    tr = hg.simulate(sim, run).arrays()
    hi = sim.arms["iiwa"].limits[:, 1]
    assert tr["locked"][:, 5].any()  # joint 6 reached its stop
    assert tr["q"][:, 5].max() <= hi[5] - LIMIT_MARGIN_RAD + math.radians(0.5)
    s = hg.summarize(hg.Trace(**{k: list(v) for k, v in tr.items()}), run,
                     sim.arms["iiwa"].limits)
    assert s["joint_limit_violations"] == 0


# ----------------------------------------------------------------------------- recording
@pytest.mark.slow
def test_recording_has_arms_arrows_plots_and_depth(capsys, tmp_path):
    prof = tmp_path / "short.json"
    prof.write_text(json.dumps({"name": "short", "pushes": [
        {"link": "link4", "start_s": 0.0, "duration_s": 0.6, "force_world_n": [0, 20, 0],
         "point_link_m": [0, 0, 0.1], "ramp_s": 0.2}]}))
    rrd = tmp_path / "hg.rrd"
    code, out, err = _cli(["handguide", "--profile", str(prof), "--resolution", "320x240",
                           "--calibration-s", "0.5", "--hold-s", "0.3", "--save", str(rrd),
                           "--json"], capsys)
    assert code == 0, err
    s = json.loads(out)
    assert s["profile"] == "short" and s["frames_rendered"] > 0
    r = summarize_rrd(rrd)
    assert "Arrows3D" in r["world/hands/forces"]
    assert "DepthImage" in r["world/camera/image/depth"]
    assert "Scalars" in r["plots/tau_ext_j1_nm"] and "Scalars" in r["plots/qdot_cmd_j7_rad_s"]
    assert any(p.startswith("world/bodies/iiwa14_link4") and "Transform3D" in r[p] for p in r)


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("value, message", [
    ("0.1,0.1,-1,0.1,0.1,0.1,0.1",
     "admittance[2] = -1.0 rad/(N*m*s) must be a finite number >= 0"),
    ("0.1,0.1,0.1,nan,0.1,0.1,0.1",
     "admittance[3] = nan rad/(N*m*s) must be a finite number >= 0"),
    ("0.1,inf,0.1,0.1,0.1,0.1,0.1",
     "admittance[1] = inf rad/(N*m*s) must be a finite number >= 0"),
    ("0.1,0.1", "admittance needs 7 values (one per joint), got 2"),
    ("0.1,abc,0.1,0.1,0.1,0.1,0.1", "admittance[1] = 'abc' is not a number (rad/(N*m*s))"),
])
def test_bad_admittance_is_a_one_line_error(capsys, value, message):
    with pytest.raises(SystemExit) as exc:
        main(["handguide", "--admittance", value])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err == f"regassist handguide: error: argument --admittance: {message}\n"


# The CLI wraps these messages as `regassist handguide: error: <message>`; the messages are
# checked by containment because scenarios/cli.py currently repr()-quotes them (reported).
def _profile_error(capsys, tmp_path, text):
    path = tmp_path / "p.json"
    path.write_text(text)
    code, out, err = _cli(["handguide", "--no-render", "--profile", str(path), "--save",
                           str(tmp_path / "x.rrd")], capsys)
    assert code == 2 and out == ""
    assert err.count("\n") == 1
    return err, path


def test_unknown_link_in_a_profile(capsys, tmp_path):
    err, _ = _profile_error(capsys, tmp_path, json.dumps({"pushes": [
        {"link": "link9", "start_s": 0, "duration_s": 1, "force_world_n": [0, 1, 0]}]}))
    assert ("unknown link 'link9' in push profile; allowed: link1, link2, link3, link4, link5, "
            "link6, link7") in err


def test_malformed_profiles(capsys, tmp_path):
    err, path = _profile_error(capsys, tmp_path, "{not json")
    assert f"push profile {path} is not valid JSON" in err
    err, path = _profile_error(capsys, tmp_path, json.dumps({"pushes": [
        {"link": "link4", "start_s": 0, "force_world_n": [0, 1, 0]}]}))
    assert f"{path}: pushes[0]: missing field 'duration_s'" in err
    err, path = _profile_error(capsys, tmp_path, json.dumps({"pushes": [
        {"link": "link4", "start_s": 0, "duration_s": 1, "force_world_n": [0, 1]}]}))
    assert f"{path}: pushes[0].force_world_n must be 3 finite numbers, got [0, 1]" in err


def test_unknown_profile_name(capsys):
    code, out, err = _cli(["handguide", "--profile", "wobble"], capsys)
    assert code == 2 and err.count("\n") == 1
    message = (f"unknown push profile 'wobble'; allowed: {', '.join(hg.profile_names())} or a "
               "path to a .json file")
    assert message in err
    with pytest.raises(ValueError) as exc:
        hg.load_profile("wobble")
    assert str(exc.value) == message


def test_shipped_profiles_load():
    assert {"default", "hands_off", "wrist_to_limit"} <= set(hg.profile_names())
    for name in hg.profile_names():
        hg.load_profile(name)
