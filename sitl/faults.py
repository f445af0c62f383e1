"""The fault-injection suite: each fault a real SITL run (fake PX4s + ``companion fly`` processes).

``companion replay --faults NAME|all`` flies ``mission_configs/sitl/ring5.toml`` (five UAVs on a
ring, ~12 s flights) once per fault, injects the fault mid-flight through the replay's timed
actions (kill a companion, a command on a fake PX4's control channel, a hostile Zenoh session)
and checks from the flight logs what must hold:

- the parts of the team that should arrive do, together (spread_s <= 0.15 per part);
- the UAV hit by the fault leaves the way it should (its log says why) and the others carry on;
- every log is complete (ends in DONE), except a killed companion's;
- messages rejected by reason, summed over the logs.
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.config import MissionConfig, load
from companion.core.metrics import spread
from companion.io.flightlog import read_events, read_ticks
from companion.io.flightlog import rejected as rejected_in

from .progress import ProgressView
from .replay import Action, Plan, ReplayError, first_entry, run_sitl

AT_S = 4.0  # faults strike this long into the flight (of ~12 s)


@dataclass(frozen=True)
class Fault:
    name: str
    what: str
    plan: Plan = field(default_factory=Plan)
    sets: tuple[str, ...] = ()
    killed: tuple[int, ...] = ()  # UAV ids whose companion is killed (their log ends abruptly)
    leaves: dict[int, str] = field(default_factory=dict)  # UAV id -> text its log must show
    parts: tuple[tuple[int, ...], ...] | None = None  # groups that arrive together (None: the rest)
    must_log: dict[int, tuple[str | re.Pattern, ...]] = field(default_factory=dict)  # UAV id -> texts, patterns
    spread_s: float = 0.15
    max_ratio: float | None = None  # t* / lower bound at most this (the team was not made to wait)
    min_rejected: tuple[str, ...] = ()  # these rejection reasons must have been counted
    waits_for: int | None = None  # this UAV hovers: no other UAV's deadline may leave it behind


def _outsider_session(cfg: MissionConfig, port_offset: int = 0):
    """A Zenoh session that is no member, connected to every companion's loopback endpoint."""
    from companion.io.zenoh_link import ZenohSettings, open_session

    base = cfg.flight.zenoh_port_base + port_offset
    return open_session(
        ZenohSettings(connect=tuple(f"tcp/127.0.0.1:{base + i}" for i in range(cfg.n)), multicast=False)
    )


def _capture(s, cfg: MissionConfig, seconds: float) -> list[tuple[str, bytes]]:
    from companion import protocol

    captured: list[tuple[str, bytes]] = []
    sub = s.declare_subscriber(
        protocol.key(cfg.mission.name, "peer", "*"),
        lambda smp: captured.append((str(smp.key_expr), smp.payload.to_bytes())),
    )
    time.sleep(seconds)
    sub.undeclare()
    return captured


