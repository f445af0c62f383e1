"""Quadrotor response model for the fake autopilot, in PX4's local NED frame.

What offboard flight sees of a multicopter: horizontal velocity and yaw rate follow their
setpoints through first-order lags (the mission's ``[vehicle]`` time constants), altitude
through a P loop on a first-order vertical velocity; optional constant wind (a disturbance the
velocity loop partly rejects), a z oscillation like the paper's flight, and position noise on
what is reported. Ground truth is kept separately from what is reported.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

from companion.core.frames import wrap_pi


@dataclass
class VehicleParams:
    velocity_lag_s: float = 0.2
    yaw_rate_lag_s: float = 0.2
    climb_lag_s: float = 0.3
    max_speed_m_s: float = 12.0
    max_yaw_rate_rad_s: float = 3.5
    max_climb_m_s: float = 3.0
    pos_gain: float = 1.0  # position hold P gain [1/s]
    wind_ne_m_s2: tuple[float, float] = (0.0, 0.0)
    z_osc_amp_m: float = 0.0
    z_osc_hz: float = 0.5
    noise_m: float = 0.0


@dataclass
class VehicleState:
    n_m: float = 0.0
    e_m: float = 0.0
    d_m: float = 0.0
    yaw_rad: float = 0.0  # NED, clockwise from north
    vn: float = 0.0
    ve: float = 0.0
    vd: float = 0.0
    yaw_rate: float = 0.0  # NED rad/s
    t_s: float = 0.0


@dataclass
class Setpoint:
    """What the controllers track this step (NED). None fields are held."""

    vn: float | None = None
    ve: float | None = None
    vd: float | None = None
    yaw_rate: float | None = None
    hold_n: float | None = None  # position hold/target
    hold_e: float | None = None
    hold_d: float | None = None
    body_fwd_right: tuple[float, float] | None = None  # body-frame velocity, rotated each step


@dataclass
class Vehicle:
    params: VehicleParams = field(default_factory=VehicleParams)
    state: VehicleState = field(default_factory=VehicleState)
    rng: random.Random = field(default_factory=lambda: random.Random(0))

    def step(self, dt: float, sp: Setpoint, on_ground: bool) -> None:
        s, p = self.state, self.params
        if on_ground:
            s.vn = s.ve = s.vd = s.yaw_rate = 0.0
            s.d_m = max(s.d_m, 0.0) if s.d_m > 0 else s.d_m
            s.t_s += dt
            return
        # Position hold terms become velocity demands.
        vn_c = sp.vn if sp.vn is not None else (p.pos_gain * (sp.hold_n - s.n_m) if sp.hold_n is not None else 0.0)
        ve_c = sp.ve if sp.ve is not None else (p.pos_gain * (sp.hold_e - s.e_m) if sp.hold_e is not None else 0.0)
        vd_c = sp.vd if sp.vd is not None else (1.5 * (sp.hold_d - s.d_m) if sp.hold_d is not None else 0.0)
        speed = math.hypot(vn_c, ve_c)
        if speed > p.max_speed_m_s:
            vn_c, ve_c = vn_c * p.max_speed_m_s / speed, ve_c * p.max_speed_m_s / speed
        vd_c = max(-p.max_climb_m_s, min(p.max_climb_m_s, vd_c))
        r_c = max(-p.max_yaw_rate_rad_s, min(p.max_yaw_rate_rad_s, sp.yaw_rate or 0.0))
        a_v = math.exp(-dt / p.velocity_lag_s) if p.velocity_lag_s > 0 else 0.0
        a_z = math.exp(-dt / p.climb_lag_s) if p.climb_lag_s > 0 else 0.0
        a_r = math.exp(-dt / p.yaw_rate_lag_s) if p.yaw_rate_lag_s > 0 else 0.0
        s.vn = vn_c + (s.vn - vn_c) * a_v + p.wind_ne_m_s2[0] * dt
        s.ve = ve_c + (s.ve - ve_c) * a_v + p.wind_ne_m_s2[1] * dt
        s.vd = vd_c + (s.vd - vd_c) * a_z
        r0 = s.yaw_rate
        s.yaw_rate = r_c + (r0 - r_c) * a_r
        s.yaw_rad = wrap_pi(s.yaw_rad + r_c * dt + (r0 - r_c) * p.yaw_rate_lag_s * (1.0 - a_r))
        s.n_m += s.vn * dt
        s.e_m += s.ve * dt
        s.d_m += s.vd * dt
        s.t_s += dt

    def reported(self) -> tuple[float, float, float]:
        """Position as the estimator reports it: truth plus z oscillation and noise."""
        s, p = self.state, self.params
        dz = p.z_osc_amp_m * math.sin(2 * math.pi * p.z_osc_hz * s.t_s) if p.z_osc_amp_m else 0.0
        if p.noise_m > 0:
            return (
                s.n_m + self.rng.gauss(0, p.noise_m),
                s.e_m + self.rng.gauss(0, p.noise_m),
                s.d_m + dz + self.rng.gauss(0, p.noise_m),
            )
        return s.n_m, s.e_m, s.d_m + dz
