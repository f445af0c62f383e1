"""Setpoint shaping: the body-frame velocity that makes a multicopter's *course* follow its nose.

A multicopter told "forward v, yaw rate omega" turns its nose at omega; its velocity vector
follows the nose only through the autopilot's velocity loop (PX4: a PID of about 1 /
MPC_XY_VEL_P_ACC = 0.56 s; a first-order lag tau_v in the simple model), so the course lags
the nose and the speed drops in a turn. The law wants a unicycle: speed v along the course,
course rate omega. With the loop's time constant ``lead_s`` known, adding ``lead_s`` times the
wanted acceleration (omega x v, to the left for omega > 0) to the setpoint gives it:

    forward = v,   left = lead_s * omega * v          (body frame of the nose, ENU sense)

In a steady turn a first-order loop then lags the (rotated, longer) setpoint by exactly the
lead angle and settles on speed v along the nose. With ``lead_s`` = 0 it is the plain command.
A wrong ``lead_s`` leaves a residual lag, which the identification (:mod:`companion.core.ident`)
measures and the law compensates. Pure, scalar or array.
"""

from __future__ import annotations

from typing import Any


def body_velocity(speed_m_s: Any, omega_rad_s: Any, lead_s: Any) -> tuple[Any, Any]:
    """(forward, left) body velocity [m/s] for yaw rate ``omega`` (ENU, counter-clockwise)."""
    return speed_m_s + 0.0 * omega_rad_s, lead_s * omega_rad_s * speed_m_s