def forgeries(
    cfg: MissionConfig, victim: int, captured: list[tuple[str, bytes]], now: float
) -> list[tuple[str, bytes]]:
    """Well-formed lies in ``victim``'s name, each as a real outsider could make them.

    What is on the wire is public (the team fingerprint, the victim's boot and run ids), so the
    forgeries carry all of it; what the outsider lacks is the victim's private key. Returned as
    (key, payload) pairs: a raise of 120 s with a sequence number of 2^40 and a withdrawal,
    unsigned, signed with a guessed key, and as schema 1; a genuine message tampered with and
    moved to another member's key; a message made for another key table.
    """
    from companion import auth, protocol

    mission, law = cfg.mission.name, cfg.control.law
    theirs = [protocol.unseal(k, d).obj for k, d in captured if protocol.id_from_key(k) == victim]
    seen = theirs[-1] if theirs else {"team": "", "boot": "", "run": ""}
    guess = auth.generate().sign  # a key of the outsider's own: a guess at the victim's
    k = protocol.key(mission, "peer", victim)
    body = {
        "v": protocol.VERSION,
        "team": seen["team"],
        "boot": seen["boot"],
        "run": seen["run"],
        "id": victim,
        "seq": 2**40,
        "t": now,
        "val": now + 120.0,
        "law": law,
        "st": "fly",
    }
    out = [
        (k, protocol.seal(k, body)),  # unsigned raise
        (k, protocol.seal(k, body, guess)),  # raise, signed with a guessed key
        (k, protocol.seal(k, {**body, "st": "withdrawn"}, guess)),  # withdrawal, guessed key
        (k, protocol.seal(k, {**body, "st": "withdrawn"})),  # withdrawal, unsigned
        (k, protocol.seal(k, {**body, "team": "0" * 16}, guess)),  # made for another key table
        (k, json.dumps({**body, "v": 1}).encode()),  # schema 1, as before signatures
    ]
    if captured:
        ck, data = captured[-1]
        i = len(data) - 3  # one byte of the JSON body changed: the signature no longer covers it
        out.append((ck, data[:i] + bytes([data[i] ^ 0x01]) + data[i + 1 :]))
        other = next((u.id for u in cfg.uavs if protocol.key(mission, "peer", u.id) != ck), None)
        if other is not None:  # a genuine message moved to another member's key, its id changed to match
            obj = protocol.unseal(ck, data).obj
            ok = protocol.key(mission, "peer", other)
            sig = data[1 : 1 + protocol.SIGNATURE_BYTES]
            moved = json.dumps({**obj, "id": other}, separators=(",", ":")).encode()
            out.append((ok, bytes([protocol.TAG_SIGNED]) + sig + moved))
    return out


def outsider(cfg: MissionConfig, seconds: float, rate_hz: float = 50.0, victim: int = 2, port_offset: int = 0) -> None:
    """A non-member on the team's endpoints: captures a second of traffic, then forges at ``rate_hz``."""
    s = _outsider_session(cfg, port_offset)
    try:
        captured = _capture(s, cfg, 1.0)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            for k, data in forgeries(cfg, victim, captured, time.time()):
                s.put(k, data)
            time.sleep(1.0 / rate_hz)
    finally:
        s.close()


def hostile_peer(cfg: MissionConfig) -> None:
    """A session that is no member: captures real peer messages, then forges, poisons and replays."""
    from companion import protocol

    s = _outsider_session(cfg)
    captured = _capture(s, cfg, 1.0)
    mission = cfg.mission.name

    def put(uav: int | str, body: object, raw: bytes | None = None) -> None:
        k = protocol.key(mission, "peer", uav)
        s.put(k, raw if raw is not None else protocol.seal(k, body))

    for _ in range(5):
        now = time.time()
        for k, data in forgeries(cfg, 2, captured, now):
            s.put(k, data)
        ok = {"v": 2, "team": "", "boot": "", "run": "", "id": 2, "seq": 10**9, "t": now, "law": "robust", "st": "fly"}
        put(2, {**ok, "id": 3, "val": now + 100})  # sender id does not match the key
        put(99, {**ok, "id": 99, "val": now + 100})  # not a member of the team
        put(2, None, raw=b"x" * (protocol.MAX_PAYLOAD + 1))  # oversized
        put(2, None, raw=bytes(range(256))[:64])  # garbage
        put("not-a-number", {**ok, "val": now})  # a key that names no UAV
        for k, data in captured:  # genuine messages replayed: old sequence numbers, then old stamps
            s.put(k, data)
        time.sleep(0.3)
    s.close()


