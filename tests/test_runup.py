"""The flying start (companion.core.runup): a UAV reaches its start pose at speed, on its heading.

Flown against ``sitl.plant`` (what the simulators fly), not against the belief the command is
given: the px4 velocity PID and first-order loops the run-up was not told.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.config import ConfigError, from_dict, load
from companion.core import runup
from sitl.plant import Plant, PlantParams

DT_S = 0.02  # the companion's 50 Hz
SUBSTEPS = 10


def _fly_runup(params: PlantParams, speed: float, lag_s: float, integral_1_s: float, t_r: float = 2.5):
    """Hover at the run-up point, fly the run-up; (along past the start, speed, course) at the epoch."""
    theta0 = 0.7
    x0, y0 = runup.runup_point(1.0, -2.0, theta0, runup.runup_length_m(speed, t_r))
    pl = Plant(params, [x0], [y0], [theta0], 0.0)
    for k in range(round(t_r / DT_S)):
        to_epoch = t_r - k * DT_S
        cmd = runup.runup_command(
            float(pl.p1[0]), float(pl.p2[0]), float(pl.yaw[0]), float(pl.v1[0]), float(pl.v2[0]),
            1.0, -2.0, theta0, speed, 1.0, lag_s, integral_1_s, t_r, to_epoch,
        )  # fmt: skip
        for _ in range(SUBSTEPS):
            pl.step(DT_S / SUBSTEPS, *(np.array([c]) for c in cmd))
    dx, dy = float(pl.p1[0]) - 1.0, float(pl.p2[0]) + 2.0
    along = dx * math.cos(theta0) + dy * math.sin(theta0)
    return along, math.hypot(pl.v1[0], pl.v2[0]), math.atan2(pl.v2[0], pl.v1[0]) - theta0


def test_the_reference_runs_from_rest_behind_the_start_to_the_start_at_speed() -> None:
    along, speed, acc = runup.runup_reference(2.0, 2.5, 2.5)
    assert along == pytest.approx(-runup.runup_length_m(2.0, 2.5)) and speed == 0.0 and acc > 0
    along, speed, acc = runup.runup_reference(2.0, 2.5, 0.0)
    assert along == pytest.approx(0.0, abs=1e-12) and speed == pytest.approx(2.0) and acc == pytest.approx(0.0)
    along, speed, _ = runup.runup_reference(np.array([1.0, 3.0]), 2.0, np.array([1.0, 1.0]))  # vectorised
    assert np.all(np.diff(along) < 0) and np.all(np.diff(speed) > 0)


@pytest.mark.parametrize("speed", [1.0, 3.0])
def test_a_px4_velocity_loop_told_its_gains_passes_its_start_pose_at_speed(speed: float) -> None:
    """PX4's default PID (P 1.8, I 0.4, D 0.2): a plain step to v overshoots the speed by ~10 %
    and passes the start 0.1 v s early; the reference led through the PID's inverse does not."""
    along, v, course = _fly_runup(PlantParams(model="px4", yaw_rate_lag_s=0.2), speed, 1.2 / 1.8, 0.4 / 1.8)
    assert abs(along) <= 0.02 * speed and abs(v / speed - 1.0) <= 0.02 and abs(course) < 1e-6


@pytest.mark.parametrize("true_lag_s", [0.1, 0.2, 0.4])
def test_a_first_order_loop_it_was_not_told_still_starts_near_its_start_pose_at_speed(true_lag_s: float) -> None:
    """Told 0.2 s (the default prior), flown 0.1-0.4 s: the feedback on the reference takes up the rest."""
    along, v, _ = _fly_runup(PlantParams(model="first_order", velocity_lag_s=true_lag_s), 1.0, 0.2, 0.0)
    assert abs(along) <= 0.04 and abs(v - 1.0) <= 0.03


@pytest.mark.parametrize(
    ("params", "speed", "lag_s", "integral_1_s"),
    [
        (PlantParams(model="px4"), 3.0, 1.2 / 1.8, 0.4 / 1.8),
        (PlantParams(model="px4"), 1.0, 1.2 / 1.8, 0.4 / 1.8),
        (PlantParams(model="first_order", velocity_lag_s=0.4), 2.0, 0.2, 0.0),
    ],
)
def test_from_a_hover_at_its_start_pose_nose_turned_away_it_starts_on_time(params, speed, lag_s, integral_1_s) -> None:
    """The whole flying start in the time the team allows it (``lead_time_s``): the move back to
    the run-up point with the nose turned 90 deg away, the hold, the run-up."""
    t_r = 2.5
    length = runup.runup_length_m(speed, t_r)
    pl = Plant(params, [0.0], [0.0], [math.pi / 2], 0.0)
    steps = round(runup.lead_time_s(speed, t_r) / DT_S)
    for k in range(steps):
        to_epoch = (steps - k) * DT_S
        x, y, yaw, v1, v2 = (float(a[0]) for a in (pl.p1, pl.p2, pl.yaw, pl.v1, pl.v2))
        if to_epoch > t_r:
            cmd = runup.hold_command(x, y, yaw, -length, 0.0, 0.0, 1.0)
        else:
            cmd = runup.runup_command(x, y, yaw, v1, v2, 0.0, 0.0, 0.0, speed, 1.0, lag_s, integral_1_s, t_r, to_epoch)
        for _ in range(SUBSTEPS):
            pl.step(DT_S / SUBSTEPS, *(np.array([c]) for c in cmd))
    assert abs(pl.p1[0]) <= 0.04 * speed and abs(pl.p2[0]) <= 0.01  # on the line, at its start pose
    assert abs(math.hypot(pl.v1[0], pl.v2[0]) / speed - 1.0) <= 0.03 and abs(pl.yaw[0]) <= math.radians(1)


def test_the_run_up_must_fit_in_the_arena() -> None:
    base = load("mission_configs/table1_set1.toml")
    with pytest.raises(ConfigError, match="flight.runup_s"):
        from_dict(_with(base, arena={"x_min_m": -1.0, "x_max_m": 13.0, "y_min_m": -5.0, "y_max_m": 5.0}))
    # no flying start: the same arena holds
    from_dict(_with(base, arena={"x_min_m": -1.0, "x_max_m": 13.0, "y_min_m": -5.0, "y_max_m": 5.0}, runup=0.0))
    derived = base.arena_box()
    assert all(derived.contains(x, y) for x, y in base.runup_bounds())  # the derived arena holds them


def _with(cfg, arena: dict, runup: float = 2.5) -> dict:
    return {
        "mission": {"name": cfg.mission.name},
        "flight": {"runup_s": runup},
        "arena": arena,
        "uav": [
            {
                "id": u.id,
                "x_m": u.x_m,
                "y_m": u.y_m,
                "theta_rad": u.theta_rad,
                "target_x_m": u.target_x_m,
                "target_y_m": u.target_y_m,
                "speed_m_s": u.speed_m_s,
                "max_yaw_rate_rad_s": u.max_yaw_rate_rad_s,
            }
            for u in cfg.uavs
        ],
    }
