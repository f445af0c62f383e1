"""The fake PX4 itself: its configuration and the vehicle that the four concerns share.

:class:`FakePX4` is assembled from one mixin per concern (``link``, ``params``, ``commander``,
``telemetry``); each module cites the PX4 source it follows.
"""

from __future__ import annotations

import asyncio
import math
import random
import time
from collections import Counter, deque
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from companion.core.frames import enu_to_ned, ned_to_enu, yaw_enu_to_ned, yaw_ned_to_enu

from .. import px4
from ..plant import plant_params, reported_roll_p, reported_velocity_gains
from ..vehicle import Setpoint, Vehicle, VehicleParams, VehicleState
from .commander import LANDED_ON_GROUND, Commander
from .link import Faults, Link, _Endpoint
from .params import ParamsCommands
from .telemetry import DEFAULT_RATES_HZ, Telemetry


@dataclass
class FakeConfig:
    instance: int = 0
    host: str = "127.0.0.1"
    port_base: int = 14540  # the companion's side; we bind 14580 + instance
    local_base: int = 14580
    gcs: bool = True
    vision: bool = False  # position from VISION_POSITION_ESTIMATE / ODOMETRY only
    start_enu: tuple[float, float, float] = (0.0, 0.0, 0.0)  # x_m, y_m, theta_rad
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    physics_hz: float = 100.0  # the vehicle steps twice per 50 Hz setpoint and telemetry period
    seed: int = 0

    @property
    def sysid(self) -> int:
        return self.instance + 1


class FakePX4(Link, ParamsCommands, Commander, Telemetry):
    """One simulated vehicle. ``await start()``, then ``await stop()``."""

    def __init__(self, cfg: FakeConfig, faults: Faults | None = None) -> None:
        self.cfg = cfg
        self.faults = faults or Faults()
        self.mav = mavlink.MAVLink(None, srcSystem=cfg.sysid, srcComponent=1)
        self.rx = mavlink.MAVLink(None)  # parser, reset for every datagram (UDP frames are whole)
        self.rx.robust_parsing = True
        self.params = px4.default_params()
        self.params["MAV_SYS_ID"].value = cfg.sysid
        gains = reported_velocity_gains(cfg.vehicle.plant)
        if gains is not None:  # the velocity PID it flies, under PX4's names
            self.params.update(px4.velocity_pid_params(*gains))
        roll_p = reported_roll_p(cfg.vehicle.plant)
        if roll_p is not None:  # ... and its attitude loop's angle gain
            self.params.update(px4.attitude_params(roll_p))
        n, e, d = enu_to_ned(cfg.start_enu[0], cfg.start_enu[1], 0.0)
        self.vehicle = Vehicle(
            cfg.vehicle, VehicleState(n, e, d, yaw_enu_to_ned(cfg.start_enu[2])), random.Random(cfg.seed + cfg.instance)
        )
        self.home = (n, e, 0.0)
        self.armed = False
        self.mode = px4.HOLD
        self.landed = LANDED_ON_GROUND
        self.hold_ned = (n, e, 0.0)
        self.takeoff_alt_m = 0.0
        self.offboard_sp: Setpoint | None = None
        self._pending_sp: Setpoint | None = None  # the stream before the switch to offboard
        self.setpoint_times: deque[float] = deque(maxlen=200)
        self.last_vision_s = -math.inf
        self.landed_since_s: float | None = None
        self.armed_since_s = -math.inf
        self.taken_off_since_arming = False  # Commander's _have_taken_off_since_arming
        self.disarms: list[str] = []  # why each disarm happened (command, auto disarm: ...)
        self.mode_after_disarm = px4.HOLD  # UserModeIntention's _nav_state_after_disarming (boot: Hold)
        self.rates_hz = dict(DEFAULT_RATES_HZ)
        self.next_send: dict[int, float] = {}
        self.counters: Counter = Counter()  # received messages by type, rejections by reason
        self.mode_log: list[tuple[float, str, str]] = []  # (t, mode, why)
        self.rng = random.Random(cfg.seed * 7919 + cfg.instance)
        self.t0 = time.monotonic()
        self._main: _Endpoint | None = None
        self._gcs: _Endpoint | None = None
        self._tasks: list[asyncio.Task] = []

    @property
    def remote(self) -> tuple[str, int]:
        return self.cfg.host, self.cfg.port_base + self.cfg.instance

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        local = (self.cfg.host, self.cfg.local_base + self.cfg.instance)
        _, self._main = await loop.create_datagram_endpoint(lambda: _Endpoint(self), local_addr=local)
        if self.cfg.gcs:
            try:
                _, self._gcs = await loop.create_datagram_endpoint(
                    lambda: _Endpoint(self), local_addr=(self.cfg.host, 18570 + self.cfg.instance)
                )
            except OSError:
                self._gcs = None  # a ground-station port in use is not fatal
        self._tasks = [asyncio.create_task(self._physics())]  # the vehicle, then its telemetry (Telemetry._send_due)

    async def stop(self) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            try:
                await t
            except asyncio.CancelledError:
                pass
        for ep in (self._main, self._gcs):
            if ep and ep.transport:
                ep.transport.close()

    def now(self) -> float:
        return time.monotonic() - self.t0

    def enu_pose(self) -> tuple[float, float, float, float]:
        """Ground truth in the world frame: (x_m, y_m, z_m, theta_rad)."""
        s = self.vehicle.state
        x, y, z = ned_to_enu(s.n_m, s.e_m, s.d_m)
        return x, y, z, yaw_ned_to_enu(s.yaw_rad)


def config_for_instance(instance: int, mission_path: str | None, sets: list[str] | None = None, **kw) -> FakeConfig:
    """A fake's configuration from the mission: start pose of UAV ``instance`` and the ``[plant]`` it flies.

    Never ``[vehicle]``: that is what the companion believes, and the two are kept apart so that
    a test can fly one vehicle and tell the companion another.
    """
    params = VehicleParams()
    start = (0.0, 0.0, 0.0)
    if mission_path:
        from companion.config import load

        mission = load(mission_path, sets or [])
        if not 0 <= instance < mission.n:
            raise SystemExit(f"fake_px4: --instance {instance}: the mission has {mission.n} UAVs")
        u = mission.uavs[instance]
        start = (u.x_m, u.y_m, u.theta_rad)
        pl = mission.plant
        params = VehicleParams(plant=plant_params(pl, frame="ned"), noise_m=pl.pose_noise_m)
    return FakeConfig(instance=instance, start_enu=start, vehicle=params, **kw)
