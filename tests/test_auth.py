"""Signed messages: keys, what a member, an outsider, a stale process and another team can and cannot do."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion import auth, protocol
from companion.config import ConfigError, load
from companion.io.keys import TABLE, credentials, make_team
from companion.io.mocap_source import MocapSource
from companion.io.peers import PeerLink
from companion.io.zenoh_link import ZenohSettings, loopback, open_session

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "mission_configs" / "sitl" / "ring5.toml"


@pytest.fixture(scope="module")
def team(tmp_path_factory) -> tuple:
    cfg = load(MISSION)
    d = tmp_path_factory.mktemp("keys")
    make_team(cfg, d)
    creds = {u.id: credentials(cfg, auth.uav_principal(u.id), str(d)) for u in cfg.uavs}
    return cfg, d, creds


def link(cfg, uid: int, creds) -> PeerLink:
    ring = [(1, 2), (2, 3), (3, 4), (4, 5), (5, 1)]
    nb = [b for a, b in ring if a == uid] + [a for a, b in ring if b == uid]
    name = cfg.mission.name
    return PeerLink(name, uid, [1, 2, 3, 4, 5], nb, ZenohSettings(), 1.0, 600.0, ring, creds=creds)


def said(cfg, creds: auth.Credentials, uid: int, seq: int, value: float, state="fly", run="", boot="b2", t=None):
    """(key, payload) of UAV ``uid``'s message, signed with ``creds``."""
    t = time.time() if t is None else t
    msg = protocol.PeerValue(uid, seq, t, value, "robust", state, None, boot, run)
    return protocol.key(cfg.mission.name, "peer", uid), protocol.encode_peer(
        msg, cfg.mission.name, creds.sign, creds.team_id
    )


def test_keys_are_made_private_and_loaded_only_when_complete_and_matching(team, tmp_path) -> None:
    cfg, d, creds = team
    names = sorted(p.name for p in d.iterdir())
    assert names == sorted([TABLE, "mocap.key", *(f"uav{u.id}.key" for u in cfg.uavs)])
    assert all((d / n).stat().st_mode & 0o777 == 0o600 for n in names if n.endswith(".key"))
    assert creds[1].signs and creds[1].team_id == creds[5].team_id and len(creds[1].team_id) == 16
    with pytest.raises(ConfigError, match="companion keys"):  # no keys given: says how to make them
        credentials(cfg, "uav1", None)
    assert credentials(load(MISSION, ["comms.auth=none"]), "uav1", None) is auth.NONE
    other = tmp_path / "other"
    make_team(cfg, other)
    (tmp_path / "mixed").mkdir()
    (tmp_path / "mixed" / TABLE).write_text((d / TABLE).read_text())
    (tmp_path / "mixed" / "uav1.key").write_bytes((other / "uav1.key").read_bytes())
    os.chmod(tmp_path / "mixed" / "uav1.key", 0o600)
    with pytest.raises(ConfigError, match="not the key"):  # another team's private key
        credentials(cfg, "uav1", str(tmp_path / "mixed"))
    os.chmod(other / "uav2.key", 0o644)
    with pytest.raises(ConfigError, match="chmod 600"):
        credentials(cfg, "uav2", str(other))
    with pytest.raises(ConfigError, match="no key for uav6"):
        credentials(load(ROOT / "mission_configs" / "ring10.toml", ["mission.name=ring5"]), "uav1", str(d))
    with pytest.raises(ConfigError, match="keys of mission"):
        credentials(load(MISSION, ["mission.name=elsewhere"]), "uav1", str(d))


