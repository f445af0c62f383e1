"""Peers over Zenoh: this UAV's value out, its neighbours' values in, readiness, liveliness.

Every companion publishes a :class:`companion.protocol.PeerValue` on
``companion/v1/<mission>/peer/<id>`` (at once when its value changes, else every
``KEEPALIVE_S``) and holds a liveliness token on
``companion/v1/<mission>/alive/<id>``. Messages from neighbours (the mission's graph) feed the
consensus table; readiness is read from *every* UAV of the mission (the start needs all), and
once the start is agreed only the neighbours are subscribed.
Every rejected message is counted by reason; none can raise the team's value past the
plausibility window.

Who is heard (:mod:`companion.auth`): a message counts only when it is signed by the member its
key names, for this team's key table; a forged one, whatever its sequence number, changes
nothing and locks nobody out. Of a member's messages, those of its run only: each member's boot
id is pinned by its first ready message, the run id agreed at the start (:meth:`agree_run`)
rides on everything said after it. A genuine message replayed later than ``timeout_s`` is
``stale``. Liveliness tokens are not signed, so their loss withdraws a member only once its
signed messages have stopped too.
"""

from __future__ import annotations

import asyncio
import hashlib
import logging
import math
import random
import secrets
import time
from collections import Counter
from dataclasses import dataclass, field, replace

from companion import auth, clock, protocol
from companion.core import graph
from companion.core.consensus import NeighbourTable
from companion.io.zenoh_link import ZenohSettings, open_session, subscribe_to_loop

log = logging.getLogger("companion.peers")

READY_CHECK_S = 0.1  # of a member's repeated ready messages, one per this is verified (start-up CPU)


@dataclass(frozen=True)
class Traffic:
    """A member's position, velocity and turn as it said them (world ENU, at ``stamp_s``, epoch)."""

    x_m: float
    y_m: float
    vx_m_s: float
    vy_m_s: float
    stamp_s: float
    seq: int
    state: str  # "fly": it runs the same avoidance now; anything else: an obstacle that does not
    boot: str
    w_rad_s: float = 0.0  # its yaw rate, counter-clockwise positive (0: said none, straight on)
    yielding: bool = False  # it has time to lose: it gives way to one that has none


KEEPALIVE_S = 0.1  # a value that has not changed is said again this often; a change goes out at once
ALIVE_CONFIRM_S = 2.5 * KEEPALIVE_S  # a lost liveliness token withdraws a member silent this long


