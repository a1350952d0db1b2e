"""Verdicts on the paper's claims follow the numbers (scenarios.claims)."""

from __future__ import annotations

import pytest

from scenarios import claims


def _cases(reductions: dict[tuple[float, float], float]) -> list[dict]:
    return [{"planner": "paper", "speed_ratio": r, "offset_deg": o, "reduction": v}
            for (r, o), v in reductions.items()] + [
        {"planner": "static", "speed_ratio": 1.2, "offset_deg": 0.0, "reduction": None}]


def _lab(speed: float, static_mm: float, paper_mm: float, vis=(0.6, 0.9), err=(0.8, 1.4),
         contacts: int = 0, nearest_mm=(8.0, 40.0)) -> dict:
    """``static_mm``/``paper_mm``: the tip's mean distances; ``nearest_mm``: the nearest
    point's (static, paper)."""
    def run(planner, tip_mm, v):
        near = nearest_mm[planner == "paper"]
        return {"planner": planner, "los_tip_distance_mean_m": tip_mm / 1e3,
                "los_distance_mean_m": near / 1e3,
                "visible_fraction_min": v, "registration_error_mm_median": err[0],
                "registration_error_mm_max": err[1], "arm_contacts": contacts,
                "joint_limit_violations": 0}
    return {"obstacle_speed_mps": speed,
            "runs": [run("static", static_mm, vis[0]), run("paper", paper_mm, vis[1])]}


GOOD_FIG3 = {(1.2, 0.0): 0.8, (1.2, 10.0): 0.97, (1.5, 0.0): 0.7, (1.5, 10.0): 0.95,
             (2.0, 0.0): 0.5, (2.0, 10.0): 0.8, (3.0, 0.0): 0.3, (3.0, 10.0): 0.6}


def test_figure3_claims_hold_on_good_numbers():
    verdicts = [c.verdict for c in claims.figure3_claims(_cases(GOOD_FIG3))]
    assert verdicts == [claims.HOLDS] * 3


def test_one_case_at_two_thirds_fails_the_first_claim_and_is_named():
    c = claims.figure3_claims(_cases({**GOOD_FIG3, (1.5, 0.0): 2 / 3}))[0]
    assert c.verdict == claims.FAILS
    assert "not above 2/3: 1.5x at 0 deg: 0.667" in c.measured


def test_faster_obstacles_doing_better_fails_the_third_claim():
    c = claims.figure3_claims(_cases({**GOOD_FIG3, (3.0, 0.0): 0.99, (3.0, 10.0): 0.99}))[2]
    assert c.verdict == claims.FAILS


def test_figure5_claims_judge_each_target():
    labs = [_lab(0.1, 33.0, 70.0, nearest_mm=(8.0, 60.0)), _lab(0.15, 33.0, 50.0),
            _lab(0.2, 33.0, 45.0, nearest_mm=(8.0, 30.0)),
            _lab(0.3, 33.0, 40.0, nearest_mm=(8.0, 20.0)),
            _lab(0.4, 33.0, 37.0, nearest_mm=(8.0, 12.0))]
    out = claims.figure5_claims(labs, ideal={0.15: {"los_tip_distance_mean_m": (1.4, 1.7),
                                                    "los_distance_mean_m": (4.0, 4.5)}})
    tip = {c.claim.split(" the ")[0]: c for c in out if "tool tip" in c.claim}
    near = {c.claim.split(" the ")[0]: c for c in out if "nearest point" in c.claim}
    assert tip["at 0.1 m/s"].verdict == claims.HOLDS
    assert tip["at 0.15 m/s"].verdict == claims.FAILS
    assert tip["at 0.15 m/s"].measured == "1.52x; ideal camera, same planner: 1.40-1.70x"
    # 40 / 8 mm: each reading judged alone, each with its own ideal range
    assert near["at 0.15 m/s"].measured == "5.00x; ideal camera, same planner: 4.00-4.50x"
    assert near["at 0.15 m/s"].verdict == claims.HOLDS
    assert near["at 0.1 m/s"].measured == "7.50x"  # no ideal range given for 0.1 m/s
    verdicts = [c.verdict for c in claims.figure5_claims(labs)]
    # nearest point then tip at 0.1 and 0.15 m/s, the trend, visibility, error, safety
    assert verdicts == [claims.HOLDS, claims.HOLDS, claims.HOLDS, claims.FAILS, claims.HOLDS,
                        claims.HOLDS, claims.HOLDS, claims.HOLDS]
    trend = out[4].measured
    # the gain over static: (1.50 - 1) / (7.50 - 1) = 0.08 of 0.1 m/s's is left at 0.4 m/s
    assert trend.startswith("nearest point: 0.1 m/s 7.50x, 0.2 m/s 3.75x, 0.3 m/s 2.50x, "
                            "0.4 m/s 1.50x (at 0.3-0.4 m/s 150 % and 50 % farther than "
                            "static's; the gain over static at 0.4 m/s is 0.08 of that at "
                            "0.1 m/s); tip: ")


