"""The simultaneous-arrival control law: the paper's (Section III) and a robust one.

Both laws are pure functions ``step(obs, neighbour_max, state, cfg) -> (omega, value, state,
counts)``: ``value`` is what the UAV broadcasts to its neighbours and ``neighbour_max`` the max of
the fresh values it received (``-inf`` if none). They work on scalars (the companion) and numpy
arrays (the simulator) alike. omega is ENU, rad/s, counter-clockwise positive.

``law = "paper"``: T_i = L/v, T_i^d = max over neighbours *and itself*; the time-optimal
bang-bang omega* inside the open region D or when synchronised, otherwise a saturated P law on
the heading that puts the target at the bearing p_d = T^-1(T_i^d). The only additions are what
it needs to run at all: the open D, self in the max, and a tolerance band with hysteresis on
T_i = T_i^d (enter below ``sync_enter_s``, leave above ``sync_leave_s``); the literal switch
chatters and never arrives. Every crossing of the arrival radius counts as an arrival.

``law = "robust"`` (the default) keeps the paper's geometry but fixes what breaks it in flight:

- *Epochs, not durations.* A UAV broadcasts a team deadline E (an absolute time, clocks
  synchronised), not T_i. A message that arrives 100 ms late is still exactly right, where a
  late T_j is 100 ms too large and ratchets the max around the ring.
- *A deadline that only rises, and only when someone cannot make it.* E is the sticky max of
  the neighbours' E and the UAV's own earliest feasible arrival epoch; the own epoch is
  raised past the Schur gap when the deadline falls inside it (no path has such a length).
- *Lag compensation.* Commands act through a first-order yaw-rate lag tau (and half a control
  period of zero-order hold). The law evaluates everything at the pose the UAV will coast to,
  heading theta + tau * omega_actual, with omega_actual from the lag model driven by its own
  commands; its T already includes the lag, so the leader's epoch does not drift.
- *One continuous law instead of a switch.* omega = sat(omega_ff + k_eff * sigma * (p - p_d)) with
  p_d the bearing whose optimal path has exactly the length left to the deadline and a
  feed-forward sigma * wbar * min(1, p_d / ramp) that equals omega* along that path. A UAV that is
  exactly on time flies the optimal path; one that is early opens its bearing; nothing toggles.
  The gain is capped for the sampled loop (k_eff <= 0.5 / dt).
- *Hysteresis* on the turn side sigma near phi = 0 and on D membership (L jumps across D); L is
  priced on the branch flown (a UAV a hair inside D still turning towards sees its arc), and the
  cliff guard holds there too: pricing CC while flying CS orbited the target at r = 2 rho.
- *Terminal lock (commit).* Once the team deadline is less than ``lock_T_s`` away (and the UAV
  is not late), it is frozen: the UAV no longer raises it nor follows rises, absorbs what early
  slack its low branch allows but never loops, and below ``home_T_s`` flies the optimal path
  home. The deadline is shared, so the whole team commits within a few ms: a late raise can no
  longer take everyone round a loop, nor one UAV round a loop alone. Never sooner than
  ``settle_s`` after first hearing the team (the consensus time of the graph, from the config):
  the max from the far end must have arrived. Symmetrically, a loop-sized raise less than
  ``lock_T_s + settle_s`` before the deadline would reach part of the team after it committed:
  the UAV commits instead.
- *The disc, not its centre.* An arrival is the entry into the radius R, R / v before the
  centre; the deadline is for that entry, so UAVs of different speeds enter R together.
- *Fly-through.* A crossing counts as an arrival only when the UAV is due (deadline within
  ``count_tol_s``); an early crossing is flown through and the UAV comes back.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from companion.core.dubins import (
    PI,
    bearing_for_length,
    heading_to_target,
    in_region,
    length_gap,
    path_length,
    path_length_as,
)
from companion.core.estimator import blend, gain
from companion.core.kinematics import propagate
from companion.core.xp import namespace, wrap_pi

NEG_INF = float("-inf")


@dataclass(frozen=True)
class LawConfig:
    """Tuning of both laws; times in seconds, angles in radians."""

    law: str = "robust"
    expect_peers: bool = True  # False for a UAV without neighbours (a team of one)
    k_theta: float = 100.0
    dt_s: float = 0.0  # control period (0: continuous)
    yaw_lag_s: float = 0.0  # first-order yaw-rate lag the robust law compensates
    sync_enter_s: float = 1e-3  # paper: enter synchronised mode below this |T^d - T|
    sync_leave_s: float = 0.05  # paper: leave above this
    margin_s: float = 0.0  # robust: aim this much before the deadline
    count_tol_s: float = 0.25  # robust: a crossing counts if the deadline is this close
    ff_ramp_rad: float = 0.05  # robust: feed-forward ramp width in bearing
    side_hyst_rad: float = 0.02  # robust: keep the turn side until |phi| exceeds this
    region_hyst: float = 0.05  # robust: D hysteresis, fraction of rho (0.02 orbits at r = 2 rho under a 0.4 s lag)
    lock_T_s: float = 1.5  # robust: commit to the deadline when it is this close (0: off)
    lock_slack_s: float = 0.05  # robust: ... unless late by more than this
    home_T_s: float = 0.5  # robust: a committed UAV below this T flies the optimal path home
    settle_s: float = 0.0  # robust: no commit until this long after first hearing the team
    unlock_s: float = 1.0  # robust: a lock this far past its deadline (a miss) is released
    gap_tol_s: float = 0.05  # robust: arrive up to this early rather than loop past a Schur gap
    pose_filter_s: float = 0.1  # robust: complementary pose filter time constant (0: off)
    raise_deadband_s: float = 0.02  # robust: own epoch raises the deadline only past this
    cliff_rad: float = 0.05  # robust: no opening of the bearing this close to the D boundary
    arrival_radius_m: float = 0.0  # robust: aim to enter the arrival disc (not its centre) on time


@dataclass
class Obs:
    """What one control tick sees (all ENU): pose estimate, target, vehicle limits, clock."""

    x_m: Any
    y_m: Any
    theta_rad: Any
    xt_m: Any
    yt_m: Any
    speed_m_s: Any
    wbar_rad_s: Any
    now_s: Any


@dataclass
class LawState:
    """Per-UAV memory of the laws (scalars or arrays)."""

    synced: Any = False
    side: Any = 1.0
    in_d: Any = False
    deadline_s: Any = NEG_INF
    locked: Any = False
    heard_s: Any = float("inf")  # epoch it first heard a neighbour (inf: not yet)
    lock_deadline_s: Any = NEG_INF
    omega_act: Any = 0.0  # modelled yaw rate of the vehicle at the last tick
    omega_cmd: Any = 0.0  # command sent at the last tick
    est_x: Any = float("nan")  # pose filter estimate (NaN: not started)
    est_y: Any = float("nan")
    est_th: Any = float("nan")
    p_guess: Any = None

    @staticmethod
    def initial(n: int | None = None) -> LawState:
        if n is None:
            return LawState()
        import numpy as np

        return LawState(
            synced=np.zeros(n, bool),
            side=np.ones(n),
            in_d=np.zeros(n, bool),
            deadline_s=np.full(n, NEG_INF),
            locked=np.zeros(n, bool),
            heard_s=np.full(n, np.inf),
            lock_deadline_s=np.full(n, NEG_INF),
            omega_act=np.zeros(n),
            omega_cmd=np.zeros(n),
            est_x=np.full(n, np.nan),
            est_y=np.full(n, np.nan),
            est_th=np.full(n, np.nan),
            p_guess=None,
        )


def virtual_time(r_m: Any, phi_rad: Any, speed_m_s: Any, wbar_rad_s: Any) -> Any:
    """T = L(r, phi; v / wbar) / v, the minimum time to the target."""
    return path_length(r_m, phi_rad, speed_m_s / wbar_rad_s) / speed_m_s


def optimal_rate(r_m: Any, phi_rad: Any, wbar_rad_s: Any, rho_m: Any) -> Any:
    """Time-optimal bang-bang omega* (eq. 6, open D): towards outside D, away inside, 0 at phi = 0."""
    xp = namespace(r_m, phi_rad, wbar_rad_s, rho_m)
    sgn = xp.sign(phi_rad)
    return xp.where(in_region(r_m, phi_rad, rho_m), -sgn * wbar_rad_s, sgn * wbar_rad_s)


def paper_step(obs: Obs, neighbour_max: Any, state: LawState, cfg: LawConfig) -> tuple[Any, Any, LawState, Any]:
    """Section III as printed (plus open D, self in the max, hysteresis). Broadcasts T_i."""
    xp = namespace(obs.x_m, neighbour_max)
    v, wbar = obs.speed_m_s, obs.wbar_rad_s
    rho = v / wbar
    r, phi = heading_to_target(obs.x_m, obs.y_m, obs.theta_rad, obs.xt_m, obs.yt_m)
    t_own = path_length(r, phi, rho) / v
    t_d = xp.maximum(t_own, neighbour_max)
    lag = t_d - t_own
    synced = xp.where(state.synced, lag <= cfg.sync_leave_s, lag <= cfg.sync_enter_s)
    sigma = xp.where(phi >= 0.0, 1.0, -1.0)  # sgn(0) taken as +1 so phi = 0 can still open
    p_d = bearing_for_length(r, v * t_d, rho)
    omega_p = xp.clip(cfg.k_theta * wrap_pi(phi - sigma * p_d, xp), -wbar, wbar)
    use_opt = xp.logical_or(in_region(r, phi, rho), synced)
    omega = xp.where(use_opt, optimal_rate(r, phi, wbar, rho), omega_p)
    every_crossing = xp.logical_or(synced, True)  # the paper counts any crossing (True, shaped like synced)
    return omega, t_own, replace(state, synced=synced), every_crossing


def robust_step(obs: Obs, neighbour_max: Any, state: LawState, cfg: LawConfig) -> tuple[Any, Any, LawState, Any]:
    """The default law (see the module docstring). Broadcasts the team deadline epoch E."""
    xp = namespace(obs.x_m, neighbour_max)
    v, wbar, now = obs.speed_m_s, obs.wbar_rad_s, obs.now_s
    rho = v / wbar
    tau = cfg.yaw_lag_s
    dt = cfg.dt_s
    # Pose filter: propagate the last estimate with the commanded motion, blend the measurement.
    dt_model = dt if dt > 0.0 else 1e-3
    ex, ey, eth, w_a = propagate(
        state.est_x, state.est_y, state.est_th, v * dt_model, state.omega_cmd, state.omega_act, dt_model, tau
    )
    alpha = gain(dt_model, cfg.pose_filter_s)
    fresh = ex != ex  # NaN: first tick, take the measurement
    ex = xp.where(fresh, obs.x_m, blend(ex, obs.x_m, alpha))
    ey = xp.where(fresh, obs.y_m, blend(ey, obs.y_m, alpha))
    eth = xp.where(fresh, obs.theta_rad, blend(eth, obs.theta_rad, alpha, angle=True))
    # Where the commands of this tick start to act: coast through the lag and half a ZOH period.
    # Near the target the position prediction must not fly past it (L would jump to ~2 pi
    # rho behind it): the horizon shrinks to half the remaining distance.
    r_now = xp.hypot(obs.xt_m - ex, obs.yt_m - ey)
    horizon = xp.minimum(tau + 0.5 * dt, 0.5 * r_now / v)
    theta_p = eth + tau * w_a
    theta_m = eth + 0.5 * tau * w_a
    x_p = ex + v * horizon * xp.cos(theta_m)
    y_p = ey + v * horizon * xp.sin(theta_m)
    r, phi = heading_to_target(x_p, y_p, theta_p, obs.xt_m, obs.yt_m)
    p = xp.abs(phi)
    # D membership with hysteresis (L jumps across its boundary). A UAV a hair inside D but
    # still turning towards (entering the band) is priced on its arc, the continuation of CS,
    # not on the CC loop the geometric test would pick (that mismatch was a livelock at r = 2 rho).
    margin = r - 2.0 * rho * xp.sin(p)
    band = cfg.region_hyst * rho
    in_d = xp.where(state.in_d, margin < band, margin < -band)
    length = path_length_as(r, phi, rho, xp.logical_and(in_d, margin < 0.0))
    # On the low branch (target outside the turning circle, r < 2 rho) a path can be
    # lengthened only up to 2 rho p_b; past that lies the Schur gap.
    near = r < 2.0 * rho
    low = xp.logical_and(near, xp.logical_not(in_d))
    # The arrival is the entry into the disc of radius R, R / v before the centre: aiming the
    # centre at the deadline makes UAVs of different speeds enter R (1/v_i - 1/v_j) apart.
    lead = cfg.arrival_radius_m
    own_epoch = now + horizon + (length - lead) / v

    # Team deadline: sticky max; own epoch raised past the Schur gap if the deadline is in it.
    base = xp.maximum(state.deadline_s, neighbour_max)
    # Noise must not ratchet the sticky max: the own epoch counts once the deadline is set
    # only when it exceeds it by the deadband (then fully, so the UAV is on time again).
    own_epoch = xp.where(own_epoch > base + cfg.raise_deadband_s, own_epoch, NEG_INF)
    cand = xp.maximum(base, own_epoch)
    gap_lo, gap_hi = length_gap(r, rho)
    need = v * (cand - now - horizon) + lead
    top = xp.maximum(gap_lo, length)  # the longest low-branch path from here
    in_gap = xp.logical_and(xp.logical_and(low, top + v * cfg.gap_tol_s < need), need < gap_hi)
    # A loop-sized raise must reach the whole team before anyone commits (it takes up to
    # settle_s to cross the graph): closer to the commit than that, part of the team would
    # arrive and the rest loop. Too late to take the team round: commit now instead.
    window = cfg.lock_T_s + cfg.settle_s + 2.0 * dt if cfg.lock_T_s > 0 else float("-inf")
    heard_before = state.heard_s < float("inf")
    gap_too_late = xp.logical_and(xp.logical_and(in_gap, heard_before), base - now < window)
    in_gap = xp.logical_and(in_gap, xp.logical_not(gap_too_late))
    own_epoch = xp.where(in_gap, now + horizon + (gap_hi - lead) / v + 1e-6, own_epoch)
    # A locked UAV (see below) keeps its own epoch out of the team deadline: in the last
    # instants the coast prediction can pass the target and L jumps to ~2 pi rho. It unlocks
    # and speaks again only once its deadline is ``unlock_s`` past (it missed).
    missed = xp.logical_and(state.locked, now > state.lock_deadline_s + cfg.unlock_s)
    locked_prev = xp.logical_and(state.locked, xp.logical_not(missed))
    own_epoch = xp.where(locked_prev, NEG_INF, own_epoch)
    deadline = xp.maximum(xp.maximum(state.deadline_s, neighbour_max), own_epoch)

    use = xp.where(locked_prev, state.lock_deadline_s, deadline)
    slack = use - now - horizon - (length - lead) / v  # > 0: early, must lose this much time

    # Side of the target with hysteresis (phi ~ 0 must not flip the turn direction).
    side = xp.where(phi > cfg.side_hyst_rad, 1.0, xp.where(phi < -cfg.side_hyst_rad, -1.0, state.side))

    need = v * (use - now - horizon - cfg.margin_s) + lead
    # Committed: never into the Schur gap (no loop: the team will not wait for it), and at the
    # very end home along the optimal path; a few ms of slack are not worth the bearing offsets
    # that absorbing them takes at short range (they make it miss the disc).
    need = xp.where(xp.logical_and(locked_prev, near), xp.minimum(need, gap_lo), need)
    homing = xp.logical_and(locked_prev, length / v < cfg.home_T_s)
    need = xp.where(homing, xp.minimum(need, length), need)
    l_pi = path_length(r, PI + 0.0 * r, rho)
    p_d = bearing_for_length(r, need, rho, state.p_guess, l_pi_m=l_pi)
    # Cliff guard: on the low branch with the bearing near p_b = asin(r / 2 rho), opening it
    # further drops the target inside the turning circle (L jumps by ~2 pi rho: a forced
    # loop). Never open the bearing there; arrive up to gap_tol_s early instead.
    p_b = xp.arcsin(xp.clip(r / (2.0 * rho), 0.0, 1.0))
    cliff = xp.logical_and(xp.logical_and(low, p_b - p < cfg.cliff_rad), need < top + v * cfg.gap_tol_s)
    p_d = xp.where(xp.logical_and(cliff, p < PI - p_b), xp.minimum(p_d, p), p_d)  # not on the high branch
    reachable = need < l_pi
    ramp = xp.clip(p_d / cfg.ff_ramp_rad, 0.0, 1.0)
    omega_ff = xp.where(reachable, side * wbar * ramp, 0.0)
    k_eff = cfg.k_theta if dt <= 0.0 else min(cfg.k_theta, 0.5 / dt)
    omega_p = xp.clip(omega_ff + k_eff * side * (p - p_d), -wbar, wbar)
    omega = xp.where(in_d, -side * wbar, omega_p)
    # Until a UAV has heard its team its deadline is only its own: no lock, no arrival. Once
    # heard, always: a team that later loses its peers still arrives.
    heard = xp.logical_or(xp.logical_or(neighbour_max > NEG_INF, not cfg.expect_peers), heard_before)
    heard_s = xp.where(xp.logical_and(heard, xp.logical_not(heard_before)), now, state.heard_s)
    # Commit on the shared deadline (not on the own T) so that the team commits together; a
    # late UAV first raises the deadline (it does, by the deadband, every tick) and commits then.
    # Never before the consensus has had time to bring the max from the far end of the graph
    # (two short-range UAVs would otherwise commit to their own deadline and arrive alone).
    settled = now - heard_s >= cfg.settle_s
    due = xp.logical_and(use - now < cfg.lock_T_s, slack > -cfg.lock_slack_s) if cfg.lock_T_s > 0 else False
    lock_now = xp.logical_and(
        xp.logical_or(due, gap_too_late),
        xp.logical_and(xp.logical_and(xp.logical_not(locked_prev), heard), settled),
    )
    locked = xp.logical_or(locked_prev, lock_now)
    lock_deadline = xp.where(lock_now, use, state.lock_deadline_s)
    counts = xp.logical_and((use - now) <= (length - lead) / v + cfg.count_tol_s, xp.logical_or(heard, locked))
    new = LawState(
        synced=xp.abs(slack) < 0.05,
        side=side,
        in_d=in_d,
        deadline_s=deadline,
        locked=locked,
        heard_s=heard_s,
        lock_deadline_s=lock_deadline,
        omega_act=w_a,
        omega_cmd=omega,
        est_x=ex,
        est_y=ey,
        est_th=eth,
        p_guess=p_d,
    )
    return omega, deadline, new, counts


def hold_value(obs: Obs, state: LawState, cfg: LawConfig, resume_s: float) -> tuple[Any, LawState]:
    """What a UAV that hovers in place (its pose is stale) tells its team, and its new state.

    Its T stops falling. Robust law: its earliest arrival is ``now + resume_s + T`` and only grows
    while it waits, so the team deadline rises with it and the others wait through the
    consensus; the pose filter restarts on resume (the vehicle did not move as commanded).
    Paper's law: T_i itself, which the max makes the team's.
    """
    xp = namespace(obs.x_m, state.deadline_s)
    r, phi = heading_to_target(obs.x_m, obs.y_m, obs.theta_rad, obs.xt_m, obs.yt_m)
    t_own = virtual_time(r, phi, obs.speed_m_s, obs.wbar_rad_s)
    nan = float("nan")
    if cfg.law == "paper":
        return t_own, state
    deadline = xp.maximum(state.deadline_s, obs.now_s + resume_s + t_own - cfg.arrival_radius_m / obs.speed_m_s)
    new = replace(
        state, deadline_s=deadline, locked=False, omega_act=0.0, omega_cmd=0.0, est_x=nan, est_y=nan, est_th=nan
    )
    return deadline, new


LAWS = {"paper": paper_step, "robust": robust_step}


def step(obs: Obs, neighbour_max: Any, state: LawState, cfg: LawConfig) -> tuple[Any, Any, LawState, Any]:
    """Dispatch to the configured law."""
    return LAWS[cfg.law](obs, neighbour_max, state, cfg)
