"""A fake PX4 autopilot on the wire: pymavlink, MAVLink 2 over UDP, asyncio.

The real MAVSDK v4 drives it exactly as it drives PX4 SITL. Instance I uses system id I + 1 and
sends from 127.0.0.1:14580+I to 127.0.0.1:14540+I (``udpin://0.0.0.0:14540+I`` connects), plus
a ground-station link from 18570+I to 14550. What it reproduces:

- HEARTBEAT 1 Hz (MAV_AUTOPILOT_PX4, MAV_TYPE_QUADROTOR, PX4 custom_mode, armed flag);
  SYS_STATUS with sensor health and PREARM_CHECK; EXTENDED_SYS_STATE; LOCAL_POSITION_NED,
  ATTITUDE, ATTITUDE_QUATERNION (50 Hz default, SET_MESSAGE_INTERVAL honoured);
  AUTOPILOT_VERSION and HOME_POSITION on request; PING and TIMESYNC answered.
- Parameters (read, set, list) with PX4 types, ints byte-wise.
- COMMAND_LONG / COMMAND_INT, each acknowledged: arm/disarm (denied when prearm fails),
  NAV_TAKEOFF to MIS_TAKEOFF_ALT, NAV_LAND, DO_SET_MODE, REQUEST_MESSAGE, SET_MESSAGE_INTERVAL;
  anything else UNSUPPORTED.
- OFFBOARD as PX4 grants it: a setpoint arrived within COM_OF_LOSS_T and the estimate it needs is
  valid (local position for a position setpoint, local velocity for a velocity one), else
  TEMPORARILY_REJECTED (PX4: ``src/modules/commander/HealthAndArmingChecks/checks/
  offboardCheck.cpp`` sets the mode requirement, ``src/modules/commander/Commander.cpp``
  DO_SET_MODE answers TEMPORARILY_REJECTED when the mode change is refused). No time of streaming
  is asked for: one setpoint and an immediate start (MAVSDK's own example) is accepted. Setpoint
  loss for COM_OF_LOSS_T triggers the COM_OBL_RC_ACT failsafe.
- SET_POSITION_TARGET_LOCAL_NED in the frames and masks MAVSDK uses; anything else rejected and
  counted. Messages for another system id are ignored and counted; so is garbage.
- VISION_POSITION_ESTIMATE / ODOMETRY accepted; with ``vision = True`` (no GPS) the local
  position is valid only while they arrive, as with EKF2 fed by mocap.

Fault knobs (:class:`Faults`) drop or delay traffic, refuse offboard, stop heartbeats, cut the
link, and inject a mode change as if a pilot took over. A fake running as a process takes them
at run time over ``--control-port`` (see :mod:`sitl.fake_control`).

    python -m sitl.fake_px4 --instance 0 --config mission_configs/table1_set1.toml
"""

from __future__ import annotations

import argparse
import asyncio
import math
import random
import signal
import time
from collections import Counter, deque
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from companion.core.frames import enu_to_ned, ned_to_enu, yaw_enu_to_ned, yaw_ned_to_enu
from sitl import px4
from sitl.plant import plant_params
from sitl.vehicle import Setpoint, Vehicle, VehicleParams, VehicleState

M = mavlink
LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 1, 2, 3, 4
SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_AHRS
)
# type_mask bits of SET_POSITION_TARGET_LOCAL_NED
IGNORE_POS, IGNORE_VEL, IGNORE_ACC, IGNORE_YAW, IGNORE_YAW_RATE = 0x7, 0x38, 0x1C0, 0x400, 0x800
ORIGIN_LAT_DEG, ORIGIN_LON_DEG, ORIGIN_ALT_M = 47.397742, 8.545594, 488.0  # PX4 SITL's default home
DEFAULT_RATES_HZ = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.2,
}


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


