"""The robust law's steering stage against the two ways it once chattered in SITL.

A UAV is flown in closed loop through the pure law and the unicycle model with a yaw-rate lag.
"""

from __future__ import annotations

import math

import numpy as np

from companion.core.kinematics import propagate
from companion.core.law import LawConfig, LawState, Obs, step, virtual_time

EPOCH = 1000.0
R_M = 0.05
LAG_S = 0.2


def _cfg() -> LawConfig:
    return LawConfig(dt_s=0.02, yaw_lag_s=LAG_S, arrival_radius_m=R_M)


def test_a_bearing_inside_the_side_band_is_steered_towards_not_away() -> None:
    """phi slightly right of the nose while the kept side is left (+1, the hysteresis band): the
    rate must turn right, towards the target. The unsigned error side * (|phi| - p_d) turned
    left, away, until phi left the band: a +-0.7 rad/s burst every second on straight legs."""
    obs = Obs(0.0, 0.0, 0.0, 5.0, -0.05, 1.0, 1.0, EPOCH, LAG_S, 0.0)  # phi = -0.01 rad
    w, *_ = step(obs, -math.inf, LawState(side=1.0), _cfg())
    assert w < -0.1, w


def test_on_time_with_timing_jitter_flies_its_optimal_path_without_chatter() -> None:
    """A UAV exactly on time, straight at its target at 0.5 m/s, whose clock (the pose's time)
    jitters by +-2 ms: the slack it measures is noise of +-1 mm. It must fly straight and arrive
    on time; inverting that noise into a bearing (a cube root) gave -wbar ticks every 0.1 s."""
    cfg, rng = _cfg(), np.random.default_rng(5)
    x = y = th = w_act = t = 0.0
    v, wbar, target_x = 0.5, 0.4, 6.0
    st, deadline, rates, entry = LawState(), None, [], None
    while t < 14.0 and entry is None:
        now = EPOCH + t + rng.uniform(-0.002, 0.002)
        obs = Obs(x, y, th, target_x, 0.0, v, wbar, now, LAG_S, 0.0)
        w, value, st, counts = step(obs, deadline or -math.inf, st, cfg)
        deadline = value if deadline is None else deadline  # the team's: this UAV's own on-time epoch
        if t > 0.5:
            rates.append(abs(float(w)))
        for _ in range(20):
            x, y, th, w_act = propagate(x, y, th, v * 0.001, w, w_act, 0.001, LAG_S)
            t += 0.001
            if counts and math.hypot(target_x - x, y) <= R_M:
                entry = EPOCH + t
                break
    assert entry is not None
    assert max(rates) < 0.05 * wbar, max(rates)
    assert abs(entry - deadline) < 0.01, entry - deadline


def test_the_law_steers_on_the_measured_period_and_the_configured_one_is_its_floor() -> None:
    """``Obs.period_s``: the loop as it really ticks. None is the configured period exactly; a
    late loop (0.1 s) caps the gain at 0.5 / 0.1 s, a fast tick never raises it past 0.5 / dt."""
    cfg = LawConfig(dt_s=0.02, yaw_lag_s=0.2)
    base = dict(x_m=0.0, y_m=0.0, theta_rad=0.03, xt_m=10.0, yt_m=0.0, speed_m_s=1.0, wbar_rad_s=1.0, now_s=100.0)

    def omega(period_s: float | None) -> float:
        w, *_ = step(Obs(**base, period_s=period_s), 100.0 + 10.0, LawState(), cfg)  # on time
        return float(w)

    assert omega(None) == omega(0.02)
    assert omega(0.005) == omega(0.02)  # the configured period is the floor
    assert abs(omega(0.1)) < 0.5 * abs(omega(0.02))  # a gentler loop for a slower tick


def test_the_first_deadline_is_priced_on_the_measured_coast_not_the_belief() -> None:
    """A UAV that believes a 0.6 s lag but has measured nothing yet (``deadline_coast_s`` = 0)
    sets the team deadline its unicycle path allows; the deadline is a sticky max, so a
    belief it took would stand. Told its measured coast, the deadline takes that coast; the
    steering flies the belief in both cases."""
    cfg = LawConfig(dt_s=0.02, yaw_lag_s=0.6, arrival_radius_m=R_M)
    v, wbar = 1.0, 1.0
    target = (0.0, 3.0)  # on the left, r = 3 m, phi = pi / 2: the coast flies it past

    def first(coast_s: float | None) -> tuple[float, float]:
        obs = Obs(0.0, 0.0, 0.0, *target, v, wbar, EPOCH, 0.6, 0.0, deadline_coast_s=coast_s)
        w, value, *_ = step(obs, -math.inf, LawState(), cfg)
        return float(value) - EPOCH, float(w)

    unicycle = virtual_time(3.0, math.pi / 2, v, wbar) - R_M / v
    measured_nothing, w0 = first(0.0)
    believed, w1 = first(None)
    measured, w2 = first(0.6)
    assert abs(measured_nothing - (unicycle + 0.5 * cfg.dt_s)) < 0.01, (measured_nothing, unicycle)
    assert believed > unicycle + 0.5, believed  # the belief's 0.6 s coast, straight on: a longer path
    assert measured == believed
    assert w0 == w1 == w2  # the steering is the belief's
