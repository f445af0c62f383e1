"""From a mission to what the pure core takes: the law's, the identifiers', the avoidance filter's
and the mocap screen's configurations. One place, used by ``companion sim`` and ``companion fly``
alike; the plant (what the simulators fly) never enters here, only the belief."""

from __future__ import annotations

from dataclasses import fields

from companion.config.schema import MissionConfig
from companion.core.cbf import CbfConfig
from companion.core.ident import IdentConfig
from companion.core.law import LawConfig, LawTuning
from companion.core.mocap_frame import FrameMap
from companion.core.pose_screen import ScreenConfig
from companion.core.velocity_ident import VelocityIdentConfig, attitude_lag_from_gains, prior_from_gains


def law_config(cfg: MissionConfig) -> LawConfig:
    """The law's configuration from a mission: ``[control]``'s knobs as they are, plus what the
    mission and the belief fix. One place, used by sim and fly alike.

    The lag it carries is the *belief* (``[vehicle]``, else the default), the seed of the
    identification; the plant never enters here.
    """
    c = cfg.control
    dt = cfg.control_period_s
    return LawConfig(
        **{f.name: getattr(c, f.name) for f in fields(LawTuning)},
        law=c.law,
        expect_peers=cfg.n > 1,
        dt_s=dt,
        yaw_lag_s=cfg.vehicle.prior_lag_s(),
        settle_s=cfg.consensus_time_s(),
        arrival_radius_m=cfg.mission.arrival_radius_m,
    )


def cbf_config(cfg: MissionConfig) -> CbfConfig:
    """The avoidance filter's tuning from ``[avoidance]``: one place, sim and fly alike."""
    a = cfg.avoidance
    return CbfConfig(
        gamma_per_s=a.gamma_per_s,
        margin_m=a.margin_m,
        range_s=a.range_s,
        min_lookahead_s=a.min_lookahead_s,
        drop_back_m=a.drop_back_m,
        drop_back_after_s=a.drop_back_after_s,
        yield_margin_m=a.yield_margin_m,
    )


def velocity_ident_config(
    cfg: MissionConfig, gains: tuple[float, float, float] | None = None, roll_p_1_s: float | None = None
) -> VelocityIdentConfig:
    """The velocity loop's identification: its period is the control period, its prior the belief.

    ``gains``: the autopilot's own velocity PID (``MPC_XY_VEL_P_ACC``, ``_I_ACC``, ``_D_ACC``, read
    at preflight; None: not reported) give the prior's lag and integral
    (:func:`companion.core.velocity_ident.prior_from_gains`), also where ``[vehicle]
    velocity_lag_s`` names one: the mission's is a belief about the loop, the gains are the loop
    (the px4 plant in SITL, the companion told half or one and a half times a lag: with the
    mission's word winning, a first-order lead until the bank believed an integral, and 7 of 12
    cells spread 0.051-0.130 s; kinematic, told the same: spreads up to 0.37 s and a miss,
    with the gains winning <= 0.018 s and all arrive). ``[vehicle] velocity_lag_s`` seeds the
    bank where the autopilot reports nothing (not a PX4, or a fake flying a first-order loop).
    ``roll_p_1_s``: its attitude loop's ``MC_ROLL_P`` (None: not reported, no attitude lag led),
    the attitude's lag the setpoint leads (:func:`companion.core.velocity_ident.attitude_lag_from_gains`).
    """
    dt = cfg.control_period_s
    d = gains[2] if gains is not None else 0.0
    tilt = 0.0 if roll_p_1_s is None else attitude_lag_from_gains(roll_p_1_s, d)
    if gains is not None:
        # What the autopilot reports stands until the bank holds a whole memory of its own: the
        # early fits wander (0.68-0.84 s in the first second for PX4's 0.67), and each change of
        # the belief moves the law's prediction (kinematic, the px4 plant, told nothing: with
        # the 8 periods of a guessed prior Sim-1 groups 1-2 lost 2-3 UAVs; with this all arrive).
        lag, rate = prior_from_gains(*gains)
        memory = round(VelocityIdentConfig.memory_s / dt)
        return VelocityIdentConfig(
            dt_s=dt, prior_lag_s=lag, prior_integral_1_s=rate, min_evidence=memory, attitude_lag_s=tilt
        )
    return VelocityIdentConfig(dt_s=dt, prior_lag_s=cfg.vehicle.velocity_prior_s(), attitude_lag_s=tilt)


def ident_config(cfg: MissionConfig) -> IdentConfig:
    """The identification's settings: its period is the control period, its prior the belief."""
    dt = cfg.control_period_s
    return IdentConfig(dt_s=dt, prior_lag_s=cfg.vehicle.prior_lag_s(), prior_dead_s=cfg.vehicle.dead_time_s or 0.0)


def frame_map(cfg: MissionConfig) -> FrameMap:
    """Where the mocap's frame sits in the mission's, from ``[mocap]``: the bridge and SITL alike."""
    m = cfg.mocap
    return FrameMap(m.axes, (m.origin_x_m, m.origin_y_m, m.origin_z_m), m.yaw_offset_rad)


def screen_config(cfg: MissionConfig, static: bool = False) -> ScreenConfig:
    """Which mocap poses are measurements, from ``[mocap]`` (``static``: a mock's fixed bodies)."""
    m = cfg.mocap
    return ScreenConfig(m.max_speed_m_s, m.jump_margin_m, m.frozen_s, static)
