"""The identifications against plants whose response is known (open loop, sitl.plant)."""

from __future__ import annotations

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
    return float(ist.lag_s[0]), float(vst.lag_s[0])


@pytest.mark.parametrize("tau_v", [0.0, 0.1, 0.3, 0.5])
def test_velocity_loop_lag_is_recovered(tau_v: float) -> None:
    _, found = _fly(PlantParams(model="first_order", yaw_rate_lag_s=0.2, velocity_lag_s=tau_v), 30.0)
    assert abs(found - tau_v) <= max(0.1 * tau_v, 0.02), found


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
    assert np.allclose(big.cost[:4], small.cost) and np.allclose(big.lag_s[:4], small.lag_s)
    assert np.allclose(big.cost[-4:], ident.update(before, course, w, cfg).cost[-4:])
    assert abs(float(small.lag_s[0]) - 0.25) < 0.03
