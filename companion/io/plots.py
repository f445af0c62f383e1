"""Figures like the paper's Figs. 6-8 and 10, written as PNG files (matplotlib, no display)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _snapshots(t: np.ndarray, t_star: float | None) -> list[int]:
    """Sample indices at t = i t* / 4, i = 0..4 (t* = end if no arrival)."""
    end = t_star if t_star else float(t[-1])
    return [int(np.argmin(np.abs(t - i * end / 4))) for i in range(5)]


def write_mission_plots(
    out_dir: str | Path,
    t_s: np.ndarray,
    x_m: np.ndarray,
    y_m: np.ndarray,
    T_s: np.ndarray,
    r_m: np.ndarray,
    omega: np.ndarray,
    targets: np.ndarray,
    ids: list[int],
    t_star: float | None,
    title: str,
) -> list[Path]:
    """Trajectories with snapshots, T_i(t), r_i(t), omega_i(t); arrays are (time, uav)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n = x_m.shape[1]
    colors = plt.cm.viridis(np.linspace(0, 0.9, n)) if n > 10 else plt.cm.tab10(np.arange(n))
    files = []

    fig, ax = plt.subplots(figsize=(6.5, 6))
    snaps = _snapshots(t_s, t_star)
    for i in range(n):
        ax.plot(x_m[:, i], y_m[:, i], color=colors[i], lw=1.2, label=f"UAV {ids[i]}" if n <= 10 else None)
        ax.plot(*targets[i], marker="*", ms=11, color=colors[i], mec="k")
        ax.plot(x_m[0, i], y_m[0, i], marker="s", ms=5, color=colors[i])
        for k in snaps[1:]:
            ax.plot(x_m[k, i], y_m[k, i], marker="o", ms=4, color=colors[i], alpha=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_title(f"{title}: trajectories (dots at t = i t*/4)")
    if n <= 10:
        ax.legend(fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    files.append(out / "trajectories.png")
    fig.savefig(files[-1], dpi=120, bbox_inches="tight")
    plt.close(fig)

    for name, data, label in (
        ("virtual_time", T_s, "T_i [s]"),
        ("distance", r_m, "r_i [m]"),
        ("control", omega, "omega_i [rad/s]"),
    ):
        fig, ax = plt.subplots(figsize=(7, 3.6))
        for i in range(n):
            ax.plot(t_s, data[:, i], color=colors[i], lw=1.0, label=f"UAV {ids[i]}" if n <= 10 else None)
        if t_star:
            ax.axvline(t_star, color="k", ls="--", lw=0.8)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(label)
        ax.set_title(f"{title}: {label}")
        ax.grid(alpha=0.3)
        if n <= 10:
            ax.legend(fontsize=7, ncol=2)
        files.append(out / f"{name}.png")
        fig.savefig(files[-1], dpi=120, bbox_inches="tight")
        plt.close(fig)
    return files
