"""What the simulators fly: a multicopter's horizontal response to body velocity + yaw-rate setpoints.

This is the *plant*, the vehicle as it is; what the companion *believes* about it lives elsewhere
(``[vehicle]``, and the online identification in :mod:`companion.core.ident`). The kinematic
simulator (N vehicles at once) and the fake PX4 (one) step the same code, so what is tested in
the one is what flies in the other.

Frame: ENU (the simulator's): yaw counter-clockwise from the first axis, body setpoints as
(forward, left).
Units: m, m/s, m/s^2, rad, rad/s.

Two models, ``PlantParams.model``:

``first_order``
    The velocity vector and the yaw rate each follow their setpoint through a first-order lag
    (``velocity_lag_s``, ``yaw_rate_lag_s``; 0: at once). With both lags 0 it is the paper's
    unicycle. A lagging velocity vector means the *course* lags the nose and the speed drops in
    a turn, as on a real multicopter flying body-frame velocity.

``px4`` (the default plant)
    PX4's multicopter velocity controller (``src/modules/mc_pos_control/PositionControl/
    PositionControl.cpp``, ``_velocityControl``): a PID on the velocity error with the default
    gains ``MPC_XY_VEL_P_ACC`` = 1.8 /s, ``MPC_XY_VEL_I_ACC`` = 0.4 /s^2, ``MPC_XY_VEL_D_ACC``
    = 0.2 (``multicopter_position_control_gain_params.yaml``), the demanded horizontal
    acceleration limited by the tilt, g tan(``MPC_TILTMAX_AIR`` = 45 deg) = 9.8 m/s^2
    (``_accelerationControl``, ``ControlMath::limitTilt``; the integral stops while limited), and
    the attitude loop's tilt response as a first-order lag (``tilt_lag_s``, 0.1 s: MC_ROLL_P =
    6.5 gives about 1/6.5 s). No ``MPC_ACC_HOR`` or ``MPC_JERK_MAX`` limit: an offboard setpoint
    goes from the MAVLink receiver to ``MulticopterPositionControl::Run`` and into
    ``PositionControl`` as it is; those two shape the setpoints of PX4's own flight tasks (the
    manual and auto modes' smoothing, collision prevention), not offboard ones. ``jerk_max_m_s3``
    > 0 adds one for a vehicle that has it (a companion that smooths, another autopilot).
    The yaw rate follows its setpoint, clipped to ``MC_YAWRATE_MAX`` = 200 deg/s, through a
    first-order lag (``yaw_rate_lag_s``; the rate loop's MC_YAWRATE_P). Its velocity's response
    is not first order: a world-frame integral that, in a sustained turn, speeds the vehicle up
    (+15 % after a few seconds at 0.45 rad/s) and lets the course fall behind the nose. Told a
    plain body velocity, its course answers a yaw-rate step after about 0.15 s of dead time
    with a 0.5-0.6 s time constant (the companion's lead, :mod:`companion.core.setpoint`,
    shortens that to ~0.15 s, with an overshoot).

Disturbances (both models): a steady wind and Ornstein-Uhlenbeck gusts, acting as an
acceleration ``drag_1_s * (wind - v)`` that the velocity loop must reject. Position follows the
integrated velocity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.core import xp
from companion.core.setpoint import body_to_world

PLANT_MODELS = ("first_order", "px4")


@dataclass(frozen=True)
class PlantParams:
    """The response one vehicle flies (fields documented in the module docstring)."""

    model: str = "px4"
    yaw_rate_lag_s: float = 0.1
    velocity_lag_s: float = 0.0  # first_order only
    vel_p_1_s: float = 1.8  # MPC_XY_VEL_P_ACC
    vel_i_1_s2: float = 0.4  # MPC_XY_VEL_I_ACC
    vel_d: float = 0.2  # MPC_XY_VEL_D_ACC
    acc_max_m_s2: float = 9.80665  # g tan(MPC_TILTMAX_AIR = 45 deg)
    jerk_max_m_s3: float = 0.0  # none (0), as PX4 on offboard setpoints
    tilt_lag_s: float = 0.1
    yaw_rate_max_rad_s: float = math.radians(200.0)  # MC_YAWRATE_MAX
    wind_1_m_s: float = 0.0  # steady wind along the frame's first axis
    wind_2_m_s: float = 0.0
    gust_m_s: float = 0.0  # gust standard deviation
    gust_tau_s: float = 2.0  # gust correlation time
    drag_1_s: float = 0.3  # how strongly the air pulls the vehicle's velocity towards the wind


class Plant:
    """N vehicles' horizontal state; ``step`` integrates one time step for all of them."""

    def __init__(
        self,
        params: PlantParams,
        p1_m: np.ndarray,
        p2_m: np.ndarray,
        yaw_rad: np.ndarray,
        speed_m_s: np.ndarray | float = 0.0,
        seed: int = 0,
    ) -> None:
        if params.model not in PLANT_MODELS:
            raise ValueError(f"plant.model: unknown model {params.model!r} (choose from {', '.join(PLANT_MODELS)})")
        self.p = params
        self.p1 = np.array(p1_m, dtype=float)
        self.p2 = np.array(p2_m, dtype=float)
        self.yaw = np.array(yaw_rad, dtype=float)
        n = self.p1.shape
        speed = np.broadcast_to(np.asarray(speed_m_s, dtype=float), n)
        self.v1 = speed * np.cos(self.yaw)
        self.v2 = speed * np.sin(self.yaw)
        self.rate = np.zeros(n)
        self.a1 = np.zeros(n)  # achieved acceleration (px4)
        self.a2 = np.zeros(n)
        self.c1 = np.zeros(n)  # jerk-limited acceleration command (px4)
        self.c2 = np.zeros(n)
        self.i1 = np.zeros(n)  # velocity-error integral (px4)
        self.i2 = np.zeros(n)
        self.g1 = np.zeros(n)  # gust state
        self.g2 = np.zeros(n)
        self.rng = np.random.default_rng(seed)
        self._nose = _Nose(self.yaw)

    def course_rad(self) -> np.ndarray:
        """Direction of the velocity (what a multicopter's track follows), the nose when at rest."""
        moving = np.hypot(self.v1, self.v2) > 1e-6
        return np.where(moving, np.arctan2(self.v2, self.v1), self.yaw)

    def step(self, dt_s: float, fwd_m_s: np.ndarray, left_m_s: np.ndarray, rate_sp: np.ndarray) -> None:
        """Advance ``dt_s`` towards a body-frame velocity setpoint and a yaw-rate setpoint.

        The body setpoint turns with the nose, as the autopilot rotates it at every step: it is
        taken at the yaw reached at the end of the step (with no velocity lag the position then
        follows the paper's unicycle arc to second order in the step).
        """
        start = self.yaw
        turn = self._yaw_step(dt_s, rate_sp)
        c, s = self._nose.turned(start, self.yaw, turn)
        self._velocity_step(dt_s, fwd_m_s * c - left_m_s * s, fwd_m_s * s + left_m_s * c)

    def step_frame(self, dt_s: float, v1_m_s: np.ndarray, v2_m_s: np.ndarray, rate_sp: np.ndarray) -> None:
        """As :meth:`step` with the velocity setpoint in the frame (a position hold, a world-frame setpoint)."""
        self._yaw_step(dt_s, rate_sp)
        self._velocity_step(dt_s, np.asarray(v1_m_s, dtype=float), np.asarray(v2_m_s, dtype=float))

    def _yaw_step(self, dt_s: float, rate_sp: np.ndarray) -> np.ndarray:
        """Turn the nose through one step; returns the turn [rad]."""
        p = self.p
        # Yaw: clipped to the rate limit, first-order rate response, heading exact for the lag.
        r_c = xp.array.clip(rate_sp, -p.yaw_rate_max_rad_s, p.yaw_rate_max_rad_s)
        if p.yaw_rate_lag_s > 0:
            a = math.exp(-dt_s / p.yaw_rate_lag_s)
            turn = r_c * dt_s + (self.rate - r_c) * p.yaw_rate_lag_s * (1.0 - a)
            self.rate = r_c + (self.rate - r_c) * a
        else:
            turn = r_c * dt_s
            self.rate = r_c
        self.yaw = self.yaw + turn
        return turn

    def _velocity_step(self, dt_s: float, vsp1: np.ndarray, vsp2: np.ndarray) -> None:
        p = self.p
        d1, d2 = self._disturbance(dt_s)
        if p.model == "first_order":
            if p.velocity_lag_s > 0:
                a = math.exp(-dt_s / p.velocity_lag_s)
                n1 = vsp1 + (self.v1 - vsp1) * a
                n2 = vsp2 + (self.v2 - vsp2) * a
            else:
                n1, n2 = vsp1 + 0.0, vsp2 + 0.0
            if d1 is not None:
                n1 += d1 * dt_s
                n2 += d2 * dt_s
        else:
            e1, e2 = vsp1 - self.v1, vsp2 - self.v2
            self.i1 = self.i1 + e1 * dt_s
            self.i2 = self.i2 + e2 * dt_s
            dem1 = p.vel_p_1_s * e1 + p.vel_i_1_s2 * self.i1 - p.vel_d * self.a1
            dem2 = p.vel_p_1_s * e2 + p.vel_i_1_s2 * self.i2 - p.vel_d * self.a2
            norm = np.hypot(dem1, dem2)
            over = norm > p.acc_max_m_s2
            if np.any(over):  # limited acceleration: the integral stops winding up
                scale = np.where(over, p.acc_max_m_s2 / np.maximum(norm, 1e-12), 1.0)
                dem1, dem2 = dem1 * scale, dem2 * scale
                self.i1 = np.where(over, self.i1 - e1 * dt_s, self.i1)
                self.i2 = np.where(over, self.i2 - e2 * dt_s, self.i2)
            if p.jerk_max_m_s3 > 0:
                j1, j2 = dem1 - self.c1, dem2 - self.c2
                jn = np.hypot(j1, j2)
                jmax = p.jerk_max_m_s3 * dt_s
                js = np.where(jn > jmax, jmax / np.maximum(jn, 1e-12), 1.0)
                self.c1 = self.c1 + j1 * js
                self.c2 = self.c2 + j2 * js
            else:
                self.c1, self.c2 = dem1, dem2
            a = math.exp(-dt_s / p.tilt_lag_s) if p.tilt_lag_s > 0 else 0.0
            self.a1 = self.c1 + (self.a1 - self.c1) * a
            self.a2 = self.c2 + (self.a2 - self.c2) * a
            n1 = self.v1 + (self.a1 if d1 is None else self.a1 + d1) * dt_s
            n2 = self.v2 + (self.a2 if d2 is None else self.a2 + d2) * dt_s
        # Position: the trapezoid of the velocities (exact for a linear change over the step).
        self.p1 = self.p1 + 0.5 * (self.v1 + n1) * dt_s
        self.p2 = self.p2 + 0.5 * (self.v2 + n2) * dt_s
        self.v1, self.v2 = n1, n2

    def rest(self) -> None:
        """On the ground: no motion, and the velocity loop's memory cleared (PX4 resets it when landed)."""
        for a in (self.v1, self.v2, self.rate, self.a1, self.a2, self.c1, self.c2, self.i1, self.i2):
            a[...] = 0.0

    def _disturbance(self, dt_s: float) -> tuple[np.ndarray, np.ndarray] | tuple[None, None]:
        """The wind's and gusts' acceleration this step [m/s^2] (None, None: calm air)."""
        p = self.p
        if p.gust_m_s > 0:
            a = math.exp(-dt_s / p.gust_tau_s)
            s = p.gust_m_s * math.sqrt(1.0 - a * a)
            self.g1 = self.g1 * a + s * self.rng.standard_normal(self.g1.shape)
            self.g2 = self.g2 * a + s * self.rng.standard_normal(self.g2.shape)
        if p.wind_1_m_s == 0 and p.wind_2_m_s == 0 and p.gust_m_s == 0:
            return None, None
        w1, w2 = p.wind_1_m_s + self.g1, p.wind_2_m_s + self.g2
        return p.drag_1_s * (w1 - self.v1), p.drag_1_s * (w2 - self.v2)


