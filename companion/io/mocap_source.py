"""Pose from motion capture over Zenoh (the layout ``sitl.mocap`` publishes, see ``companion.protocol``).

Keeps the newest sample only; its age counts from the measurement stamp (wall clock,
synchronised), not from its arrival, so mocap latency is part of the pose age. The velocity
(for course steering and the speed hold) is the difference over ``VELOCITY_BASELINE_S`` of
samples, not of successive ones: a sample's position is not exactly of its stamp (SITL: the
fake's last physics step, 0-10 ms before; a real system: the network's arrival jitter), and over
10 ms that is noise of the order of the displacement itself, which a ratio turns into bias: the
speed read 5-10 % high, the speed hold slowed the vehicle by as much, and a UAV 10 % slower than
it believed arrived 0.2 s late or ratcheted its team's deadline (CI, SITL on mocap). Over 0.1 s
the same jitter is a 0.3 % effect. Optionally
forwards each pose to PX4 as VISION_POSITION_ESTIMATE (MAVSDK mocap plugin) at most
``forward_hz`` times a second, as EKF2 wants for flight on mocap.

Every sample is authenticated (:mod:`companion.auth`: signed by the team's ``mocap`` key) on
Zenoh's thread before it can become the pose; a forged pose steers nothing. Within one
publisher process (its ``boot``) the sequence must rise; a new boot (the publisher restarted) is
taken only with a newer stamp than the last accepted one, so a replayed old stream is refused.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import Counter, deque
from concurrent.futures import ThreadPoolExecutor

from companion import auth, clock, protocol
from companion.core.frames import enu_to_ned, yaw_enu_to_ned
from companion.io.autopilot import Pose
from companion.io.zenoh_link import subscribe_to_loop

VELOCITY_BASELINE_S = 0.1  # the velocity is the displacement over this long (see the module docstring)
MAX_GAP_S = 0.25  # samples further apart than this start the velocity again


class MocapSource:
    def __init__(
        self,
        session,
        mission: str,
        uav_id: int,
        forward_to=None,
        forward_hz: float = 40.0,
        creds: auth.Credentials = auth.NONE,
    ) -> None:
        self.uav_id = uav_id
        self.creds = creds
        self.latest: Pose | None = None
        self.last_seq = -1
        self.last_boot: str | None = None
        self.last_stamp_s = -math.inf
        self._past: deque[protocol.MocapPose] = deque()  # the samples of the last baseline, oldest first
        self._v = (0.0, 0.0)
        self.rejected: Counter = Counter()
        self.forwarded = 0
        self.forward_failed = 0  # MAVSDK refused a forward (not a refused pose: not in ``rejected``)
        self._fwd = None
        self._fwd_period = 1.0 / forward_hz if forward_hz > 0 else math.inf
        self._fwd_next = 0.0
        if forward_to is not None:  # an io.autopilot.Autopilot: the poses go to its vision input too
            from mavsdk.plugins.mocap import Mocap

            self._fwd = forward_to.sync_plugin(Mocap)
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mocap-forward")
        self.sub = None
        if session is not None:  # (None: samples are fed to _on_sample by hand, as in tests)
            k = protocol.key(mission, "mocap", uav_id)
            self.sub = subscribe_to_loop(session, k, asyncio.get_running_loop(), self._accept, self._screen)

    def _screen(self, key: str, data: bytes) -> protocol.MocapPose | str:
        """Zenoh's thread: parse and authenticate; the pose or a rejection reason."""
        try:
            p, sealed = protocol.decode_mocap(data, key)
            auth.check(self.creds, sealed, auth.MOCAP)
        except protocol.ProtocolError as exc:
            return exc.reason
        return p

    def _on_sample(self, key: str, data: bytes) -> None:
        self._accept(self._screen(key, data))

    def _accept(self, p: protocol.MocapPose | str) -> None:
        if isinstance(p, str):
            self.rejected[p] += 1
            return
        same_boot = p.boot == self.last_boot
        if (same_boot and p.seq <= self.last_seq) or (not same_boot and p.stamp_s <= self.last_stamp_s):
            self.rejected["replayed_or_reordered"] += 1
            return
        self.last_seq, self.last_boot, self.last_stamp_s = p.seq, p.boot, p.stamp_s
        self._v = self._velocity(p)
        age = max(0.0, clock.now_s() - p.stamp_s)
        self.latest = Pose(p.x_m, p.y_m, p.z_m, p.yaw_rad, time.monotonic() - age, *self._v)
        if self._fwd is not None and time.monotonic() >= self._fwd_next:
            self._fwd_next = time.monotonic() + self._fwd_period
            self._pool.submit(self._forward, p)

    def _velocity(self, p: protocol.MocapPose) -> tuple[float, float]:
        """ENU velocity: the displacement from the newest sample at least a baseline older; from
        the oldest one while the stream is younger than that; reset after a gap."""
        past = self._past
        if past and p.stamp_s - past[-1].stamp_s < 1e-3:
            return self._v  # (the same instant again: nothing new to difference)
        if past and p.stamp_s - past[-1].stamp_s > MAX_GAP_S:
            past.clear()  # a gap: start again
        past.append(p)
        while len(past) > 2 and p.stamp_s - past[1].stamp_s >= VELOCITY_BASELINE_S:
            past.popleft()
        if len(past) < 2:
            return 0.0, 0.0
        q = past[0]  # (at least 1 ms older: equal stamps are not appended)
        dt = p.stamp_s - q.stamp_s
        return (p.x_m - q.x_m) / dt, (p.y_m - q.y_m) / dt

    def _forward(self, p: protocol.MocapPose) -> None:
        from mavsdk.plugins.mocap import AngleBody, Covariance, PositionBody, VisionPositionEstimate

        n, e, d = enu_to_ned(p.x_m, p.y_m, p.z_m)
        est = VisionPositionEstimate(
            0, PositionBody(n, e, d), AngleBody(0.0, 0.0, yaw_enu_to_ned(p.yaw_rad)), Covariance([math.nan]), 0
        )
        try:
            self._fwd.set_vision_position_estimate(est)
            self.forwarded += 1
        except Exception:  # noqa: BLE001 - a failed forward is counted, never fatal
            self.forward_failed += 1

    def pose(self) -> Pose | None:
        return self.latest

    def close(self) -> None:
        try:
            if self.sub is not None:
                self.sub.undeclare()
        except Exception:  # noqa: BLE001
            pass