class FakePX4:
    """One simulated vehicle. ``await start()``, then ``await stop()``."""

    def __init__(self, cfg: FakeConfig, faults: Faults | None = None) -> None:
        self.cfg = cfg
        self.faults = faults or Faults()
        self.mav = mavlink.MAVLink(None, srcSystem=cfg.sysid, srcComponent=1)
        self.rx = mavlink.MAVLink(None)  # parser, reset for every datagram (UDP frames are whole)
        self.rx.robust_parsing = True
        self.params = px4.default_params()
        self.params["MAV_SYS_ID"].value = cfg.sysid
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
        self.rates_hz = dict(DEFAULT_RATES_HZ)
        self.next_send: dict[int, float] = {}
        self.counters: Counter = Counter()  # received messages by type, rejections by reason
        self.mode_log: list[tuple[float, str, str]] = []  # (t, mode, why)
        self.rng = random.Random(cfg.seed * 7919 + cfg.instance)
        self.t0 = time.monotonic()
        self._main: _Endpoint | None = None
        self._gcs: _Endpoint | None = None
        self._tasks: list[asyncio.Task] = []

    # ---- lifecycle -----------------------------------------------------------------------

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
        self._tasks = [asyncio.create_task(self._physics()), asyncio.create_task(self._telemetry())]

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

    # ---- state queries -------------------------------------------------------------------

    @property
    def local_position_valid(self) -> bool:
        if self.cfg.vision:
            return self.now() - self.last_vision_s < 0.5
        return True

    @property
    def prearm_ok(self) -> bool:
        return self.local_position_valid

    def set_mode(self, mode: tuple[int, int], why: str) -> None:
        if mode != self.mode:
            self.mode_log.append((self.now(), px4.mode_name(mode), why))
        self.mode = mode
        s = self.vehicle.state
        if mode in (px4.HOLD, px4.POSCTL):
            self.hold_ned = (s.n_m, s.e_m, min(s.d_m, 0.0))
        if mode == px4.LAND and self.landed != LANDED_ON_GROUND:
            self.landed = LANDED_LANDING
        if mode != px4.OFFBOARD:
            self.offboard_sp = None

    def pilot_takeover(self, mode: tuple[int, int] = px4.POSCTL) -> None:
        """Fault: the pilot flips the mode switch (MAVSDK sees it in the heartbeat)."""
        self.set_mode(mode, "pilot takeover")

    def enu_pose(self) -> tuple[float, float, float, float]:
        """Ground truth in the world frame: (x_m, y_m, z_m, theta_rad)."""
        s = self.vehicle.state
        x, y, z = ned_to_enu(s.n_m, s.e_m, s.d_m)
        return x, y, z, yaw_ned_to_enu(s.yaw_rad)

    # ---- I/O -----------------------------------------------------------------------------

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

    # ---- message handlers ----------------------------------------------------------------

    def _on_heartbeat(self, msg) -> None:
        pass

    def _on_ping(self, msg) -> None:
        if msg.target_system == 0:
            self.send(self.mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()))

    def _on_timesync(self, msg) -> None:
        if msg.tc1 == 0:
            self.send(self.mav.timesync_encode(time.monotonic_ns(), msg.ts1))

    def _on_param_request_list(self, msg) -> None:
        for i, name in enumerate(self.params):
            self._send_param(name, i)

    def _on_param_request_read(self, msg) -> None:
        names = list(self.params)
        pid = _param_id(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                self._send_param(names[msg.param_index], msg.param_index)
            else:
                self.counters["rejected:param_index"] += 1
        elif pid in self.params:
            self._send_param(pid, names.index(pid))
        else:
            self.counters["rejected:param_unknown"] += 1

    def _on_param_set(self, msg) -> None:
        pid = _param_id(msg.param_id)
        if pid not in self.params:
            self.counters["rejected:param_unknown"] += 1
            return
        p = self.params[pid]
        want = px4.PARAM_TYPE_INT32 if p.kind == "int" else px4.PARAM_TYPE_REAL32
        if msg.param_type != want:
            self.counters["rejected:param_type"] += 1
        else:
            value = px4.param_from_wire(msg.param_value, msg.param_type)
            if isinstance(value, float) and not math.isfinite(value):
                self.counters["rejected:param_value"] += 1
            else:
                p.value = value
        self._send_param(pid, list(self.params).index(pid))

    def _send_param(self, name: str, index: int) -> None:
        value, ptype = px4.param_wire(self.params[name])
        self.send(self.mav.param_value_encode(name.encode(), value, ptype, len(self.params), index))

    def _on_command_int(self, msg) -> None:
        self._command(msg, msg.command, (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z))

    def _on_command_long(self, msg) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(msg, msg.command, p)

    def _command(self, msg, command: int, p: tuple) -> None:
        result = self._run_command(command, p)
        self.counters[f"cmd:{command}:{result}"] += 1
        self.send(self.mav.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
        if command == M.MAV_CMD_REQUEST_MESSAGE and result == M.MAV_RESULT_ACCEPTED:
            self._send_now(int(p[0]))
        if command == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._send_now(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)

    def _run_command(self, command: int, p: tuple) -> int:
        ok, denied, temp = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_DENIED, M.MAV_RESULT_TEMPORARILY_REJECTED
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] >= 0.5:
                if not self.prearm_ok:
                    return denied
                self.armed = True
                self.landed_since_s = self.now()
                return ok
            forced = abs(p[1] - 21196) < 0.5
            if self.landed != LANDED_ON_GROUND and not forced:
                return denied
            self.armed = False
            return ok
        if command == M.MAV_CMD_NAV_TAKEOFF:
            if not self.armed:
                return denied
            self.takeoff_alt_m = float(self.params["MIS_TAKEOFF_ALT"].value)
            s = self.vehicle.state
            self.hold_ned = (s.n_m, s.e_m, -self.takeoff_alt_m)
            self.landed = LANDED_TAKEOFF
            self.set_mode(px4.TAKEOFF, "command")
            return ok
        if command == M.MAV_CMD_NAV_LAND:
            self.set_mode(px4.LAND, "command")
            return ok
        if command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self.set_mode(px4.RTL, "command")
            return ok
        if command == M.MAV_CMD_DO_SET_MODE:
            mode = (int(p[1]), int(p[2]) if int(p[1]) == px4.MAIN_AUTO else 0)
            if mode not in px4.MODE_NAMES:
                return denied
            if mode == px4.OFFBOARD:
                if self.faults.refuse_offboard or not self._offboard_available():
                    return temp
            if mode == px4.TAKEOFF:
                return self._run_command(M.MAV_CMD_NAV_TAKEOFF, p)
            self.set_mode(mode, "command")
            if mode == px4.OFFBOARD:
                self.offboard_sp = self._pending_sp
            return ok
        if command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = int(p[0]), p[1]
            if interval_us < 0:
                self.rates_hz[msg_id] = 0.0
            elif interval_us == 0:
                self.rates_hz[msg_id] = DEFAULT_RATES_HZ.get(msg_id, 0.0)
            else:
                self.rates_hz[msg_id] = 1e6 / interval_us
            self.next_send.pop(msg_id, None)
            return ok
        if command == M.MAV_CMD_REQUEST_MESSAGE:
            return ok if int(p[0]) in self._builders() else denied
        if command in (M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_REQUEST_PROTOCOL_VERSION):
            return ok
        return M.MAV_RESULT_UNSUPPORTED

    def _offboard_available(self) -> bool:
        """PX4's offboard mode requirement (commander ``offboardCheck.cpp``).

        The last setpoint arrived within COM_OF_LOSS_T, and the estimate it needs is valid: the
        local position for a position setpoint, the local velocity (here: the same estimate) for a
        velocity one. Nothing about how long or how fast setpoints have streamed.
        """
        if not self.setpoint_times or self._pending_sp is None:
            return False
        if self.now() - self.setpoint_times[-1] > float(self.params["COM_OF_LOSS_T"].value):
            return False
        return self.local_position_valid

    def _on_set_position_target_local_ned(self, msg) -> None:
        sp = self._decode_setpoint(msg)
        if sp is None:
            return
        self.setpoint_times.append(self.now())
        if self.mode == px4.OFFBOARD:
            self.offboard_sp = sp
        else:
            self._pending_sp = sp

    def _decode_setpoint(self, msg) -> Setpoint | None:
        mask, frame = msg.type_mask, msg.coordinate_frame
        values = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.yaw, msg.yaw_rate)
        if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_FRD):
            self.counters["rejected:setpoint_frame"] += 1
            return None
        use_pos, use_vel = not mask & IGNORE_POS, not mask & IGNORE_VEL
        if (
            (mask & IGNORE_POS) not in (0, IGNORE_POS)
            or (mask & IGNORE_VEL) not in (0, IGNORE_VEL)
            or not (use_pos or use_vel)
            or not mask & IGNORE_ACC
        ):
            self.counters["rejected:setpoint_mask"] += 1
            return None
        if not all(
            math.isfinite(v)
            for v, used in zip(values, (use_pos,) * 3 + (use_vel,) * 3 + (True, True), strict=True)
            if used
        ):
            self.counters["rejected:setpoint_nan"] += 1
            return None
        yaw_rate = None if mask & IGNORE_YAW_RATE else msg.yaw_rate
        sp = Setpoint(yaw_rate=yaw_rate if yaw_rate is not None else 0.0)
        if use_vel:
            if frame == M.MAV_FRAME_LOCAL_NED:
                sp.vn, sp.ve = msg.vx, msg.vy
            else:  # body frame: forward/right, turned with the nose at every physics step
                sp.body_fwd_right = (msg.vx, msg.vy)
            sp.vd = msg.vz
        if use_pos and not use_vel:
            sp.hold_n, sp.hold_e, sp.hold_d = msg.x, msg.y, msg.z
        return sp

    def _on_vision_position_estimate(self, msg) -> None:
        if all(math.isfinite(v) for v in (msg.x, msg.y, msg.z)):
            self.last_vision_s = self.now()
        else:
            self.counters["rejected:vision_nan"] += 1

    def _on_odometry(self, msg) -> None:
        self._on_vision_position_estimate(msg)

    # ---- loops ---------------------------------------------------------------------------

    async def _physics(self) -> None:
        dt = 1.0 / self.cfg.physics_hz
        next_t = time.monotonic()
        last = self.now()
        while True:
            next_t += dt
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
            now = self.now()
            self._update(now, now - last)
            last = now

    def _update(self, now: float, dt: float) -> None:
        """Mode logic and one vehicle step."""
        s = self.vehicle.state
        if (
            self.mode == px4.OFFBOARD
            and self.setpoint_times
            and now - self.setpoint_times[-1] > float(self.params["COM_OF_LOSS_T"].value)
        ):
            action = px4.OBL_ACTIONS.get(int(self.params["COM_OBL_RC_ACT"].value), px4.HOLD)
            self.set_mode(action, "offboard setpoints lost")
        sp = Setpoint(yaw_rate=0.0)
        if self.mode == px4.OFFBOARD and self.offboard_sp is not None:
            sp = self.offboard_sp  # a body-frame one turns with the nose (sitl.vehicle)
        elif self.mode == px4.TAKEOFF:
            sp = Setpoint(hold_n=self.hold_ned[0], hold_e=self.hold_ned[1], hold_d=self.hold_ned[2], yaw_rate=0.0)
            if abs(s.d_m - self.hold_ned[2]) < 0.03:
                target = self.hold_ned
                self.landed = LANDED_IN_AIR
                self.set_mode(px4.HOLD, "takeoff complete")
                self.hold_ned = target  # hold the takeoff altitude, not where the climb stopped
        elif self.mode == px4.LAND:
            sp = Setpoint(
                hold_n=self.hold_ned[0], hold_e=self.hold_ned[1], vd=float(self.params["MPC_LAND_SPEED"].value)
            )
        elif self.mode == px4.RTL:
            dn, de = self.home[0] - s.n_m, self.home[1] - s.e_m
            dist = math.hypot(dn, de)
            if dist < 0.2:
                self.hold_ned = (self.home[0], self.home[1], s.d_m)
                self.set_mode(px4.LAND, "RTL at home")
            sp = Setpoint(
                vn=2.0 * dn / max(dist, 1e-6) * min(1.0, dist),
                ve=2.0 * de / max(dist, 1e-6) * min(1.0, dist),
                hold_d=s.d_m,
            )
        else:  # HOLD, POSCTL and the rest hold their position
            sp = Setpoint(hold_n=self.hold_ned[0], hold_e=self.hold_ned[1], hold_d=self.hold_ned[2], yaw_rate=0.0)
        climbing = self.armed and (
            (sp.vd is not None and sp.vd < 0) or (sp.hold_d is not None and sp.hold_d < s.d_m - 0.01)
        )
        on_ground = not self.armed or (s.d_m >= 0.0 and not climbing)
        if on_ground and self.landed != LANDED_ON_GROUND and s.d_m >= 0.0:
            self.landed = LANDED_ON_GROUND
            self.landed_since_s = now
            s.d_m = 0.0
        if not on_ground and self.landed == LANDED_ON_GROUND:
            self.landed = LANDED_TAKEOFF if self.mode == px4.TAKEOFF else LANDED_IN_AIR
        if (
            self.armed
            and self.landed == LANDED_ON_GROUND
            and self.mode == px4.LAND
            and self.landed_since_s is not None
            and now - self.landed_since_s > float(self.params["COM_DISARM_LAND"].value)
        ):
            self.armed = False
        self.vehicle.step(dt, sp, on_ground)
        if s.d_m > 0.0:
            s.d_m, s.vd = 0.0, 0.0

    async def _telemetry(self) -> None:
        while True:
            await asyncio.sleep(0.004)
            now = self.now()
            for msg_id, rate in list(self.rates_hz.items()):
                if rate <= 0:
                    continue
                due = self.next_send.get(msg_id, now)
                if now >= due:
                    self.next_send[msg_id] = max(due + 1.0 / rate, now)
                    if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT and not self.faults.heartbeats:
                        continue
                    self._send_now(msg_id)

    def _builders(self) -> dict:
        return {
            M.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            M.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: lambda: self.mav.extended_sys_state_encode(0, self.landed),
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position,
            M.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_q,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position,
            M.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
        }

    def _send_now(self, msg_id: int) -> None:
        build = self._builders().get(msg_id)
        if build is None:
            return
        msg = build()
        if msg is not None:
            self.send(msg)

    def _ms(self) -> int:
        return int(self.now() * 1000) & 0xFFFFFFFF

    def _heartbeat(self):
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        status = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
        return self.mav.heartbeat_encode(
            M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, px4.encode_custom_mode(self.mode), status
        )

    def _sys_status(self):
        present = SENSORS | M.MAV_SYS_STATUS_PREARM_CHECK
        present |= M.MAV_SYS_STATUS_SENSOR_VISION_POSITION if self.cfg.vision else M.MAV_SYS_STATUS_SENSOR_GPS
        health = (
            present
            if self.prearm_ok
            else present & ~(M.MAV_SYS_STATUS_PREARM_CHECK | M.MAV_SYS_STATUS_SENSOR_VISION_POSITION)
        )
        return self.mav.sys_status_encode(present, present, health, 200, 16000, 500, 90, 0, 0, 0, 0, 0, 0)

    def _local_position(self):
        if not self.local_position_valid:
            return None
        n, e, d = self.vehicle.reported()
        s = self.vehicle.state
        return self.mav.local_position_ned_encode(self._ms(), n, e, d, s.vn, s.ve, s.vd)

    def _attitude(self):
        s = self.vehicle.state
        return self.mav.attitude_encode(self._ms(), 0.0, 0.0, s.yaw_rad, 0.0, 0.0, s.yaw_rate)

    def _attitude_q(self):
        s = self.vehicle.state
        h = 0.5 * s.yaw_rad
        return self.mav.attitude_quaternion_encode(self._ms(), math.cos(h), 0.0, 0.0, math.sin(h), 0.0, 0.0, s.yaw_rate)

    def _global_position(self):
        if self.cfg.vision:
            return None
        s = self.vehicle.state
        lat = ORIGIN_LAT_DEG + math.degrees(s.n_m / 6378137.0)
        lon = ORIGIN_LON_DEG + math.degrees(s.e_m / (6378137.0 * math.cos(math.radians(ORIGIN_LAT_DEG))))
        hdg = int(math.degrees(s.yaw_rad) % 360 * 100)
        return self.mav.global_position_int_encode(
            self._ms(),
            int(lat * 1e7),
            int(lon * 1e7),
            int((ORIGIN_ALT_M - s.d_m) * 1000),
            int(-s.d_m * 1000),
            int(s.vn * 100),
            int(s.ve * 100),
            int(s.vd * 100),
            hdg,
        )

    def _home_position(self):
        q = (1.0, 0.0, 0.0, 0.0)
        return self.mav.home_position_encode(
            int(ORIGIN_LAT_DEG * 1e7),
            int(ORIGIN_LON_DEG * 1e7),
            int(ORIGIN_ALT_M * 1000),
            self.home[0],
            self.home[1],
            self.home[2],
            q,
            0.0,
            0.0,
            0.0,
        )

    def _autopilot_version(self):
        caps = (
            M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        )
        version = (1 << 24) | (15 << 16) | (0 << 8) | 255  # 1.15.0 release
        return self.mav.autopilot_version_encode(
            caps, version, version, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1000 + self.cfg.sysid
        )


