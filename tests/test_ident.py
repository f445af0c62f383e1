"""The identifications against plants whose response is known (open loop, sitl.plant)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from companion.core import ident, velocity_ident
from companion.core.setpoint import body_to_world, body_velocity
from sitl.plant import Plant, PlantParams

DT = 0.02


def _fly(params: PlantParams, seconds: float, lead_s: float = 0.0, turns: bool = True, seed: int = 3):
    """Fly a plant on a random sequence of yaw-rate steps; identify both loops as the companion does."""
    rng = np.random.default_rng(seed)
    plant = Plant(params, [0.0], [0.0], [0.0], 1.0)
    icfg = ident.IdentConfig(dt_s=DT, prior_lag_s=0.3)
    vcfg = velocity_ident.VelocityIdentConfig(dt_s=DT, prior_lag_s=0.2)
    ist, vst = ident.IdentState.initial(1, icfg), velocity_ident.VelocityIdentState.initial(1, vcfg)
    omega = np.zeros(1)
    w_model = np.zeros(1)
    for k in range(int(seconds / DT)):
        if turns and k % 40 == 0:
            omega = np.array([rng.choice([-1.0, -0.5, 0.0, 0.5, 1.0])])
        ist = ident.update(ist, plant.course_rad(), omega, icfg)
        a = np.exp(-DT / max(float(ist.lag_s[0]), 1e-6))
        w_model = omega + (w_model - omega) * a
        fwd, left = body_velocity(np.ones(1), w_model, lead_s)
        sp = np.stack(body_to_world(fwd, left, plant.yaw), axis=1)
        vst = velocity_ident.update(vst, np.stack([plant.v1, plant.v2], axis=1), sp, vcfg)
        for _ in range(4):
            plant.step(DT / 4, fwd, left, omega)
    _fly.integral_1_s = float(vst.integral_1_s[0])  # (the velocity loop's other parameter, for the tests that ask)
    return float(ist.lag_s[0]), float(vst.lag_s[0])


@pytest.mark.parametrize("tau_v", [0.0, 0.1, 0.3, 0.5])
def test_velocity_loop_lag_is_recovered(tau_v: float) -> None:
    _, found = _fly(PlantParams(model="first_order", yaw_rate_lag_s=0.2, velocity_lag_s=tau_v), 30.0)
    assert abs(found - tau_v) <= max(0.1 * tau_v, 0.02), found
    assert _fly.integral_1_s == 0.0  # a first-order loop has no integral


def test_px4_velocity_pid_is_identified_as_a_lag_and_an_integral() -> None:
    """PX4's loop (P 1.8, I 0.4, D 0.2 and a 0.1 s tilt lag) is a lag (1 + D) / P = 0.67 s with an
    integral over P / I = 4.5 s: the grid's 4 s (the nearest) or 8 s, never none."""
    _, found = _fly(PlantParams(model="px4", yaw_rate_lag_s=0.1), 40.0, lead_s=0.0)
    assert 0.6 <= found <= 0.85, found
    assert _fly.integral_1_s in (0.125, 0.25), _fly.integral_1_s


def test_the_transition_is_the_exact_step_of_the_loop() -> None:
    """Each candidate's (v - s, z) over a period against a fine Euler integration of its ODE."""
    dt = 0.02
    phi = velocity_ident.transition(dt)[..., 0]
    for k in range(len(velocity_ident.TAU_K)):
        a = 1.0 / max(velocity_ident.TAU_K[k], velocity_ident.TAU_FLOOR_S)
        c = velocity_ident.RATE_K[k]
        fine = np.linalg.matrix_power(np.eye(2) + np.array([[-a, a], [-c, 0.0]]) * (dt / 20000), 20000)
        assert np.abs(fine - phi[:, :, k]).max() < 1e-4, k


def test_no_excitation_keeps_the_prior() -> None:
    _, found = _fly(PlantParams(model="first_order", yaw_rate_lag_s=0.2, velocity_lag_s=0.5), 20.0, turns=False)
    assert found == pytest.approx(0.2)  # a straight line at constant speed says nothing of the loop