def catalogue(cfg: MissionConfig) -> dict[str, Fault]:
    """Every fault of the suite, by name (UAV ids 1-5 of ring5; plan indices are 0-4)."""
    ids = [u.id for u in cfg.uavs]
    out = [
        Fault(
            "kill_one",
            "companion of UAV 3 killed (SIGKILL) mid-flight",
            Plan(actions=(Action(AT_S, "kill", 2),), may_leave=frozenset({2})),
            killed=(3,),
            must_log={2: ("peer 3 liveliness lost",), 4: ("peer 3 liveliness lost",)},
        ),
        Fault(
            "split_ring",
            "companions of UAVs 1 and 3 killed: the ring splits into {2} and {4, 5}",
            Plan(actions=(Action(AT_S, "kill", 0), Action(AT_S, "kill", 2)), may_leave=frozenset({0, 2})),
            killed=(1, 3),
            parts=((2,), (4, 5)),
            must_log={4: ("team split: my part is [4, 5]",), 2: ("team split: my part is [2]",)},
        ),
        Fault(
            "peer_delay",
            "every peer message delayed 100 ms + up to 40 ms jitter, 30 % lost (shim in the peer adapter)",
            sets=("comms.shim_delay_s=0.1", "comms.shim_jitter_s=0.04", "comms.shim_loss=0.3"),
        ),
        Fault(
            "mocap_dropout",
            "UAV 2 flies on mocap; 1.2 s mocap blackout (more than its slack): it hovers, the team waits, it resumes",
            Plan(
                fake_args={
                    1: (
                        "--mocap-hz",
                        "100",
                        "--zenoh-connect",
                        f"tcp/127.0.0.1:{cfg.flight.zenoh_port_base + 1}",
                        "--no-multicast",
                    )
                },
                fly_args={1: ("--pose", "mocap")},
                actions=(Action(AT_S, "fake", 1, {"cmd": "mocap_blackout", "s": 1.2}),),
            ),
            must_log={2: ("pose stale", "pose back after")},
            waits_for=2,
        ),
        Fault(
            "autopilot_link_lost",
            "UAV 4's MAVLink link cut: its companion aborts and withdraws, the others carry on",
            Plan(actions=(Action(AT_S, "fake", 3, {"cmd": "link_cut", "on": True}),), may_leave=frozenset({3})),
            leaves={4: "autopilot link lost"},
            must_log={3: ("peer 4 withdrew",)},
        ),
        Fault(
            "loop_stall",
            "UAV 5's event loop blocks for 2 s: the watchdog commands Hold within 0.5 s",
            Plan(fly_args={4: ("--fault-stall", f"{AT_S}:2.0")}, may_leave=frozenset({4})),
            leaves={5: "watchdog fired"},
            must_log={5: ("watchdog: no setpoint for 0.4", "Hold commanded")},
        ),
        Fault(
            "pilot_takeover",
            "the pilot of UAV 1 switches to Position: its companion stops commanding, withdraws",
            Plan(actions=(Action(AT_S, "fake", 0, {"cmd": "pilot_takeover"}),), may_leave=frozenset({0})),
            leaves={1: "pilot takeover"},
            must_log={2: ("peer 1 withdrew",)},
        ),
        Fault(
            "offboard_refused",
            "UAV 3's autopilot refuses offboard: bounded retries, a clean abort, the others fly",
            Plan(fake_args={2: ("--refuse-offboard",)}, may_leave=frozenset({2})),
            leaves={3: "offboard"},
            must_log={3: ("offboard start refused",)},
        ),
        Fault(
            "clock_offset",
            "UAV 3's clock runs 0.2 s ahead: it refuses to start, its neighbours name it, the others fly",
            Plan(fly_args={2: ("--fault-clock-offset", "0.2")}, may_leave=frozenset({2})),
            leaves={3: "clock offset beyond"},
            # The neighbours name it, its clock ahead (ours minus theirs < 0) by about 0.2 s: by
            # two-way ages exactly, by one-way ones less the latency (-0.19 s under load).
            must_log={i: (re.compile(r"clock of UAV 3: -0\.[12]\d\d s"),) for i in (2, 4)},
        ),
        Fault(
            "mavlink_garbage",
            "400 malformed or misaddressed MAVLink datagrams into UAV 2's companion link",
            Plan(actions=(Action(2.0, "fake", 1, {"cmd": "garbage", "n": 400}),)),
        ),
        Fault(
            "hostile_peer",
            "a non-member Zenoh session forges well-formed raises and withdrawals (unsigned, signed with a"
            " guessed key, for another key table, as schema 1), tampers with and re-addresses genuine messages,"
            " replays them, and sends mis-sent, oversized and garbage ones (in flight each companion"
            " hears its neighbours' keys only: what it says on a foreign or malformed key is not even"
            " routed to it; tests/test_core.py has those rejections)",
            Plan(actions=(Action(1.0, "call", call=lambda: hostile_peer(cfg)),)),
            max_ratio=1.10,
            min_rejected=(
                "peer.unsigned",
                "peer.bad_signature",
                "peer.other_run",
                "peer.schema_v1",
                "peer.sender_mismatch",
                "peer.oversized",
                "peer.garbage",
                "peer.replayed_or_reordered",
                "peer.stale",
            ),
        ),
    ]
    assert all(set(f.leaves) | set(f.killed) <= set(ids) for f in out)
    return {f.name: f for f in out}


