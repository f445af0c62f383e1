"""The robust law's end game: the commit (terminal lock) and no livelock on the D boundary.

A UAV is flown in closed loop through the pure law and the unicycle model with a yaw-rate lag,
against a neighbour deadline scripted by the test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.core.kinematics import propagate
from companion.core.law import LawConfig, LawState, Obs, step, virtual_time

EPOCH = 1000.0  # absolute clock of the scripted flights
R_M = 0.05


def _cfg(**kw) -> LawConfig:
    return LawConfig(dt_s=0.02, yaw_lag_s=0.2, arrival_radius_m=R_M, **kw)


def _fly(target_x_m: float, deadline_at, cfg: LawConfig, t_end_s: float = 14.0, wbar: float = 1.0):
    """One UAV from the origin heading +x at 1 m/s; returns (entry time, path length, max value)."""
    x = y = th = w_act = t = path = 0.0
    st = LawState()
    top = -math.inf
    while t < t_end_s:
        obs = Obs(x, y, th, target_x_m, 0.0, 1.0, wbar, EPOCH + t)
        w, value, st, counts = step(obs, deadline_at(t), st, cfg)
        top = max(top, value - EPOCH)
        for _ in range(20):  # 1 ms integration of the 20 ms command
            x, y, th, w_act = propagate(x, y, th, 0.001, w, w_act, 0.001, cfg.yaw_lag_s)
            path += 0.001
            t += 0.001
            if counts and math.hypot(target_x_m - x, y) <= R_M:
                return t, path, top
    return None, path, top


def test_committed_uav_ignores_a_late_raise_and_arrives_on_the_committed_deadline() -> None:
    deadline = EPOCH + 3.0 - R_M + 0.02  # on time (2 cm of slack) for a 3 m straight flight
    # 1 s before the deadline a neighbour raises it by 4 s (someone must loop): too late to follow
    arrive, path, top = _fly(3.0, lambda t: deadline + (4.0 if t > 2.0 else 0.0), _cfg())
    assert arrive is not None and abs(arrive - (deadline - EPOCH)) < 0.03
    assert path < 3.1  # no loop
    assert top > deadline - EPOCH + 3.9  # it still relays the raise to its other neighbours
    # The same raise 3 s before the deadline is followed: the team waits for the one that loops.
    long_deadline = EPOCH + 6.0 - R_M
    arrive, path, _ = _fly(6.0, lambda t: long_deadline + (1.0 if t > 3.0 else 0.0), _cfg())
    assert arrive is not None and abs(arrive - (long_deadline + 1.0 - EPOCH)) < 0.05


def test_early_at_commit_arrives_early_rather_than_loop_alone() -> None:
    # 1.6 m to go (inside 2 rho) and 0.1 s early: the lag leaves too little turn to absorb it.
    deadline = EPOCH + 1.6 - R_M + 0.1
    arrive, path, top = _fly(1.6, lambda t: deadline, _cfg())
    assert arrive is not None and -0.1 <= arrive - (deadline - EPOCH) <= 0.0
    assert path < 2.0 and top <= deadline - EPOCH + 1e-9  # no loop, and no raise for the team
    # Without the commit the same UAV raises the deadline past the Schur gap and flies a loop.
    arrive, path, top = _fly(1.6, lambda t: deadline, _cfg(lock_T_s=0.5))
    assert path > 5.0 and top > deadline - EPOCH + 4.0


def test_no_livelock_on_the_d_boundary_under_random_deadline_raises() -> None:
    """Random starts, and a neighbour deadline raised once at a random time: all arrive.

    The law used to orbit the target at r = 2 rho for ever (phi = pi / 2, the two edges of
    the Schur gap meeting): it priced the path with the CC branch while flying the CS arc.
    """
    n = 300
    for lag_s, seed in ((0.2, 1), (0.4, 2)):
        rng = np.random.default_rng(seed)
        v = np.ones(n)
        wbar = rng.uniform(0.6, 1.5, n)
        rho = v / wbar
        r0 = rng.uniform(0.5, 4.0, n) * rho
        ph0 = rng.uniform(-math.pi, math.pi, n)
        xt, yt = r0 * np.cos(ph0), r0 * np.sin(ph0)
        t0 = virtual_time(r0, ph0, v, wbar)
        raise_at = rng.uniform(0.0, 1.0, n) * t0
        raise_by = rng.choice([0.0, 0.05, 0.1, 0.2, 0.5, 1.0], n)
        base = EPOCH + t0 + 0.3
        cfg = LawConfig(dt_s=0.02, yaw_lag_s=lag_s, arrival_radius_m=R_M)
        st = LawState.initial(n)
        x, y, th, w_act = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
        arrived = np.zeros(n, bool)
        t = 0.0
        while t < 25.0 and not arrived.all():
            nmax = base + np.where(t >= raise_at, raise_by, 0.0)
            w, _, st, counts = step(Obs(x, y, th, xt, yt, v, wbar, EPOCH + t), nmax, st, cfg)
            for _ in range(4):  # 5 ms integration
                x, y, th, w_act = propagate(x, y, th, v * 0.005, w, w_act, 0.005, lag_s)
                t += 0.005
                arrived |= counts & (np.hypot(xt - x, yt - y) <= R_M)
        assert arrived.all(), f"lag {lag_s}: {np.count_nonzero(~arrived)} of {n} never arrive"


def test_short_range_uavs_wait_for_the_far_end_of_the_graph_before_committing(tmp_path) -> None:
    """Chain 1-2-...-6, 0.1 s links with loss: UAVs 1-3 are 1.3 s from their targets, UAV 6 is
    5 s away. UAV 1 hears UAV 2's deadline (1.3 s out) first; committing to it then, before
    UAV 6's reaches it over five hops, left UAVs 1-3 arriving 3.7 s before the others."""
    from companion.config import load
    from sitl.kinematic import run

    head = (
        '[mission]\nname = "chain6"\narrival_radius_m = 0.05\n[control]\nrate_hz = 50.0\n'
        '[comms]\ngraph = "chain"\ndelay_s = 0.1\njitter_s = 0.02\nloss = 0.3\n'
        "[vehicle]\nyaw_rate_lag_s = 0.2\nvelocity_lag_s = 0.2\n"
    )
    uavs = "".join(
        f"[[uav]]\nid = {i + 1}\nx_m = 0.0\ny_m = {3.0 * i}\ntheta_rad = 0.0\nspeed_m_s = 1.0\n"
        f"max_yaw_rate_rad_s = 1.0\ntarget_x_m = {d}\ntarget_y_m = {3.0 * i}\n"
        for i, d in enumerate([1.3, 1.3, 1.3, 3.0, 4.0, 5.0])
    )
    path = tmp_path / "chain6.toml"
    path.write_text(head + uavs)
    cfg = load(path)
    assert cfg.diameter() == 5 and 1.0 < cfg.consensus_time_s() < 1.3
    s = run(cfg, record=False).summary
    assert s["arrived"] == 6 and s["spread_s"] <= 0.1, s


