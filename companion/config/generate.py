"""Seeded generated teams (``[generator]``): random starts and targets in a disc (the paper's Sim 2)
or crossing traffic (starts round a circle, targets across it)."""

from __future__ import annotations

import numpy as np

from companion.config.schema import GENERATORS, ConfigError, Generator, Uav, require_positive


def generate_uavs(gen: Generator, seed: int) -> tuple[Uav, ...]:
    """Random starts (and targets), deterministic in ``seed``.

    ``random_disc``: in a disc, as the paper's Sim 2. ``crossing``: starts spread round a circle
    of ``radius_m`` (grown so that they are ``min_spacing_m`` apart), each target across the
    circle from its start (within +-45 deg of the antipode, 60-100 % of the radius), targets
    ``min_spacing_m`` apart and from every start, headings within +-30 deg of the target: every
    straight path crosses the middle, the traffic the avoidance must handle.
    """
    if gen.kind not in GENERATORS:
        raise ConfigError(f"generator.kind: unknown generator {gen.kind!r} (choose from {', '.join(GENERATORS)})")
    if gen.n < 1:
        raise ConfigError(f"generator.n: must be >= 1, got {gen.n}")
    if gen.targets not in ("random", "common"):
        raise ConfigError(f"generator.targets: must be 'random' or 'common', got {gen.targets!r}")
    for lo, hi, name in (
        (gen.speed_min_m_s, gen.speed_max_m_s, "speed"),
        (gen.yaw_rate_min_rad_s, gen.yaw_rate_max_rad_s, "yaw_rate"),
    ):
        if not 0 < lo <= hi:
            raise ConfigError(f"generator.{name}_min: must satisfy 0 < min <= max, got {lo}, {hi}")
    require_positive("generator.radius_m", gen.radius_m)
    rng = np.random.default_rng(seed)
    if gen.kind == "crossing":
        return _crossing(gen, rng)

    def disc(k: int) -> np.ndarray:
        rad = gen.radius_m * np.sqrt(rng.uniform(0, 1, k))
        ang = rng.uniform(0, 2 * np.pi, k)
        return np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=1)

    start = disc(gen.n)
    target = disc(gen.n) if gen.targets == "random" else np.zeros((gen.n, 2))
    theta = rng.uniform(0, 2 * np.pi, gen.n)
    v = rng.uniform(gen.speed_min_m_s, gen.speed_max_m_s, gen.n)
    w = rng.uniform(gen.yaw_rate_min_rad_s, gen.yaw_rate_max_rad_s, gen.n)
    return tuple(
        Uav(i + 1, *map(float, (start[i, 0], start[i, 1], theta[i], v[i], w[i], target[i, 0], target[i, 1])))
        for i in range(gen.n)
    )


def _crossing(gen: Generator, rng: np.random.Generator) -> tuple[Uav, ...]:
    n, gap = gen.n, gen.min_spacing_m
    step = 2 * np.pi / n
    ring = gap / (2 * np.sin(0.4 * step) * 0.9) if n > 1 else 0.0  # n points gap apart, jittered
    r_target = max(0.5 * gen.radius_m, ring)
    radius = max(gen.radius_m, r_target + gap)
    ang = step * np.arange(n) + rng.uniform(-0.1, 0.1, n) * step
    start = radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    for _ in range(200):
        turn = rng.uniform(-np.pi / 4, np.pi / 4)  # the whole pattern rotated: paths cross off-centre
        a = ang + np.pi + turn + rng.uniform(-0.1, 0.1, n) * step
        target = r_target * rng.uniform(0.9, 1.0, n)[:, None] * np.stack([np.cos(a), np.sin(a)], axis=1)
        tt = np.hypot(target[:, None, 0] - target[None, :, 0], target[:, None, 1] - target[None, :, 1])
        ts = np.hypot(target[:, None, 0] - start[None, :, 0], target[:, None, 1] - start[None, :, 1])
        np.fill_diagonal(tt, np.inf)
        if tt.min() >= gap and ts.min() >= gap:
            break
    else:
        raise ConfigError(f"generator: no room for {n} targets {gap} m apart (radius {radius:.1f} m)")
    aim = np.arctan2(target[:, 1] - start[:, 1], target[:, 0] - start[:, 0])
    theta = aim + rng.uniform(-np.pi / 6, np.pi / 6, n)
    v = rng.uniform(gen.speed_min_m_s, gen.speed_max_m_s, n)
    w = rng.uniform(gen.yaw_rate_min_rad_s, gen.yaw_rate_max_rad_s, n)
    return tuple(
        Uav(i + 1, *map(float, (start[i, 0], start[i, 1], theta[i], v[i], w[i], target[i, 0], target[i, 1])))
        for i in range(n)
    )