def test_only_the_member_a_key_names_is_heard(team) -> None:
    cfg, d, creds = team
    one = link(cfg, 1, creds[1])  # neighbours 2 and 5
    now = time.time()
    one._on_peer(*said(cfg, creds[2], 2, 1, now + 10))
    assert one.table.entries[2].value == pytest.approx(now + 10)
    k2 = protocol.key(cfg.mission.name, "peer", 2)
    # UAV 3 (a member) speaks for UAV 2 with its own key: refused
    _, by3 = said(cfg, creds[3], 2, 2, now + 100)
    one._on_peer(k2, by3)
    # an outsider with a key of its own, a sequence number of 2^40
    guess = auth.Credentials("ed25519", "uav2", creds[1].team, auth.generate())
    one._on_peer(*said(cfg, guess, 2, 2**40, now + 120))
    one._on_peer(*said(cfg, guess, 2, 2**40 + 1, now, state="withdrawn"))
    # unsigned, and a genuine message with one byte of its value changed
    one._on_peer(*said(cfg, _unsigned(creds), 2, 3, now))
    k, data = said(cfg, creds[2], 2, 4, now + 11)
    i = data.index(b'"val":') + 8
    one._on_peer(k, data[:i] + bytes([data[i] ^ 0x01]) + data[i + 1 :])
    assert one.rejected["bad_signature"] == 4 and one.rejected["unsigned"] == 1
    assert one.table.entries[2].value == pytest.approx(now + 10) and 2 not in one.table.withdrawn
    one._on_peer(*said(cfg, creds[2], 2, 5, now + 12))  # the forged 2^40 locked nobody out
    assert one.table.entries[2].value == pytest.approx(now + 12) and one.table.entries[2].seq == 5
    # another team (same mission name, other keys): another run
    other = auth.Credentials("ed25519", "uav2", auth.TeamKeys("x", {"uav2": b"\1" * 32}), auth.generate())
    one._on_peer(*said(cfg, other, 2, 6, now + 50))
    assert one.rejected["other_run"] == 1 and one.table.entries[2].value == pytest.approx(now + 12)
    # a non-neighbour's flight value is not even verified (it changes nothing here)
    before = dict(one.rejected)
    one._on_peer(*said(cfg, guess, 3, 1, now + 300))
    assert dict(one.rejected) == before and 3 not in one.table.entries


def test_a_member_that_missed_a_ready_still_joins_once_the_others_agreed(team) -> None:
    """Ready messages are said every 0.1 s and may be lost: the first of UAV 5's that UAV 1 hears
    may already carry the run UAV 5 agreed. It still counts as UAV 5's ready (before UAV 1 has
    agreed), so UAV 1 agrees the same run; after that, only the agreed run is heard."""
    cfg, d, creds = team
    five = link(cfg, 5, creds[5])
    one = link(cfg, 1, creds[1])
    now = time.time()
    boots = {u: f"boot{u}" for u in (2, 3, 4)} | {1: one.boot, 5: five.boot}
    for u in (1, 2, 3, 4):
        five._on_peer(*said(cfg, creds[u], u, 1, now, state="ready", boot=boots[u]))
    run = five.agree_run(now + 3.0)
    for u in (2, 3, 4):
        one._on_peer(*said(cfg, creds[u], u, 1, now, state="ready", boot=boots[u]))
    one._on_peer(*said(cfg, creds[5], 5, 7, now, state="ready", run=run, boot=five.boot))
    assert set(one.ready) == {2, 3, 4, 5} and not one.rejected, one.rejected
    assert one.agree_run(now + 3.0) == run
    one._on_peer(*said(cfg, creds[5], 5, 8, now + 4, run="0123456789abcdef", boot=five.boot))
    assert one.rejected["other_run"] == 1


def _unsigned(creds) -> auth.Credentials:
    """Mode "none" with the team's fingerprint: well-formed, unsigned."""
    return auth.Credentials("none", "uav2", creds[1].team, None)


def test_a_run_hears_its_own_members_only(team) -> None:
    cfg, d, creds = team
    one = link(cfg, 1, creds[1])
    now = time.time()
    for u in (2, 3, 4, 5):
        one._on_peer(*said(cfg, creds[u], u, 1, now, state="ready", boot=f"new{u}"))
    assert set(one.ready) == {2, 3, 4, 5} and one.boots[2] == "new2"
    run = one.agree_run(now + 3.0)
    two = link(cfg, 2, creds[2])
    two.boot = two.boots[2] = "new2"
    for u in (1, 3, 4, 5):
        two._on_peer(*said(cfg, creds[u], u, 1, now, state="ready", boot=one.boot if u == 1 else f"new{u}"))
    assert two.agree_run(now + 3.0) == run  # every member names the same run
    # a stale companion of UAV 2 from the previous run, still flying, signs with the same key
    one._on_peer(*said(cfg, creds[2], 2, 900, now + 100, run="0123456789abcdef", boot="old2"))
    assert one.rejected["other_run"] == 1 and 2 not in one.table.entries
    one._on_peer(*said(cfg, creds[2], 2, 2, now + 5, run=run, boot="new2"))
    assert one.table.entries[2].value == pytest.approx(now + 5)
    # a genuine message of this run, replayed two seconds later
    k, data = said(cfg, creds[2], 2, 3, now + 6, run=run, boot="new2", t=now - 2.0)
    one._on_peer(k, data)
    assert one.rejected["stale"] == 1 and one.table.entries[2].seq == 2


