"""The end of a sweep: a summary table and a plot of a metric against obstacle speed, one line per
planner, with the spread over the other swept options, e.g. seeds (min–max band around the
mean)."""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path

DEFAULT_METRIC = {"lab": "los_distance_mean_m", "lab-ideal": "ratio",
                  "paper-sim": "reduction",
                  "scene": "real_time_factor", "handguide": "camera_rotation_deg",
                  "register": "tre_mm_median"}
X_CANDIDATES = ("obstacle-speed", "obstacle_speed_mps", "speed_ratio", "crossing-offset-m")


def _num(v) -> float | None:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def aggregate(rows: list[dict], x_key: str, metric: str) -> dict[str, list[tuple]]:
    """{group: [(x, mean, min, max, n), ...]} over the ok rows, grouped by planner."""
    groups: dict[str, dict[float, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        if r.get("status") != "ok":
            continue
        x, y = _num(r.get(x_key)), _num(r.get(metric))
        if x is None or y is None:
            continue
        groups[str(r.get("planner") or "all")][x].append(y)
    return {g: [(x, sum(v) / len(v), min(v), max(v), len(v)) for x, v in sorted(d.items())]
            for g, d in sorted(groups.items())}


def write(out: Path, rows: list[dict], scenario: str, metric: str | None,
          swept: list[str] | None = None) -> Path | None:
    """Write ``summary.txt`` and ``metric_vs_<x>.png``; return the figure path (None if there
    is nothing numeric to plot or matplotlib is missing). ``swept``: the grid's option names
    (without dashes), to say what the spread is over."""
    metric = metric or DEFAULT_METRIC.get(scenario, "")
    keys = set().union(*(r.keys() for r in rows)) if rows else set()
    x_key = next((k for k in X_CANDIDATES if k in keys), None)
    if not metric or metric not in keys or x_key is None:
        return None
    agg = aggregate(rows, x_key, metric)
    others = [a for a in (swept or []) if a not in (x_key, "planners", "planner")]
    over = ", ".join(others) if others else "runs"
    lines = [f"{metric} against {x_key} (mean [min, max] over {over}; n runs)"]
    for group, pts in agg.items():
        for x, mean, lo, hi, n in pts:
            lines.append(f"  {group:10s} {x_key}={x:<8g} {mean:10.4g} [{lo:.4g}, {hi:.4g}] n={n}")
    (out / "summary.txt").write_text("\n".join(lines) + "\n")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for group, pts in agg.items():
        xs = [p[0] for p in pts]
        style = "--" if group == "static" else "-"
        ax.plot(xs, [p[1] for p in pts], style, marker="o", label=group,
                color="black" if group == "static" else None)
        ax.fill_between(xs, [p[2] for p in pts], [p[3] for p in pts], alpha=0.2)
    ax.set_xlabel(x_key)
    ax.set_ylabel(metric)
    ax.set_title(f"{scenario}: {metric}" + (f" (band: {over})" if others else ""))
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path = out / f"{metric}_vs_{x_key.replace('-', '_')}.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
