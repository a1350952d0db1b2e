"""The paper's claims (Liu et al., CAOS 2017, §3) and the issue's targets, judged on measurements.

Each check takes the summaries a run produced (``paper-sim`` cases, ``lab`` runs, the ideal-camera
model of :mod:`scenarios.lab_kinematic`) and returns a :class:`Claim`: the claim in words, what was
measured, and a plain verdict. The thresholds that turn the paper's words into numbers are stated
in each claim's text; nothing here knows the expected outcome.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass

HOLDS, FAILS, UNMEASURED = "holds", "does not hold", "not measured"
DOUBLING_THRESHOLD = 1.8  # "almost doubles" read as >= 1.8x, as the issue states
SLOW_SPEEDS_MPS = (0.1, 0.15)  # the "slow" speeds for the doubling target
PAPER_SPEEDS_MPS = (0.1, 0.2, 0.3, 0.4)  # the paper's four lab speeds (Figure 5)


@dataclass(frozen=True)
class Claim:
    source: str  # "paper Fig. 3", "paper Fig. 5" or "issue 6"
    claim: str
    measured: str
    verdict: str


def _verdict(ok: bool | None) -> str:
    return UNMEASURED if ok is None else (HOLDS if ok else FAILS)


def figure3_claims(cases: list[dict]) -> list[Claim]:
    """The simulation study's three claims on the ``paper`` planner's cases."""
    paper = [c for c in cases if c["planner"] == "paper" and c["reduction"] is not None]
    by_ratio: dict[float, dict[float, float]] = defaultdict(dict)
    for c in paper:
        by_ratio[float(c["speed_ratio"])][float(c["offset_deg"])] = float(c["reduction"])
    out = []
    slow = {r: by_ratio[r] for r in (1.2, 1.5) if r in by_ratio}
    both = len(slow) == 2  # the claims name both ratios: judged only when both were run
    missing = "" if both else " (not all of 1.2x, 1.5x run)"
    misses = [f"{r:g}x at {o:g} deg: {v:.3f}" for r, d in slow.items() for o, v in d.items()
              if v <= 2 / 3]
    out.append(Claim(
        "paper Fig. 3",
        "at 1.2x and 1.5x the camera's speed, penetration of the cone is reduced by more than 2/3",
        "; ".join(f"{r:g}x: {min(d.values()):.3f}-{max(d.values()):.3f}" for r, d in slow.items())
        + (f" (not above 2/3: {', '.join(misses)})" if misses else "") + missing,
        _verdict(not misses if both else None)))
    offs = {r: max(d.items()) for r, d in slow.items() if d}
    out.append(Claim(
        "paper Fig. 3",
        "almost entirely effective when the obstacle crosses the cone away from its axis "
        "(reduction >= 0.9 at the largest offset, 1.2x and 1.5x)",
        "; ".join(f"{r:g}x at {o:g} deg: {v:.3f}" for r, (o, v) in offs.items()) + missing,
        _verdict(all(v >= 0.9 for _, v in offs.values()) if both else None)))
    means = {r: sum(d.values()) / len(d) for r, d in sorted(by_ratio.items()) if d}
    fast = [means[r] for r in means if r >= 2]
    slow_means = [means[r] for r in means if r < 2]
    out.append(Claim(
        "paper Fig. 3",
        "the avoidance is less effective for faster obstacles (mean reduction over the offsets "
        "falls as the speed ratio grows)",
        ", ".join(f"{r:g}x {m:.3f}" for r, m in means.items()),
        _verdict(_decreasing(list(means.values())) if fast and slow_means else None)))
    return out


def _decreasing(values: list[float]) -> bool:
    return len(values) >= 2 and all(a > b for a, b in zip(values, values[1:], strict=False))


def _lab_table(labs: Iterable[dict]) -> dict[float, dict[str, dict]]:
    return {float(s["obstacle_speed_mps"]): {r["planner"]: r for r in s["runs"]} for s in labs}


# The two readings of "the obstacle's distance to the line of sight" a lab summary carries: the
# issue's, DESIGN.md's and the paper's (the end-effector's nearest point), and one fixed point.
# Summary key -> (short name, the reading in words).
DISTANCE_METRICS = {
    "los_distance_mean_m": ("nearest point",
                            "the end-effector's nearest point, 0 while the tool cuts the line"),
    "los_tip_distance_mean_m": ("tip", "the tool tip's distance"),
}


def lab_ratios(labs: Iterable[dict], metric: str = "los_distance_mean_m") -> dict[float, float]:
    """{speed [m/s]: paper / static mean of ``metric``} over the runs that measured it in both
    (``inf`` when only the static mean is 0: the tool cut its line of sight throughout)."""
    out = {}
    for v, runs in sorted(_lab_table(labs).items()):
        p, s = (runs.get(k, {}).get(metric) for k in ("paper", "static"))
        if p is None or s is None or not (math.isfinite(p) and math.isfinite(s)):
            continue
        if s > 0:
            out[v] = p / s
        elif p > 0:
            out[v] = math.inf
    return out


def figure5_claims(labs: list[dict],
                   ideal: dict[float, dict[str, tuple[float, float]]] | None = None
                   ) -> list[Claim]:
    """The lab experiment's claims and the issue's lab targets. ``ideal``: {speed: {metric:
    (min, max)}} of the ideal-camera model's paper / static ratio (context for each reading)."""
    by_metric = {metric: lab_ratios(labs, metric) for metric in DISTANCE_METRICS}
    table = _lab_table(labs)
    out = []
    for v in SLOW_SPEEDS_MPS:
        for metric, (_, reading) in DISTANCE_METRICS.items():
            r = by_metric[metric].get(v)
            absent = "not run" if v not in table else "not measured"
            context = ""
            if ideal and metric in ideal.get(v, {}):
                lo, hi = ideal[v][metric]
                context = f"; ideal camera, same planner: {lo:.2f}-{hi:.2f}x"
            out.append(Claim(
                "paper Fig. 5" if v == 0.1 else "issue 6",
                f"at {v:g} m/s the paper planner's mean distance to the line of sight almost "
                f"doubles the static camera's (>= {DOUBLING_THRESHOLD:g}x; {reading})",
                (absent if r is None else f"{r:.2f}x") + context,
                _verdict(None if r is None else r >= DOUBLING_THRESHOLD)))
    parts, falls = [], []
    for metric, ratios in by_metric.items():
        speeds = [v for v in ratios if v in PAPER_SPEEDS_MPS]
        if len(speeds) < 2:
            parts.append(f"{DISTANCE_METRICS[metric][0]}: not measured at two speeds")
            falls.append(None)
            continue
        text = f"{DISTANCE_METRICS[metric][0]}: " + ", ".join(f"{v:g} m/s {ratios[v]:.2f}x"
                                                         for v in speeds)
        if all(v in ratios for v in (0.3, 0.4)):
            text += f" (at 0.3-0.4 m/s {_gain(ratios, (0.3, 0.4))} farther than static's"
            left = _advantage_left(ratios[0.4], ratios[speeds[0]])
            if left is not None and speeds[0] != 0.4:
                text += (f"; the gain over static at 0.4 m/s is {left:.2f} of that at "
                         f"{speeds[0]:g} m/s")
            text += ")"
        parts.append(text)
        falls.append(_decreasing([ratios[v] for v in speeds]))
    out.append(Claim(
        "paper Fig. 5",
        "as the obstacle gets faster the advantage shrinks (paper / static falls with speed, "
        "under each reading)",
        "; ".join(parts), _verdict(None if None in falls else all(falls))))
    vis = {v: (t["paper"]["visible_fraction_min"], t["static"]["visible_fraction_min"])
           for v, t in sorted(table.items()) if "paper" in t and "static" in t
           and all(isinstance(x, (int, float)) and math.isfinite(x)
                   for x in (t["paper"]["visible_fraction_min"],
                             t["static"]["visible_fraction_min"]))}
    out.append(Claim(
        "issue 6",
        "the paper planner's minimum visible fraction of the bone exceeds static's",
        ", ".join(f"{v:g} m/s {p:.2f} vs {s:.2f}" for v, (p, s) in vis.items()),
        _verdict(all(p > s for p, s in vis.values()) if vis else None)))
    runs = [r for t in table.values() for r in t.values()]
    med = [r["registration_error_mm_median"] for r in runs]
    mx = [r["registration_error_mm_max"] for r in runs]
    ok = None if not runs or None in med or None in mx else max(med) <= 2.0 and max(mx) <= 5.0
    out.append(Claim(
        "issue 6", "tracked registration error <= 2 mm median and <= 5 mm max in every run",
        "not measured" if ok is None else f"median <= {max(med):.2f} mm, max {max(mx):.2f} mm",
        _verdict(ok)))
    contacts = sum(r["arm_contacts"] for r in runs)
    limits = sum(r["joint_limit_violations"] for r in runs)
    out.append(Claim(
        "issue 6", "no contact between the arms and no joint-limit violation",
        f"{contacts} contact ticks, {limits} joint-limit violation ticks over {len(runs)} runs",
        _verdict(contacts == 0 and limits == 0 if runs else None)))
    return out


def _advantage_left(ratio: float, ratio_slowest: float) -> float | None:
    """(ratio - 1) / (ratio_slowest - 1): how much of the slowest speed's gain over static is
    left; None when that gain is not a positive finite number."""
    gain0 = ratio_slowest - 1.0
    if not (math.isfinite(gain0) and gain0 > 0 and math.isfinite(ratio)):
        return None
    return (ratio - 1.0) / gain0


def _gain(ratios: dict[float, float], speeds: tuple[float, ...]) -> str:
    return " and ".join(f"{(ratios[v] - 1) * 100:.0f} %" for v in speeds)


def markdown(claims: list[Claim]) -> list[str]:
    """The claims as a markdown table (lines)."""
    lines = ["| source | claim | measured | verdict |", "|---|---|---|---|"]
    lines += [f"| {c.source} | {c.claim} | {c.measured} | **{c.verdict}** |" for c in claims]
    return lines
