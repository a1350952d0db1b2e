"""The lab experiment's figure, laid out like the paper's Figure 5: the obstacle's distance to
the line of sight and the angle between camera and obstacle against time, static dashed,
planners solid, with the cone boundary."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_figure5(series: dict, obstacle_speed_mps: float, path: Path,
                 half_angle_deg: float = 15.0) -> Path:
    """``series``: planner -> object with t_s, los_m, angle_deg lists. Writes a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7.0, 6.0), sharex=True)
    for name, s in series.items():
        style = dict(color="black", linestyle="--") if name == "static" else dict(linestyle="-")
        t = np.asarray(s.t_s)
        ax1.plot(t, 1e3 * np.asarray(s.los_m), label=name, **style)
        ax2.plot(t, np.asarray(s.angle_deg), label=name, **style)
    ax2.axhline(half_angle_deg, color="black", linestyle=":",
                label=f"cone boundary ({2 * half_angle_deg:g}° apex)")
    ax1.set_ylabel("obstacle to line of sight [mm]")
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
    """Four panels (a-d) like the paper's Figure 5: angle(a, b) against time per obstacle speed,
    static dashed, planners solid, the cone boundary dotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    speeds = sorted(series_by_speed)
    fig, axes = plt.subplots(1, len(speeds), figsize=(3.2 * len(speeds), 3.4), sharey=True,
                             squeeze=False)
    for ax, v, letter in zip(axes[0], speeds, "abcdefgh", strict=False):
        for name, s in series_by_speed[v].items():
            style = dict(color="black", linestyle="--") if name == "static" else {}
            ax.plot(np.asarray(s.t_s), np.asarray(s.angle_deg), label=name, **style)
        ax.axhline(half_angle_deg, color="black", linestyle=":", linewidth=1)
        ax.set_title(f"({letter}) {v:g} m/s")
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("angle(a, b) [deg]")
    axes[0][-1].legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
