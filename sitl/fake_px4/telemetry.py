"""The fake PX4's telemetry: the messages MAVSDK's plugins read, at PX4's default rates.

HEARTBEAT 1 Hz (MAV_AUTOPILOT_PX4, MAV_TYPE_QUADROTOR, PX4 custom_mode, armed flag); SYS_STATUS
with sensor health and PREARM_CHECK; EXTENDED_SYS_STATE; LOCAL_POSITION_NED, ATTITUDE,
ATTITUDE_QUATERNION at 50 Hz (SET_MESSAGE_INTERVAL honoured, 0 restores the default, -1 stops);
GLOBAL_POSITION_INT (not without GPS); AUTOPILOT_VERSION and HOME_POSITION on request.
"""

from __future__ import annotations

import math
from functools import cached_property

from pymavlink.dialects.v20 import common as mavlink

from .. import px4

M = mavlink
SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_AHRS
)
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


class Telemetry:
    """Message builders and the send loop (mixed into :class:`FakePX4`)."""

    def _send_due(self, now: float) -> None:
        """Send every message that is due; called after each physics step (``physics_hz``, twice
        per 50 Hz period), so one timer drives the vehicle and its telemetry: a separate 4 ms
        polling loop was most of the fake's CPU (9.3 % of a core for a fake alone, now 5.3 %;
        ten fakes share two cores with their companions in ring10)."""
        for msg_id, rate in self.rates_hz.items():
            if rate <= 0:
                continue
            due = self.next_send.get(msg_id, now)
            if now >= due - 1e-3:  # the physics clock's jitter: a message due within 1 ms goes now
                self.next_send[msg_id] = max(due + 1.0 / rate, now)
                if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT and not self.faults.heartbeats:
                    continue
                self._send_now(msg_id)

    @cached_property
    def _builders(self) -> dict:
        """Each message's builder by id (built once: telemetry asks ~200 times a second)."""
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
        build = self._builders.get(msg_id)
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