@pytest.mark.parametrize("tau", [0.1, 0.2, 0.35])
def test_course_lag_is_the_yaw_lag_once_the_velocity_loop_is_led_away(tau: float) -> None:
    """With the setpoint led by the true velocity lag the course responds as the nose: first order."""
    lag, _ = _fly(PlantParams(model="first_order", yaw_rate_lag_s=tau, velocity_lag_s=0.3), 40.0, lead_s=0.3)
    assert abs(lag - tau) <= 0.15 * tau, lag


def test_course_lag_without_the_lead_is_the_sum() -> None:
    """Not led, a 0.2 s yaw loop behind a 0.3 s velocity loop looks like ~0.5 s of course lag."""
    lag, _ = _fly(PlantParams(model="first_order", yaw_rate_lag_s=0.2, velocity_lag_s=0.3), 40.0)
    assert 0.35 <= lag <= 0.6, lag


def test_a_large_bank_scores_as_a_small_one() -> None:
    """Many UAVs take other code paths (reused memory, column-wise extremes, several scoring
    blocks): the same figures as a bank of four, and the state before the update stands."""
    rng = np.random.default_rng(5)
    cfg = ident.IdentConfig(prior_lag_s=0.3)
    n = 2 * ident.BLOCK_ROWS + 300
    assert n >= ident.LARGE_BANK
    big, small = ident.IdentState.initial(n, cfg), ident.IdentState.initial(4, cfg)
    course, rate, w = np.zeros(n), np.zeros(n), np.zeros(n)
    for k in range(300):
        if k % 25 == 0:
            w = rng.choice([-1.0, 0.0, 1.0], n)
        rate = w + (rate - w) * np.exp(-DT / 0.25)
        course = course + rate * DT
        before, kept = big, big.cost.copy()
        big = ident.update(big, course, w, cfg)
        small = ident.update(small, course[:4], w[:4], cfg)
        assert np.array_equal(before.cost, kept)  # the last state is not overwritten by the next update
    assert np.allclose(big.cost[..., :4], small.cost) and np.allclose(big.lag_s[:4], small.lag_s)
    assert np.allclose(big.cost[..., -4:], ident.update(before, course, w, cfg).cost[..., -4:])
    assert abs(float(small.lag_s[0]) - 0.25) < 0.03


def _fly_late_loop(tau: float, tau_v: float, seconds: float, seed: int = 4):
    """As :func:`_fly`, the loop ticking as an overloaded companion's did in SITL (a 20 ms period
    ticking every 17-110 ms, 22 Hz on average): every call gets the time since the last tick,
    and the setpoint is held in between (its lead follows the nose's rate at the tick)."""
    rng = np.random.default_rng(seed)
    plant = Plant(PlantParams(model="first_order", yaw_rate_lag_s=tau, velocity_lag_s=tau_v), [0.0], [0.0], [0.0], 1.0)
    icfg = ident.IdentConfig(dt_s=DT, prior_lag_s=0.3)
    vcfg = velocity_ident.VelocityIdentConfig(dt_s=DT, prior_lag_s=0.3)
    ist, vst = ident.IdentState.initial(1, icfg), velocity_ident.VelocityIdentState.initial(1, vcfg)
    omega, t, next_turn_s, elapsed = np.zeros(1), 0.0, 0.0, None
    ticks = 0
    while t < seconds:
        new = omega
        if t >= next_turn_s:
            next_turn_s += 0.8
            new = np.array([rng.choice([-1.0, -0.5, 0.0, 0.5, 1.0])])
        ist = ident.update(ist, plant.course_rad(), omega, icfg, elapsed_s=elapsed)
        fwd, left = body_velocity(np.ones(1), plant.rate, tau_v)  # led by the nose's rate (the gyro)
        sp = np.stack(body_to_world(fwd, left, plant.yaw + 0.5 * DT * plant.rate), axis=1)  # as the companion
        vst = velocity_ident.update(vst, np.stack([plant.v1, plant.v2], axis=1), sp, vcfg, elapsed_s=elapsed)
        omega = new
        elapsed = float(rng.choice([0.017, 0.03, 0.045, 0.06, 0.075, 0.11], p=[0.2, 0.2, 0.25, 0.15, 0.15, 0.05]))
        for _ in range(round(elapsed / 0.001)):
            plant.step(0.001, fwd, left, omega)
        t += elapsed
        ticks += 1
    return float(ist.lag_s[0]), float(vst.lag_s[0]), int(ist.evidence[0]), ticks


