"""Simulated motion capture: a fake PX4's ground-truth pose, through the real mocap bridge.

Each sample is the fake's true ENU pose (plus optional Gaussian noise), expressed in the
mission's mocap frame (``[mocap]`` axes, origin, yaw offset) as the lab's system would stream it,
and handed to :class:`companion.io.mocap_bridge.MocapBridge`: the same screening, frame map,
stamping, signing and publishing as ``companion mocap`` on a real system. ``latency_s`` delays
the frame's arrival and is reported with it (as Vicon reports its own), so the stamp is the
measurement time. Dropouts lose a sample with ``dropout`` probability, or all of them during a
``blackout(seconds)``. Signed with the team's ``mocap`` key when given credentials.
"""

from __future__ import annotations

import asyncio
import random
import time
from dataclasses import dataclass

import numpy as np

from companion import auth, clock
from companion.config import MissionConfig, frame_map, screen_config
from companion.core.mocap_frame import FrameMap, to_system
from companion.core.pose_screen import ScreenConfig
from companion.io.mocap_bridge import MocapBridge, PosePublisher

from .fake_px4 import FakePX4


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
        cfg: MissionConfig | None = None,
    ):
        self.fake = fake
        self.settings = s = settings or MocapSettings()
        self.uav_id = uav_id
        self.publisher = PosePublisher(session, mission, [uav_id], creds)
        noiseless = not (s.noise_m or s.noise_rad)  # an exact simulated pose is constant by design
        if cfg is not None:
            u = cfg.uavs[cfg.index_of(uav_id)]
            self.body = u.body_name
            self.frame_map = frame_map(cfg)
            screen = screen_config(cfg, static=noiseless)
        else:
            self.body, self.frame_map, screen = f"uav{uav_id}", FrameMap(), ScreenConfig(static=noiseless)
        self.bridge = MocapBridge(self.publisher, {self.body: uav_id}, self.frame_map, screen)
        self.blackout_until = 0.0
        self.rng = random.Random(s.seed + uav_id)
        self._task: asyncio.Task | None = None

    @property
    def sent(self) -> int:
        return self.publisher.sent[self.uav_id]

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
        self.publisher.close()

    def _sample(self) -> dict:
        """The system's frame: the true pose (with noise) in the mocap's own axes."""
        s = self.settings
        x, y, z, yaw = self.fake.enu_pose()
        g = self.rng.gauss
        if s.noise_m:
            x, y, z = x + g(0, s.noise_m), y + g(0, s.noise_m), z + g(0, s.noise_m)
        if s.noise_rad:
            yaw += g(0, s.noise_rad)
        p, q = to_system(self.frame_map, np.array([[x, y, z]]), np.array([yaw]))
        return {self.body: (p[0], q[0])}

    def _arrive(self, frame: dict) -> None:
        self.bridge.frame(frame, clock.now_s(), latency_s=self.settings.latency_s)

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
            frame = self._sample()
            if s.latency_s > 0:
                loop.call_later(s.latency_s, self._arrive, frame)
            else:
                self._arrive(frame)
