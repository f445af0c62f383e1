"""Figures like the paper's Figs. 6-8 and 10, written as PNG files (matplotlib, no display).

Every figure says what its marks are: a legend for the start (square), the configured target
(star) with its arrival disc (radius R), the snapshots at t = i t*/4 (dots, with their times and
the heading as a tick), the first arrival t* and the arrival window [t*, last arrival]. Each arrived UAV's
curves stop at its closest approach (what follows is the hold, not the law). ``fig10.png`` puts the four
panels together as the paper does; the single-panel files are written too.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402


def _snapshots(t: np.ndarray, t_star: float | None) -> list[int]:
    """Sample indices at t = i t* / 4, i = 0..4 (t* = end if no arrival)."""
    end = t_star if t_star else float(np.nanmax(t))
    return [int(np.nanargmin(np.abs(t - i * end / 4))) for i in range(5)]


def _until_arrival(t: np.ndarray, r: np.ndarray, data: np.ndarray, arrived: list[bool]) -> np.ndarray:
    """``data`` with each arrived UAV's samples after its closest approach to its target blanked
    (past the target, r grows again and T_i jumps to a turn back: the hold, not the law)."""
    out = np.array(data, dtype=float, copy=True)
    for i, did in enumerate(arrived):
        if did and np.any(np.isfinite(r[:, i])):
            out[t > t[int(np.nanargmin(r[:, i]))], i] = np.nan
    return out


def _first(v: np.ndarray) -> float:
    finite = v[np.isfinite(v)]
    return float(finite[0]) if finite.size else np.nan


def _trajectories(ax, t, x, y, theta, targets, ids, colors, t_star, radius_m, title) -> None:
    n = x.shape[1]
    snaps = _snapshots(t, t_star)
    span = max(np.nanmax(x) - np.nanmin(x), np.nanmax(y) - np.nanmin(y), 1.0)
    for i in range(n):
        c = colors[i]
        ax.plot(x[:, i], y[:, i], color=c, lw=1.2)
        ax.plot(_first(x[:, i]), _first(y[:, i]), marker="s", ms=6, color=c, mec="k", ls="")
        ax.plot(*targets[i], marker="*", ms=12, color=c, mec="k", ls="")
        if radius_m:
            ax.add_patch(plt.Circle(tuple(targets[i]), radius_m, color=c, alpha=0.25, lw=0))
        for k in snaps[1:]:
            if not np.isfinite(x[k, i]):
                continue
            ax.plot(x[k, i], y[k, i], marker="o", ms=4, color=c, ls="")
            if theta is not None and np.isfinite(theta[k, i]):
                d = 0.04 * span
                ax.plot([x[k, i], x[k, i] + d * np.cos(theta[k, i])], [y[k, i], y[k, i] + d * np.sin(theta[k, i])],
                        color=c, lw=1.5)  # fmt: skip
    for k in snaps[1:]:  # the snapshot times, once, at the first UAV's dot
        if np.isfinite(x[k, 0]):
            ax.annotate(f"{t[k]:.1f} s", (x[k, 0], y[k, 0]), fontsize=7, xytext=(4, 4), textcoords="offset points")
    ax.set_aspect("equal")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_title(f"{title}: trajectories")
    ax.grid(alpha=0.3)
    marks = [
        Line2D([], [], marker="s", color="grey", mec="k", ls="", label="start"),
        Line2D([], [], marker="*", ms=11, color="grey", mec="k", ls="", label="target (configured)"),
        Line2D([], [], marker="o", color="grey", ls="", label="t = i t*/4" if t_star else "t = i t_end/4"),
    ]
    if radius_m:
        marks.append(Patch(color="grey", alpha=0.25, label=f"arrival disc R = {radius_m:g} m"))
    if n <= 10:
        marks += [Line2D([], [], color=colors[i], label=f"UAV {ids[i]}") for i in range(n)]
    ax.legend(handles=marks, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))


def _series(ax, t, data, label, ids, colors, t_star, t_last, title) -> None:
    n = data.shape[1]
    for i in range(n):
        ax.plot(t, data[:, i], color=colors[i], lw=1.0, label=f"UAV {ids[i]}" if n <= 10 else None)
    if t_star:
        ax.axvline(t_star, color="k", ls="--", lw=0.8, label=f"first arrival t* = {t_star:.2f} s")
        if t_last and t_last > t_star:
            ax.axvspan(t_star, t_last, color="k", alpha=0.08, label=f"arrival window {t_last - t_star:.3f} s")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(label)
    ax.set_title(f"{title}: {label}")
    ax.grid(alpha=0.3)
    if n <= 10 or t_star:
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))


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
    *,
    theta_rad: np.ndarray | None = None,
    radius_m: float | None = None,
    t_last: float | None = None,
    arrived: list[bool] | None = None,
) -> list[Path]:
    """Trajectories with snapshots, T_i(t), r_i(t), omega_i(t) and the four together (fig10.png).

    Arrays are (time, uav); ``targets`` (uav, 2) are the configured ones; ``t_star`` None when
    nobody arrived (then no t* is drawn); ``radius_m`` the arrival radius R; ``arrived`` which
    UAVs arrived (unset: all of them when ``t_star`` is set).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n = x_m.shape[1]
    colors = plt.cm.viridis(np.linspace(0, 0.9, n)) if n > 10 else plt.cm.tab10(np.arange(n))
    arrived = arrived if arrived is not None else [t_star is not None] * n
    T_s = _until_arrival(t_s, r_m, T_s, arrived)
    omega = _until_arrival(t_s, r_m, omega, arrived)
    r_m = _until_arrival(t_s, r_m, r_m, arrived)
    series = (
        ("virtual_time", T_s, "T_i [s]"),
        ("distance", r_m, "r_i [m]"),
        ("control", omega, "omega_i [rad/s]"),
    )
    files = []
    fig, ax = plt.subplots(figsize=(7.5, 6))
    _trajectories(ax, t_s, x_m, y_m, theta_rad, targets, ids, colors, t_star, radius_m, title)
    files.append(out / "trajectories.png")
    fig.savefig(files[-1], dpi=120, bbox_inches="tight")
    plt.close(fig)
    for name, data, label in series:
        fig, ax = plt.subplots(figsize=(8, 3.6))
        _series(ax, t_s, data, label, ids, colors, t_star, t_last, title)
        files.append(out / f"{name}.png")
        fig.savefig(files[-1], dpi=120, bbox_inches="tight")
        plt.close(fig)
    fig, axes = plt.subplots(2, 2, figsize=(15, 10))
    _trajectories(axes[0, 0], t_s, x_m, y_m, theta_rad, targets, ids, colors, t_star, radius_m, title)
    for ax, (_, data, label) in zip((axes[0, 1], axes[1, 0], axes[1, 1]), series, strict=True):
        _series(ax, t_s, data, label, ids, colors, t_star, t_last, title)
    fig.tight_layout()
    files.append(out / "fig10.png")
    fig.savefig(files[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)
    return files


def flight_log_data(paths: list[str], radius_m: float | None = None) -> dict:
    """The arguments of :func:`write_mission_plots` from flight logs (each says its UAV and target):
    on a common time grid from the earliest row; t* the first arrival (None if nobody arrived)."""
    from companion.io.flightlog import outcome, read_ticks

    logs = [read_ticks(p) for p in paths]
    t0 = min(lg["t_epoch_s"][0] for lg in logs)
    ends = [float(lg["t_epoch_s"][-1]) - t0 for lg in logs]
    arrived = [outcome(p).arrived for p in paths]
    done = [e for e, a in zip(ends, arrived, strict=True) if a]
    grid = np.linspace(0.0, max(ends), 2000)

    def on_grid(name: str, angle: bool = False) -> np.ndarray:
        out = np.full((grid.size, len(logs)), np.nan)
        for i, lg in enumerate(logs):
            t = lg["t_epoch_s"] - t0
            inside = (grid >= t[0]) & (grid <= t[-1])
            v = np.unwrap(lg[name]) if angle else lg[name]  # an angle across +-pi: the short way
            out[inside, i] = np.interp(grid[inside], t, v)
        return out

    return {
        "t_s": grid,
        "x_m": on_grid("x_m"),
        "y_m": on_grid("y_m"),
        "T_s": on_grid("T_s"),
        "r_m": on_grid("r_m"),
        "omega": on_grid("omega_rad_s"),
        "targets": np.array([[lg["target_x_m"][0], lg["target_y_m"][0]] for lg in logs]),  # as configured
        "ids": [int(lg["uav"][0]) for lg in logs],
        "t_star": min(done) if done else None,
        "theta_rad": on_grid("theta_rad", angle=True),
        "radius_m": radius_m,
        "t_last": max(done) if done else None,
        "arrived": arrived,
    }


def plot_flight_logs(
    paths: list[str], out_dir: str | Path, title: str = "flight", radius_m: float | None = None
) -> list[Path]:
    """The paper's Fig. 10 from flight logs: trajectories with snapshots at t = i t*/4, T_i, r_i,
    omega_i, and the four together; ``radius_m`` (the arrival radius) draws the arrival discs."""
    d = flight_log_data(paths, radius_m)
    return write_mission_plots(
        out_dir,
        d.pop("t_s"),
        d.pop("x_m"),
        d.pop("y_m"),
        d.pop("T_s"),
        d.pop("r_m"),
        d.pop("omega"),
        d.pop("targets"),
        d.pop("ids"),
        d.pop("t_star"),
        title,
        **d,
    )
