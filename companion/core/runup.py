"""The flying start: a multicopter reaches its start pose at speed, on its start heading.

The law is a Dubins car: constant speed v from the start epoch on, and its lower bound
max_i T_i(0) is priced on that. A multicopter hovering at its start pose is not at speed: its
velocity loop takes seconds to get there (PX4's velocity PID: a lag of (1 + D) / P = 0.67 s at
the default gains, and the integral's slow tail), and while it accelerates the nose turns at
the law's full rate with the course far behind it (the course is the direction of a velocity
still being built). Measured (the kinematic simulator started from hover, the ``px4`` plant
with a 0.2 s yaw lag, told nothing): Sim-1 group 3 went round (ratio 2.1, spread 0.67 s),
group 1 lost a UAV; started at speed on the same plant every team arrived, ratio <= 1.11.

So the companion starts flying before the start epoch E, as a car takes a run-up: after the
team has agreed E, each UAV moves in the hover to a point ``runup_length_m`` = 2/3 v t_r
behind its start pose along its start heading, holds it with the nose on that heading, and for
the last t_r = ``flight.runup_s`` before E follows a reference along the start heading: the
cubic from rest there to the start pose at v with no acceleration left (``runup_reference``).
The setpoint is the reference's speed led through the believed velocity loop's inverse (the
lead of :mod:`companion.core.setpoint`, on a straight line) plus feedback on the position and
speed errors, so a loop other than the belief still passes the start pose at about v at
about E (PX4's PI, stepped to v from rest instead, overshoots its speed by ~10 % and passes
0.1 v s early). The law then begins from wherever the UAV actually is.

Frame: ENU (x east, y north, yaw counter-clockwise from east). Units: m, m/s, rad, rad/s, s.
Pure, scalar or array (numpy broadcasting), as the rest of the core.
"""

from __future__ import annotations

from typing import Any

from companion.core.xp import namespace, wrap_pi

HOLD_SPEED_M_S = 1.0  # the fastest the hover moves towards the run-up point
HOLD_GAIN_1_S = 1.5  # velocity towards the point per metre of error (a P loop, as PX4's position hold)
YAW_GAIN_1_S = 2.0  # yaw rate per radian of heading error, clipped to the UAV's wbar
RUNUP_FRACTION = 2.0 / 3.0  # the run-up's length over v x runup_s (the cubic that ends with no acceleration)
ALONG_GAIN_1_S = 1.5  # speed per metre off the reference
SPEED_GAIN = 1.0  # speed per m/s off the reference's speed (damps the position loop)
SPEED_CAP = 1.5  # the run-up's setpoint at most this times the mission speed
HOLD_SETTLE_S = 2.0  # the P loop's tail after its saturated part (ln(1 m / 5 cm) / gain)


def runup_length_m(speed_m_s: Any, runup_s: float) -> Any:
    """How far behind its start pose the run-up begins: the reference's length, 2/3 v t."""
    return RUNUP_FRACTION * speed_m_s * runup_s


def runup_reference(speed_m_s: Any, runup_s: float, to_epoch_s: Any) -> tuple[Any, Any, Any]:
    """(along [m], speed [m/s], acceleration [m/s^2]) of the run-up's reference, ``to_epoch_s``
    before the epoch: the cubic from rest at -2/3 v t to the start pose at v with no acceleration
    left (speed v (2 x - x^2), x the fraction of the run-up flown)."""
    xp = namespace(speed_m_s, to_epoch_s)
    x = xp.clip(1.0 - to_epoch_s / runup_s, 0.0, 1.0)
    along = speed_m_s * runup_s * (x * x - x * x * x / 3.0 - RUNUP_FRACTION)
    return along, speed_m_s * (2.0 * x - x * x), speed_m_s / runup_s * (2.0 - 2.0 * x)


def runup_point(x_m: Any, y_m: Any, theta_rad: Any, length_m: Any) -> tuple[Any, Any]:
    """Where the run-up starts: ``length_m`` behind the start pose along its heading."""
    xp = namespace(x_m, theta_rad, length_m)
    return x_m - length_m * xp.cos(theta_rad), y_m - length_m * xp.sin(theta_rad)


def lead_time_s(max_speed_m_s: float, runup_s: float) -> float:
    """How long before the start epoch the team must know it: the move to the run-up point (at
    most 2/3 ``max_speed_m_s x runup_s`` away, at ``HOLD_SPEED_M_S``, then settled) and the run-up."""
    if runup_s <= 0.0:
        return 0.0
    return runup_length_m(max_speed_m_s, runup_s) / HOLD_SPEED_M_S + HOLD_SETTLE_S + runup_s


