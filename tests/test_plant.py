"""The simulators' plant: a large team's carried nose direction flies as the exact one."""

from __future__ import annotations

import numpy as np

from sitl.plant import Plant, PlantParams, _Nose


def _fly(n: int, steps: int, seed: int) -> Plant:
    rng = np.random.default_rng(seed)
    plant = Plant(PlantParams(model="px4"), rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(-3, 3, n), 1.0)
    rate = rng.uniform(-2.0, 2.0, n)
    for k in range(steps):
        if k % 200 == 0:
            rate = rng.uniform(-2.0, 2.0, n)
        plant.step(0.001, np.full(n, 1.0), 0.1 * rate, rate)
    return plant


def test_a_large_team_flies_the_same_paths_as_one_vehicle_at_a_time() -> None:
    """From LARGE_TEAM vehicles the nose's direction is carried by the turn of each step
    (a Taylor rotation) instead of the yaw's cosine and sine: the same positions."""
    n = _Nose.LARGE_TEAM + 44
    many = _fly(n, 2500, seed=4)
    rng = np.random.default_rng(4)
    x0, y0, yaw0 = rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(-3, 3, n)
    for i in (0, 7, n - 1):
        one = Plant(PlantParams(model="px4"), x0[i : i + 1], y0[i : i + 1], yaw0[i : i + 1], 1.0)
        r = np.random.default_rng(4)
        r.uniform(-5, 5, n), r.uniform(-5, 5, n), r.uniform(-3, 3, n)
        rate = r.uniform(-2.0, 2.0, n)
        for k in range(2500):
            if k % 200 == 0:
                rate = r.uniform(-2.0, 2.0, n)
            one.step(0.001, np.full(1, 1.0), 0.1 * rate[i : i + 1], rate[i : i + 1])
        assert abs(one.p1[0] - many.p1[i]) < 1e-9 and abs(one.p2[0] - many.p2[i]) < 1e-9


def test_the_carried_direction_is_recomputed_when_the_yaw_is_set_from_outside() -> None:
    n = _Nose.LARGE_TEAM
    plant = _fly(n, 10, seed=1)
    plant.yaw = plant.yaw + 1.0  # assigned: the next step must not rotate the old direction
    plant.step(0.001, np.full(n, 1.0), np.zeros(n), np.zeros(n))
    assert np.allclose(plant._nose.c, np.cos(plant.yaw), atol=1e-15)
    assert np.allclose(plant._nose.s, np.sin(plant.yaw), atol=1e-15)