# ---- reading the logs -----------------------------------------------------------------------


def log_events(path: Path) -> list[tuple[float, str]]:
    """(when, text) of every event row of a flight log."""
    return [(e.t_epoch_s, e.text) for e in read_events(path)]


def evaluate(fault: Fault, cfg: MissionConfig, out: Path, summary: dict | None, error: str | None) -> dict:
    """Check the fault's expectations against the flight logs; the suite's row for it."""
    checks: list[tuple[str, bool]] = []
    if error:
        checks.append((f"replay ran: {error}", False))
    logs = {u.id: out / f"uav{u.id}.csv" for u in cfg.uavs}
    events = {i: log_events(p) if p.exists() else [] for i, p in logs.items()}
    texts = {i: [e for _, e in ev] for i, ev in events.items()}
    arrived = {i: next((t for t, e in ev if "-> arrived" in e), None) for i, ev in events.items()}
    rejected: dict[str, int] = {}
    for p in logs.values():
        for k, v in rejected_in(p).items():
            rejected[k] = rejected.get(k, 0) + v
    complete = {i: any("-> done" in e for e in tx) for i, tx in texts.items()}
    checks.append(
        ("every log complete (killed ones excepted)", all(complete[i] for i in logs if i not in fault.killed))
    )
    for i in fault.killed:
        checks.append((f"UAV {i} killed, did not arrive", arrived[i] is None))
    for i, why in fault.leaves.items():
        checks.append((f"UAV {i} left: '{why}'", arrived[i] is None and any(why in e for e in texts[i])))
    for i, needles in fault.must_log.items():
        for n in needles:
            if isinstance(n, re.Pattern):
                checks.append((f"UAV {i} log: /{n.pattern}/", any(n.search(e) for e in texts[i])))
            else:
                checks.append((f"UAV {i} log: '{n}'", any(n in e for e in texts[i])))
    gone = set(fault.killed) | set(fault.leaves)
    parts = fault.parts or (tuple(i for i in logs if i not in gone),)
    part_rows = []
    by_id = {u.id: u for u in cfg.uavs}
    for part in parts:
        times = [arrived[i] for i in part]
        if any(t is None for t in times):
            checks.append((f"part {list(part)} all arrive", False))
            continue
        _, dist = first_entry([read_ticks(logs[i]) for i in part], cfg.mission.arrival_radius_m)
        _, s_s = spread(np.array(dist), np.array([by_id[i].speed_m_s for i in part]), cfg.mission.arrival_radius_m)
        part_rows.append({"part": list(part), "spread_s": s_s})
        checks.append(
            (f"part {list(part)} arrives together (spread {s_s:.3f} s <= {fault.spread_s})", s_s <= fault.spread_s)
        )
    if fault.killed and summary:  # the survivors noticed each kill within the peer timeout
        kills = {cfg.uavs[a["index"]].id: a["wall_s"] for a in summary.get("actions", []) if a["kind"] == "kill"}
        for victim, t_kill in kills.items():
            for i in logs:
                if i in fault.killed:
                    continue
                seen = [t for t, e in events[i] if e == f"peer {victim} liveliness lost"]
                lag = seen[0] - t_kill if seen else float("inf")
                timeout = cfg.comms.peer_timeout_s
                checks.append(
                    (f"UAV {i} noticed UAV {victim}'s kill in {lag:.2f} s <= {timeout}", bool(lag <= timeout))
                )
    if fault.waits_for is not None:
        checks += _team_waited(fault.waits_for, events, logs)
    if fault.max_ratio is not None and summary:
        checks.append(
            (
                f"team not made to wait (ratio {summary['ratio']:.3f} <= {fault.max_ratio})",
                bool(summary["ratio"] <= fault.max_ratio),
            )
        )
    for reason in fault.min_rejected:
        checks.append((f"rejected and counted: {reason}", bool(rejected.get(reason, 0) > 0)))
    return {
        "fault": fault.name,
        "what": fault.what,
        "survived": bool(all(ok for _, ok in checks)),
        "checks": [{"check": c, "ok": ok} for c, ok in checks],
        "parts": part_rows,
        "rejected": dict(sorted(rejected.items())),
        "logs_complete": bool(all(complete[i] for i in logs if i not in fault.killed)),
        "ratio": summary["ratio"] if summary else None,
    }