class _Nose:
    """The nose's direction (cos, sin of the yaw), carried from step to step for large teams.

    Turning a body setpoint into the frame takes the yaw's cosine and sine every step, which
    for 10,000 vehicles was the simulator's largest single cost (0.3 of a flown second). A
    step turns the nose by less than ``SMALL_TURN_RAD``, so the direction is rotated by that
    turn with its Taylor series instead, exact to rounding (the first term left out,
    turn^8/40320, is below 1e-20). It is recomputed from the yaw itself every ``REFRESH_STEPS``
    steps, after a larger turn, when the step did not start from the yaw it left last (the yaw
    was assigned from outside), and always for small teams (a fake PX4's one vehicle, whose yaw
    its state writes in place: there the two calls are cheaper anyway).
    """

    SMALL_TURN_RAD = 0.01
    REFRESH_STEPS = 1000
    LARGE_TEAM = 256

    def __init__(self, yaw_rad: np.ndarray) -> None:
        self._exact(yaw_rad)

    def _exact(self, yaw_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.c, self.s = np.cos(yaw_rad), np.sin(yaw_rad)
        self.yaw_before = yaw_rad
        self.steps = 0
        return self.c, self.s

    def turned(self, start_rad: np.ndarray, yaw_rad: np.ndarray, turn_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(cos, sin) of ``yaw_rad``, which this step reached from ``start_rad`` by ``turn_rad``."""
        carried = start_rad is self.yaw_before
        self.yaw_before = yaw_rad
        self.steps += 1
        if (
            not carried
            or yaw_rad.size < self.LARGE_TEAM
            or self.steps >= self.REFRESH_STEPS
            or not np.all(np.abs(turn_rad) < self.SMALL_TURN_RAD)
        ):
            return self._exact(yaw_rad)
        t2 = turn_rad * turn_rad
        cos_t = 1.0 - t2 * (0.5 - t2 * (1.0 / 24.0 - t2 / 720.0))
        sin_t = turn_rad * (1.0 - t2 * (1.0 / 6.0 - t2 * (1.0 / 120.0 - t2 / 5040.0)))
        c, s = self.c, self.s
        self.c, self.s = c * cos_t - s * sin_t, s * cos_t + c * sin_t
        return self.c, self.s


def reported_velocity_gains(pl) -> tuple[float, float, float] | None:
    """The velocity PID gains (P, I, D) an autopilot flying this plant reports (``MPC_XY_VEL_*_ACC``):
    a ``px4`` plant its own, a first-order one none (it has no such loop to describe). ``pl``: a
    :class:`PlantParams` or a mission's ``[plant]`` (the same field names). The kinematic
    simulator hands them to the companion's mapping as ``companion fly`` reads them; the fake
    PX4 lists them as parameters."""
    return (pl.vel_p_1_s, pl.vel_i_1_s2, pl.vel_d) if pl.model == "px4" else None


def reported_roll_p(pl) -> float | None:
    """The attitude loop's ``MC_ROLL_P`` [1/s] an autopilot flying this plant reports: a ``px4``
    plant's tilt follows its demand through ``tilt_lag_s`` = 1 / ``MC_ROLL_P`` (a P on the angle
    over a fast rate loop, ``src/modules/mc_att_control/mc_att_control_params.yaml``); none for a
    first-order plant or one with no tilt lag (no such loop to describe)."""
    return 1.0 / pl.tilt_lag_s if pl.model == "px4" and pl.tilt_lag_s > 0 else None


def plant_params(pl, frame: str = "enu") -> PlantParams:
    """A mission's ``[plant]`` (:class:`companion.config.Plant`) for a simulator whose frame is ``frame``.

    ENU (the kinematic simulator): first axis east. NED (the fake PX4): first axis north, so the
    wind's components swap; the yaw and the body frame need nothing (see :func:`body_to_frame`).
    """
    w1, w2 = (pl.wind_east_m_s, pl.wind_north_m_s) if frame == "enu" else (pl.wind_north_m_s, pl.wind_east_m_s)
    return PlantParams(
        model=pl.model,
        yaw_rate_lag_s=pl.yaw_rate_lag_s,
        velocity_lag_s=pl.velocity_lag_s,
        vel_p_1_s=pl.vel_p_1_s,
        vel_i_1_s2=pl.vel_i_1_s2,
        vel_d=pl.vel_d,
        acc_max_m_s2=pl.acc_max_m_s2,
        jerk_max_m_s3=pl.jerk_max_m_s3,
        tilt_lag_s=pl.tilt_lag_s,
        yaw_rate_max_rad_s=pl.yaw_rate_max_rad_s,
        wind_1_m_s=w1,
        wind_2_m_s=w2,
        gust_m_s=pl.gust_m_s,
        gust_tau_s=pl.gust_tau_s,
    )


def body_to_frame(fwd_m_s: np.ndarray, left_m_s: np.ndarray, yaw_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A body-frame velocity (forward, to the left of the nose) in the frame whose yaw is given.

    Left, not right: in the ENU simulator yaw is counter-clockwise and left is +90 deg; the NED
    fake, whose yaw is clockwise, passes its ``right`` component here (+90 deg in its frame).
    The companion's own conversion (:func:`companion.core.setpoint.body_to_world`) does it.
    """
    return body_to_world(fwd_m_s, left_m_s, np.asarray(yaw_rad, dtype=float))