def test_two_live_processes_for_one_uav_stop_the_start_and_a_restart_replaces(team) -> None:
    cfg, d, creds = team
    one = link(cfg, 1, creds[1])
    now = time.time()
    one._on_peer(*said(cfg, creds[2], 2, 1, now, state="ready", boot="a"))
    one._on_peer(*said(cfg, creds[2], 2, 1, now, state="ready", boot="b"))
    assert one.conflicts == {2: {"a", "b"}} and one.boots[2] == "a"
    assert any("two companions speak for UAV 2" in e for _, e in one.events)
    three = link(cfg, 1, creds[1])
    three._on_peer(*said(cfg, creds[2], 2, 1, now, state="ready", boot="a"))
    three.heard_s[2] = now - 5.0  # the first process went quiet: a restart
    three._on_peer(*said(cfg, creds[2], 2, 1, now, state="ready", boot="b"))
    assert not three.conflicts and three.boots[2] == "b"


def test_a_forged_liveliness_loss_withdraws_nobody_who_still_speaks(team) -> None:
    cfg, d, creds = team
    one = link(cfg, 1, creds[1])
    one._on_peer(*said(cfg, creds[2], 2, 1, time.time() + 10))
    lost_s = time.time() - 0.5
    one._confirm_lost(2, lost_s)  # signed messages after the token went: still here
    assert 2 in one.table.entries and 2 not in one.table.withdrawn
    one._confirm_lost(2, time.time() + 1.0)  # silent since: withdrawn
    assert 2 in one.table.withdrawn


def test_a_forged_or_replayed_mocap_pose_steers_nothing(team) -> None:
    cfg, d, creds = team
    mocap = credentials(cfg, auth.MOCAP, str(d))
    src = MocapSource(None, cfg.mission.name, 1, creds=creds[1])  # no session: fed directly
    k = protocol.key(cfg.mission.name, "mocap", 1)
    now = time.time()

    def pose(c, seq, x, boot="m1", t=None):
        p = protocol.MocapPose(1, seq, now if t is None else t, x, 0.0, 1.0, 0.0, boot)
        return protocol.encode_mocap(p, cfg.mission.name, c.sign, c.team_id)

    src._on_sample(k, pose(mocap, 1, 1.0))
    assert src.latest.x_m == 1.0
    src._on_sample(k, pose(creds[2], 2, 9.0))  # a member's key is not the mocap's
    src._on_sample(k, pose(auth.Credentials("ed25519", "mocap", mocap.team, auth.generate()), 3, 9.0))
    src._on_sample(k, pose(mocap, 1, 9.0))  # replayed sequence
    src._on_sample(k, pose(mocap, 50, 9.0, boot="old", t=now - 10))  # an older publisher's stream
    assert src.latest.x_m == 1.0
    assert src.rejected == {"bad_signature": 2, "replayed_or_reordered": 2}
    src._on_sample(k, pose(mocap, 1, 2.0, boot="m2", t=now + 0.01))  # the publisher restarted
    assert src.latest.x_m == 2.0


def test_an_outsider_on_real_zenoh_changes_nothing(team) -> None:
    """Two members and an outsider on loopback sessions: every forgery is refused and counted."""
    cfg, d, creds = team

    async def main() -> tuple[PeerLink, PeerLink]:
        one = link(cfg, 1, creds[1])
        two = link(cfg, 2, creds[2])
        one.settings = loopback(17601, [17602])
        two.settings = loopback(17602, [17601])
        await one.open()
        await two.open()
        out = open_session(ZenohSettings(connect=("tcp/127.0.0.1:17601", "tcp/127.0.0.1:17602"), multicast=False))
        await asyncio.sleep(0.8)
        guess = auth.Credentials("ed25519", "uav2", creds[1].team, auth.generate())
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            now = time.time()
            two.publish(now + 20.0, "robust", "fly")
            out.put(*said(cfg, guess, 2, 2**40, now + 120.0))
            out.put(*said(cfg, guess, 2, 2**40, now, state="withdrawn"))
            out.put(*said(cfg, _unsigned(creds), 2, 2**40, now + 120.0))
            await asyncio.sleep(0.02)
        await asyncio.sleep(0.3)
        out.close()
        one.close()
        two.close()
        return one, two

    one, _ = asyncio.run(main())
    e = one.table.entries[2]
    assert e.value < time.time() + 21.0 and e.seq < 1000  # the genuine value, never the forged one
    assert one.rejected["bad_signature"] >= 100 and one.rejected["unsigned"] >= 50
    assert 2 not in one.table.withdrawn and one.states[2] == "fly"


