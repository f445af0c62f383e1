"""Setpoint shaping: the body-frame velocity that makes a multicopter's *course* follow its nose.

A multicopter told "forward v, yaw rate omega" turns its nose at omega; its velocity vector
follows the nose only through the autopilot's velocity loop (PX4: a PID of about 1 /
MPC_XY_VEL_P_ACC = 0.56 s; a first-order lag tau_v in the simple model), so the course lags
the nose and the speed drops in a turn. The law wants a unicycle: speed v along the course,
course rate omega. With the loop's time constant ``lead_s`` known, adding ``lead_s`` times the
acceleration the *nose* asks for (omega_nose x v, to the left for omega_nose > 0) gives it:

    forward = v,   left = lead_s * omega_nose * v     (body frame of the nose, ENU sense)

A first-order loop then keeps the velocity on the nose at speed v, in the turn and in the
transients: the course responds to the command exactly as the nose does (the yaw-rate loop),
one first-order response the identification (:mod:`companion.core.ident`) fits. omega_nose is
the nose's *measured* yaw rate (the gyro; the law's model of it where there is none), not the
command: led by the command, the course would run ahead of the nose in every change of turn
and then fall back, a response no single lag fits (measured: lags of 0.0-0.17 s identified for
a 0.2 s yaw loop, 0.12 s arrival spreads). Led by the law's *model* of the nose, the lead
follows the identified lag, which the lead itself shortens: a fixed point below the true yaw
lag (0.23 s identified for a 0.35 s yaw loop in SITL).
With ``lead_s`` = 0 it is the plain command; a wrong ``lead_s`` leaves a residual lag, which
the identification measures and the law compensates. Pure, scalar or array.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def body_velocity(speed_m_s: Any, nose_rate_rad_s: Any, lead_s: Any) -> tuple[Any, Any]:
    """(forward, left) body velocity [m/s] for the nose's measured yaw rate (ENU, counter-clockwise)."""
    return speed_m_s + 0.0 * nose_rate_rad_s, lead_s * nose_rate_rad_s * speed_m_s


def body_to_world(fwd_m_s: Any, left_m_s: Any, yaw_rad: Any) -> tuple[Any, Any]:
    """A body-frame velocity (forward, to the left of the nose) in the world frame of ``yaw``.

    Any frame whose yaw turns from its first axis towards its second: ENU (left is +90 deg) or
    NED (then pass the *right* component: +90 deg there is to the right).
    """
    xp = np if isinstance(yaw_rad, np.ndarray) else math
    c, s = xp.cos(yaw_rad), xp.sin(yaw_rad)
    return fwd_m_s * c - left_m_s * s, fwd_m_s * s + left_m_s * c
