"""The fake PX4's commander: modes, arming state, landed state, offboard entry and loss, physics.

- OFFBOARD as PX4 grants it: a setpoint arrived within COM_OF_LOSS_T and the estimate it needs is
  valid (``src/modules/commander/HealthAndArmingChecks/checks/offboardCheck.cpp``); no time of
  streaming is asked for.
- Offboard loss: no setpoint for COM_OF_LOSS_T, or no valid estimate for it -> the COM_OBL_RC_ACT
  action, fallen through to a mode that can run (``src/modules/commander/failsafe/framework.cpp``
  and ``failsafe.cpp``; ``sitl.px4.OBL_ACTIONS``, ``FAILSAFE_FALLBACK``). Not modelled: the
  return to OFFBOARD once the signal is back (PX4 clears the failsafe; MAVSDK has stopped its
  stream by then, having seen the mode change in the heartbeat).
- Mode changes as ``src/modules/commander/UserModeIntention.cpp`` (``change``) allows them: any
  mode while disarmed (OFFBOARD with no setpoint too; arming in it is then refused); armed, only
  a mode whose requirements hold (``sitl.px4.MODE_REQUIREMENTS``, PX4's
  ``ModeUtil/mode_requirements.cpp``). After a disarm the mode returns to the last one asked for
  that allows arming and is not Takeoff (``onDisarm``).
- Arming (``Commander::arm``): the pre-arm checks and the current mode's requirements must hold
  and the mode must allow arming (Land and RTL do not); from MAVLink the checks run even when
  forced. Disarming (``Commander::disarm``): only landed (or maybe landed), unless forced.
- Landed state (EXTENDED_SYS_STATE): on ground, taking off, in air, landing
  (``src/modules/land_detector``). Auto-disarm (``Commander::handleAutoDisarm``), in any mode:
  COM_DISARM_LAND s on the ground after a takeoff since arming; COM_DISARM_PRFLT s after arming
  when it never took off.
- SET_POSITION_TARGET_LOCAL_NED in the frames and type masks MAVSDK uses (local NED and body
  NED/FRD; position or velocity, yaw rate); anything else rejected and counted.
- VISION_POSITION_ESTIMATE / ODOMETRY: with ``vision = True`` (no GPS) the local position is
  valid once they arrive and for EKF2_NOAID_TOUT (5 s) of dead-reckoning after the last one, as
  with EKF2 fed by mocap.
"""

from __future__ import annotations

import asyncio
import math
import time

from pymavlink.dialects.v20 import common as mavlink

from .. import px4
from ..vehicle import Setpoint

M = mavlink
LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 1, 2, 3, 4  # MAV_LANDED_STATE
# type_mask bits of SET_POSITION_TARGET_LOCAL_NED
IGNORE_POS, IGNORE_VEL, IGNORE_ACC, IGNORE_YAW, IGNORE_YAW_RATE = 0x7, 0x38, 0x1C0, 0x400, 0x800


