"""MAVSDK v4 adapter: the only module that talks to the autopilot.

- The position arrives through the synchronous plugin's callback (MAVSDK's thread) and is kept
  as *latest value + receive time*: no queue, so the control loop never reads a stale sample.
  The attitude and the gyro are *polled* at the tick from MAVSDK's own cache (its getters
  return the newest value): every callback into Python costs about 0.1 ms of CPU (measured:
  PX4's 100 Hz ATTITUDE plus 50 Hz ATTITUDE_QUATERNION fire 250 of them a second, 2.7 % of a
  core per companion), and ten companions share two cores in SITL. The attitude's receive
  time is when its autopilot stamp last changed.
- Setpoints go through the synchronous offboard call, inline on the loop: it only encodes and
  queues one MAVLink message (measured 3.6 us; MAVSDK's plugin resends it at 20 Hz on its own).
  No executor: a thread hop cost 120 us of CPU per tick, and a shared pool, busy with slow
  awaited calls elsewhere (parameter time-outs), once stalled the setpoints for 9 s.
- Everything else (arm, takeoff, modes, params) uses the asyncio plugins.
- ``hold_now()`` is safe to call from any thread: the watchdog uses it when the loop is stuck. It
  stops MAVSDK's setpoint stream before asking for Hold.
- MAVSDK's own log lines go to Python's ``mavsdk`` logger (``mavsdk.logging.log_subscribe``)
  instead of its console printer: plain text in the log files (no terminal colour codes), its
  debug lines below the INFO level the companion logs at.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from dataclasses import dataclass

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityBodyYawspeed
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import Offboard
from mavsdk.plugins.telemetry import Telemetry

from companion.core.frames import (
    body_yaw_rate_frd_to_omega_enu,
    ned_to_enu,
    omega_enu_to_yawspeed_deg_s,
    yaw_ned_to_enu,
)

_ROUTED = False


def route_mavsdk_log() -> None:
    """MAVSDK's log into the ``mavsdk`` Python logger, once per process."""
    global _ROUTED
    if _ROUTED:
        return
    from mavsdk.logging import LogLevel, log_subscribe

    out = logging.getLogger("mavsdk")
    levels = {LogLevel.DEBUG: logging.DEBUG, LogLevel.INFO: logging.INFO, LogLevel.WARN: logging.WARNING}

    def handler(level: LogLevel, message: str, file: str | None, line: int) -> bool:
        out.log(levels.get(level, logging.ERROR), "%s", message)
        return True  # handled: MAVSDK prints nothing itself

    log_subscribe(handler)
    _ROUTED = True


@dataclass(frozen=True)
class Pose:
    """A pose in the world frame ENU with the monotonic time it was received."""

    x_m: float
    y_m: float
    z_m: float
    theta_rad: float  # yaw (ENU heading of the nose)
    received_mono_s: float  # when it arrived, monotonic clock
    vx_m_s: float = 0.0  # ENU velocity, when the source has it
    vy_m_s: float = 0.0

    def course_rad(self, min_speed_m_s: float) -> float:
        """Direction of travel (the Dubins heading of a multicopter), or the yaw when slow."""
        if math.hypot(self.vx_m_s, self.vy_m_s) < min_speed_m_s:
            return self.theta_rad
        return math.atan2(self.vy_m_s, self.vx_m_s)


class Latest:
    """A value written by another thread, read by the loop: one atomic reference swap."""

    def __init__(self) -> None:
        self.item: tuple[object, float] | None = None

    def set(self, value: object) -> None:
        self.item = (value, time.monotonic())

    def get(self) -> tuple[object, float] | None:
        return self.item