@dataclass
class PeerLink:
    mission: str
    uav_id: int
    team: list[int]
    neighbours: list[int]
    settings: ZenohSettings
    timeout_s: float
    max_plausible_s: float
    edges: list[tuple[int, int]] = field(default_factory=list)  # the mission graph, by UAV id
    shim: tuple[float, float, float] = (0.0, 0.0, 0.0)  # fault shim: delay_s, jitter_s, loss
    table: NeighbourTable = field(init=False)
    ready: dict[int, float] = field(default_factory=dict)  # uav id -> first ready stamp
    states: dict[int, str] = field(default_factory=dict)
    rejected: Counter = field(default_factory=Counter)
    alive: set[int] = field(default_factory=set)
    events: list[tuple[float, str]] = field(default_factory=list)
    clock_age_min: dict[int, float] = field(default_factory=dict)  # uav id -> min(receive - stamp) [s]
    their_age_min: dict[int, float] = field(default_factory=dict)  # uav id -> its min for our messages
    shimmed: Counter = field(default_factory=Counter)
    creds: auth.Credentials = auth.NONE  # the team's keys and ours (companion.auth)
    boots: dict[int, str] = field(default_factory=dict)  # uav id -> the boot id it announced ready with
    heard_s: dict[int, float] = field(default_factory=dict)  # uav id -> last authenticated message [epoch s]
    conflicts: dict[int, set[str]] = field(default_factory=dict)  # two live processes claim one UAV
    # Collision avoidance: every member's said position, not only the neighbours' (whoever is
    # near matters, not who is on the graph). Off: from the start only the neighbours are heard.
    hear_traffic: bool = False
    traffic: dict[int, Traffic] = field(default_factory=dict)  # uav id -> its last said position

    def __post_init__(self) -> None:
        self.table = NeighbourTable(frozenset(self.neighbours), self.timeout_s)
        self.seq = 0
        self.session = None
        self.silent: set[int] = set()
        self.part: frozenset[int] = frozenset(self.team)
        self.rng = random.Random(self.uav_id)
        self.team_set = frozenset(self.team)
        self.boot = secrets.token_hex(8)  # this process, for its life
        self.boots[self.uav_id] = self.boot
        self.run = ""  # agreed at the start (agree_run)
        self.loop: asyncio.AbstractEventLoop | None = None
        self.verified_m: dict[int, float] = {}  # uav id -> last good signature (monotonic s), Zenoh's thread
        self._said: tuple[float, str, str] | None = None  # the last (value, law, state) sent, and when
        self._said_m = -math.inf

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        self.loop = loop
        self.session = await loop.run_in_executor(None, open_session, self.settings)
        s = self.session
        self.pub = s.declare_publisher(protocol.key(self.mission, "peer", self.uav_id))
        self.token = s.liveliness().declare_token(protocol.key(self.mission, "alive", self.uav_id))
        self.subs = [self._subscribe("*")]

        def on_alive(sample) -> None:
            try:
                loop.call_soon_threadsafe(self._on_alive, str(sample.key_expr), str(sample.kind))
            except RuntimeError:
                pass

        self.alive_sub = s.liveliness().declare_subscriber(
            protocol.key(self.mission, "alive", "*"), on_alive, history=True
        )

    def _subscribe(self, who: str | int):
        """Peer messages from ``who`` (an id, or ``*``): parsed and verified on Zenoh's thread."""
        k = protocol.key(self.mission, "peer", who)
        if self.shim == (0.0, 0.0, 0.0):  # parse and verify on Zenoh's thread, accept on the loop
            return subscribe_to_loop(self.session, k, self.loop, self._accept, self._screen)
        return subscribe_to_loop(self.session, k, self.loop, self._through_shim)

    def _narrow_to_neighbours(self) -> None:
        """From the start on, hear the neighbours only: the others' values change nothing here.

        Zenoh routes by subscription, so a non-neighbour's messages are then not even sent to
        this process (ten UAVs on a ring: 2 of 9 streams instead of 9, the receive work and the
        senders' fan-out cut by as much). The new subscriptions come first, so nothing said by
        a neighbour falls in a gap; a message heard twice meanwhile is a ready one, idempotent.
        """
        if self.session is None or self.hear_traffic:
            return
        narrow = [self._subscribe(n) for n in sorted(self.table.neighbours)]
        for sub in self.subs:
            sub.undeclare()
        self.subs = narrow

    def close(self) -> None:
        if self.session is not None:
            try:
                self.token.undeclare()
                self.session.close()
            except Exception:  # noqa: BLE001 - closing twice or after a Zenoh error is harmless
                pass
            self.session = None

    def publish(
        self,
        value: float,
        law: str,
        state: str,
        pv: tuple[float, float, float, float, float] | None = None,
        yielding: bool = False,
    ) -> None:
        """Say ``value`` in ``state``: at once if it changed, else once per ``KEEPALIVE_S``.

        The robust law's value is the team deadline, an epoch that changes only when someone
        raises it: said at every tick it cost each receiver a signature check (0.1 ms here) and
        each sender a signature and a send for nothing (ten UAVs on two cores starved). What
        changes still goes out the same tick; the repeats keep the neighbours' timeouts and
        the liveliness cross-check fed. ``pv`` (position, velocity and yaw rate now, world
        ENU) rides along: at 10 Hz, carried along its velocity by the receiver, it is within millimetres.
        ``yielding`` (with ``pv``): the law has this UAV losing time; a change goes out at once.
        """
        now_mono_s = time.monotonic()
        said = (float(value), law, state, bool(yielding and pv is not None))
        if said == self._said and now_mono_s - self._said_m < KEEPALIVE_S:
            return
        self._said, self._said_m = said, now_mono_s
        self.seq += 1
        ages = None
        if state == "ready":  # what the neighbours need for the two-way clock estimate
            ages = {u: a for u, a in self.clock_age_min.items() if u in self.table.neighbours} or None
        msg = protocol.PeerValue(
            self.uav_id, self.seq, clock.now_s(), float(value), law, state, ages, self.boot, self.run, pv, said[3]
        )
        self.pub.put(protocol.encode_peer(msg, self.mission, self.creds.sign, self.creds.team_id))

    def agree_run(self, start_epoch: float) -> str:
        """Name the run the team agreed on: every member's boot id and the start epoch, hashed.

        Every member computes it from the same ready messages, so all get the same id; a process
        of another run (a stale companion, another team) has another boot or epoch, and what it
        says after the start is refused as ``other_run``.
        """
        h = hashlib.sha256(f"{self.mission}|{self.creds.team_id}|{start_epoch!r}".encode())
        for u in sorted(self.team):
            h.update(f"|{u}:{self.boots.get(u, '')}".encode())
        self.run = h.hexdigest()[:16]
        self._narrow_to_neighbours()
        return self.run

    def _through_shim(self, key: str, data: bytes) -> None:
        """Fault injection on the inbound path: loss, then delay plus uniform jitter (may reorder)."""
        delay_s, jitter_s, loss = self.shim
        if loss and self.rng.random() < loss:
            self.shimmed["lost"] += 1
            return
        self.shimmed["delayed"] += 1
        self.loop.call_later(delay_s + self.rng.uniform(0.0, jitter_s), self._on_peer, key, data)

    def _on_peer(self, key: str, data: bytes) -> None:
        self._accept(self._screen(key, data))

    def _screen(self, key: str, data: bytes) -> protocol.PeerValue | str | None:
        """Parse and authenticate (on Zenoh's thread): the message, a rejection reason, or None.

        None: nothing for us (our own echo; a non-neighbour's flight value, which changes
        nothing here and so costs no signature check; with avoidance on its position does).
        Everything else is verified before it can touch the table, the readiness or the
        withdrawals.
        """
        try:
            sender = protocol.id_from_key(key)
        except protocol.ProtocolError as exc:
            return exc.reason
        if sender == self.uav_id:
            return None
        if sender not in self.team_set:
            return "not_in_team"
        if self.run and sender not in self.table.neighbours and not self.hear_traffic:
            return None  # in flight a non-neighbour changes nothing here: not even parsed
        try:
            msg, sealed = protocol.decode_peer(data, key)
        except protocol.ProtocolError as exc:
            return exc.reason
        if msg.state == "fly" and sender not in self.table.neighbours and not (self.hear_traffic and msg.pv):
            return None  # (with avoidance on, a flying member's position matters: verified like the rest)
        now_mono_s = time.monotonic()
        repeat = msg.state == "ready" and msg.boot == self.boots.get(sender)
        if repeat and now_mono_s - self.verified_m.get(sender, -math.inf) < READY_CHECK_S:
            return None  # a repeated ready: one every READY_CHECK_S is verified, the rest say nothing new
        try:
            auth.check(self.creds, sealed, auth.uav_principal(sender))
        except protocol.ProtocolError as exc:
            return exc.reason
        self.verified_m[sender] = now_mono_s
        return msg

    def _run_reason(self, msg: protocol.PeerValue, now: float) -> str | None:
        """Is this authenticated message of our run? Pins each member's boot at its first ready."""
        sender = msg.uav_id
        # Said after its start agreement: the agreed run or nothing. But a member's ready counts
        # for one who has not agreed yet (its ready messages carry the run from the moment it
        # agreed): else a member that missed one ready (30 % loss) could never hear the team
        # again, and waited alone until the ready timeout.
        if msg.run and (self.run or msg.state != "ready"):
            return None if msg.run == self.run else "other_run"
        pinned = self.boots.get(sender)
        if pinned is None:
            if msg.state == "ready":
                self.boots[sender] = msg.boot
            return None
        if msg.boot == pinned:
            return None
        if msg.state == "ready" and not self.run and now - self.heard_s.get(sender, now) > self.timeout_s:
            # The pinned process went quiet before the start: a restart. The new one replaces it.
            self.boots[sender] = msg.boot
            self.ready.pop(sender, None)
            self.events.append((now, f"peer {sender} restarted before the start (boot {msg.boot})"))
            return None
        if msg.state == "ready" and sender not in self.conflicts:
            self.conflicts[sender] = {pinned, msg.boot}
            self.events.append((now, f"two companions speak for UAV {sender} (boots {pinned}, {msg.boot})"))
        return "other_run"

    def _accept(self, result: protocol.PeerValue | str | None) -> None:
        """On the event loop: count a rejection, or let an authenticated message in."""
        if result is None:
            return
        if isinstance(result, str):
            self.rejected[result] += 1
            return
        msg, sender, now = result, result.uav_id, clock.now_s()
        age = now - msg.stamp_s  # transit time plus the clock offset between us
        if age > self.timeout_s:  # a genuine message, replayed late
            self.rejected["stale"] += 1
            return
        reason = self._run_reason(msg, now)
        if reason:
            self.rejected[reason] += 1
            return
        self.heard_s[sender] = now
        self.clock_age_min[sender] = min(age, self.clock_age_min.get(sender, age))
        if msg.ages and self.uav_id in msg.ages:
            self.their_age_min[sender] = msg.ages[self.uav_id]
        if msg.state == "ready" and sender not in self.ready:
            self.ready[sender] = msg.value
        prev = self.states.get(sender)
        self.states[sender] = msg.state
        if msg.pv is not None:
            seen = self.traffic.get(sender)
            newer = msg.seq > seen.seq if seen is not None and msg.boot == seen.boot else True
            if seen is None or (newer and msg.stamp_s > seen.stamp_s):
                x, y, vx, vy, w = msg.pv
                self.traffic[sender] = Traffic(x, y, vx, vy, msg.stamp_s, msg.seq, msg.state, msg.boot, w, msg.yielding)
        elif sender in self.traffic and self.traffic[sender].state != msg.state:  # e.g. withdrew: no longer avoids
            self.traffic[sender] = replace(self.traffic[sender], state=msg.state)
        if msg.state == "withdrawn":
            if prev != "withdrawn" and sender in self.table.neighbours:
                self.table.withdraw(sender)
                self.events.append((now, f"peer {sender} withdrew"))
            return
        if msg.state != "fly" or sender not in self.table.neighbours:
            return
        lo, hi = now - self.max_plausible_s, now + self.max_plausible_s
        if msg.law == "paper":
            lo, hi = 0.0, self.max_plausible_s
        reason = self.table.offer(sender, msg.value, msg.stamp_s, msg.seq, now, lo, hi)
        if reason:
            self.rejected[reason] += 1

    def _on_alive(self, key: str, kind: str) -> None:
        try:
            uid = protocol.id_from_key(key)
        except protocol.ProtocolError:
            return
        if "DELETE" in kind.upper():
            self.alive.discard(uid)
            self.events.append((clock.now_s(), f"peer {uid} liveliness lost"))
            # Liveliness is not signed: withdraw only if the member's signed messages stopped too
            # (a live member speaks every tick), so a forged token taken back withdraws nobody.
            if self.loop is not None:
                self.loop.call_later(ALIVE_CONFIRM_S, self._confirm_lost, uid, clock.now_s())
            else:
                self._confirm_lost(uid, clock.now_s())
        else:
            self.alive.add(uid)

    def _confirm_lost(self, uid: int, lost_s: float) -> None:
        if self.heard_s.get(uid, -math.inf) > lost_s:
            self.alive.add(uid)
            self.events.append((clock.now_s(), f"peer {uid} still speaks: liveliness loss ignored"))
            return
        if uid in self.table.neighbours:
            self.table.withdraw(uid)
        self._check_split()

    def reachable(self) -> frozenset[int]:
        """The UAVs still alive that this one can reach along the mission graph (itself included)."""
        up = (self.alive | {self.uav_id}) & set(self.team)
        return graph.reachable(self.uav_id, graph.adjacency(up, self.edges))

    def _check_split(self) -> None:
        part = self.reachable()
        cut = sorted((self.alive & set(self.team)) - part)
        if part != self.part and cut:
            self.events.append(
                (clock.now_s(), f"team split: my part is {sorted(part)}, cut off from {cut} (alive, unreachable)")
            )
        self.part = part

    def clock_offsets(self, tolerance_s: float) -> dict[int, float]:
        """Peers whose clock is off beyond what the team can take: uav id -> our clock minus theirs.

        Two-way where the peer told us its figure for our messages: (a_ij - a_ji) / 2 with a the
        smallest (receive - send) time each way, free of the transit time (as NTP). One-way
        otherwise: a negative age is unambiguous (the peer is ahead of us at least that much),
        a positive one is allowed up to the peer timeout (it may be latency).
        """
        out = {}
        for u, a in self.clock_age_min.items():
            if u in self.their_age_min:
                off = 0.5 * (a - self.their_age_min[u])
                if abs(off) > tolerance_s:
                    out[u] = off
            elif a < -tolerance_s or a > self.timeout_s:
                out[u] = a
        return out

    def neighbour_max(self, now_s: float) -> float:
        fresh = self.table.fresh(now_s)
        for uid, age in self.table.ages(now_s).items():  # silent past the timeout: log it once
            if uid not in fresh and uid not in self.silent:
                self.silent.add(uid)
                self.events.append((now_s, f"peer {uid} silent for {age:.1f} s: left the consensus"))
            elif uid in fresh:
                self.silent.discard(uid)
        return max(fresh.values()) if fresh else float("-inf")