class Commander:
    """Modes, arming, setpoints and the vehicle step (mixed into :class:`FakePX4`)."""

    @property
    def local_position_valid(self) -> bool:
        """With mocap as the only aiding (``vision``): valid from the first sample until
        EKF2_NOAID_TOUT (5 s) of dead-reckoning after the last one (EKF2's
        ``src/modules/ekf2/EKF/ekf_helper.cpp``, ``updateHorizontalDeadReckoningstatus``)."""
        if self.cfg.vision:
            return self.now() - self.last_vision_s < int(self.params["EKF2_NOAID_TOUT"].value) * 1e-6
        return True

    @property
    def prearm_ok(self) -> bool:
        return self.local_position_valid

    def can_run(self, mode: tuple[int, int]) -> bool:
        """The mode's requirements hold now (HealthAndArmingChecks ``canRun``)."""
        req = px4.MODE_REQUIREMENTS.get(mode)
        if req is None or req.mission:
            return False
        if req.local_position and not self.local_position_valid:
            return False
        return not (req.offboard_signal and not self._offboard_available())

    def can_arm(self) -> bool:
        """``canArm(nav_state)``: the pre-arm checks, the mode's requirements, a mode that allows it."""
        req = px4.MODE_REQUIREMENTS.get(self.mode)
        return self.prearm_ok and self.can_run(self.mode) and not (req is not None and req.prevents_arming)

    def change_mode(self, mode: tuple[int, int], why: str) -> bool:
        """A requested mode change (UserModeIntention ``change``): always while disarmed, armed only
        into a mode that can run. Returns whether it was taken."""
        if self.armed and not self.can_run(mode):
            return False
        self.set_mode(mode, why)
        return True

    def disarm(self, why: str) -> None:
        """Disarm; the mode goes back to the last one asked for that allows arming (``onDisarm``)."""
        self.armed = False
        self.taken_off_since_arming = False
        self.disarms.append(why)
        self.set_mode(self.mode_after_disarm, why)

    def set_mode(self, mode: tuple[int, int], why: str) -> None:
        if mode != self.mode:
            self.mode_log.append((self.now(), px4.mode_name(mode), why))
        self.mode = mode
        req = px4.MODE_REQUIREMENTS.get(mode)
        if mode != px4.TAKEOFF and req is not None and not req.prevents_arming:
            self.mode_after_disarm = mode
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

    def _offboard_available(self) -> bool:
        """PX4's offboard mode requirement (commander ``offboardCheck.cpp``).

        The last setpoint arrived within COM_OF_LOSS_T, and the estimate it needs is valid: the
        local position for a position setpoint, the local velocity (here: the same estimate) for a
        velocity one. Nothing about how long or how fast setpoints have streamed.
        """
        return self._pending_sp is not None and self._setpoint_recent() and self.local_position_valid

    def _setpoint_recent(self) -> bool:
        """The last setpoint arrived within COM_OF_LOSS_T (offboardCheck.cpp ``data_is_recent``)."""
        loss_s = float(self.params["COM_OF_LOSS_T"].value)
        return bool(self.setpoint_times) and self.now() - self.setpoint_times[-1] <= loss_s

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

    def _failsafe_mode(self) -> tuple[int, int]:
        """The offboard-loss failsafe (COM_OBL_RC_ACT), fallen through to a mode that can run.

        PX4's ``offboardCheck.cpp`` counts the offboard signal lost when the setpoint is older
        than COM_OF_LOSS_T *or* the estimate it needs is invalid; ``failsafe.cpp``
        (``checkModeFallback``) and ``framework.cpp`` then fall Position -> Altitude -> Stabilized
        and Hold -> Return -> Land -> Descend (``sitl.px4.FAILSAFE_FALLBACK``). Mocap lost under
        OFFBOARD thus ends in Altitude mode (default COM_OBL_RC_ACT 0), or Descend (4, 5).
        """
        mode = px4.OBL_ACTIONS.get(int(self.params["COM_OBL_RC_ACT"].value), px4.POSCTL)
        while not self.can_run(mode) and mode in px4.FAILSAFE_FALLBACK:
            mode = px4.FAILSAFE_FALLBACK[mode]
        return mode

    def _auto_disarm(self, now: float) -> None:
        """Commander ``handleAutoDisarm``: landed COM_DISARM_LAND s after a takeoff (any mode), or
        COM_DISARM_PRFLT s after arming without one (a parameter <= 0 turns its rule off)."""
        if not self.armed:
            return
        land_s = float(self.params["COM_DISARM_LAND"].value)
        preflight_s = float(self.params["COM_DISARM_PRFLT"].value)
        if self.taken_off_since_arming:
            if land_s > 0 and self.landed == LANDED_ON_GROUND and now - self.landed_since_s > land_s:
                self.disarm("auto disarm: landed")
        elif preflight_s > 0 and now - self.armed_since_s > preflight_s:
            self.disarm("auto disarm: no takeoff since arming")

    def _on_vision_position_estimate(self, msg) -> None:
        if all(math.isfinite(v) for v in (msg.x, msg.y, msg.z)):
            self.last_vision_s = self.now()
        else:
            self.counters["rejected:vision_nan"] += 1

    def _on_odometry(self, msg) -> None:
        self._on_vision_position_estimate(msg)

    async def _physics(self) -> None:
        dt = 1.0 / self.cfg.physics_hz
        next_t = time.monotonic()
        last = self.now()
        while True:
            next_t += dt
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
            now = self.now()
            self._update(now, now - last)
            self._send_due(now)
            last = now

    def _update(self, now: float, dt: float) -> None:
        """Mode logic and one vehicle step."""
        s = self.vehicle.state
        if self.mode == px4.OFFBOARD and self.armed and not self._offboard_available():
            why = "offboard: no valid estimate for the setpoint"
            self.set_mode(self._failsafe_mode(), why if self._setpoint_recent() else "offboard setpoints lost")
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
        if self.armed and self.landed != LANDED_ON_GROUND:
            self.taken_off_since_arming = True
        self._auto_disarm(now)
        self.vehicle.step(dt, sp, on_ground)
        if s.d_m > 0.0:
            s.d_m, s.vd = 0.0, 0.0
