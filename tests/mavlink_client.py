"""A raw pymavlink ground station for tests: what MAVSDK will not do (stop streaming, garbage)."""

from __future__ import annotations

import socket
import time

from pymavlink.dialects.v20 import common as mavlink


class RawClient:
    """Binds the companion's port 14540 + instance and talks to the fake's 14580 + instance."""

    def __init__(self, instance: int, sysid: int = 245) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 14540 + instance))
        self.sock.settimeout(0.05)
        self.peer = ("127.0.0.1", 14580 + instance)
        self.target = instance + 1
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=190)
        self.mav.robust_parsing = True
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True

    def close(self) -> None:
        self.sock.close()

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.peer)

    def raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.peer)

    def drain(self) -> None:
        """Forget everything queued: the next recv sees only what the fake sends from now on."""
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recvfrom(65536)
        except (BlockingIOError, OSError):
            pass
        finally:
            self.sock.settimeout(0.05)

    def recv(self, timeout_s: float = 1.0, kind: str | None = None, pred=None):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                data, _ = self.sock.recvfrom(4096)
            except TimeoutError:
                continue
            for m in self.rx.parse_buffer(data) or []:
                if (kind is None or m.get_type() == kind) and (pred is None or pred(m)):
                    return m
        return None

    def command(self, cmd: int, *params: float, target: int | None = None, timeout_s: float = 2.0):
        p = list(params) + [0.0] * (7 - len(params))
        self.drain()
        self.send(self.mav.command_long_encode(self.target if target is None else target, 1, cmd, 0, *p))
        return self.recv(timeout_s, "COMMAND_ACK", lambda m: m.command == cmd)

    def velocity_body(self, fwd: float, right: float = 0.0, down: float = 0.0, yaw_rate: float = 0.0) -> None:
        self.send(
            self.mav.set_position_target_local_ned_encode(
                0, self.target, 1, mavlink.MAV_FRAME_BODY_NED, 1479, 0, 0, 0, fwd, right, down, 0, 0, 0, 0, yaw_rate
            )
        )

    def mode(self) -> tuple[int, int] | None:
        self.drain()
        hb = self.recv(2.5, "HEARTBEAT")
        return None if hb is None else ((hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF)
