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


def encode_custom_mode(mode: tuple[int, int]) -> int:
    main, sub = mode
    return (main << 16) | (sub << 24)


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def mode_name(mode: tuple[int, int]) -> str:
    return MODE_NAMES.get(mode, f"UNKNOWN({mode[0]}.{mode[1]})")


# COM_OBL_RC_ACT: what PX4 does when offboard setpoints stop (PX4 >= 1.13 numbering).
OBL_ACTIONS = {0: POSCTL, 1: (MAIN_ALTCTL, 0), 2: (MAIN_MANUAL, 0), 3: RTL, 4: LAND, 5: HOLD}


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
        "MPC_XY_VEL_MAX": Param(12.0, "float"),
        "MPC_Z_VEL_MAX_UP": Param(3.0, "float"),
        "MPC_LAND_SPEED": Param(0.7, "float"),
        "COM_DISARM_LAND": Param(2.0, "float"),
        "MAV_SYS_ID": Param(1, "int"),
    }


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
