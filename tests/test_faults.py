"""Issue 6: the fault-injection suite in SITL, and the pieces it rests on.

The suite test runs ``companion replay --faults all`` once: ten faults, each a real SITL run of
five fake PX4 processes and five ``companion fly`` processes on loopback Zenoh.
"""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.core.law import LawConfig, LawState, Obs, hold_value, virtual_time
from companion.io.peers import PeerLink
from companion.io.zenoh_link import ZenohSettings
from sitl import fake_control, px4
from sitl.fake_px4 import FakeConfig
from tests.fake_thread import FakeInThread

ROOT = Path(__file__).resolve().parents[1]


def pgrep(pattern: str) -> list[str]:
    return subprocess.run(["pgrep", "-f", pattern], capture_output=True, text=True).stdout.split()


@pytest.mark.sitl
def test_the_fault_suite_survives_every_fault(tmp_path: Path) -> None:
    cfg = tmp_path / "ring5.toml"  # a private copy: its path tells this test's children apart
    cfg.write_text((ROOT / "mission_configs" / "sitl" / "ring5.toml").read_text())
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "companion.cli",
            "replay",
            "--faults",
            "all",
            str(cfg),
            "--json",
            "--out",
            str(tmp_path),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=1500,
    )
    rows = {r["fault"]: r for r in map(json.loads, p.stdout.strip().splitlines())}
    failed = {n: [c["check"] for c in r["checks"] if not c["ok"]] for n, r in rows.items() if not r["survived"]}
    assert p.returncode == 0 and not failed, (failed, p.stderr[-2000:])
    assert sorted(rows) == sorted(
        [
            "kill_one",
            "split_ring",
            "peer_delay",
            "mocap_dropout",
            "autopilot_link_lost",
            "loop_stall",
            "pilot_takeover",
            "offboard_refused",
            "clock_offset",
            "mavlink_garbage",
            "hostile_peer",
        ]
    )
    for r in rows.values():
        assert r["logs_complete"], r["fault"]
        assert all(part["spread_s"] <= 0.15 for part in r["parts"]), r
    assert [p["part"] for p in rows["split_ring"]["parts"]] == [[2], [4, 5]]
    assert rows["peer_delay"]["rejected"]["shim.lost"] > 0  # the shim really dropped messages
    hostile = rows["hostile_peer"]["rejected"]
    for reason in ("peer.bad_signature", "peer.unsigned", "peer.other_run", "peer.stale", "peer.replayed_or_reordered"):
        assert hostile[reason] > 0, (reason, hostile)  # forged, foreign and replayed: refused, counted
    assert rows["hostile_peer"]["ratio"] <= 1.10  # nobody was made to wait for the poison
    table = (tmp_path / "faults.md").read_text()
    assert "| kill_one | yes |" in table and "peer.bad_signature" in table
    time.sleep(0.5)
    assert not pgrep(str(cfg))  # every child stopped


def test_fake_control_channel_pulls_the_fault_levers() -> None:
    ft = FakeInThread(FakeConfig(instance=38))
    with ft as fake:
        loop = ft.loop
        t = asyncio.run_coroutine_threadsafe(fake_control.serve(fake, 14658), loop).result(5)
        try:
            assert fake_control.send(14658, {"cmd": "status"})["mode"] == px4.mode_name(px4.HOLD)
            assert fake_control.send(14658, {"cmd": "link_cut", "on": True})["ok"] and fake.faults.link_cut
            assert fake_control.send(14658, {"cmd": "refuse_offboard", "on": True})["ok"]
            assert fake.faults.refuse_offboard
            r = fake_control.send(14658, {"cmd": "garbage", "n": 8})
            assert r["ok"] and r["counters"]["garbage_sent"] == 8
            assert fake_control.send(14658, {"cmd": "pilot_takeover"})["mode"] == px4.mode_name(px4.POSCTL)
            bad = fake_control.send(14658, {"cmd": "explode"})
            assert not bad["ok"] and "unknown command" in bad["error"]
            assert not fake_control.send(14658, {"cmd": "mocap_blackout", "s": 1})["ok"]  # no mocap here
            assert "error" in fake_control.send(14658, {"nocmd": 1})
        finally:
            loop.call_soon_threadsafe(t.close)


