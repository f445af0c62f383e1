"""The `px4` plant as PX4's offboard velocity path is, and the companion's speed hold on it.

PX4 flies a body-velocity setpoint through a PID whose integral lives in the world frame: in a
sustained turn it sees a rotating error and the speed climbs. The law plans on the mission's
speed, so the companion holds the measured speed there (``setpoint.speed_trim``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.core.setpoint import body_velocity, speed_trim
from sitl.plant import Plant, PlantParams

DT = 0.02  # the companion's period
SUB = 10  # plant steps per period


def _turn(hold_s: float, seconds: float = 12.0, rate: float = 0.45, lead_s: float = 0.55) -> np.ndarray:
    """A px4 vehicle told "forward 1 m/s, yaw rate ``rate``", led and trimmed as the companion does; its speeds."""
    plant = Plant(PlantParams(model="px4"), [0.0], [0.0], [0.0], 1.0)
    trim = np.zeros(1)
    speeds = []
    for _ in range(int(seconds / DT)):
        speed = np.hypot(plant.v1, plant.v2)
        trim = speed_trim(trim, speed, np.ones(1), DT, hold_s, 0.3, np.ones(1, bool))
        fwd, left = body_velocity(1.0 + trim, plant.rate.copy(), lead_s)
        for _ in range(SUB):
            plant.step(DT / SUB, fwd, left, np.array([rate]))
        speeds.append(float(np.hypot(plant.v1, plant.v2)[0]))
    return np.array(speeds)


def test_px4_plant_speeds_up_in_a_sustained_turn() -> None:
    """The mechanism: untrimmed, the world-frame integral takes the speed 8 % or more over the setpoint."""
    speeds = _turn(hold_s=0.0)
    assert speeds[-int(3.0 / DT) :].mean() > 1.08


def test_speed_hold_keeps_the_planned_speed_in_the_turn() -> None:
    speeds = _turn(hold_s=1.0)
    assert abs(speeds[-int(3.0 / DT) :].mean() - 1.0) < 0.02


def test_speed_trim_integrates_the_relative_error_and_is_bounded() -> None:
    assert speed_trim(0.0, 0.9, 1.0, 0.1, 1.0, 0.3) == pytest.approx(0.01)  # 10 % slow for 0.1 s of a 1 s hold
    assert speed_trim(0.29, 0.0, 1.0, 1.0, 1.0, 0.3) == pytest.approx(0.3)  # clipped
    assert speed_trim(0.1, 2.0, 1.0, 1.0, 1.0, 0.3, use=False) == 0.1  # a stale or off-period sample teaches nothing
    assert speed_trim(0.1, 2.0, 1.0, 1.0, 0.0, 0.3) == 0.0  # off
    arr = speed_trim(np.zeros(2), np.array([1.1, 0.9]), np.ones(2), 0.1, 1.0, 0.3, np.array([True, False]))
    assert arr == pytest.approx([-0.01, 0.0])


def test_offboard_velocity_has_no_jerk_limit_only_the_tilt() -> None:
    """PositionControl takes an offboard setpoint as it is: a 5 m/s step demands P * 5 = 9 m/s^2 on the
    first step (under the tilt's 9.8); a 20 m/s step is held at g tan 45 deg."""
    for step_m_s, expect in ((5.0, 1.8 * 5.0), (20.0, 9.80665)):
        plant = Plant(PlantParams(model="px4"), [0.0], [0.0], [0.0], 0.0)
        plant.step_frame(1e-3, np.array([step_m_s]), np.zeros(1), np.zeros(1))
        demand = math.hypot(float(plant.c1[0]), float(plant.c2[0]))
        assert demand == pytest.approx(expect, rel=0.01)


def test_a_jerk_limit_is_there_when_asked_for() -> None:
    plant = Plant(PlantParams(model="px4", jerk_max_m_s3=8.0, tilt_lag_s=0.0), [0.0], [0.0], [0.0], 0.0)
    for _ in range(100):  # 0.1 s
        plant.step_frame(1e-3, np.array([5.0]), np.zeros(1), np.zeros(1))
    assert float(plant.c1[0]) == pytest.approx(0.8, rel=0.02)  # 8 m/s^3 for 0.1 s