def _team_waited(uav: int, events: dict, logs: dict, tol_s: float = 0.1) -> list[tuple[str, bool]]:
    """Nobody left ``uav`` behind: after it hovered and resumed, every other UAV's deadline is at
    least the hoverer's earliest arrival then (``t + T``, half a second after resuming).

    The deadline need not rise when the hoverer had more slack than the hover cost it (it was
    early anyway); it must rise by what the hover cost beyond that slack.
    """
    stale = [t for t, e in events[uav] if e.startswith("pose stale")]
    back = [t for t, e in events[uav] if e.startswith("pose back")]
    if not stale or not back:
        return [(f"UAV {uav} hovered and resumed", False)]

    mine = read_ticks(logs[uav])
    resumed = np.flatnonzero(mine["t_epoch_s"] > back[0] + 0.5)
    if not resumed.size:
        return [(f"UAV {uav} flew on after resuming", False)]
    k = resumed[0]
    need = float(mine["t_epoch_s"][k] + mine["T_s"][k])  # its earliest arrival epoch then
    out = []
    for i, path in logs.items():
        if i == uav:
            continue
        d = read_ticks(path)
        t, value = d["t_epoch_s"], d["value_epoch_s"]
        before = list(value[t < stale[0]])
        after = list(value[t > back[0] + 0.5])
        if not before or not after:
            out.append((f"UAV {i} flew through UAV {uav}'s hover", False))
            continue
        rise, short = after[0] - before[-1], need - after[0]
        out.append(
            (
                f"UAV {i} waited for UAV {uav}: its deadline rose {rise:.2f} s and is {max(short, 0.0):.2f} s short of"
                f" UAV {uav}'s earliest arrival",
                bool(short <= tol_s),
            )
        )
    return out


def run_fault(name: str, config: str, sets: list[str], out: Path, view: ProgressView | None = None) -> dict:
    cfg = load(config, sets)
    fault = catalogue(cfg)[name]
    all_sets = [*sets, *fault.sets]
    summary, error = None, None
    try:
        summary = run_sitl(config, all_sets, out, view, fault.plan)
    except ReplayError as exc:
        error = str(exc)
    row = evaluate(fault, load(config, all_sets), out, summary, error)
    (out / "fault.json").write_text(to_json(row, indent=1))
    return row


def to_json(row: dict, indent: int | None = None) -> str:
    """JSON of a fault row (numpy scalars as Python numbers)."""
    return json.dumps(row, indent=indent, default=lambda o: o.item() if hasattr(o, "item") else str(o))


def summary_md(rows: list[dict]) -> str:
    lines = ["| fault | survived | parts: spread [s] | rejected by reason | logs complete |", "|---|---|---|---|---|"]
    for r in rows:
        parts = "; ".join(f"{p['part']}: {p['spread_s']:.3f}" for p in r["parts"]) or "-"
        rej = ", ".join(f"{k} {v}" for k, v in r["rejected"].items()) or "none"
        lines.append(f"| {r['fault']} | {'yes' if r['survived'] else 'NO'} | {parts} | {rej} | {r['logs_complete']} |")
    for r in rows:
        bad = [c["check"] for c in r["checks"] if not c["ok"]]
        if bad:
            lines.append(f"\n{r['fault']} failed: " + "; ".join(bad))
    return "\n".join(lines) + "\n"