def test_fly_refuses_to_start_without_its_key(tmp_path) -> None:
    p = subprocess.run(
        [sys.executable, "-m", "companion.cli", "fly", "--config", str(MISSION), "--uav", "1"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2 and "companion keys" in p.stderr
    p = subprocess.run(
        [sys.executable, "-m", "companion.cli", "keys", str(MISSION), "--out", str(tmp_path / "k")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 0 and "uav3.key (private, 0600)" in p.stdout
    assert json.dumps(sorted(x.name for x in (tmp_path / "k").iterdir())).count(".key") == 6


# ---- SITL: the whole team, with an outsider, and with a second team on the same endpoints ----------

# The companion is told nothing of the vehicle: the fake flies its default plant (0.2 s lags), the
# companion identifies it, as it would a real one.
SITL_SETS = ["mission.arrival_radius_m=0.05"]


def _set1(tmp: Path, name: str) -> Path:
    p = tmp / f"{name}.toml"  # a private copy: its path tells this test's children apart
    p.write_text((ROOT / "mission_configs" / "table1_set1.toml").read_text())
    return p


@pytest.mark.sitl
def test_sitl_an_outsider_forging_at_50_hz_changes_nothing_and_is_counted(tmp_path: Path) -> None:
    """Raises of 120 s with sequence 2^40 and withdrawals in UAV 2's name, unsigned and signed with
    guessed keys, tampered and re-addressed genuine messages, all flight long: the team arrives as
    without it and the report counts every refusal."""
    from sitl.faults import outsider
    from sitl.replay import Action, Plan, run_sitl

    config = _set1(tmp_path, "outsider")
    cfg = load(config, SITL_SETS)
    plan = Plan(actions=(Action(0.5, "call", call=lambda: outsider(cfg, seconds=14.0, rate_hz=50.0)),))
    s = run_sitl(str(config), SITL_SETS, tmp_path / "out", plan=plan)
    assert s["arrived"] == 2 and s["ok"], s
    assert abs(s["spread_m"]) <= 0.05 and s["ratio"] <= 1.05, s
    got = s["rejected"]["1"]  # UAV 1 hears UAV 2: every forgery in UAV 2's name reached it
    for reason in ("peer.unsigned", "peer.bad_signature", "peer.other_run", "peer.schema_v1"):
        assert got.get(reason, 0) >= 300, (reason, got)
    report = (tmp_path / "out" / "report.md").read_text()
    assert "## Rejected messages" in report and "peer.bad_signature" in report


@pytest.mark.sitl
def test_sitl_two_teams_with_one_mission_name_on_shared_endpoints_do_not_mix(tmp_path: Path) -> None:
    """Two replays of Table I set 1 at once, the second's companions connected to the first's
    endpoints too: each team refuses the other's messages (another key table) and both arrive."""
    a, b = _set1(tmp_path, "team_a"), _set1(tmp_path, "team_b")
    sets = [x for s in SITL_SETS for x in ("--set", s)]
    base = load(a).flight.zenoh_port_base
    cmd = [sys.executable, "-m", "companion.cli", "replay", "--json", *sets]
    pa = subprocess.Popen([*cmd, str(a), "--out", str(tmp_path / "a")], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    time.sleep(1.0)
    shared = [x for i in range(2) for x in ("--zenoh-connect", f"tcp/127.0.0.1:{base + i}")]
    pb = subprocess.Popen(
        [*cmd, str(b), "--out", str(tmp_path / "b"), "--port-offset", "100", *shared],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    out_a, out_b = pa.communicate(timeout=300)[0], pb.communicate(timeout=300)[0]
    assert pa.returncode == 0 and pb.returncode == 0, (out_a[-2000:], out_b[-2000:])
    for out in (out_a, out_b):
        s = json.loads(out.strip().splitlines()[-1])
        assert s["arrived"] == 2 and s["ok"] and abs(s["spread_m"]) <= 0.05 and s["ratio"] <= 1.05, s
    sb = json.loads(out_b.strip().splitlines()[-1])
    assert all(r.get("peer.other_run", 0) > 100 for r in sb["rejected"].values()), sb["rejected"]
