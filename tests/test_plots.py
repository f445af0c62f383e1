"""What the figures show, from logs the real writer makes: configured targets, whose log it is,
a legend for every mark, no t* when nobody arrived, curves that stop at the arrival."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from companion.io.flightlog import FlightLog
from companion.io.plots import _trajectories, flight_log_data, plot_flight_logs


class _Pose:
    def __init__(self, x: float, y: float, theta: float) -> None:
        self.x_m, self.y_m, self.z_m, self.theta_rad = x, y, 1.0, theta


def _log(path: Path, uav: int, target: tuple[float, float], arrive: bool, t0: float = 1.8e9) -> None:
    """A UAV flying east along y = target y at 1 m/s from x = target x - 3, through its target."""
    log = FlightLog(path, [], (target[0], target[1], 1.0, 1.0), uav)
    log.start_epoch_s = t0
    log.event(t0, "ready", "state ready -> fly: start")
    steps = 200 if arrive else 100  # 4 s past the target, or 2 s short of it
    for k in range(steps):
        t = t0 + 0.02 * k
        x = target[0] - 3.0 + 0.02 * k
        r = abs(target[0] - x)
        log.row(
            t, _Pose(x, target[1], 0.0), r, t0 + 3.0, -math.inf, 0.0, 1.0, 0.0, "OFFBOARD", "fly", {}, 0.02, 0.01, 0.01
        )
    if arrive:
        log.event(t0 + 4.0, "fly", "state fly -> arrived: within R")
    log.close()


def test_the_targets_and_ids_come_from_the_logs_and_every_mark_has_a_legend(tmp_path: Path) -> None:
    _log(tmp_path / "a.csv", 5, (2.0, -1.0), arrive=False)  # a UAV that never arrived: stars at its target
    d = flight_log_data([str(tmp_path / "a.csv")], radius_m=0.05)
    assert d["ids"] == [5] and d["targets"].tolist() == [[2.0, -1.0]]  # not "UAV 1", not the last position
    assert d["t_star"] is None  # nobody arrived: no t* line anywhere
    fig, ax = plt.subplots()
    colors = plt.cm.tab10(np.arange(1))
    _trajectories(ax, d["t_s"], d["x_m"], d["y_m"], d["theta_rad"], d["targets"], d["ids"], colors, None, 0.05, "t")
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels[:4] == ["start", "target (configured)", "t = i t_end/4", "arrival disc R = 0.05 m"]
    assert "UAV 5" in labels
    stars = [ln for ln in ax.get_lines() if ln.get_marker() == "*"]
    assert [tuple(ln.get_xydata()[0]) for ln in stars] == [(2.0, -1.0)]
    squares = [ln for ln in ax.get_lines() if ln.get_marker() == "s"]
    assert tuple(squares[0].get_xydata()[0]) == (-1.0, -1.0)  # the start, from the first row
    plt.close(fig)


def test_fig10_and_curves_that_end_at_the_arrival(tmp_path: Path) -> None:
    _log(tmp_path / "uav1.csv", 1, (0.0, 0.0), arrive=True)
    _log(tmp_path / "uav2.csv", 2, (0.0, 2.0), arrive=True)
    paths = [str(tmp_path / "uav1.csv"), str(tmp_path / "uav2.csv")]
    d = flight_log_data(paths)
    assert d["t_star"] is not None and d["arrived"] == [True, True]
    files = plot_flight_logs(paths, tmp_path / "out", "two", radius_m=0.05)
    assert {f.name for f in files} == {
        "trajectories.png",
        "virtual_time.png",
        "distance.png",
        "control.png",
        "fig10.png",
    }
    assert all(f.stat().st_size > 10_000 for f in files)
    from companion.io.plots import _until_arrival

    T = _until_arrival(d["t_s"], d["r_m"], d["T_s"], d["arrived"])
    after = d["t_s"] > 3.1  # past the closest approach at t = 3 s: the hold, blanked
    assert np.all(np.isnan(T[after])) and np.isfinite(T[d["t_s"] < 2.9]).all()
