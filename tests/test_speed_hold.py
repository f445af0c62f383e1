"""The `px4` plant as PX4's offboard velocity path is, and the companion's speed hold on it.

PX4 flies a body-velocity setpoint through a PID whose integral lives in the world frame: in a
sustained turn it sees a rotating error and the speed climbs. The law plans on the mission's
speed, so the companion holds the measured speed there (``setpoint.speed_trim``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.core.setpoint import body_velocity, slow_acceleration, speed_trim, world_to_body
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


def _led_turn(integral_1_s: float, seconds: float = 12.0, rate: float = 0.45, lead_s: float = 0.67):
    """The px4 vehicle told "forward 1 m/s, yaw rate ``rate``", led by the inverse of its PID
    (``setpoint.slow_acceleration``: ``integral_1_s`` = 0 is the plain lead), no trim: its speeds
    and its sideslip (course minus nose) [rad]."""
    plant = Plant(PlantParams(model="px4"), [0.0], [0.0], [0.0], 1.0)
    slow = (np.zeros(1), np.zeros(1))
    speeds, slips = [], []
    for _ in range(int(seconds / DT)):
        w = plant.rate.copy()
        slow = slow_acceleration(slow, np.ones(1), w, plant.yaw, DT, np.array([integral_1_s]))
        fwd, left = body_velocity(np.ones(1), w, lead_s, *world_to_body(*slow, plant.yaw))
        for _ in range(SUB):
            plant.step(DT / SUB, fwd, left, np.array([rate]))
        speeds.append(float(np.hypot(plant.v1, plant.v2)[0]))
        slips.append(float(np.angle(np.exp(1j * (plant.course_rad() - plant.yaw))[0])))
    return np.array(speeds), np.array(slips)


def test_the_lead_that_inverts_the_pid_keeps_speed_and_course_on_the_nose() -> None:
    """PX4's PID is a lag tau = (1 + D) / P and an integral over tau_i = P / I: the plain lead of
    tau gives the turn's acceleration twice (lead and integral) and the speed climbs; the lead on
    the high-passed acceleration (1 / G(s) = 1 + tau s * tau_i s / (tau_i s + 1)) does not, and
    the course keeps to the nose after the turn's first second."""
    plain, _ = _led_turn(0.0)
    inverse, slip = _led_turn(0.4 / 1.8)
    late = slice(-int(6.0 / DT), None)
    assert plain[late].mean() > 1.06  # the double count
    assert abs(inverse[late].mean() - 1.0) < 0.03
    assert np.abs(slip[int(1.0 / DT) :]).max() < 0.03  # rad, from 1 s into the turn on


def test_with_no_integral_the_lead_is_the_plain_one() -> None:
    slow = slow_acceleration((0.0, 0.0), 1.0, 0.5, 0.3, DT, 0.0)
    assert slow == (0.0, 0.0)
    assert body_velocity(1.0, 0.5, 0.2, *world_to_body(*slow, 0.3)) == pytest.approx((1.0, 0.1))


def test_a_loop_found_to_have_no_integral_keeps_no_slow_acceleration() -> None:
    """The identification may believe an integral for a while and then none: the low-pass it fed
    must not stay frozen at the last vector (it took 15 % off every later lead in SITL)."""
    slow = (np.zeros(1), np.zeros(1))
    for _ in range(int(2.0 / DT)):  # 2 s of a full-rate turn believed to have an integral
        slow = slow_acceleration(slow, 1.0, np.ones(1), np.zeros(1), DT, np.array([0.5]))
    assert abs(float(slow[1][0])) > 0.3  # it learnt a good part of the turn's 1 m/s^2
    slow = slow_acceleration(slow, 1.0, -np.ones(1), np.zeros(1), DT, np.array([0.0]))
    assert float(slow[0][0]) == 0.0 and float(slow[1][0]) == 0.0
    fwd, left = body_velocity(1.0, -1.0, 0.2, *world_to_body(slow[0], slow[1], 0.0))
    assert float(fwd[0]) == pytest.approx(1.0) and float(left[0]) == pytest.approx(-0.2)  # the plain lead
    s = slow_acceleration((0.3, 0.4), 1.0, 0.5, 0.3, DT, 0.0)  # the scalar form alike
    assert s == (0.0, 0.0)


def _turn_then_straight(attitude_lag_s: float, v: float = 3.0, rate: float = 1.0) -> np.ndarray:
    """A 3 m/s px4 vehicle (tilt lag 0.1 s, yaw lag 0.2 s) led by the inverse of its PID through
    a 2.5 s full-rate turn, then told to fly straight: its sideslip (course minus nose) [rad]
    from the end of the turn on."""
    plant = Plant(PlantParams(model="px4", yaw_rate_lag_s=0.2, tilt_lag_s=0.1), [0.0], [0.0], [0.0], v)
    slow, w_prev, slips = (np.zeros(1), np.zeros(1)), None, []
    for k in range(int(5.0 / DT)):
        w = plant.rate.copy()
        w_dot = np.zeros(1) if w_prev is None else (w - w_prev) / DT
        w_prev = w
        slow = slow_acceleration(slow, v, w, plant.yaw, DT, np.array([0.4 / 1.8]))
        fwd, left = body_velocity(v, w, 1.2 / 1.8, *world_to_body(*slow, plant.yaw), attitude_lag_s, w_dot)
        for _ in range(SUB):
            plant.step(DT / SUB, fwd, left, np.array([rate if k * DT < 2.5 else 0.0]))
        slips.append(float(np.angle(np.exp(1j * (plant.course_rad() - plant.yaw))[0])))
    return np.array(slips[int(2.5 / DT) :])


def test_the_lead_of_the_attitudes_lag_keeps_the_course_on_the_nose_after_a_turn() -> None:
    """The tilt follows the velocity loop's demand through the attitude loop (1 / MC_ROLL_P):
    led through the PID alone, the course runs on past the nose for a second after the turn
    (the mechanism of 3 cm misses at 3 m/s in SITL); led through the attitude's lag too
    (tau_t / (1 + D), on the rate of change of the turn's acceleration) it keeps to the nose."""
    from companion.core.velocity_ident import attitude_lag_from_gains

    pid_only = _turn_then_straight(0.0)
    both = _turn_then_straight(attitude_lag_from_gains(1.0 / 0.1, 0.2))
    assert np.abs(pid_only).max() > 0.04  # rad: 0.12 m/s across the track at 3 m/s
    assert np.abs(both).max() < 0.4 * np.abs(pid_only).max()
    late = int(1.0 / DT)  # a second after the turn: the PID-only course still 3 cm/m off the nose
    assert abs(pid_only[late]) > 0.025 and np.abs(both[late:]).max() < 0.01
    assert attitude_lag_from_gains(0.0, 0.2) == 0.0  # no such loop: no lead
