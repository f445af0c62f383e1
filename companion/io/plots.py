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


def read_flight_log(path: str | Path) -> dict[str, np.ndarray]:
    """The tick rows (not the event rows) of a ``companion fly`` CSV as float arrays."""
    import csv

    cols = ("t_s", "x_m", "y_m", "T_s", "r_m", "omega_rad_s", "pose_age_s")
    data: dict[str, list[float]] = {c: [] for c in cols}
    with Path(path).open() as f:
        for row in csv.DictReader(f):
            if row["event"] or row["state"] != "fly":
                continue
            for c in cols:
                data[c].append(float(row[c]))
    if not data["t_s"]:
        raise ValueError(f"{path}: no flight rows (state 'fly')")
    return {c: np.asarray(v) for c, v in data.items()}


def plot_flight_logs(paths: list[str], out_dir: str | Path, title: str = "flight") -> list[Path]:
    """The paper's Fig. 10 from flight logs: trajectories with snapshots at t = i t*/4, T_i, omega_i."""
    logs = [read_flight_log(p) for p in paths]
    t0 = min(lg["t_s"][0] for lg in logs)
    t_star = min(lg["t_s"][-1] for lg in logs) - t0  # the first arrival ends the first log
    end = max(lg["t_s"][-1] for lg in logs) - t0
    grid = np.linspace(0.0, end, 2000)

    def on_grid(name: str) -> np.ndarray:
        out = np.full((grid.size, len(logs)), np.nan)
        for i, lg in enumerate(logs):
            t = lg["t_s"] - t0
            inside = (grid >= t[0]) & (grid <= t[-1])
            out[inside, i] = np.interp(grid[inside], t, lg[name])
        return out

    targets = np.array([[lg["x_m"][-1], lg["y_m"][-1]] for lg in logs])
    ids = list(range(1, len(logs) + 1))
    return write_mission_plots(
        out_dir,
        grid,
        on_grid("x_m"),
        on_grid("y_m"),
        on_grid("T_s"),
        on_grid("r_m"),
        on_grid("omega_rad_s"),
        targets,
        ids,
        t_star,
        title,
    )
