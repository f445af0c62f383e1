"""Parameters and commands of the fake PX4: PARAM_* and COMMAND_LONG / COMMAND_INT.

Parameters carry PX4's types, ints sent byte-wise (``sitl.px4``). The parameter protocol is
PX4's ``src/modules/mavlink/mavlink_parameters.cpp`` (``handle_message``): messages for another
component are ignored; an unknown name or index is answered with PARAM_ERROR
(MAV_PARAM_ERROR_DOES_NOT_EXIST); a PARAM_SET whose type is not the parameter's is dropped
without an answer; any other PARAM_SET is stored (no range or NaN test there) and echoed.

Every command is acknowledged (COMMAND_ACK); what PX4's commander
(``src/modules/commander/Commander.cpp``, ``handle_command``) accepts, denies or does not support,
the fake answers alike: arm (TEMPORARILY_REJECTED when a pre-arm check or the mode's
requirement fails), disarm (TEMPORARILY_REJECTED in the air unless forced with 21196),
NAV_TAKEOFF, NAV_LAND, NAV_RETURN_TO_LAUNCH and DO_SET_MODE (a mode change, TEMPORARILY_REJECTED
when armed and the mode cannot run; see ``commander.py``), SET_MESSAGE_INTERVAL,
REQUEST_MESSAGE; anything else UNSUPPORTED. Modes PX4 has and the fake does not fly (Follow Me,
Precision Land, external modes) are refused.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from .. import px4
from .commander import LANDED_ON_GROUND, LANDED_TAKEOFF
from .telemetry import DEFAULT_RATES_HZ

M = mavlink
COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1: PX4's autopilot component
ARM, DISARM = 1, 0  # ARM_DISARM param1 (vehicle_command ARMING_ACTION_*)
FORCE_CODE = 21196  # ARM_DISARM param2: forced


def _param_id(raw: bytes | str) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0]


class ParamsCommands:
    """Parameter protocol and commands (mixed into :class:`FakePX4`)."""

    def _for_us(self, msg) -> bool:
        """PX4 answers a parameter message addressed to its component or to all (0) only."""
        if msg.target_component in (0, COMPONENT_ID):
            return True
        self.counters["rejected:param_component"] += 1
        return False

    def _param_error(self, msg, error: int, name: str = "", index: int = -1) -> None:
        """PARAM_ERROR to the sender (PX4's ``send_error``: the name, or the index when given)."""
        self.counters[f"param_error:{error}"] += 1
        self.send(self.mav.param_error_encode(msg.get_srcSystem(), msg.get_srcComponent(), name.encode(), index, error))

    def _on_param_request_list(self, msg) -> None:
        if self._for_us(msg):
            for i, name in enumerate(self.params):
                self._send_param(name, i)

    def _on_param_request_read(self, msg) -> None:
        if not self._for_us(msg):
            return
        names = list(self.params)
        pid = _param_id(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                self._send_param(names[msg.param_index], msg.param_index)
            else:
                self._param_error(msg, M.MAV_PARAM_ERROR_DOES_NOT_EXIST, index=msg.param_index)
        elif pid in self.params:
            self._send_param(pid, names.index(pid))
        else:
            self._param_error(msg, M.MAV_PARAM_ERROR_DOES_NOT_EXIST, name=pid)

    def _on_param_set(self, msg) -> None:
        """PX4: an unknown name gets PARAM_ERROR; a type that is not the parameter's gets nothing
        at all (PX4 logs "param types mismatch" and leaves the sender to time out); a match is
        stored whatever its value (no range or finiteness test on this path) and echoed."""
        if not self._for_us(msg):
            return
        pid = _param_id(msg.param_id)
        if pid not in self.params:
            self._param_error(msg, M.MAV_PARAM_ERROR_DOES_NOT_EXIST, name=pid)
            return
        p = self.params[pid]
        want = px4.PARAM_TYPE_INT32 if p.kind == "int" else px4.PARAM_TYPE_REAL32
        if msg.param_type != want:
            self.counters["rejected:param_type"] += 1
            return
        value = px4.param_from_wire(msg.param_value, msg.param_type)
        if isinstance(value, float) and not math.isfinite(value):
            self.counters["param_set:nonfinite"] += 1  # stored, as PX4 does
        p.value = value
        self._send_param(pid, list(self.params).index(pid))

    def _send_param(self, name: str, index: int) -> None:
        value, ptype = px4.param_wire(self.params[name])
        self.send(self.mav.param_value_encode(name.encode(), value, ptype, len(self.params), index))

    def _arm_disarm(self, p: tuple) -> int:
        """``Commander::arm`` / ``disarm`` and their ACKs: param1 rounds to 1 (arm) or 0 (disarm),
        anything else is UNSUPPORTED; a refusal is TEMPORARILY_REJECTED; arming when armed or
        disarming when disarmed is ACCEPTED. From MAVLink the arming checks run even with the
        force code 21196 (``arm(reason, from_external || !forced)``); it forces a disarm only."""
        action = round(p[0]) if math.isfinite(p[0]) else -1
        forced = math.isfinite(p[1]) and round(p[1]) == FORCE_CODE
        if action == ARM:
            if self.armed:
                return M.MAV_RESULT_ACCEPTED
            if not self.can_arm():
                return M.MAV_RESULT_TEMPORARILY_REJECTED
            self.armed = True
            self.armed_since_s = self.landed_since_s = self.now()
            self.taken_off_since_arming = False
            if self.mode == px4.TAKEOFF:  # takeoff asked for while disarmed: it goes now
                self.landed = LANDED_TAKEOFF
            return M.MAV_RESULT_ACCEPTED
        if action == DISARM:
            if not self.armed:
                return M.MAV_RESULT_ACCEPTED
            if self.landed != LANDED_ON_GROUND and not forced:
                return M.MAV_RESULT_TEMPORARILY_REJECTED
            self.disarm("command")
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_UNSUPPORTED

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
        """One command's result, as ``Commander::handle_command`` gives it (PX4's commander)."""
        ok, temp = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_TEMPORARILY_REJECTED
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(p)
        if command == M.MAV_CMD_NAV_TAKEOFF:
            s = self.vehicle.state
            alt = float(p[6]) if math.isfinite(p[6]) else float(self.params["MIS_TAKEOFF_ALT"].value)
            if not self.change_mode(px4.TAKEOFF, "command"):
                return temp
            self.takeoff_alt_m = alt
            self.hold_ned = (s.n_m, s.e_m, -alt)
            if self.armed and self.landed == LANDED_ON_GROUND:
                self.landed = LANDED_TAKEOFF
            return ok
        if command == M.MAV_CMD_NAV_LAND:
            return ok if self.change_mode(px4.LAND, "command") else temp
        if command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return ok if self.change_mode(px4.RTL, "command") else temp
        if command == M.MAV_CMD_DO_SET_MODE:
            mode = px4.mode_from_set_mode(int(p[0]), int(p[1]), int(p[2]))
            if mode == px4.NOT_CHANGED:
                return ok
            if mode == px4.REJECTED or mode not in px4.MODE_REQUIREMENTS:  # or one the fake does not fly
                return temp
            if mode == px4.OFFBOARD and self.faults.refuse_offboard:
                return temp
            if mode == px4.TAKEOFF:
                return self._run_command(M.MAV_CMD_NAV_TAKEOFF, (math.nan,) * 7)
            if not self.change_mode(mode, "command"):
                return temp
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
            return ok if int(p[0]) in self._builders else M.MAV_RESULT_DENIED
        if command in (M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_REQUEST_PROTOCOL_VERSION):
            return ok
        return M.MAV_RESULT_UNSUPPORTED