def test_a_loop_sized_raise_too_close_to_the_commit_commits_instead() -> None:
    """1 m from the target (inside 2 rho) and far too early: only a loop loses the time. Raised
    1.55 s before the deadline (commit at 1.5 s, 0.1 s to cross the graph) the raise would reach
    some UAVs after they committed: in SITL one of five arrived 5.5 s before the others."""
    cfg = _cfg(settle_s=0.1)
    now = EPOCH

    def one_tick(deadline_s: float):
        st = LawState(heard_s=now - 5.0, deadline_s=deadline_s)
        obs = Obs(0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, now)
        _, value, st, _ = step(obs, deadline_s, st, cfg)
        return value, bool(st.locked)

    assert one_tick(now + 1.55) == (now + 1.55, True)  # commits early, arrives early alone-free
    value, locked = one_tick(now + 1.8)  # in time for the team to follow: raise past the gap
    assert value > now + 5.0 and not locked


@pytest.mark.parametrize(
    ("speed_m_s", "lag_s", "range_m", "bearing_rad"),
    [(4.0, 0.3, 5.0, 0.6), (4.0, 0.4, 5.0, 1.2), (4.0, 0.4, 8.0, 2.0), (2.5, 0.4, 8.0, 1.2)],
)
def test_a_fast_uav_with_a_lag_aims_its_last_metres(speed_m_s, lag_s, range_m, bearing_rad) -> None:
    """Near the target the prediction's horizon shrinks (the predicted position must not pass
    the target); the predicted heading must shrink with it. Turned for the whole coast at a
    position not yet reached, the pose read as already aimed: a fast UAV with a lag the law
    knows under-steered its last 2 v tau metres, passed 0.1-0.6 m from the target and looped
    past it for ever (each of these; Sim 2's fast UAVs at 0.3-0.4 s lags)."""
    wbar, dt = 2.0, 0.02
    cfg = LawConfig(dt_s=dt, yaw_lag_s=lag_s, arrival_radius_m=R_M, expect_peers=False)
    xt, yt = range_m * math.cos(bearing_rad), range_m * math.sin(bearing_rad)
    x = y = th = w_act = t = 0.0
    st = LawState()
    arrived_s = None
    while t < range_m / speed_m_s + 10.0 and arrived_s is None:
        w, _, st, counts = step(Obs(x, y, th, xt, yt, speed_m_s, wbar, EPOCH + t), -math.inf, st, cfg)
        for _ in range(20):
            x, y, th, w_act = propagate(x, y, th, speed_m_s * 0.001, w, w_act, 0.001, lag_s)
            t += 0.001
            if counts and math.hypot(xt - x, yt - y) <= R_M:
                arrived_s = t
                break
    t0_s = virtual_time(range_m, bearing_rad, speed_m_s, wbar)
    assert arrived_s is not None and arrived_s < t0_s + 2.0 * lag_s + 0.5, (arrived_s, t0_s)  # no loop


