"""PX4 facts the fake autopilot reproduces: custom-mode encoding, mode names, parameters.

A registry of quirks in one place (the skybrush way), so the server module reads as behaviour.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

# custom_mode = main << 16 | sub << 24 (px4_custom_mode.h)
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = 1, 2, 3, 4, 5, 6, 7
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6

MODE_NAMES = {
    (MAIN_MANUAL, 0): "MANUAL",
    (MAIN_ALTCTL, 0): "ALTCTL",
    (MAIN_POSCTL, 0): "POSCTL",
    (MAIN_AUTO, SUB_READY): "AUTO.READY",
    (MAIN_AUTO, SUB_TAKEOFF): "AUTO.TAKEOFF",
    (MAIN_AUTO, SUB_LOITER): "AUTO.LOITER",
    (MAIN_AUTO, SUB_MISSION): "AUTO.MISSION",
    (MAIN_AUTO, SUB_RTL): "AUTO.RTL",
    (MAIN_AUTO, SUB_LAND): "AUTO.LAND",
    (MAIN_ACRO, 0): "ACRO",
    (MAIN_OFFBOARD, 0): "OFFBOARD",
    (MAIN_STABILIZED, 0): "STABILIZED",
}
HOLD = (MAIN_AUTO, SUB_LOITER)
LAND = (MAIN_AUTO, SUB_LAND)
TAKEOFF = (MAIN_AUTO, SUB_TAKEOFF)
RTL = (MAIN_AUTO, SUB_RTL)
OFFBOARD = (MAIN_OFFBOARD, 0)
POSCTL = (MAIN_POSCTL, 0)
MISSION = (MAIN_AUTO, SUB_MISSION)


@dataclass(frozen=True)
class ModeRequirements:
    """What a mode needs before PX4 lets it run armed, and whether it lets the vehicle arm.

    PX4's ``src/modules/commander/ModeUtil/mode_requirements.cpp`` (``getModeRequirements``), for
    the modes the fake flies. Not modelled: the manual-control (RC) requirement of the manual
    modes (the fake assumes a safety pilot's RC is connected) and the global position of Hold,
    RTL and Mission (the fake treats a valid local position as enough, as PX4 does once EKF2 has
    an origin).
    """

    local_position: bool = False  # mode_req_local_position (or _relaxed)
    offboard_signal: bool = False  # mode_req_offboard_signal
    mission: bool = False  # mode_req_mission: the fake never has one
    prevents_arming: bool = False  # mode_req_prevent_arming


MODE_REQUIREMENTS = {
    (MAIN_MANUAL, 0): ModeRequirements(),
    (MAIN_ALTCTL, 0): ModeRequirements(),
    POSCTL: ModeRequirements(local_position=True),
    HOLD: ModeRequirements(local_position=True),
    MISSION: ModeRequirements(local_position=True, mission=True),
    RTL: ModeRequirements(local_position=True, prevents_arming=True),
    (MAIN_ACRO, 0): ModeRequirements(),
    OFFBOARD: ModeRequirements(offboard_signal=True),
    (MAIN_STABILIZED, 0): ModeRequirements(),
    TAKEOFF: ModeRequirements(local_position=True),
    LAND: ModeRequirements(local_position=True, prevents_arming=True),
}

# DO_SET_MODE's base-mode flags (MAV_MODE_FLAG) that Commander.cpp reads
MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_FLAG_STABILIZE_ENABLED, MODE_FLAG_GUIDED_ENABLED = 1, 16, 8
MODE_FLAG_AUTO_ENABLED, MODE_FLAG_MANUAL_INPUT_ENABLED = 4, 64
NOT_CHANGED = "not changed"  # DO_SET_MODE named no mode PX4 knows: accepted, nothing changes
REJECTED = "rejected"  # ... named one PX4 refuses outright (an unknown auto sub-mode)


def mode_from_set_mode(base: int, main: int, sub: int) -> tuple[int, int] | str:
    """The mode a DO_SET_MODE asks for, as ``Commander::handle_command`` decodes it.

    With the custom-mode flag: PX4's main mode, and for AUTO its sub mode (0 is Mission; one PX4
    does not know is refused: TEMPORARILY_REJECTED); a main mode PX4 does not know changes nothing
    and is ACCEPTED. Without it, the base-mode flags (auto: Mission; manual input with guided:
    Position, with stabilize: Stabilized, else Manual; none: nothing, ACCEPTED).
    """
    if base & MODE_FLAG_CUSTOM_MODE_ENABLED:
        if main == MAIN_AUTO:
            if sub == 0:
                return MISSION
            return (MAIN_AUTO, sub) if (MAIN_AUTO, sub) in MODE_NAMES and sub != SUB_READY else REJECTED
        return (main, 0) if (main, 0) in MODE_NAMES else NOT_CHANGED
    if base & MODE_FLAG_AUTO_ENABLED:
        return MISSION
    if base & MODE_FLAG_MANUAL_INPUT_ENABLED:
        if base & MODE_FLAG_GUIDED_ENABLED:
            return POSCTL
        return (MAIN_STABILIZED, 0) if base & MODE_FLAG_STABILIZE_ENABLED else (MAIN_MANUAL, 0)
    return NOT_CHANGED


def encode_custom_mode(mode: tuple[int, int]) -> int:
    main, sub = mode
    return (main << 16) | (sub << 24)


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def mode_name(mode: tuple[int, int]) -> str:
    return MODE_NAMES.get(mode, f"UNKNOWN({mode[0]}.{mode[1]})")


# COM_OBL_RC_ACT: what PX4 does when offboard setpoints stop (PX4 >= 1.13 numbering).
OBL_ACTIONS = {0: POSCTL, 1: (MAIN_ALTCTL, 0), 2: (MAIN_MANUAL, 0), 3: RTL, 4: LAND, 5: HOLD}
# What a failsafe mode falls to when it cannot run (commander failsafe: ``checkModeFallback``,
# Position -> Altitude -> Stabilized; ``framework.cpp``, Hold -> Return -> Land -> Descend). Descend
# needs only the attitude and is reported as AUTO.LAND (get_px4_custom_mode): the fake's LAND.
FAILSAFE_FALLBACK = {POSCTL: (MAIN_ALTCTL, 0), (MAIN_ALTCTL, 0): (MAIN_STABILIZED, 0), HOLD: RTL, RTL: LAND}


@dataclass
class Param:
    value: float | int
    kind: str  # "float" (MAV_PARAM_TYPE_REAL32) or "int" (MAV_PARAM_TYPE_INT32)


def default_params() -> dict[str, Param]:
    """The parameters that matter to offboard flight, with PX4's types and defaults."""
    return {
        "MIS_TAKEOFF_ALT": Param(2.5, "float"),
        "COM_OF_LOSS_T": Param(1.0, "float"),
        "COM_OBL_RC_ACT": Param(0, "int"),
        "EKF2_EV_CTRL": Param(0, "int"),
        "EKF2_NOAID_TOUT": Param(5_000_000, "int"),  # us of dead-reckoning the position stays valid
        "MPC_XY_VEL_MAX": Param(12.0, "float"),
        "MPC_Z_VEL_MAX_UP": Param(3.0, "float"),
        "MPC_LAND_SPEED": Param(0.7, "float"),
        "COM_DISARM_LAND": Param(2.0, "float"),
        "COM_DISARM_PRFLT": Param(10.0, "float"),
        "MAV_SYS_ID": Param(1, "int"),
    }


