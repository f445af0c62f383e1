"""Simulated motion capture: a fake PX4's ground-truth pose published over Zenoh.

Key ``companion/v1/<mission>/mocap/<id>`` (see ``companion.protocol``), ENU, stamped with the
wall clock at the measurement, at ``rate_hz`` (100 by default), with optional latency, Gaussian
noise and dropouts (each sample lost with ``dropout`` probability, or all of them during a
``blackout(seconds)``). Signed with the team's ``mocap`` key when given credentials (as a
real mocap bridge is), unsigned otherwise.
"""

from __future__ import annotations

import asyncio
import random
import secrets
import time
from dataclasses import dataclass

from companion import auth, protocol
from sitl.fake_px4 import FakePX4


@dataclass
class MocapSettings:
    rate_hz: float = 100.0
    latency_s: float = 0.0
    noise_m: float = 0.0
    noise_rad: float = 0.0
    dropout: float = 0.0
    seed: int = 0


class MocapPublisher:
    def __init__(
        self,
        fake: FakePX4,
        session,
        mission: str,
        uav_id: int,
        settings: MocapSettings | None = None,
        creds: auth.Credentials = auth.NONE,
    ):
        self.fake = fake
        self.mission = mission
        self.creds = creds
        self.boot = secrets.token_hex(8)
        self.settings = settings or MocapSettings()
        self.pub = session.declare_publisher(protocol.key(mission, "mocap", uav_id))
        self.uav_id = uav_id
        self.seq = 0
        self.sent = 0
        self.blackout_until = 0.0
        self.rng = random.Random(self.settings.seed + uav_id)
        self._task: asyncio.Task | None = None
        self.closed = False

    def blackout(self, seconds: float) -> None:
        """Fault: nothing is published for ``seconds``."""
        self.blackout_until = time.monotonic() + seconds

    def start(self) -> None:
        self._task = asyncio.create_task(self._run())

    async def stop(self) -> None:
        if self._task:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
        self.closed = True
        self.pub.undeclare()

    async def _run(self) -> None:
        s = self.settings
        period = 1.0 / s.rate_hz
        loop = asyncio.get_running_loop()
        next_t = time.monotonic()
        while True:
            next_t += period
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
            if time.monotonic() < self.blackout_until or (s.dropout and self.rng.random() < s.dropout):
                continue
            x, y, z, yaw = self.fake.enu_pose()
            g = self.rng.gauss
            pose = protocol.MocapPose(
                self.uav_id,
                self.seq,
                time.time(),
                x + (g(0, s.noise_m) if s.noise_m else 0.0),
                y + (g(0, s.noise_m) if s.noise_m else 0.0),
                z + (g(0, s.noise_m) if s.noise_m else 0.0),
                yaw + (g(0, s.noise_rad) if s.noise_rad else 0.0),
                self.boot,
            )
            self.seq += 1
            data = protocol.encode_mocap(pose, self.mission, self.creds.sign, self.creds.team_id)
            if s.latency_s > 0:
                loop.call_later(s.latency_s, self._put, data)
            else:
                self._put(data)

    def _put(self, data: bytes) -> None:
        if self.closed:  # a delayed sample after stop()
            return
        self.pub.put(data)
        self.sent += 1