@pytest.mark.parametrize(
    ("lag_s", "dead_s", "bearing_rad"), [(0.2, 0.08, 2.0), (0.4, 0.04, 2.0), (0.2, 0.0, 0.3), (0.4, 0.04, 0.3)]
)
def test_the_last_metres_of_a_fast_lagged_uav_pass_through_a_1_cm_disc(lag_s, dead_s, bearing_rad) -> None:
    """3 m/s, a course that answers through a lag after a dead time (the law told both), R = 1 cm.
    Closer than v x coast the predicted pose is cut short and a bearing loop on it steers on a
    pose its command cannot reach: it missed by 12-18 mm (the first two) and looped. The rate
    whose lagged response passes through the target arrives on the first pass."""
    from collections import deque

    v, wbar, dt, r_m = 3.0, 1.0, 0.02, 0.01
    cfg = LawConfig(dt_s=dt, yaw_lag_s=lag_s, arrival_radius_m=r_m, expect_peers=False)
    xt, yt = 4.0 * math.cos(bearing_rad), 4.0 * math.sin(bearing_rad)
    x = y = th = w_act = t = 0.0
    st = LawState()
    in_flight = deque([0.0] * round(dead_s / 0.001))  # the commands still in the dead time, 1 ms apart
    arrived_s = None
    first_pass_s = virtual_time(4.0, bearing_rad, v, wbar) + 2.0 * (lag_s + dead_s) + 0.5
    while t < first_pass_s and arrived_s is None:
        obs = Obs(x, y, th, xt, yt, v, wbar, EPOCH + t, lag_s=lag_s, dead_s=dead_s)
        w, _, st, counts = step(obs, -math.inf, st, cfg)
        for _ in range(20):
            in_flight.append(w)
            x, y, th, w_act = propagate(x, y, th, v * 0.001, in_flight.popleft(), w_act, 0.001, lag_s)
            t += 0.001
            if counts and math.hypot(xt - x, yt - y) <= r_m:
                arrived_s = t
                break
    assert arrived_s is not None and arrived_s < first_pass_s, (arrived_s, first_pass_s)
