"""The MAVLink link of the fake PX4: UDP endpoints, parsing, dispatch, and the link's fault knobs.

One datagram is one or more whole MAVLink 2 frames (UDP keeps them whole). A message for another
system id is ignored and counted (``rejected:wrong_target``), as PX4's MAVLink receiver only
acts on messages addressed to it or broadcast (``src/modules/mavlink/mavlink_receiver.cpp``);
garbage is counted, never raised. The fault knobs drop, delay or cut traffic both ways.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

if TYPE_CHECKING:
    from .fake import FakePX4


@dataclass
class Faults:
    """Knobs for reliability tests; all off by default."""

    drop_out: float = 0.0  # probability an outgoing message is lost
    drop_in: float = 0.0  # probability an incoming message is lost
    delay_out_s: float = 0.0
    delay_in_s: float = 0.0
    refuse_offboard: bool = False
    heartbeats: bool = True
    link_cut: bool = False


class _Endpoint(asyncio.DatagramProtocol):
    def __init__(self, owner: FakePX4) -> None:
        self.owner = owner
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        self.owner._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:  # ICMP unreachable: nobody listening yet
        self.owner.counters["udp_error"] += 1


class Link:
    """Sending and receiving (mixed into :class:`FakePX4`)."""

    def send(self, msg: mavlink.MAVLink_message) -> None:
        f = self.faults
        if f.link_cut or (f.drop_out and self.rng.random() < f.drop_out):
            self.counters["dropped_out"] += 1
            return
        buf = msg.pack(self.mav)
        if f.delay_out_s > 0:
            asyncio.get_running_loop().call_later(f.delay_out_s, self._sendto, buf)
        else:
            self._sendto(buf)

    def _sendto(self, buf: bytes) -> None:
        if self._main and self._main.transport:
            self._main.transport.sendto(buf, self.remote)
        if self._gcs and self._gcs.transport:
            self._gcs.transport.sendto(buf, (self.cfg.host, 14550))

    def _on_datagram(self, data: bytes, addr: tuple) -> None:
        f = self.faults
        if f.link_cut or (f.drop_in and self.rng.random() < f.drop_in):
            self.counters["dropped_in"] += 1
            return
        if f.delay_in_s > 0:
            asyncio.get_running_loop().call_later(f.delay_in_s, self._parse, data)
        else:
            self._parse(data)

    def _parse(self, data: bytes) -> None:
        rx = self.rx
        rx.buf, rx.buf_index, rx.expected_length = bytearray(), 0, mavlink.HEADER_LEN_V1 + 2
        try:
            msgs = rx.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - pymavlink raises many kinds on garbage
            self.counters["rejected:unparseable"] += 1
            return
        if len(rx.buf) - rx.buf_index > 0:
            self.counters["rejected:truncated"] += 1
        for msg in msgs:
            try:
                self._dispatch(msg)
            except Exception:  # noqa: BLE001 - a bad field must never stop the vehicle
                self.counters["rejected:handler_error"] += 1

    def _dispatch(self, msg: mavlink.MAVLink_message) -> None:
        name = msg.get_type()
        if name == "BAD_DATA":
            self.counters["rejected:bad_data"] += 1
            return
        self.counters[f"rx:{name}"] += 1
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.cfg.sysid):
            self.counters["rejected:wrong_target"] += 1
            return
        handler = getattr(self, f"_on_{name.lower()}", None)
        if handler:
            handler(msg)

    def _on_heartbeat(self, msg) -> None:
        pass

    def _on_ping(self, msg) -> None:
        if msg.target_system == 0:
            self.send(self.mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()))

    def _on_timesync(self, msg) -> None:
        if msg.tc1 == 0:
            self.send(self.mav.timesync_encode(time.monotonic_ns(), msg.ts1))