def _param_id(raw: bytes | str) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0]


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


async def _serve(
    cfg: FakeConfig, mocap: dict | None = None, control_port: int = 0, faults: Faults | None = None
) -> None:
    fake = FakePX4(cfg, faults)
    await fake.start()
    publisher = session = None
    if mocap is not None:
        from companion.io.zenoh_link import open_session
        from sitl.mocap import MocapPublisher, MocapSettings

        session = open_session(mocap["zenoh"])
        publisher = MocapPublisher(
            fake, session, mocap["mission"], mocap["uav_id"], MocapSettings(**mocap["settings"]), mocap["creds"]
        )
        publisher.start()
    control = None
    if control_port:
        from sitl import fake_control

        control = await fake_control.serve(fake, control_port, publisher)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    print(f"fake_px4: instance {cfg.instance} sysid {cfg.sysid} sending to udp {cfg.host}:{fake.remote[1]}", flush=True)
    await stop.wait()
    if control is not None:
        control.close()
    if publisher is not None:
        await publisher.stop()
        session.close()
    await fake.stop()


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m sitl.fake_px4", description="A fake PX4 on MAVLink/UDP.")
    p.add_argument("--instance", type=int, default=0)
    p.add_argument("--config", help="mission TOML: start pose of UAV #instance and the [plant] it flies")
    p.add_argument("--port-base", type=int, default=14540, help="the companion's UDP port is this + instance")
    p.add_argument("--local-base", type=int, default=14580, help="this fake's UDP port is this + instance")
    p.add_argument("--keys", metavar="DIR", help="the team's keys: the simulated mocap signs with mocap.key")
    p.add_argument("--vision", action="store_true", help="no GPS: local position only while vision arrives")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="mission override")
    p.add_argument("--mocap-hz", type=float, default=0.0, help="publish ground truth over Zenoh (0: off)")
    p.add_argument("--mocap-latency-s", type=float, default=0.0)
    p.add_argument("--mocap-noise-m", type=float, default=0.0)
    p.add_argument("--mocap-dropout", type=float, default=0.0)
    p.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT", help="e.g. tcp/127.0.0.1:7447")
    p.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--no-multicast", action="store_true", help="disable Zenoh multicast scouting")
    p.add_argument("--control-port", type=int, default=0, help="fault knobs over UDP 127.0.0.1:PORT (0: off)")
    p.add_argument("--refuse-offboard", action="store_true", help="fault: deny every switch to offboard")
    a = p.parse_args(argv)
    cfg = config_for_instance(
        a.instance, a.config, a.set, port_base=a.port_base, local_base=a.local_base, vision=a.vision
    )
    mocap = None
    if a.mocap_hz > 0:
        from companion.auth import MOCAP, NONE
        from companion.config import ConfigError, load
        from companion.io.keys import credentials
        from companion.io.zenoh_link import ZenohSettings

        mission = load(a.config, a.set) if a.config else None
        try:
            creds = credentials(mission, MOCAP, a.keys) if mission is not None else NONE
        except ConfigError as exc:
            raise SystemExit(f"fake_px4: {exc}") from None
        mocap = {
            "creds": creds,
            "zenoh": ZenohSettings(
                listen=tuple(a.zenoh_listen), connect=tuple(a.zenoh_connect), multicast=not a.no_multicast
            ),
            "mission": mission.mission.name if mission else "mission",
            "uav_id": mission.uavs[a.instance].id if mission else a.instance + 1,
            "settings": {
                "rate_hz": a.mocap_hz,
                "latency_s": a.mocap_latency_s,
                "noise_m": a.mocap_noise_m,
                "dropout": a.mocap_dropout,
            },
        }
    asyncio.run(_serve(cfg, mocap, a.control_port, Faults(refuse_offboard=a.refuse_offboard)))


if __name__ == "__main__":
    main()