def link(uid: int) -> PeerLink:
    ring = [(1, 2), (2, 3), (3, 4), (4, 5), (5, 1)]
    nb = [b for a, b in ring if a == uid] + [a for a, b in ring if b == uid]
    return PeerLink("m", uid, [1, 2, 3, 4, 5], nb, ZenohSettings(), 1.0, 600.0, ring)


def test_a_split_of_the_ring_is_detected_and_logged() -> None:
    pl = link(4)
    for u in (1, 2, 3, 5):
        pl._on_alive(f"companion/v1/m/alive/{u}", "PUT")
    assert pl.reachable() == {1, 2, 3, 4, 5}
    pl._on_alive("companion/v1/m/alive/1", "DELETE")
    assert pl.reachable() == {2, 3, 4, 5} and not any("split" in e for _, e in pl.events)  # still a path
    pl._on_alive("companion/v1/m/alive/3", "DELETE")
    assert pl.reachable() == {4, 5}
    assert any("team split: my part is [4, 5], cut off from [2]" in e for _, e in pl.events)
    assert 3 in pl.table.withdrawn  # a neighbour's liveliness loss takes it out of the consensus


def test_clock_offsets_flag_peers_ahead_and_tolerate_latency() -> None:
    pl = link(1)
    pl.clock_age_min = {2: 0.10, 5: -0.2, 3: 5.0}  # one-way: 100 ms latency; 5 is 0.2 s ahead; 3 far behind
    assert pl.clock_offsets(0.05) == {5: -0.2, 3: 5.0}


def test_two_way_clock_offset_separates_latency_from_offset() -> None:
    from companion import protocol

    one, two = link(1), link(2)
    now = time.time()
    # UAV 2's clock is 80 ms behind UAV 1's; the network takes 30 ms each way.
    one._on_peer(
        "companion/v1/m/peer/2",
        protocol.encode_peer(protocol.PeerValue(2, 1, now - 0.03 - 0.08, now, "robust", "ready"), "m"),
    )
    age_12 = one.clock_age_min[2]  # 0.03 + 0.08
    two.clock_age_min = {1: 0.03 - 0.08}
    data = protocol.encode_peer(
        protocol.PeerValue(2, 2, now - 0.11, now, "robust", "ready", {1: two.clock_age_min[1]}), "m"
    )
    msg, _ = protocol.decode_peer(data, "companion/v1/m/peer/2")
    assert msg.ages == {1: -0.05}
    time.sleep(0.11)  # of repeated ready messages one per 0.1 s is verified (READY_CHECK_S)
    one._on_peer("companion/v1/m/peer/2", data)
    off = one.clock_offsets(0.05)
    assert abs(off[2] - 0.08) < 5e-3 and abs(age_12 - 0.11) < 5e-3  # offset 80 ms, latency cancelled
    assert one.clock_offsets(0.1) == {}  # within a 100 ms tolerance
    pl = link(1)
    pl.clock_age_min, pl.their_age_min = {2: 0.13}, {2: 0.13}  # 130 ms latency, no offset: fine
    assert pl.clock_offsets(0.05) == {}
    bad = b'\x01{"v":2,"id":2,"seq":3,"t":1,"val":1,"law":"robust","st":"ready","ages":{"x":1}}'
    with pytest.raises(protocol.ProtocolError):
        protocol.decode_peer(bad, "companion/v1/m/peer/2")


def test_a_hovering_uav_raises_the_team_deadline_as_time_passes() -> None:
    obs = Obs(0.0, 0.0, 0.0, 5.0, 0.0, 1.0, 1.0, 100.0)
    state = LawState(deadline_s=103.0)
    v1, s1 = hold_value(obs, state, LawConfig(), resume_s=0.2)
    assert math.isclose(v1, 100.0 + 0.2 + 5.0)  # earliest arrival once it resumes
    later = Obs(0.0, 0.0, 0.0, 5.0, 0.0, 1.0, 1.0, 101.0)
    v2, s2 = hold_value(later, s1, LawConfig(), resume_s=0.2)
    assert v2 > v1 and s2.deadline_s == v2 and math.isnan(s2.est_x)  # the filter restarts on resume
    t, _ = hold_value(obs, state, LawConfig(law="paper"), resume_s=0.2)
    assert math.isclose(t, virtual_time(5.0, 0.0, 1.0, 1.0))  # its T stops falling


def test_replay_rejects_an_unknown_fault() -> None:
    from companion.cli import main

    assert main(["replay", "--faults", "meteor"]) == 2
