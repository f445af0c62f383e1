"""The companion's avoidance stage (``Node._avoid``): which members' said positions it flies by.

No link is opened: the node is built, its traffic table filled as the peer link would fill it,
and the stage called directly at one tick.
"""

from __future__ import annotations

import time
from pathlib import Path

from companion.config import load
from companion.io.keys import make_team
from companion.io.peers import Traffic
from companion.io.zenoh_link import loopback
from companion.node import TRAFFIC_FORGET_S, Node, NodeOptions

ROOT = Path(__file__).resolve().parents[1]


def node(tmp: Path) -> Node:
    text = (ROOT / "mission_configs" / "sitl" / "headon2.toml").read_text()
    text = text.replace("[comms]\n", '[comms]\nkeys_dir = "keys"\n')  # signed, as flown
    p = tmp / "m.toml"
    p.write_text(text)
    make_team(load(p), tmp / "keys")
    return Node(NodeOptions(load(p), 1, "udpin://0.0.0.0:14999", loopback(7999, [])))


def test_an_arrived_member_stays_an_obstacle_after_its_companion_ends(tmp_path: Path) -> None:
    """UAV 2 said "arrived" 1 m ahead of UAV 1 and then went quiet (its companion landed and ended):
    long after TRAFFIC_FORGET_S it is still where it landed, and UAV 1 still steers clear. A member
    that withdrew (a pilot took it) is not known to stay put: forgotten after TRAFFIC_FORGET_S."""
    n = node(tmp_path)
    now = time.time()
    old = now - 4.0 * TRAFFIC_FORGET_S
    for state, kept in (("arrived", True), ("withdrawn", False)):
        n.peers.traffic = {2: Traffic(1.5, 0.0, 0.0, 0.0, old, 7, state, "b")}
        w = n._avoid(0.0, 0.0, 0.0, 0.0, now, 10.0)
        assert (abs(w) > 0.1) == kept, (state, w)
    # and a fresh withdrawn member is an obstacle too (its margin grows with its age)
    n.peers.traffic = {2: Traffic(1.5, 0.0, 0.0, 0.0, now - 0.1, 7, "withdrawn", "b")}
    assert abs(n._avoid(0.0, 0.0, 0.0, 0.0, now, 10.0)) > 0.1


def test_abreast_and_held_off_its_turn_the_companion_drops_back_until_behind(tmp_path: Path) -> None:
    """UAV 2 flies beside UAV 1, 1.2 m on its right, the same way and closing a little; UAV 1's law
    asks to turn right, towards it, which the pair's barrier forbids. Held off so for
    ``drop_back_after_s`` (0.2 s), UAV 1 drops back: it turns left at full rate (an event names
    UAV 2), keeps turning on the next tick though its law now asks nothing, and flies its law
    again once UAV 2 is ahead of it."""
    n = node(tmp_path)
    wbar = n.uav.max_yaw_rate_rad_s
    now = time.time()
    n.peers.traffic = {2: Traffic(0.0, -1.2, 1.0, 0.1, now, 7, "fly", "b")}
    first = n._avoid(-0.5 * wbar, 0.0, 0.0, 0.0, now, 10.0, 0.1)
    assert -0.5 * wbar < first < 0.5 * wbar  # held off its turn, not yet for long
    assert n._avoid(-0.5 * wbar, 0.0, 0.0, 0.0, now, 10.0, 0.1) == wbar
    assert any(e.startswith("avoidance: dropping back behind UAV 2, turning left") for e in n.events), n.events
    assert n._avoid(0.0, 0.0, 0.0, 0.0, now, 10.0) == wbar  # the manoeuvre has a memory
    n.peers.traffic = {2: Traffic(2.0, -1.2, 1.0, 0.0, now, 8, "fly", "b")}
    assert n._avoid(0.0, 0.0, 0.0, 0.0, now, 10.0) == 0.0  # it is behind UAV 2: the law again


def test_with_time_to_lose_the_companion_swerves_wider(tmp_path: Path) -> None:
    """UAV 2 crosses 3 m ahead from the right (1.5 m off UAV 1's line, flying north). Both swerve;
    the one whose law has it losing time (``LawState.absorbing``) keeps ``yield_margin_m`` more."""
    n = node(tmp_path)
    now = time.time()
    rates = []
    for yielding in (False, True):
        n.peers.traffic = {2: Traffic(3.0, -1.5, 0.0, 1.0, now, 7, "fly", "b")}
        rates.append(n._avoid(0.0, 0.0, 0.0, 0.0, now, 10.0, 0.02, yielding))
    assert rates[0] < -0.1 and rates[1] < rates[0] - 0.1, rates  # right, behind it; wider when yielding


def test_the_companion_counts_a_neighbours_said_turn(tmp_path: Path) -> None:
    """UAV 2 crosses 3 m ahead from the right, flying north; turning left (west, towards UAV 1's
    path) it is more of a conflict than flying straight on, turning right (east, away) less: UAV 1
    swerves hardest in the first case, least in the last (the peer message's fifth number)."""
    n = node(tmp_path)
    now = time.time()
    rates = []
    for turn in (0.8, 0.0, -0.8):
        n.peers.traffic = {2: Traffic(3.0, -1.5, 0.0, 1.0, now, 7, "fly", "b", turn)}
        rates.append(n._avoid(0.0, 0.0, 0.0, 0.0, now, 10.0, 0.02))
    assert rates[0] < rates[1] - 0.1 and rates[1] < rates[2] - 0.1, rates


def test_the_companion_gives_a_member_with_time_to_lose_the_wider_berth(tmp_path: Path) -> None:
    """UAV 2 crosses 3 m ahead from the right, flying north. Said to have time to lose (its
    message's ``yd``), it gives way and UAV 1, with none, stands on: it keeps only 2 r_c, so it
    swerves less than from a UAV 2 that has none to lose either (both give way)."""
    n = node(tmp_path)
    now = time.time()
    rates = []
    for yielding in (False, True):
        n.peers.traffic = {2: Traffic(3.0, -1.5, 0.0, 1.0, now, 7, "fly", "b", 0.0, yielding)}
        rates.append(n._avoid(0.0, 0.0, 0.0, 0.0, now, 10.0, 0.02))
    assert rates[0] < -0.1 and rates[0] + 0.05 < rates[1] <= 0.0, rates
