"""Quadrotor response model for the fake autopilot, in PX4's local NED frame.

What offboard flight sees of a multicopter. Horizontally it flies the mission's ``[plant]``
through :class:`sitl.plant.Plant`, the same code the kinematic simulator steps (``first_order``
or the PX4-like ``px4`` velocity loop, wind, gusts), so what one tests is what the other flies.
Vertically a P loop on a first-order vertical velocity; an optional z oscillation like the
paper's flight, and position noise on what is reported. Ground truth is kept separately from
what is reported.

Frame: the plant runs in NED coordinates (first axis north, second east, yaw clockwise from
north): a rotation from the first axis towards the second, as its ENU use, so body (forward,
right) maps through :func:`sitl.plant.body_to_frame` unchanged.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

import numpy as np

from companion.core.frames import wrap_pi

from .plant import Plant, PlantParams


@dataclass
class VehicleParams:
    """What the fake flies; ``plant`` is the horizontal response (NED wind components)."""

    plant: PlantParams = field(
        default_factory=lambda: PlantParams(model="first_order", yaw_rate_lag_s=0.2, velocity_lag_s=0.2)
    )
    climb_lag_s: float = 0.3
    max_speed_m_s: float = 12.0  # MPC_XY_VEL_MAX
    max_climb_m_s: float = 3.0
    pos_gain: float = 1.0  # position hold P gain [1/s]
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
    plant: Plant | None = None  # the horizontal response; made on the first step

    def step(self, dt: float, sp: Setpoint, on_ground: bool) -> None:
        s, p = self.state, self.params
        if self.plant is None:
            self.plant = Plant(p.plant, [s.n_m], [s.e_m], [s.yaw_rad], 0.0, seed=self.rng.randrange(2**31))
        pl = self.plant
        # The state is the truth; whoever moved it (a start pose, a reset) moved the plant too.
        pl.p1[0], pl.p2[0], pl.yaw[0], pl.v1[0], pl.v2[0], pl.rate[0] = s.n_m, s.e_m, s.yaw_rad, s.vn, s.ve, s.yaw_rate
        if on_ground:
            pl.rest()
            s.vn = s.ve = s.vd = s.yaw_rate = 0.0
            s.d_m = min(s.d_m, 0.0)  # on the ground, never below it (NED: down is positive)
            s.t_s += dt
            return
        rate = np.array([sp.yaw_rate or 0.0])
        if sp.body_fwd_right is not None:
            fwd, right = sp.body_fwd_right
            speed = math.hypot(fwd, right)
            k = min(1.0, p.max_speed_m_s / speed) if speed > 0 else 1.0
            pl.step(dt, np.array([fwd * k]), np.array([right * k]), rate)
        else:
            # Position hold terms become velocity demands.
            vn_c = sp.vn if sp.vn is not None else (p.pos_gain * (sp.hold_n - s.n_m) if sp.hold_n is not None else 0.0)
            ve_c = sp.ve if sp.ve is not None else (p.pos_gain * (sp.hold_e - s.e_m) if sp.hold_e is not None else 0.0)
            speed = math.hypot(vn_c, ve_c)
            k = min(1.0, p.max_speed_m_s / speed) if speed > 0 else 1.0
            pl.step_frame(dt, np.array([vn_c * k]), np.array([ve_c * k]), rate)
        vd_c = sp.vd if sp.vd is not None else (1.5 * (sp.hold_d - s.d_m) if sp.hold_d is not None else 0.0)
        vd_c = max(-p.max_climb_m_s, min(p.max_climb_m_s, vd_c))
        a_z = math.exp(-dt / p.climb_lag_s) if p.climb_lag_s > 0 else 0.0
        s.vd = vd_c + (s.vd - vd_c) * a_z
        s.n_m, s.e_m, s.vn, s.ve = float(pl.p1[0]), float(pl.p2[0]), float(pl.v1[0]), float(pl.v2[0])
        pl.yaw[0] = wrap_pi(float(pl.yaw[0]))
        s.yaw_rad, s.yaw_rate = float(pl.yaw[0]), float(pl.rate[0])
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
