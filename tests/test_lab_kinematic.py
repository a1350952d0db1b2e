"""The ideal-camera model of the lab crossing (scenarios.lab_kinematic)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.escape import angle_between_deg
from scenarios.lab_kinematic import LabKinematicConfig, compare, run_crossing


def test_static_camera_sees_the_straight_crossing_geometry():
    # The tip's line crosses the line of sight at right angles: its distance is |s| along the
    # line, so over |s| <= r (uniform in time) the mean is r / 2 and the minimum ~0.
    cfg = LabKinematicConfig(speed_mps=0.2)
    c = run_crossing(cfg, "static")
    r = cfg.crossing_radius_m
    assert r == pytest.approx(0.25 * math.tan(math.radians(15.0)))
    assert c.los_tip_distance_mean_m == pytest.approx(r / 2, rel=0.01)
    assert c.los_tip_distance_min_m <= cfg.speed_mps * cfg.dt_s
    # The tool sphere (0.04 m) sits on the tip, so it cuts the line of sight mid-crossing.
    assert c.los_distance_min_m == 0.0
    assert np.all(c.los_m <= c.tip_m)
    assert not c.reacting.any()
    assert np.all(c.camera_m == c.camera_m[0])


def test_offset_is_the_static_minimum():
    cfg = LabKinematicConfig(speed_mps=0.2, crossing_offset_m=0.08)
    c = run_crossing(cfg, "static")
    assert c.los_tip_distance_min_m == pytest.approx(0.08, abs=1e-6)
    # The sphere's centre is r above the tip; with the view tilted 30 deg from the vertical that
    # brings it r sin 30 deg nearer the line (the offset is toward the line's lower side), and
    # its surface is r nearer still.
    r = cfg.tool_radius_m
    expected = 0.08 - r * math.sin(math.radians(cfg.view_tilt_deg)) - r
    assert c.los_distance_min_m == pytest.approx(expected, abs=1e-6)


def test_camera_stays_on_its_sphere_at_no_more_than_its_speed():
    cfg = LabKinematicConfig(speed_mps=0.1)
    c = run_crossing(cfg, "paper")
    radius = np.linalg.norm(c.camera_m, axis=1)
    assert np.allclose(radius, cfg.camera_distance_m, atol=1e-9)
    steps = [angle_between_deg(u, v) for u, v in zip(c.camera_m[:-1], c.camera_m[1:],
                                                        strict=True)]
    assert max(steps) <= cfg.camera_speed_dps * cfg.dt_s * (1 + 1e-6)
    assert max(steps) > 0.9 * cfg.camera_speed_dps * cfg.dt_s  # it does run at full speed


def test_reacts_only_once_the_tool_is_in_the_cone():
    cfg = LabKinematicConfig(speed_mps=0.1)
    c = run_crossing(cfg, "paper")
    first = int(np.flatnonzero(c.reacting)[0])
    # Before the first reaction the camera has not moved, so the cone is the start cone: the
    # tool sphere (centre r above the tip) is outside it one step before and inside it then.
    a0 = c.camera_m[0]
    half = math.radians(cfg.cone_half_angle_deg)

    def tool_gap_rad(j: int) -> float:
        # Angle of the sphere's centre from the axis minus the sphere's angular radius.
        t = c.t_s[j]
        tilt = math.radians(cfg.view_tilt_deg)
        a_hat = np.array([-math.sin(tilt), 0.0, math.cos(tilt)])
        along = np.array([0.0, 1.0, 0.0])
        s0 = -(cfg.crossing_radius_m + cfg.tool_radius_m + 0.05)
        centre = (cfg.crossing_height_m * a_hat + (s0 + cfg.speed_mps * t) * along
                  + np.array([0.0, 0.0, cfg.tool_radius_m]))
        d = float(np.linalg.norm(centre))
        ang = math.radians(angle_between_deg(a0, centre))
        return ang - math.asin(cfg.tool_radius_m / d) - half

    assert tool_gap_rad(first - 1) > 0.0
    assert tool_gap_rad(first) < 0.0


def test_reaction_delay_shifts_the_first_reaction():
    t0 = run_crossing(LabKinematicConfig(speed_mps=0.1), "paper")
    t1 = run_crossing(LabKinematicConfig(speed_mps=0.1, reaction_delay_s=0.05), "paper")
    first = [c.t_s[np.flatnonzero(c.reacting)[0]] for c in (t0, t1)]
    assert first[1] - first[0] == pytest.approx(0.05, abs=0.0021)


def test_more_camera_speed_helps_a_slow_crossing():
    slow = compare(LabKinematicConfig(speed_mps=0.1, camera_speed_dps=5.0))["paper"]["ratio"]
    fast = compare(LabKinematicConfig(speed_mps=0.1, camera_speed_dps=15.0))["paper"]["ratio"]
    assert 1.0 < slow < fast


@pytest.mark.parametrize("key", ["ratio", "tip_ratio"])
def test_the_advantage_shrinks_with_obstacle_speed(key):
    ratios = [compare(LabKinematicConfig(speed_mps=v))["paper"][key] for v in (0.1, 0.4)]
    assert ratios[0] > 1.8  # slow: the camera keeps ahead (tip: 2.2x measured)
    assert 1.0 < ratios[1] < ratios[0]


def test_ratio_ranges_cover_each_delay():
    from scenarios.lab_kinematic import METRICS, paper_ratio_ranges

    delays = (0.0, 0.03)
    ranges = paper_ratio_ranges(0.2, delays)
    assert tuple(ranges) == METRICS
    base = run_crossing(LabKinematicConfig(speed_mps=0.2), "static")
    for metric, (lo, hi) in ranges.items():
        each = [getattr(run_crossing(LabKinematicConfig(speed_mps=0.2, reaction_delay_s=d),
                                     "paper"), metric) / getattr(base, metric) for d in delays]
        assert (lo, hi) == (min(each), max(each))


@pytest.mark.parametrize(("field", "value", "message"), [
    ("speed_mps", -0.1, "speed_mps -0.1 is not allowed; allowed: > 0 [m/s]"),
    ("crossing_height_m", 1.2,
     "crossing_height_m 1.2 is not allowed; allowed: in (0, camera_distance_m) [m]"),
    ("reaction_delay_s", float("nan"), "reaction_delay_s nan is not allowed; allowed: >= 0 [s]"),
    ("dt_s", 0.0, "dt_s 0.0 is not allowed; allowed: in (0, 0.05] [s]"),
])
def test_bad_configuration_names_the_value(field, value, message):
    with pytest.raises(ValueError) as err:
        LabKinematicConfig(**{field: value})
    assert str(err.value) == message


def test_unknown_planner_lists_the_choices():
    with pytest.raises(ValueError, match="allowed"):
        run_crossing(LabKinematicConfig(), "sideways")


def test_lab_ideal_cli_prints_both_planners(capsys):
    import json

    from scenarios.cli import main

    assert main(["lab-ideal", "--obstacle-speed", "0.1", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    runs = {r["planner"]: r for r in summary["runs"]}
    assert runs["static"]["ratio"] == 1.0
    assert runs["paper"]["ratio"] == pytest.approx(
        compare(LabKinematicConfig(speed_mps=0.1))["paper"]["ratio"])


def test_lab_ideal_cli_refuses_a_crossing_beyond_the_camera(capsys):
    from scenarios.cli import main

    assert main(["lab-ideal", "--crossing-height-m", "1.5"]) == 2
    assert capsys.readouterr().err.strip() == (
        "regassist lab-ideal: error: --crossing-height-m 1.5 is not allowed; allowed: in "
        "(0, --camera-distance-m) [m]")


def test_lab_ideal_sweeps_and_a_bad_grid_stops_before_any_run(tmp_path, capsys):
    import csv

    from scenarios.cli import main

    out = tmp_path / "ideal"
    assert main(["sweep", "lab-ideal", "--out", str(out), "--obstacle-speeds", "0.1,0.4",
                 "--grid", "reaction-delay-s=0,0.03", "--json"]) == 0
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert sorted((r["obstacle-speed"], r["planner"]) for r in rows) == [
        ("0.1", "paper")] * 2 + [("0.1", "static")] * 2 + [("0.4", "paper")] * 2 + [
        ("0.4", "static")] * 2
    assert (out / "summary.txt").read_text().splitlines()[0] == (
        "ratio against obstacle-speed (mean [min, max] over reaction-delay-s; n runs)")
    capsys.readouterr()
    bad = tmp_path / "bad"
    assert main(["sweep", "lab-ideal", "--out", str(bad), "--grid",
                 "crossing-height-m=0.25,2.0"]) == 2
    assert "--crossing-height-m 2.0 is not allowed" in capsys.readouterr().err
    assert not (bad / "results.csv").exists() or not (bad / "results.csv").read_text().strip()
