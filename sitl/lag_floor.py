"""The fastest a lagged vehicle can arrive: the floor under any law's ratio on that vehicle.

The paper's lower bound max_i T_i(0) is the unicycle's: the yaw rate jumps to +-wbar at once.
A vehicle whose yaw rate follows its command through a lag tau (and whose velocity follows the
nose through another) cannot fly the unicycle's path, so a ratio over 1 is partly the vehicle's
and not the law's. This module measures how much: the earliest time a first-order plant
(:class:`sitl.plant.Plant`, yaw-rate and velocity lags, the companion's lead keeping the course
on the nose as :mod:`companion.core.setpoint` does) passes within the arrival radius of its
target, over every manoeuvre of the time-optimal form

    omega_cmd = s wbar on [0, t1),  -s wbar on [t1, t1 + t2),  0 after   (s = +-1)

a full-rate turn, a full-rate brake, and the straight line (Pontryagin's structure for a lagged
turn to a point: bang, bang, then the singular arc omega = 0). A grid over (t1, t2, s), all
flown at once as one vectorised plant. It is an upper bound on the vehicle's optimum (the
family is not proved to contain it) and in practice close to it: with no lag it returns the
unicycle's Dubins time less R / v.

Measured (Sim-1 group 3, R = 5 cm, equal lags): 0.3 s: 1.099 x the unicycle bound; 0.4 s:
1.134 (the robust law told nothing: 1.105 and 1.132).

Run: ``python -m sitl.lag_floor mission_configs/sim1_group3.toml --lag 0.4 --radius 0.05``.
Units: s, m, rad.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

import numpy as np

from companion.config import load
from companion.config.schema import Uav

from .plant import Plant, PlantParams


@dataclass(frozen=True)
class Grid:
    """The manoeuvres searched (seconds): turn times up to ``t1_max_s``, brake times up to ``t2_max_s``."""

    t1_max_s: float = 4.0
    t1_step_s: float = 0.02
    t2_max_s: float = 1.2
    t2_step_s: float = 0.01
    dt_s: float = 0.002  # the plant's step


def fastest_arrival_s(u: Uav, lag_s: float, radius_m: float, grid: Grid = Grid()) -> tuple[float, tuple]:
    """(earliest arrival [s], its (t1, t2, s)) of UAV ``u`` with yaw-rate and velocity lags ``lag_s``."""
    t1, t2, side = np.meshgrid(
        np.arange(0.0, grid.t1_max_s, grid.t1_step_s),
        np.arange(0.0, grid.t2_max_s, grid.t2_step_s),
        [-1.0, 1.0],
        indexing="ij",
    )
    t1, t2, side = t1.ravel(), t2.ravel(), side.ravel()
    n, v, wbar = t1.size, u.speed_m_s, u.max_yaw_rate_rad_s
    params = PlantParams(model="first_order", yaw_rate_lag_s=lag_s, velocity_lag_s=lag_s)
    plant = Plant(params, np.full(n, u.x_m), np.full(n, u.y_m), np.full(n, u.theta_rad), v)
    arrival = np.full(n, np.inf)
    t_max = 3.0 * math.hypot(u.target_x_m - u.x_m, u.target_y_m - u.y_m) / v + grid.t1_max_s + grid.t2_max_s
    t, x0, y0 = 0.0, plant.p1.copy(), plant.p2.copy()
    while t < t_max and not (np.isfinite(arrival).any() and t > arrival.min() + 0.1):
        omega = np.where(t < t1, side * wbar, np.where(t < t1 + t2, -side * wbar, 0.0))
        plant.step(grid.dt_s, np.full(n, v), lag_s * plant.rate * v, omega)  # the lead: course on the nose
        # the step's segment against the disc (the arrival test of the simulator and the companion)
        ax, ay = x0 - u.target_x_m, y0 - u.target_y_m
        dx, dy = plant.p1 - x0, plant.p2 - y0
        k = np.clip(-(ax * dx + ay * dy) / np.maximum(dx * dx + dy * dy, 1e-18), 0.0, 1.0)
        inside = (np.hypot(ax + k * dx, ay + k * dy) <= radius_m) & ~np.isfinite(arrival)
        arrival[inside] = t + k[inside] * grid.dt_s
        t += grid.dt_s
        x0, y0 = plant.p1.copy(), plant.p2.copy()
    i = int(np.argmin(arrival))
    return float(arrival[i]), (float(t1[i]), float(t2[i]), float(side[i]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("mission")
    ap.add_argument("--lag", type=float, action="append", help="yaw-rate and velocity lag [s] (repeatable)")
    ap.add_argument("--radius", type=float, default=None, help="arrival radius [m] (default: the mission's)")
    args = ap.parse_args()
    cfg = load(args.mission)
    radius = cfg.mission.arrival_radius_m if args.radius is None else args.radius
    for lag in args.lag or [0.2]:
        times = []
        for u in cfg.uavs:
            t, (t1, t2, s) = fastest_arrival_s(u, lag, radius)
            times.append(t)
            print(
                f"  lag {lag:g} s, UAV {u.id}: {t:.3f} s"
                f" (turn {'left' if s > 0 else 'right'} {t1:.2f} s, brake {t2:.2f} s, then straight)"
            )
        print(
            f"{cfg.mission.name}, lag {lag:g} s, R {radius:g} m:"
            f" the team can arrive at {max(times):.3f} s at the earliest"
        )


if __name__ == "__main__":
    main()