def _to_body(vx: Any, vy: Any, theta_rad: Any, xp: Any) -> tuple[Any, Any]:
    c, s = xp.cos(theta_rad), xp.sin(theta_rad)
    return vx * c + vy * s, -vx * s + vy * c


def _heading_rate(theta_rad: Any, theta_goal_rad: Any, wbar_rad_s: Any, xp: Any) -> Any:
    return xp.clip(YAW_GAIN_1_S * wrap_pi(theta_goal_rad - theta_rad, xp), -wbar_rad_s, wbar_rad_s)


def hold_command(
    x_m: Any, y_m: Any, theta_rad: Any, x_goal_m: Any, y_goal_m: Any, theta_goal_rad: Any, wbar_rad_s: Any
) -> tuple[Any, Any, Any]:
    """(forward, left, yaw rate) that move the hover to a point and turn the nose to a heading.

    A P loop on the position error, its speed clipped to ``HOLD_SPEED_M_S``, given in the
    nose's frame (the setpoint the companion streams is body-frame).
    """
    xp = namespace(x_m, y_m, theta_rad)
    ex, ey = x_goal_m - x_m, y_goal_m - y_m
    speed = HOLD_GAIN_1_S * xp.hypot(ex, ey)
    k = HOLD_GAIN_1_S * xp.minimum(1.0, HOLD_SPEED_M_S / xp.maximum(speed, 1e-12))
    fwd, left = _to_body(k * ex, k * ey, theta_rad, xp)
    return fwd, left, _heading_rate(theta_rad, theta_goal_rad, wbar_rad_s, xp)


def runup_command(
    x_m: Any,
    y_m: Any,
    theta_rad: Any,
    vx_m_s: Any,
    vy_m_s: Any,
    x_start_m: Any,
    y_start_m: Any,
    theta_start_rad: Any,
    speed_m_s: Any,
    wbar_rad_s: Any,
    lag_s: Any,
    integral_1_s: Any,
    runup_s: float,
    to_epoch_s: Any,
) -> tuple[Any, Any, Any]:
    """(forward, left, yaw rate) of the run-up, ``to_epoch_s`` before the start epoch.

    Along the line through the start pose on its heading: the reference's speed led by the
    believed loop's inverse (lag ``lag_s`` times the reference's acceleration, less the part
    the loop's integral, ``integral_1_s`` = 1 / tau_i, already supplies: the lead of
    :mod:`companion.core.setpoint` on a straight line), corrected by
    ``ALONG_GAIN_1_S`` per metre and ``SPEED_GAIN`` per m/s off the reference, so that whatever
    the loop really is the UAV passes the start pose at the epoch at speed (a step to v from
    rest overshot PX4's PI loop's speed by 5-10 % and the pose by 0.15 m); across the line, the
    cross-track error pulled in by the hold's gain; the nose held on the heading.
    """
    xp = namespace(x_m, y_m, theta_rad)
    c0, s0 = xp.cos(theta_start_rad), xp.sin(theta_start_rad)
    dx, dy = x_m - x_start_m, y_m - y_start_m
    along = dx * c0 + dy * s0  # past the start pose along its heading [m] (negative: behind it)
    ref, ref_speed, ref_acc = runup_reference(speed_m_s, runup_s, to_epoch_s)
    # Less the part of the acceleration the loop's integral already supplies: the reference's
    # acceleration low-passed over tau_i (0 for no integral: tau_i -> infinity).
    t = xp.clip(runup_s - to_epoch_s, 0.0, runup_s)
    ti = 1.0 / xp.maximum(integral_1_s, 1e-9)
    ref_acc = ref_acc - 2.0 * speed_m_s / runup_s * ((1.0 + ti / runup_s) * (1.0 - xp.exp(-t / ti)) - t / runup_s)
    speed_along = vx_m_s * c0 + vy_m_s * s0
    ahead = ref_speed + lag_s * ref_acc + ALONG_GAIN_1_S * (ref - along) + SPEED_GAIN * (ref_speed - speed_along)
    ahead = xp.clip(ahead, 0.0, SPEED_CAP * speed_m_s)
    back = HOLD_GAIN_1_S * (dx * s0 - dy * c0)  # towards the line, to its left
    fwd, left = _to_body(ahead * c0 - back * s0, ahead * s0 + back * c0, theta_rad, xp)
    return fwd, left, _heading_rate(theta_rad, theta_start_rad, wbar_rad_s, xp)
