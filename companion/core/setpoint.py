"""Setpoint shaping: the body-frame velocity that makes a multicopter's *course* follow its nose.

A multicopter told "forward v, yaw rate omega" turns its nose at omega; its velocity vector
follows the nose only through the autopilot's velocity loop, so the course lags the nose and
the speed changes in a turn. The law wants a unicycle: speed v along the course, course rate
omega. The setpoint that gives it is the desired velocity passed through the inverse of the
loop. PX4's loop is a PID (:mod:`companion.core.velocity_ident` has its response G(s), a lag
``lead_s`` = tau and an integral time tau_i), whose inverse is

    1 / G(s) = 1 + tau s * tau_i s / (tau_i s + 1)

a lead of tau on the *high-passed* acceleration: the acceleration the nose asks for (omega_nose
x v, to the left for omega_nose > 0) less its low-pass over tau_i, which is what the loop's
integral already supplies in a sustained turn. In the body frame of the nose (ENU sense):

    forward = v - tau a_slow_fwd,   left = tau (omega_nose v - a_slow_left)

With no integral (tau_i infinite: a first-order loop) a_slow is 0 and this is the plain lead
``left = tau omega_nose v``, which keeps a first-order loop's velocity on the nose at speed v.

Led that way, PX4's PID got the turn's acceleration twice, from the lead and from its integral:
+10-15 % of speed after a few seconds of turning and a course that crept on for seconds after
the turn (a slow mode at 1 / tau_i), a response no lag fits; its UAVs missed the 1 cm disc and
looped (sim1_group4: 1 of 5 arrived). omega_nose is the nose's *measured* yaw rate (the gyro;
the law's model of it where there is none), not the command: led by the command, the course
would run ahead of the nose in every change of turn and then fall back, a response no single
lag fits (measured: lags of 0.0-0.17 s identified for a 0.2 s yaw loop, 0.12 s arrival
spreads). Led by the law's *model* of the nose, the lead follows the identified lag, which the
lead itself shortens: a fixed point below the true yaw lag (0.23 s identified for a 0.35 s yaw
loop in SITL). With ``lead_s`` = 0 it is the plain command; a wrong ``lead_s`` leaves a residual
lag, which the identification measures and the law compensates.

*The attitude's lag.* A multicopter makes its acceleration by tilting, and the tilt follows the
velocity loop's demand through the attitude loop, about 1 / ``MC_ROLL_P`` s
(``src/modules/mc_att_control/mc_att_control_params.yaml``: the angle's P gain, desired rate
per radian over a fast rate loop). With it the loop is tau_t da/dt + (1 + D) a = P e + I int(e),
whose inverse adds tau ``attitude_lag_s`` times the *rate of change* of the acceleration asked
for, ``attitude_lag_s`` = tau_t / (1 + D). For a = omega_nose v to the left of the nose, its
rate in the nose's frame is (-omega_nose^2 v, d(omega_nose)/dt v):

    forward -= tau attitude_lag_s omega_nose^2 v,   left += tau attitude_lag_s d(omega_nose)/dt v

Without it, the course ran on past the nose for a second after every turn: the `px4` plant
(tilt lag 0.1 s), 1 rad/s at 3 m/s, 0.045 rad of sideslip 0.4-0.6 s after the nose stopped,
decaying over 1.5 s (0.006 rad with no tilt lag). A fast UAV that had just levelled out on its
target had its course turn away from it while the law turned the nose in: in SITL a 3 m/s UAV
held a constant 0.07 rad bearing to its target from 2.6 m to 0.6 m, missed the 1 cm disc by
3 cm and looped.

*The speed is measured, not assumed.* The law is a Dubins car: its times are lengths over the
mission's speed v. A multicopter told "forward v" does not fly v: PX4's velocity PID carries
an integral in the world frame, which in a steady turn sees a rotating error and pushes the
speed up (the ``px4`` plant: +15 % after 10 s of turning at 0.45 rad/s), and wind or a
mis-trimmed vehicle shift it either way. Every second at 8 % too fast is 80 ms of arrival
the law did not plan: an on-time UAV finds itself early on its last arc, where it cannot lose
the time without a loop. :func:`speed_trim` closes the loop the law assumes: an integral on
the measured ground speed scales the setpoint so that the vehicle flies v (the trim, a
fraction of v, bounded).

Pure, scalar or array.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from companion.core.xp import namespace


def shape(
    trim: Any,
    slow_m_s2: tuple[Any, Any],
    speed_m_s: Any,
    measured_speed_m_s: Any,
    nose_rate_rad_s: Any,
    yaw_rad: Any,
    held_s: float,
    lead_s: Any,
    integral_1_s: Any,
    speed_hold_s: float,
    trim_max: float,
    use: Any = True,
    attitude_lag_s: Any = 0.0,
    nose_accel_rad_s2: Any = 0.0,
) -> tuple[Any, Any, Any, tuple[Any, Any]]:
    """One tick's body-frame velocity setpoint, as ``companion fly`` and the simulator both send it.

    The three stages in order: the speed trim on the measured ground speed (:func:`speed_trim`,
    ``use`` false keeps it), the slow acceleration the loop's integral supplies
    (:func:`slow_acceleration`), the lead of the rest (:func:`body_velocity`), all over the
    period ``held_s`` the last setpoint was held, at the nose's ``yaw_rad`` and measured rate
    (and that rate's change per second, ``nose_accel_rad_s2``, for the attitude's lag
    ``attitude_lag_s``). Returns ``(forward, left, trim, slow)``: the setpoint [m/s] and the
    state for the next tick.
    """
    trim = speed_trim(trim, measured_speed_m_s, speed_m_s, held_s, speed_hold_s, trim_max, use)
    speed_sp = speed_m_s * (1.0 + trim)
    slow = slow_acceleration(slow_m_s2, speed_sp, nose_rate_rad_s, yaw_rad, held_s, integral_1_s)
    forward, left = body_velocity(
        speed_sp, nose_rate_rad_s, lead_s, *world_to_body(*slow, yaw_rad), attitude_lag_s, nose_accel_rad_s2
    )
    return forward, left, trim, slow


def body_velocity(
    speed_m_s: Any,
    nose_rate_rad_s: Any,
    lead_s: Any,
    slow_fwd_m_s2: Any = 0.0,
    slow_left_m_s2: Any = 0.0,
    attitude_lag_s: Any = 0.0,
    nose_accel_rad_s2: Any = 0.0,
) -> tuple[Any, Any]:
    """(forward, left) body velocity [m/s] for the nose's measured yaw rate (ENU, counter-clockwise),
    less the lead of the slow acceleration the loop's integral supplies (body frame, m/s^2), plus
    the lead of the attitude's lag on the rate of change of the turn's acceleration (module docstring)."""
    tilt = lead_s * attitude_lag_s * speed_m_s  # [s^2 m/s]: 0 for a loop with no attitude lag believed
    forward = speed_m_s - lead_s * slow_fwd_m_s2 - tilt * nose_rate_rad_s * nose_rate_rad_s
    return forward, lead_s * (nose_rate_rad_s * speed_m_s - slow_left_m_s2) + tilt * nose_accel_rad_s2


def slow_acceleration(
    slow_m_s2: tuple[Any, Any], speed_m_s: Any, nose_rate_rad_s: Any, yaw_rad: Any, dt_s: float, integral_1_s: Any
) -> tuple[Any, Any]:
    """The world-frame low-pass (time constant 1 / ``integral_1_s``) of the acceleration the nose
    asks for, after one period ``dt_s``: the part of the turn the velocity loop's integral supplies.

    ``slow_m_s2`` is its value a period ago. A loop with no integral (``integral_1_s`` = 0)
    supplies none, so it is 0 there, whatever it was: the identification may find an integral
    for a while and then none, and a low-pass with no time constant would keep the old vector
    for the rest of the flight (SITL, first-order loop: 0.125 /s believed for 1 s in a turn, then
    a frozen 0.17 m/s^2 that took 15 % off every later lead, 2 % of the speed in a full-rate turn
    and arrivals 30-50 ms late).
    Any frame whose yaw turns from its first axis towards its second (ENU here).
    """
    xp = namespace(yaw_rad, integral_1_s, nose_rate_rad_s)
    acc = speed_m_s * nose_rate_rad_s
    k = 1.0 - xp.exp(-dt_s * integral_1_s)
    on = integral_1_s > 0.0
    s1, s2 = slow_m_s2
    return (
        xp.where(on, s1 + (-acc * xp.sin(yaw_rad) - s1) * k, 0.0),
        xp.where(on, s2 + (acc * xp.cos(yaw_rad) - s2) * k, 0.0),
    )


def world_to_body(v1: Any, v2: Any, yaw_rad: Any) -> tuple[Any, Any]:
    """A world-frame vector as (forward, left) of the nose at ``yaw_rad``: :func:`body_to_world` turned back."""
    return body_to_world(v1, v2, -yaw_rad)


def body_to_world(fwd_m_s: Any, left_m_s: Any, yaw_rad: Any) -> tuple[Any, Any]:
    """A body-frame velocity (forward, to the left of the nose) in the world frame of ``yaw``.

    Any frame whose yaw turns from its first axis towards its second: ENU (left is +90 deg) or
    NED (then pass the *right* component: +90 deg there is to the right).
    """
    xp = np if isinstance(yaw_rad, np.ndarray) else math
    c, s = xp.cos(yaw_rad), xp.sin(yaw_rad)
    return fwd_m_s * c - left_m_s * s, fwd_m_s * s + left_m_s * c


def speed_trim(
    trim: Any, measured_m_s: Any, speed_m_s: Any, dt_s: float, hold_s: float, limit: float, use: Any = True
) -> Any:
    """The forward-speed trim after one period: the setpoint is ``(1 + trim)`` times the plain one.

    An integral on the relative speed error ``(v - |v_measured|) / v`` with time constant
    ``hold_s`` [s] (0: off, the trim stays 0), clipped to ``+-limit``. The velocity loop it
    drives is a lag of ~0.6 s (PX4's default gains); ``hold_s`` of 1 s or more keeps the outer
    loop well damped (a first-order plant tau under an integral of time T_i: zeta =
    sqrt(T_i / tau) / 2). ``use`` false (a re-read pose, a tick off the period, not yet at
    speed) keeps the trim as it was.
    """
    if hold_s <= 0.0:
        return 0.0 * trim
    xp = namespace(trim, measured_m_s)
    new = xp.clip(trim + (dt_s / hold_s) * (speed_m_s - measured_m_s) / speed_m_s, -limit, limit)
    return xp.where(use, new, trim)
