"""Runtime control channel of a fake PX4 running as a process: fault knobs over loopback UDP.

One JSON object per datagram, one JSON reply (``{"ok": true, ...}`` or ``{"ok": false, "error": ...}``)
to the sender. Bound to 127.0.0.1 only. Commands:

| ``cmd`` | fields | effect |
|---|---|---|
| ``link_cut`` | ``on`` (bool) | the MAVLink link goes silent both ways (PX4's own failsafe follows) |
| ``pilot_takeover`` | | the pilot flips the mode switch to Position |
| ``refuse_offboard`` | ``on`` (bool) | every switch to offboard is denied |
| ``mocap_blackout`` | ``s`` (float) | the simulated mocap publishes nothing for ``s`` seconds |
| ``garbage`` | ``n`` (int) | ``n`` malformed or wrongly addressed MAVLink datagrams to the companion |
| ``status`` | | mode, armed, counters |

``send(port, {...})`` is the client the replay's fault runner uses.
"""

from __future__ import annotations

import asyncio
import json
import random
import socket
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

if TYPE_CHECKING:
    from .fake_px4 import FakePX4
    from .mocap import MocapPublisher


def garbage_datagrams(fake: FakePX4, n: int, rng: random.Random) -> list[bytes]:
    """Random bytes, truncated frames, bad checksums and commands addressed to another system."""
    good = fake.mav.command_long_encode(99, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    frame = good.pack(fake.mav)
    out = []
    for i in range(n):
        kind = i % 4
        if kind == 0:
            out.append(bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 280))))
        elif kind == 1:
            out.append(frame[: rng.randint(1, len(frame) - 1)])
        elif kind == 2:
            bad = bytearray(frame)
            bad[-1] ^= 0xFF
            out.append(bytes(bad))
        else:
            out.append(frame)  # well formed, but for system 99: must be ignored
    return out


class ControlProtocol(asyncio.DatagramProtocol):
    def __init__(self, fake: FakePX4, mocap: MocapPublisher | None) -> None:
        self.fake, self.mocap = fake, mocap
        self.transport: asyncio.DatagramTransport | None = None
        self.rng = random.Random(fake.cfg.instance)

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        try:
            reply = self.handle(json.loads(data))
        except (ValueError, TypeError, KeyError) as exc:
            reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
        if self.transport:
            self.transport.sendto(json.dumps(reply).encode(), addr)

    def handle(self, msg: dict) -> dict:
        from . import px4

        f, cmd = self.fake, msg["cmd"]
        f.counters[f"control_{cmd}"] += 1
        if cmd == "link_cut":
            f.faults.link_cut = bool(msg["on"])
        elif cmd == "pilot_takeover":
            f.pilot_takeover()
        elif cmd == "refuse_offboard":
            f.faults.refuse_offboard = bool(msg["on"])
        elif cmd == "mocap_blackout":
            if self.mocap is None:
                return {"ok": False, "error": "this fake publishes no mocap (--mocap-hz 0)"}
            self.mocap.blackout(float(msg["s"]))
        elif cmd == "garbage":
            for buf in garbage_datagrams(f, int(msg["n"]), self.rng):
                f._sendto(buf)
            f.counters["garbage_sent"] += int(msg["n"])
        elif cmd != "status":
            return {"ok": False, "error": f"unknown command {cmd!r}"}
        return {"ok": True, "mode": px4.mode_name(f.mode), "armed": f.armed, "counters": dict(f.counters)}


async def serve(fake: FakePX4, port: int, mocap: MocapPublisher | None = None) -> asyncio.DatagramTransport:
    loop = asyncio.get_running_loop()
    transport, _ = await loop.create_datagram_endpoint(
        lambda: ControlProtocol(fake, mocap), local_addr=("127.0.0.1", port)
    )
    return transport


def send(port: int, msg: dict, timeout_s: float = 2.0) -> dict:
    """Send one command to the fake listening on 127.0.0.1:port and return its reply."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(timeout_s)
        s.sendto(json.dumps(msg).encode(), ("127.0.0.1", port))
        data, _ = s.recvfrom(65536)
    return json.loads(data)
