"""Figures of the paper simulation, drawn with matplotlib's Agg backend (no display needed).

:func:`figure3` lays the results out like the paper's Figure 3: one panel per speed ratio
(columns), angle(a, b) against time, the static camera dashed, a planner solid, one colour per
offset, and the cone's half-angle as a dotted line.  With more than one moving planner each gets
its own row (the paper shows one planner).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # before pyplot: render to files only
import matplotlib.pyplot as plt  # noqa: E402

OFFSET_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")
"""Colour of the n-th offset (cycled; matplotlib's default categorical colours)."""


def figure3(
    results: Sequence,
    half_angle_deg: float,
    path: Path | str,
    *,
    title: str | None = None,
    dpi: int = 120,
) -> Path:
    """Write the Figure 3 PNG of ``results`` (CaseResult-like: speed_ratio, offset_deg, planner,
    t_s [s], angle_deg [deg]) to ``path``; returns the path.

    Static results are drawn dashed in every row; each non-static planner has a row.
    """
    results = list(results)
    if not results:
        raise ValueError("figure3 needs at least one case result")
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"figure path must end in .png, got {str(path)!r}")
    ratios = sorted({r.speed_ratio for r in results})
    offsets = sorted({r.offset_deg for r in results})
    movers = [p for p in dict.fromkeys(r.planner for r in results) if p != "static"]
    rows = movers or ["static"]
    by_key = {(r.speed_ratio, r.offset_deg, r.planner): r for r in results}
    width_in = max(3.6 * len(ratios), 7.5)  # wide enough for the legend under one panel
    fig, axes = plt.subplots(
        len(rows), len(ratios), figsize=(width_in, 2.9 * len(rows)), squeeze=False, sharey=True,
    )
    for i, planner in enumerate(rows):
        for j, ratio in enumerate(ratios):
            ax = axes[i][j]
            for k, offset in enumerate(offsets):
                colour = OFFSET_COLOURS[k % len(OFFSET_COLOURS)]
                static = by_key.get((ratio, offset, "static"))
                if static is not None:
                    ax.plot(static.t_s, static.angle_deg, "--", color=colour, lw=1.0)
                moved = by_key.get((ratio, offset, planner)) if planner != "static" else None
                if moved is not None:
                    ax.plot(moved.t_s, moved.angle_deg, "-", color=colour, lw=1.6,
                            label=f"offset {offset:g}°")
                elif static is not None:
                    static_label = f"offset {offset:g}°"
                    ax.lines[-1].set_label(static_label)
            ax.axhline(half_angle_deg, color="0.3", ls=":", lw=1.0)
            ax.set_title(f"ω_b/ω_a = {ratio:g}" + (f" — {planner}" if len(rows) > 1 else ""),
                         fontsize=10)
            ax.grid(alpha=0.3)
            if i == len(rows) - 1:
                ax.set_xlabel("time since the obstacle started [s]")
            if j == 0:
                ax.set_ylabel(f"angle(a, b) [deg] — {planner}" if len(rows) > 1
                              else "angle(a, b) [deg]")
    handles, labels = axes[0][0].get_legend_handles_labels()
    handles += [plt.Line2D([], [], color="k", ls="--", lw=1.0),
                plt.Line2D([], [], color="k", ls="-", lw=1.6),
                plt.Line2D([], [], color="0.3", ls=":", lw=1.0)]
    labels += ["static camera", "escaping camera", f"cone half-angle {half_angle_deg:g}°"]
    ncol = min(len(labels), 6 if len(ratios) > 2 else 3)
    legend_rows = -(-len(labels) // ncol)
    fig.legend(handles, labels, loc="lower center", ncol=ncol, fontsize=9, frameon=False)
    if title:
        fig.suptitle(title, fontsize=11)
    bottom = min(0.4, 0.25 * legend_rows / (2.9 * len(rows)))  # ~0.25 in per legend row
    fig.tight_layout(rect=(0, bottom, 1, 0.96 if title else 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


__all__ = ["OFFSET_COLOURS", "figure3"]