def velocity_pid_params(vel_p_1_s: float, vel_i_1_s2: float, vel_d: float) -> dict[str, Param]:
    """The horizontal velocity PID's gains as PX4 names them (``mc_pos_control``
    ``multicopter_position_control_gain_params.yaml``: MPC_XY_VEL_P_ACC, _I_ACC, _D_ACC), for a
    fake that flies that PID (``plant.model = "px4"``). A fake flying a first-order loop has no
    such gains to report and lists none: it must not tell the companion of a loop it does not fly."""
    return {
        "MPC_XY_VEL_P_ACC": Param(float(vel_p_1_s), "float"),
        "MPC_XY_VEL_I_ACC": Param(float(vel_i_1_s2), "float"),
        "MPC_XY_VEL_D_ACC": Param(float(vel_d), "float"),
    }


def attitude_params(roll_p_1_s: float) -> dict[str, Param]:
    """The attitude loop's angle gains as PX4 names them (``mc_att_control_params.yaml``:
    MC_ROLL_P, MC_PITCH_P, desired rate per radian of error; PX4's default 4.0), for a fake whose
    tilt follows its demand through 1 / ``roll_p_1_s`` (``plant.tilt_lag_s``)."""
    return {"MC_ROLL_P": Param(float(roll_p_1_s), "float"), "MC_PITCH_P": Param(float(roll_p_1_s), "float")}


PARAM_TYPE_REAL32 = 9
PARAM_TYPE_INT32 = 6


def param_wire(p: Param) -> tuple[float, int]:
    """(param_value, param_type) as PX4 sends it: ints byte-wise inside the float field."""
    if p.kind == "int":
        return struct.unpack("<f", struct.pack("<i", int(p.value)))[0], PARAM_TYPE_INT32
    return float(p.value), PARAM_TYPE_REAL32


def param_from_wire(value: float, ptype: int) -> float | int:
    if ptype == PARAM_TYPE_INT32:
        return struct.unpack("<i", struct.pack("<f", value))[0]
    return float(value)
