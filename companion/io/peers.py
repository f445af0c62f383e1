"""Peers over Zenoh: this UAV's value out, its neighbours' values in, readiness, liveliness.

Every companion publishes a :class:`companion.protocol.PeerValue` on
``companion/v1/<mission>/peer/<id>`` each tick and holds a liveliness token on
``companion/v1/<mission>/alive/<id>``. Messages from neighbours (the mission's graph) feed the
consensus table; readiness is read from *every* UAV of the mission (the start needs all).
Every rejected message is counted by reason; none can raise the team's value past the
plausibility window.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import Counter
from dataclasses import dataclass, field

from companion import protocol
from companion.core.consensus import NeighbourTable
from companion.io.zenoh_link import ZenohSettings, open_session, subscribe_to_loop

log = logging.getLogger("companion.peers")


@dataclass
class PeerLink:
    mission: str
    uav_id: int
    team: list[int]
    neighbours: list[int]
    settings: ZenohSettings
    timeout_s: float
    max_plausible_s: float
    table: NeighbourTable = field(init=False)
    ready: dict[int, float] = field(default_factory=dict)  # uav id -> first ready stamp
    states: dict[int, str] = field(default_factory=dict)
    rejected: Counter = field(default_factory=Counter)
    alive: set[int] = field(default_factory=set)
    events: list[tuple[float, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.table = NeighbourTable(frozenset(self.neighbours), self.timeout_s)
        self.seq = 0
        self.session = None
        self.silent: set[int] = set()

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        self.session = await loop.run_in_executor(None, open_session, self.settings)
        s = self.session
        self.pub = s.declare_publisher(protocol.key(self.mission, "peer", self.uav_id))
        self.token = s.liveliness().declare_token(protocol.key(self.mission, "alive", self.uav_id))
        self.sub = subscribe_to_loop(s, protocol.key(self.mission, "peer", "*"), loop, self._on_peer)

        def on_alive(sample) -> None:
            try:
                loop.call_soon_threadsafe(self._on_alive, str(sample.key_expr), str(sample.kind))
            except RuntimeError:
                pass

        self.alive_sub = s.liveliness().declare_subscriber(
            protocol.key(self.mission, "alive", "*"), on_alive, history=True
        )

    def close(self) -> None:
        if self.session is not None:
            try:
                self.token.undeclare()
                self.session.close()
            except Exception:  # noqa: BLE001 - closing twice or after a Zenoh error is harmless
                pass
            self.session = None

    def publish(self, value: float, law: str, state: str) -> None:
        self.seq += 1
        msg = protocol.PeerValue(self.uav_id, self.seq, time.time(), float(value), law, state)
        self.pub.put(protocol.encode_peer(msg))

    def _on_peer(self, key: str, data: bytes) -> None:
        try:
            sender = protocol.id_from_key(key)
            msg = protocol.decode_peer(data, sender)
        except protocol.ProtocolError as exc:
            self.rejected[exc.reason] += 1
            return
        if sender == self.uav_id:
            return
        if sender not in self.team:
            self.rejected["not_in_team"] += 1
            return
        now = time.time()
        if msg.state == "ready" and sender not in self.ready:
            self.ready[sender] = msg.value
        prev = self.states.get(sender)
        self.states[sender] = msg.state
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
            self.events.append((time.time(), f"peer {uid} liveliness lost"))
            if uid in self.table.neighbours:
                self.table.withdraw(uid)
        else:
            self.alive.add(uid)

    def neighbour_max(self, now_s: float) -> float:
        fresh = self.table.fresh(now_s)
        for uid, age in self.table.ages(now_s).items():  # silent past the timeout: log it once
            if uid not in fresh and uid not in self.silent:
                self.silent.add(uid)
                self.events.append((now_s, f"peer {uid} silent for {age:.1f} s: left the consensus"))
            elif uid in fresh:
                self.silent.discard(uid)
        return max(fresh.values()) if fresh else float("-inf")
