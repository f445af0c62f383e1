"""Frame conversions, the only place ENU meets NED.

The mission and the law live in a world frame ENU: x east, y north, z up, heading theta
counter-clockwise from east, yaw rate omega counter-clockwise positive. PX4's local frame and
MAVSDK are NED: x north, y east, z down, yaw clockwise from north, ``yawspeed_deg_s`` clockwise
positive. Both frames share their origin (PX4's local origin is the mission's world origin).
"""

from __future__ import annotations

import math


def wrap_pi(a: float) -> float:
    """Wrap to (-pi, pi]."""
    w = math.fmod(a + math.pi, 2.0 * math.pi)
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi


def enu_to_ned(x_e_m: float, y_n_m: float, z_u_m: float) -> tuple[float, float, float]:
    """World ENU position -> PX4 local NED position."""
    return y_n_m, x_e_m, -z_u_m


def ned_to_enu(n_m: float, e_m: float, d_m: float) -> tuple[float, float, float]:
    """PX4 local NED position -> world ENU position."""
    return e_m, n_m, -d_m


def yaw_enu_to_ned(theta_enu_rad: float) -> float:
    """Heading counter-clockwise from east -> yaw clockwise from north (both wrapped)."""
    return wrap_pi(math.pi / 2.0 - theta_enu_rad)


def yaw_ned_to_enu(yaw_ned_rad: float) -> float:
    """Yaw clockwise from north -> heading counter-clockwise from east (the same map)."""
    return wrap_pi(math.pi / 2.0 - yaw_ned_rad)


def omega_enu_to_yawspeed_deg_s(omega_enu_rad_s: float) -> float:
    """ENU counter-clockwise yaw rate (rad/s) -> MAVSDK ``yawspeed_deg_s`` (clockwise, deg/s)."""
    return -math.degrees(omega_enu_rad_s)


def body_yaw_rate_frd_to_omega_enu(yaw_rad_s: float) -> float:
    """Body FRD yaw rate (about down, clockwise from above; a gyro's z) -> ENU omega (counter-clockwise)."""
    return -yaw_rad_s