@pytest.mark.parametrize("tau", [0.1, 0.2, 0.35])
def test_a_loop_ticking_late_and_unevenly_still_identifies_the_turn(tau: float) -> None:
    """The identifiers model one fixed period: the loop as it ticks is stepped through as whole
    periods with the remainder carried (model time follows the clock), and its ticks of about
    one period are scored. Stepped one period a tick whatever its length, this loop scored 20
    periods in 40 s and read 0.15, 0.27 and 0.44 s for these lags (and a 1.2 s lag for a 0.2 s
    loop in SITL). The course is the nose here (no velocity lag)."""
    lag, _, evidence, ticks = _fly_late_loop(tau, 0.0, 40.0)
    assert evidence >= 0.1 * ticks, (evidence, ticks)  # the ticks of one period teach
    assert abs(lag - tau) <= 0.1 * tau, lag


def test_a_loop_ticking_late_and_unevenly_still_identifies_the_velocity_loop() -> None:
    _, lag_v, _, _ = _fly_late_loop(0.2, 0.2, 40.0)
    assert abs(lag_v - 0.2) <= 0.03, lag_v


def test_noise_fed_back_through_a_holding_circle_does_not_teach_a_fast_lag() -> None:
    """Closed loop on a noisy course (a holding circle's P loop, 5 mrad of noise): the command
    carries the noise of the measurement its period is scored against, so the change seems to
    answer at once. Scored, 20 s of it walked a 0.4 s lag down 8 % here (0.23 s in Sim 2's
    holding circles, where the team then split); only periods whose candidates disagree by more
    than the noise teach."""
    rng = np.random.default_rng(5)
    plant = Plant(PlantParams(model="first_order", yaw_rate_lag_s=0.4, velocity_lag_s=0.0), [0.0], [0.0], [0.0], 1.0)
    icfg = ident.IdentConfig(dt_s=DT, prior_lag_s=0.2)
    st = ident.IdentState.initial(1, icfg)
    omega, ref, lags = np.zeros(1), 0.0, []
    for k in range(int(23.0 / DT)):
        course = plant.course_rad() + rng.normal(0.0, 0.005, 1)
        st = ident.update(st, course, omega, icfg)  # the command held over the period ending now
        if k * DT < 3.0:  # turns that teach the lag
            omega = np.array([rng.choice([-1.0, 1.0])]) if k % 40 == 0 else omega
            ref = float(course[0])
        else:  # a circle held by a P loop on the measured course
            ref += 0.5 * DT
            omega = np.clip(0.5 - 25.0 * (course - ref), -1.5, 1.5)
        lags.append(float(st.lag_s[0]))
        for _ in range(4):
            plant.step(DT / 4, np.ones(1), np.zeros(1), omega)
    taught = lags[int(3.0 / DT)]
    assert abs(taught - 0.4) <= 0.02, taught
    assert min(lags[int(3.0 / DT) :]) >= 0.38, min(lags[int(3.0 / DT) :])


def test_the_priced_coast_follows_a_fall_at_once_and_a_rise_slowly() -> None:
    """The team deadline is a sticky max: a fit's one-tick jump up must not price it."""
    icfg = ident.IdentConfig(dt_s=DT)
    st = ident.IdentState.initial(1, icfg)
    trusted = replace(st, evidence=np.array([icfg.trust_evidence]), coast_s=np.array([0.24]))
    up = ident._priced_coast(replace(trusted, lag_s=np.array([0.30]), dead_s=np.zeros(1)), icfg, DT)
    assert 0.24 < up[0] <= 0.24 + 0.06 * DT / icfg.coast_rise_s + 1e-12, up
    down = ident._priced_coast(replace(trusted, lag_s=np.array([0.20]), dead_s=np.zeros(1)), icfg, DT)
    assert down[0] == pytest.approx(0.20)
    untrusted = ident._priced_coast(replace(trusted, evidence=np.array([3])), icfg, DT)
    assert untrusted[0] == 0.0  # no fit yet: no coast
