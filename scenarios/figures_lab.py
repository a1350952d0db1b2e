"""The lab experiment's figure, laid out like the paper's Figure 5: the obstacle's distance to
the line of sight and the angle between camera and obstacle against time, static dashed,
planners solid, with the cone boundary."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _style(planner: str) -> dict:
    """The paper's convention: the static baseline dashed black, planners solid."""
    return dict(color="black", linestyle="--") if planner == "static" else dict(linestyle="-")


def plot_figure5(series: dict, obstacle_speed_mps: float, path: Path,
                 half_angle_deg: float = 15.0) -> Path:
    """``series``: planner -> object with t_s, los_m (the end-effector's nearest point),
    angle_deg and, optionally, tip_m (the tool tip's distance) lists. Writes a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7.0, 6.0), sharex=True)
    for name, s in series.items():
        style = _style(name)
        t = np.asarray(s.t_s)
        line, = ax1.plot(t, 1e3 * np.asarray(s.los_m), label=f"{name}, nearest point", **style)
        if len(getattr(s, "tip_m", ())) == len(t):
            ax1.plot(t, 1e3 * np.asarray(s.tip_m), color=line.get_color(), alpha=0.35,
                     linewidth=1, linestyle=style["linestyle"], label=f"{name}, tool tip")
        ax2.plot(t, np.asarray(s.angle_deg), label=name, **style)
    ax2.axhline(half_angle_deg, color="black", linestyle=":",
                label=f"cone boundary ({2 * half_angle_deg:g}° apex)")
    ax1.set_ylabel("distance to line of sight [mm]")
    ax2.set_ylabel("angle(a, b) [deg]")
    ax2.set_xlabel("time [s]")
    ax1.set_title(f"lab experiment, obstacle at {obstacle_speed_mps:g} m/s")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_figure5_grid(series_by_speed: dict, path: Path, half_angle_deg: float = 15.0) -> Path:
    """Like the paper's Figure 5, one column (a-d) per obstacle speed: the end-effector's nearest
    point to the line of sight (top) and angle(a, b) with the cone boundary dotted (bottom)
    against time, static dashed, planners solid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    speeds = sorted(series_by_speed)
    fig, axes = plt.subplots(2, len(speeds), figsize=(3.2 * len(speeds), 5.8), sharex="col",
                             sharey="row", squeeze=False)
    for j, (v, letter) in enumerate(zip(speeds, "abcdefgh", strict=False)):
        top, bottom = axes[0][j], axes[1][j]
        for name, s in series_by_speed[v].items():
            style = _style(name)
            t = np.asarray(s.t_s)
            top.plot(t, 1e3 * np.asarray(s.los_m), label=name, **style)
            bottom.plot(t, np.asarray(s.angle_deg), label=name, **style)
        bottom.axhline(half_angle_deg, color="black", linestyle=":", linewidth=1)
        top.set_title(f"({letter}) {v:g} m/s")
        bottom.set_xlabel("time [s]")
        for ax in (top, bottom):
            ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("end-effector to line of sight [mm]")
    axes[1][0].set_ylabel("angle(a, b) [deg]")
    axes[0][-1].legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
