"""Pure core pieces: consensus bookkeeping, avoidance triggers, the law's scalar/array parity."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.core import avoidance, consensus
from companion.core.law import LawConfig, LawState, Obs, optimal_rate, step, virtual_time
from companion.core.metrics import lower_bound, spread


def test_neighbour_table_rejects_and_counts() -> None:
    t = consensus.NeighbourTable(neighbours=frozenset({2, 3}), timeout_s=1.0)
    assert t.offer(2, 10.0, 0.0, 1, 0.0, 0.0, 100.0) is None
    assert t.offer(7, 10.0, 0.0, 1, 0.0, 0.0, 100.0) == "not_a_neighbour"
    assert t.offer(2, math.nan, 0.0, 2, 0.0, 0.0, 100.0) == "non_finite"
    assert t.offer(2, 1e9, 0.0, 3, 0.0, 0.0, 100.0) == "implausible"
    assert t.offer(2, 11.0, 0.0, 1, 0.0, 0.0, 100.0) == "replayed_or_reordered"
    assert t.offer(3, 20.0, 0.5, 1, 0.5, 0.0, 100.0) is None
    assert t.fresh(0.9) == {2: 10.0, 3: 20.0}
    assert t.fresh(1.2) == {3: 20.0} and t.fresh(1.6) == {}  # stale after 1 s
    t.withdraw(3)
    assert t.fresh(0.9) == {2: 10.0}
    assert sum(t.rejected.values()) == 4


def test_edge_max_matches_table() -> None:
    own = np.array([1.0, 5.0, 2.0])
    recv = np.array([0, 0, 2])
    val = np.array([3.0, 9.0, 1.0])
    got = np.array([0.0, 0.0, 0.9])
    out = consensus.edge_max(own, recv, val, got, now_s=1.5, timeout_s=1.0)
    assert out.tolist() == [1.0, 5.0, 2.0]  # edges received at 0.0 are stale at 1.5
    out = consensus.edge_max(own, recv, val, got, now_s=0.5, timeout_s=1.0)
    assert out.tolist() == [9.0, 5.0, 2.0]


def test_avoidance_triggers_head_on_not_diverging() -> None:
    rho = np.array([1.0, 1.0])
    head_on = avoidance.triggered(
        np.array([0.0, 2.0]), np.array([0.0, 0.0]), np.array([0.0, math.pi]), np.ones(2), rho, 0.5
    )
    assert head_on.all()
    apart = avoidance.triggered(
        np.array([0.0, 2.0]), np.array([0.0, 0.0]), np.array([math.pi, 0.0]), np.ones(2), rho, 0.5
    )
    assert not apart.any()
    far = avoidance.triggered(
        np.array([0.0, 20.0]), np.array([0.0, 0.0]), np.array([0.0, math.pi]), np.ones(2), rho, 0.5
    )
    assert not far.any()


def test_theorem3_counterexample_lower_bound() -> None:
    # Counterexample to Theorem 3: A = (0,0,0,1,1,3,0), B = (0,10,0,1,1,1,10); B cannot arrive at t = 3.
    r = np.array([3.0, 1.0])
    phi = np.zeros(2)
    t0, lb = lower_bound(r, phi, np.ones(2), np.ones(2))
    assert t0 == pytest.approx(3.0)
    assert lb == pytest.approx(5 * math.pi / 3)


def test_spread_definitions() -> None:
    s_m, s_s = spread(np.array([0.05, 0.15]), np.array([1.0, 2.0]), 0.05)
    assert s_m == pytest.approx(0.10) and s_s == pytest.approx(0.05)


def test_optimal_rate_sign_convention() -> None:
    # Target on the left (phi > 0) outside D: turn left (omega > 0); inside D: turn away.
    assert optimal_rate(5.0, 0.5, 1.0, 1.0) == 1.0
    assert optimal_rate(0.5, 1.0, 1.0, 1.0) == -1.0
    assert optimal_rate(5.0, 0.0, 1.0, 1.0) == 0.0
    assert virtual_time(3.0, 0.0, 2.0, 1.0) == 1.5


@pytest.mark.parametrize("law", ["paper", "robust"])
def test_scalar_and_array_law_agree(law: str) -> None:
    cfg = LawConfig(law=law, dt_s=0.02, yaw_lag_s=0.2)
    rng = np.random.default_rng(1)
    n = 40
    x, y, th = rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(-3, 3, n)
    v, w = rng.uniform(0.5, 3, n), rng.uniform(0.5, 2, n)
    nb = rng.uniform(1, 20, n)
    obs = Obs(x, y, th, np.zeros(n), np.zeros(n), v, w, 0.3)
    om_a, val_a, _, cnt_a = step(obs, nb, LawState.initial(n), cfg)
    for i in range(n):
        o = Obs(float(x[i]), float(y[i]), float(th[i]), 0.0, 0.0, float(v[i]), float(w[i]), 0.3)
        om, val, _, cnt = step(o, float(nb[i]), LawState(), cfg)
        assert om == pytest.approx(om_a[i], abs=1e-9)
        assert val == pytest.approx(val_a[i], abs=1e-9)
        assert bool(cnt) == bool(np.broadcast_to(cnt_a, (n,))[i])
        assert abs(om) <= w[i] + 1e-12  # never beyond the yaw-rate limit


def test_peer_link_logs_a_silent_neighbour_once_and_bounds_values() -> None:
    import time

    from companion import protocol
    from companion.io.peers import PeerLink
    from companion.io.zenoh_link import ZenohSettings

    link = PeerLink("m", 1, [1, 2, 3], [2], ZenohSettings(), timeout_s=1.0, max_plausible_s=60.0)
    t = time.time()
    link._on_peer(
        protocol.key("m", "peer", 2), protocol.encode_peer(protocol.PeerValue(2, 1, t, t + 10, "robust", "fly"), "m")
    )
    assert link.neighbour_max(t) == pytest.approx(t + 10.0)
    far = protocol.encode_peer(protocol.PeerValue(2, 2, t, t + 1e6, "robust", "fly"), "m")
    link._on_peer(protocol.key("m", "peer", 2), far)
    assert link.rejected["implausible"] == 1  # no peer can make the team wait past the cap
    link._on_peer(
        protocol.key("m", "peer", 3), protocol.encode_peer(protocol.PeerValue(3, 1, t, t, "robust", "fly"), "m")
    )
    assert 3 not in link.table.entries  # in the team but not a neighbour: ignored for the max
    link._on_peer(
        protocol.key("m", "peer", 9), protocol.encode_peer(protocol.PeerValue(9, 1, t, t, "robust", "fly"), "m")
    )
    assert link.rejected["not_in_team"] == 1
    link._on_peer(
        "companion/v1/m/peer/not-a-number", protocol.encode_peer(protocol.PeerValue(2, 1, t, t, "robust", "fly"), "m")
    )
    assert link.rejected["bad_key"] == 1
    link._on_peer(
        protocol.key("m", "peer", 3), protocol.encode_peer(protocol.PeerValue(2, 5, t, t, "robust", "fly"), "m")
    )
    assert link.rejected["sender_mismatch"] == 1
    assert link.neighbour_max(t + 2.0) == -math.inf
    link.neighbour_max(t + 3.0)
    assert [e for _, e in link.events] == ["peer 2 silent for 2.0 s: left the consensus"]


def test_peer_link_keeps_every_members_said_position_for_avoidance() -> None:
    """Traffic: any member's position (not only a neighbour's), the newest by sequence; a
    message that fails the checks (here: not in the team) adds nothing."""
    import time

    from companion import protocol
    from companion.io.peers import PeerLink
    from companion.io.zenoh_link import ZenohSettings

    link = PeerLink("m", 1, [1, 2, 3], [2], ZenohSettings(), 1.0, 60.0, hear_traffic=True)
    t = time.time()

    def say(uid: int, seq: int, pv: tuple, state: str = "fly", yielding: bool = False) -> None:
        msg = protocol.PeerValue(uid, seq, t + 0.01 * seq, t, "robust", state, pv=pv, yielding=yielding)
        link._on_peer(protocol.key("m", "peer", uid), protocol.encode_peer(msg, "m"))

    say(3, 1, (1.0, 2.0, 0.5, 0.0, 0.0))  # not a neighbour, but it can still fly into us
    say(3, 3, (1.2, 2.0, 0.5, 0.0, 0.3), yielding=True)  # with time to lose
    say(3, 2, (9.0, 9.0, 0.0, 0.0, 0.0))  # older: reordered on the way, not taken
    say(9, 1, (0.0, 0.0, 0.0, 0.0, 0.0))  # not in the team
    say(2, 1, (4.0, 0.0, 0.0, 0.0, 0.0), state="arrived")
    assert sorted(link.traffic) == [2, 3]
    assert (link.traffic[3].x_m, link.traffic[3].seq, link.traffic[3].w_rad_s) == (1.2, 3, 0.3)
    assert link.traffic[3].yielding and not link.traffic[2].yielding
    assert link.traffic[2].state == "arrived"
    assert 3 not in link.table.entries  # its value still counts for nothing here


def test_crossing_time_interpolates_the_entry_into_the_disc() -> None:
    from companion.core.metrics import crossing_time

    t = np.array([0.0, 0.02, 0.02, 0.04, 0.06])  # a repeated sample (same measurement time)
    r = np.array([0.09, 0.07, 0.07, 0.04, 0.02])
    assert abs(crossing_time(t, r, 0.05) - (0.02 + 0.02 * (0.07 - 0.05) / (0.07 - 0.04))) < 1e-12
    r_back = np.array([0.03, 0.06, 0.07, 0.04, 0.02])  # inside, out again (a fly-through), back in
    assert 0.02 < crossing_time(t, r_back, 0.05) < 0.04
    r_out = np.array([0.12, 0.10, 0.10, 0.08, 0.06])  # last sample 1 cm out, closing 1 m/s
    assert abs(crossing_time(t, r_out, 0.05) - 0.07) < 1e-12
