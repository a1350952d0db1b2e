"""Paper Figure 3 simulation, kinematic mode (DESIGN.md §4)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from controllers.escape import angle_between_deg
from scenarios.paper_sim import PaperSimConfig, reduction, run_case, run_paper_sim

CONFIG = PaperSimConfig()


@pytest.mark.parametrize("offset_deg", [0.0, 5.0, 10.0])
def test_static_geometry_follows_the_definition(offset_deg):
    ratio = 1.5
    res = run_case(CONFIG, ratio, offset_deg, "static")
    step_arc_deg = ratio * CONFIG.camera_speed_dps / CONFIG.rate_hz
    # obstacle on its sphere, on a great circle, at constant angular speed
    np.testing.assert_allclose(np.linalg.norm(res.obstacle_m, axis=1), 0.25, rtol=1e-14)
    steps = [
        angle_between_deg(p, q)
        for p, q in zip(res.obstacle_m[:-1], res.obstacle_m[1:], strict=True)
    ]
    np.testing.assert_allclose(steps, step_arc_deg, rtol=1e-9)
    # starts >= 40 deg before the closest approach, stops >= 40 deg after, rounded to one step
    assert -40.0 - step_arc_deg < res.obstacle_arc_deg[0] <= -40.0
    assert 40.0 <= res.obstacle_arc_deg[-1] < 40.0 + step_arc_deg
    # closest approach angle equals the offset; the camera never moves
    assert res.min_angle_deg == pytest.approx(offset_deg, abs=1e-12)
    assert float(np.min(np.abs(res.obstacle_arc_deg))) == 0.0
    np.testing.assert_array_equal(res.camera_m, np.tile([0.0, 0.0, 1.1], (len(res.t_s), 1)))
    np.testing.assert_allclose(np.diff(res.t_s), 0.01, atol=1e-12)
    assert res.t_s[0] == 0.0
    assert res.penetration_deg == pytest.approx(15.0 - offset_deg, abs=1e-12)


def test_static_penetration_at_offset_zero_is_exactly_the_half_angle():
    for ratio in CONFIG.speed_ratios:
        res = run_case(CONFIG, ratio, 0.0, "static")
        assert res.min_angle_deg == 0.0
        assert res.penetration_deg == 15.0


def test_in_cone_flags_match_the_angle_and_the_camera_holds_outside():
    res = run_case(CONFIG, 1.2, 5.0, "paper")
    np.testing.assert_array_equal(res.in_cone, res.angle_deg < 15.0)  # |b| = 0.25 < |a| = 1.1
    first = int(np.argmax(res.in_cone))
    assert first > 0
    np.testing.assert_array_equal(
        res.camera_m[: first + 1], np.tile(res.camera_m[0], (first + 1, 1))
    )
    moved = [
        angle_between_deg(p, q) for p, q in zip(res.camera_m[:-1], res.camera_m[1:], strict=True)
    ]
    moved = np.array(moved)
    # never faster than 15 deg/s, and holding exactly while the obstacle is outside the cone
    assert np.all(moved <= 15.0 / 100.0 + 1e-12)
    np.testing.assert_array_equal(moved[~res.in_cone[:-1]], 0.0)
    assert np.all(moved[res.in_cone[:-1]] > 0.0)
    np.testing.assert_allclose(np.linalg.norm(res.camera_m, axis=1), 1.1, rtol=1e-12)


def test_head_on_entry_uses_the_documented_sideways_turn():
    """Offset 0 enters head-on (k_b = n_hat = +y): k_a = k_b turned about +a by alpha."""
    ratio = 2.0
    res = run_case(CONFIG, ratio, 0.0, "paper")
    first = int(np.argmax(res.in_cone))
    step = res.camera_m[first + 1] - res.camera_m[first]
    alpha = math.acos(1.0 / ratio)
    # k_a is perpendicular to a here, so the camera moves the full 15 deg/s x 0.01 s
    assert angle_between_deg(res.camera_m[first], res.camera_m[first + 1]) == pytest.approx(
        0.15, rel=1e-12
    )
    # the chord's horizontal part points exactly along (cos alpha, sin alpha)
    np.testing.assert_allclose(
        step[:2] / np.linalg.norm(step[:2]), [math.cos(alpha), math.sin(alpha)], atol=1e-12
    )


def test_planners_reduce_penetration_at_ratio_1_2():
    for offset in CONFIG.offsets_deg:
        static = run_case(CONFIG, 1.2, offset, "static").penetration_deg
        for planner in ("paper", "greedy"):
            pen = run_case(CONFIG, 1.2, offset, planner).penetration_deg
            assert pen < static, (planner, offset, pen, static)
        # the paper's claim for slow-ish obstacles: more than 2/3 reduction
        assert reduction(run_case(CONFIG, 1.2, offset, "paper").penetration_deg, static) > 2 / 3


def test_paper_planner_results_at_ratio_1_2_match_the_recorded_numbers():
    """Regression values measured with this implementation (see the report / docs)."""
    expected_min_angle_deg = {0.0: 12.4070, 5.0: 14.4522, 10.0: 14.8775}
    for offset, expected in expected_min_angle_deg.items():
        res = run_case(CONFIG, 1.2, offset, "paper")
        assert res.min_angle_deg == pytest.approx(expected, abs=1e-4)


def test_runs_are_deterministic():
    r1 = run_case(CONFIG, 1.5, 5.0, "paper")
    r2 = run_case(CONFIG, 1.5, 5.0, "paper")
    for name in ("t_s", "angle_deg", "camera_m", "obstacle_m", "in_cone"):
        np.testing.assert_array_equal(getattr(r1, name), getattr(r2, name))
    assert r1.min_angle_deg == r2.min_angle_deg


def test_run_paper_sim_summary_and_reduction_rules():
    config = PaperSimConfig(speed_ratios=(2.0,), offsets_deg=(0.0, 10.0), cone_apex_deg=16.0)
    out = run_paper_sim(config)
    json.dumps(out)  # JSON-ready (None -> null)
    assert out["config"]["speed_ratios"] == [2.0]
    cases = {(c["offset_deg"], c["planner"]): c for c in out["cases"]}
    assert len(out["cases"]) == 6
    # offset 0: the static camera is penetrated by the half-angle (8 deg) and its reduction is 0
    assert cases[(0.0, "static")]["penetration_deg"] == 8.0
    assert cases[(0.0, "static")]["reduction"] == 0.0
    paper = cases[(0.0, "paper")]
    assert paper["reduction"] == pytest.approx(1.0 - paper["penetration_deg"] / 8.0)
    # offset 10 > half-angle 8: no static penetration, reduction undefined -> None for everyone
    for planner in ("static", "paper", "greedy"):
        assert cases[(10.0, planner)]["penetration_deg"] == 0.0
        assert cases[(10.0, planner)]["reduction"] is None
        assert cases[(10.0, planner)]["time_in_cone_s"] == 0.0


def test_static_baseline_is_run_even_if_not_listed():
    config = PaperSimConfig(speed_ratios=(3.0,), offsets_deg=(5.0,), planners=("paper",))
    out = run_paper_sim(config)
    (case,) = out["cases"]
    assert case["planner"] == "paper"
    assert case["reduction"] == pytest.approx(1.0 - case["penetration_deg"] / 10.0)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"rate_hz": 0.0}, "rate_hz must be > 0, got 0.0"),
        ({"speed_ratios": (1.2, 0.0)}, "speed ratio must be > 0, got 0.0"),
        ({"planners": ("paper", "x")}, "unknown planner 'x'; allowed: greedy, paper, static"),
        ({"cone_apex_deg": 180.0}, "cone_apex_deg must be in (0, 180), got 180.0"),
        ({"cone_apex_deg": 0.0}, "cone_apex_deg must be in (0, 180), got 0.0"),
        ({"offsets_deg": (90.0,)}, "offset_deg must be in [0, 90), got 90.0"),
        ({"offsets_deg": (-1.0,)}, "offset_deg must be in [0, 90), got -1.0"),
        ({"camera_speed_dps": -15.0}, "camera_speed_dps must be > 0, got -15.0"),
        ({"obstacle_radius_m": 0.0}, "obstacle_radius_m must be > 0, got 0.0"),
        ({"offsets_deg": ()}, "offsets_deg must not be empty"),
    ],
)
def test_config_validation_messages(kwargs, message):
    with pytest.raises(ValueError) as err:
        PaperSimConfig(**kwargs)
    assert str(err.value) == message


def test_run_case_validates_its_arguments():
    with pytest.raises(ValueError, match=r"^speed ratio must be > 0, got -2$"):
        run_case(CONFIG, -2, 0.0, "paper")
    with pytest.raises(ValueError, match=r"^offset_deg must be in \[0, 90\), got nan$"):
        run_case(CONFIG, 2.0, math.nan, "paper")
    with pytest.raises(ValueError, match=r"^unknown planner 'fast'; allowed: greedy, paper, stat"):
        run_case(CONFIG, 2.0, 0.0, "fast")