class Autopilot:
    def __init__(self) -> None:
        self.mavsdk: Mavsdk | None = None
        self.system = None
        self.pos_ned = Latest()
        self._att_stamp_us = -1  # the newest polled ATTITUDE's autopilot stamp, and when it changed
        self._att_seen_mono_s = -math.inf
        self.flight_mode = Latest()
        self.armed = Latest()
        self.landed = Latest()
        self._raw = None  # the synchronous MAVSDK System behind ``system`` (connect)
        self._sync_plugins: list = []  # kept alive as long as the connection
        self._hold_lock = threading.Lock()

    async def connect(self, url: str, timeout_s: float) -> None:
        route_mavsdk_log()
        self.mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
        await self.mavsdk.add_any_connection(url)
        self.system = await self.mavsdk.first_autopilot(timeout_s)
        if self.system is None:
            raise ConnectionError(
                f"no autopilot heartbeat on {url} within {timeout_s:.0f} s: is PX4 (or `python -m sitl.fake_px4`)"
                " running and sending to this port? Another --connect URL?"
            )
        # The synchronous plugins (callbacks, cached getters, the inline setpoint) need the sync
        # System the asyncio one wraps. MAVSDK v4's asyncio System takes it in its constructor
        # but has no public accessor: this is the one private access, kept here.
        raw = self.system._system
        self._raw = raw
        self.telemetry = TelemetryAsync(self.system)
        self.action = ActionAsync(self.system)
        self.offboard = OffboardAsync(self.system)
        self.param = ParamAsync(self.system)
        tel = Telemetry(raw)
        tel.subscribe_position_velocity_ned(lambda d, _u: self.pos_ned.set(d))
        tel.subscribe_flight_mode(lambda d, _u: self.flight_mode.set(d))
        tel.subscribe_armed(lambda d, _u: self.armed.set(d))
        tel.subscribe_landed_state(lambda d, _u: self.landed.set(d))
        self._tel = tel
        self._sync_offboard = Offboard(raw)
        self._sync_action = Action(raw)
        self._sync_plugins = [tel, self._sync_offboard, self._sync_action]

    def sync_plugin(self, plugin_class):
        """A synchronous MAVSDK plugin (e.g. ``mavsdk.plugins.mocap.Mocap``) on this autopilot's
        System: the one private access stays in :meth:`connect`."""
        plugin = plugin_class(self._raw)
        self._sync_plugins.append(plugin)
        return plugin

    def close(self) -> None:
        if self.mavsdk is not None:
            self.mavsdk.destroy()

    # ---- state ----------------------------------------------------------------------------

    def _attitude_seen_mono_s(self, stamp_us: int) -> float:
        """Monotonic time the polled attitude last changed (its autopilot stamp moved)."""
        if stamp_us != self._att_stamp_us:
            self._att_stamp_us, self._att_seen_mono_s = stamp_us, time.monotonic()
        return self._att_seen_mono_s

    def pose(self) -> Pose | None:
        """Newest autopilot pose (LOCAL_POSITION_NED + ATTITUDE yaw), NED -> ENU; call from one thread."""
        p = self.pos_ned.get()
        if p is None:
            return None
        e = self._tel.attitude_euler()
        if not math.isfinite(e.yaw_deg):  # MAVSDK's cache before the first attitude message
            return None
        seen_mono_s = self._attitude_seen_mono_s(e.timestamp_us)
        pos, vel = p[0].position, p[0].velocity
        x, y, z = ned_to_enu(pos.north_m, pos.east_m, pos.down_m)
        vx, vy, _ = ned_to_enu(vel.north_m_s, vel.east_m_s, vel.down_m_s)
        theta = yaw_ned_to_enu(math.radians(e.yaw_deg))
        return Pose(x, y, z, theta, min(p[1], seen_mono_s), vx, vy)

    def yaw_rate_enu_rad_s(self, max_age_s: float = 0.2) -> float | None:
        """The nose's measured yaw rate (ENU, counter-clockwise), None if absent or older than ``max_age_s``.

        MAVSDK fills it from ATTITUDE's and ATTITUDE_QUATERNION's body rates (PX4 streams them at
        100 and 50 Hz); it is as fresh as the attitude (the same messages), whose stamp tells.
        """
        if time.monotonic() - self._attitude_seen_mono_s(self._tel.attitude_euler().timestamp_us) > max_age_s:
            return None
        r = self._tel.attitude_angular_velocity_body()
        if not math.isfinite(r.yaw_rad_s):
            return None
        return body_yaw_rate_frd_to_omega_enu(r.yaw_rad_s)

    def link_age_s(self) -> float:
        """Seconds since the newest telemetry of any kind (inf before the first)."""
        stamps = [x.get() for x in (self.pos_ned, self.flight_mode, self.armed, self.landed)]
        return min((time.monotonic() - s[1] for s in stamps if s is not None), default=math.inf)

    def mode(self) -> FlightMode | None:
        m = self.flight_mode.get()
        return None if m is None else m[0]

    def is_armed(self) -> bool:
        a = self.armed.get()
        return bool(a and a[0])

    # ---- commands -------------------------------------------------------------------------

    async def send_setpoint(
        self, forward_m_s: float, down_m_s: float, omega_enu_rad_s: float, left_m_s: float = 0.0
    ) -> None:
        """Body velocity + yaw rate; the one place the law's omega becomes a MAVSDK yawspeed.

        ``left_m_s`` is the body-frame lateral velocity in the law's (counter-clockwise) sense;
        MAVSDK's body frame is FRD, so it goes out as ``right_m_s = -left_m_s``.
        """
        sp = VelocityBodyYawspeed(forward_m_s, -left_m_s, down_m_s, omega_enu_to_yawspeed_deg_s(omega_enu_rad_s))
        self._sync_offboard.set_velocity_body(sp)

    async def start_offboard(self) -> None:
        """Offboard start on the same plugin instance that holds our setpoint (raises OffboardError)."""
        await asyncio.get_running_loop().run_in_executor(None, self._sync_offboard.start)

    def hold_now(self) -> str:
        """Stop the setpoint stream and command Hold, from any thread (the watchdog's path).

        MAVSDK re-sends the last setpoint at 20 Hz by itself; ``Offboard.stop()`` ends that first
        and then asks for Hold (MAVSDK ``offboard_impl.cpp``, ``stop``). So even when PX4 refuses
        Hold (armed, Hold needs a position estimate: with mocap gone it has none) no stale
        setpoint keeps the offboard signal alive: PX4's own failsafe (COM_OBL_RC_ACT and its
        fallbacks) takes the UAV and cannot fall back into OFFBOARD when the pose returns.
        Returns "" when Hold was accepted, else why not (for the flight log).
        """
        with self._hold_lock:
            try:
                self._sync_offboard.stop()
                return ""
            except Exception as exc:  # noqa: BLE001 - a dead link must not kill the watchdog
                return str(exc) or type(exc).__name__