@pytest.mark.parametrize(("change", "index"), [
    ({"vis": (0.9, 0.9)}, 5),  # visible fraction only equal, not above
    ({"err": (2.5, 3.0)}, 6),  # median above 2 mm
    ({"contacts": 1}, 7),
])
def test_figure5_failures_are_reported(change, index):
    labs = [_lab(0.1, 33.0, 70.0, **change), _lab(0.4, 33.0, 37.0)]
    assert claims.figure5_claims(labs)[index].verdict == claims.FAILS


def test_the_trend_must_hold_under_both_readings():
    labs = [_lab(0.1, 33.0, 70.0, nearest_mm=(8.0, 20.0)),
            _lab(0.4, 33.0, 37.0, nearest_mm=(8.0, 30.0))]  # tip shrinks, nearest grows
    c = claims.figure5_claims(labs)[4]
    assert c.verdict == claims.FAILS
    assert "nearest point: 0.1 m/s 2.50x, 0.4 m/s 3.75x" in c.measured


def test_missing_speeds_are_not_measured():
    out = claims.figure5_claims([_lab(0.4, 33.0, 37.0)])
    assert out[0].measured == "not run" and out[0].verdict == claims.UNMEASURED
    assert out[4].verdict == claims.UNMEASURED  # one speed: no trend to judge


def test_markdown_has_a_row_per_claim():
    rows = claims.markdown(claims.figure5_claims([_lab(0.4, 33.0, 37.0)]))
    assert rows[0] == "| source | claim | measured | verdict |" and len(rows) == 2 + 8


def test_figure3_with_only_one_slow_ratio_is_not_judged():
    only_12 = {k: v for k, v in GOOD_FIG3.items() if k[0] != 1.5}
    first, second, _ = claims.figure3_claims(_cases(only_12))
    assert first.verdict == second.verdict == claims.UNMEASURED
    assert first.measured.endswith("(not all of 1.2x, 1.5x run)")


def test_a_weak_off_axis_case_fails_the_second_claim():
    c = claims.figure3_claims(_cases({**GOOD_FIG3, (1.5, 10.0): 0.85}))[1]
    assert c.verdict == claims.FAILS and "1.5x at 10 deg: 0.850" in c.measured


def test_a_static_clearance_of_zero_is_an_unbounded_ratio():
    labs = [_lab(0.1, 33.0, 70.0, nearest_mm=(0.0, 40.0))]
    assert claims.lab_ratios(labs) == {0.1: float("inf")}
    near = [c for c in claims.figure5_claims(labs) if "nearest point" in c.claim][0]
    assert near.verdict == claims.HOLDS
    # an unbounded slowest ratio gives no "gain left" figure, and no error
    trend = claims.figure5_claims(labs + [_lab(0.3, 33.0, 40.0), _lab(0.4, 33.0, 37.0)])[4]
    assert "nearest point: 0.1 m/s infx, 0.3 m/s 5.00x, 0.4 m/s 5.00x (at 0.3-0.4 m/s 400 % " \
           "and 400 % farther than static's)" in trend.measured


def test_a_run_without_the_metric_is_not_measured_rather_than_not_run():
    lab = _lab(0.1, 33.0, 70.0)
    for r in lab["runs"]:
        r["los_distance_mean_m"] = None
    out = claims.figure5_claims([lab, _lab(0.4, 33.0, 37.0)])
    assert out[0].measured == "not measured" and out[0].verdict == claims.UNMEASURED
    assert out[1].verdict == claims.HOLDS  # the tip's reading is still there
    assert out[4].verdict == claims.UNMEASURED  # the nearest-point trend lacks a speed
    assert "nearest point: not measured at two speeds" in out[4].measured


@pytest.mark.parametrize("change", [{"err": (1.0, 5.5)}, {"violations": 1}])
def test_a_large_error_or_a_limit_violation_fails(change):
    labs = [_lab(0.1, 33.0, 70.0, err=change.get("err", (0.8, 1.4)))]
    if "violations" in change:
        labs[0]["runs"][1]["joint_limit_violations"] = change["violations"]
    index = 6 if "err" in change else 7
    assert claims.figure5_claims(labs)[index].verdict == claims.FAILS
