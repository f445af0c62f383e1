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
  It is priced on the response measured so far, never on a belief (none measured: no coast):
  what the max takes it keeps, so an optimistic own epoch costs a raise, a pessimistic one
  the whole team's time.
- *Lag compensation.* Commands act through a first-order yaw-rate lag tau (and half a control
  period of zero-order hold). The law evaluates everything at the pose the UAV will coast to,
  heading theta + tau * omega_actual, with omega_actual from the lag model driven by its own
  commands; its T already includes the lag, so the leader's epoch does not drift.
- *One continuous law instead of a switch.* omega = sat(omega_ff + k_eff * (phi - sigma p_d)) with
  p_d the bearing whose optimal path has exactly the length left to the deadline and a
  feed-forward sigma * wbar * min(1, p_d / ramp) that equals omega* along that path. A UAV that is
  exactly on time flies the optimal path; one that is early opens its bearing; nothing toggles.
  The gain is capped for the sampled loop (k_eff <= 0.5 / dt), dt the period the loop really
  ticks at (measured, never below the configured one), and so is the feed-forward ramp's
  slope (wbar / ramp width, the gain of the homing law).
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

from dataclasses import dataclass, field, replace
from typing import Any

from companion.core.dubins import (
    PI,
    bearing_for_length,
    heading_to_target,
    in_region,
    length_behind,
    length_gap,
    path_length,
    path_length_as,
)
from companion.core.estimator import blend, gain
from companion.core.kinematics import propagate
from companion.core.xp import namespace, wrap_pi

NEG_INF = float("-inf")
INF = float("inf")
SAME_COAST_S = 1e-3  # coasts this close price the same own epoch (within a millisecond of flight)
TURN_DONE = 0.9  # a reversal out of D is flown once the modelled rate is this fraction of the new turn
TICK_SMOOTH_S = 0.5  # the loop's period is averaged over this long: a scheduler's jitter is not a rate


def knob(default: Any, doc: str, low: float | None = 0.0, strict: bool = False) -> Any:
    """A config knob: its default, the line that documents it, and its lower bound (``strict``:
    the bound itself is refused; ``low=None``: no bound). The one place a knob is described:
    ``[control]`` takes these fields, its validation and its README table are made from them."""
    return field(default=default, metadata={"doc": doc, "low": low, "strict": strict})


@dataclass(frozen=True)
class LawTuning:
    """The laws' knobs a mission sets in ``[control]``; times in seconds, angles in radians."""

    k_theta: float = knob(100.0, "heading gain (the robust law caps it at 0.5 / control period)", strict=True)
    sync_enter_s: float = knob(1e-3, "paper's law: enter synchronised mode below this `T_i^d - T_i`")
    sync_leave_s: float = knob(0.05, "paper's law: leave it above this (>= `sync_enter_s`)")
    margin_s: float = knob(0.0, "robust: aim this much before the team deadline")
    count_tol_s: float = knob(0.25, "robust: a crossing counts when the deadline is this close")
    ff_ramp_rad: float = knob(0.05, "robust: feed-forward ramp width in bearing", strict=True)
    side_hyst_rad: float = knob(0.02, "robust: keep the turn side until the bearing exceeds this")
    region_hyst: float = knob(0.05, "robust: hysteresis of the turning-circle region D, fraction of rho")
    lock_T_s: float = knob(
        1.5,
        "robust: commit to the team deadline once it is this close (0: off), unless late by more than"
        " `lock_slack_s`, and never before the consensus time (graph diameter x (delay + jitter +"
        " 2 periods) / (1 - loss)) after first hearing the team",
    )
    lock_slack_s: float = knob(0.05, "robust: ... unless late by more than this")
    home_T_s: float = knob(0.5, "robust: a committed UAV below this T flies the optimal path home")
    unlock_s: float = knob(1.0, "robust: a commitment this far past its deadline (a miss) is released")
    gap_tol_s: float = knob(0.05, "robust: arrive up to this early rather than loop past a Schur gap")
    absorb_min_s: float = knob(
        0.005,
        "robust: an early UAV starts to lose time only when it is this early, then loses all of it;"
        " less is the pose's timing noise (the bearing for it is a cube root of the excess length)",
    )
    pose_filter_s: float = knob(0.1, "robust: pose filter time constant (0: off)")
    raise_deadband_s: float = knob(0.02, "robust: the own epoch raises the team deadline only past this")
    cliff_rad: float = knob(0.05, "robust: no opening of the bearing this close to the region D")
    raise_persist_s: float = knob(
        0.0, "robust: the own epoch must exceed the deadline this long before it raises it (0: at once)"
    )
    loiter_radius_rho: float = knob(
        2.5, "robust: an early UAV holds on a circle of this many rho round its target (>= 2.2)", low=2.2
    )
    converge_window_s: float = knob(
        15.0,
        "robust: a team deadline that recedes 80 % of this in this long is *not converging*: the flight"
        " ends (Hold) with the cause",
    )


@dataclass(frozen=True)
class LawConfig(LawTuning):
    """Both laws' full configuration: the knobs, and what the mission and the vehicle fix."""

    law: str = "robust"
    expect_peers: bool = True  # False for a UAV without neighbours (a team of one)
    dt_s: float = 0.0  # control period (0: continuous)
    yaw_lag_s: float = 0.0  # first-order yaw-rate lag the robust law compensates
    settle_s: float = 0.0  # robust: no commit until this long after first hearing the team
    arrival_radius_m: float = 0.0  # robust: aim to enter the arrival disc (not its centre) on time


@dataclass(slots=True)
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
    lag_s: Any = None  # believed course lag now (identified); None: LawConfig.yaw_lag_s
    dead_s: Any = 0.0  # believed dead time of the course response
    fresh: Any = True  # the pose is a new sample (False: one an earlier tick already had, carried)
    period_s: Any = None  # measured time since the last tick (None: LawConfig.dt_s, the loop as configured)
    deadline_coast_s: Any = None  # the coast the own epoch is priced on: the measured one (None: lag_s + dead_s)


@dataclass(slots=True)
class LawState:
    """Per-UAV memory of the laws (scalars or arrays)."""

    synced: Any = False
    absorbing: Any = False  # robust: losing time (opened bearing) since the slack passed absorb_min_s
    side: Any = 1.0
    in_d: Any = False
    leaving_d: Any = False  # robust: left D, the reversal not yet flown (the exit is still checked)
    deadline_s: Any = NEG_INF
    locked: Any = False
    heard_s: Any = float("inf")  # epoch it first heard a neighbour (inf: not yet)
    lock_deadline_s: Any = NEG_INF
    omega_act: Any = 0.0  # modelled yaw rate of the vehicle at the last tick
    omega_cmd: Any = 0.0  # command sent at the last tick
    tick_s: Any = float("nan")  # the loop's period as it ticks, smoothed over TICK_SMOOTH_S (NaN: no tick yet)
    est_x: Any = float("nan")  # pose filter estimate (NaN: not started)
    est_y: Any = float("nan")
    est_th: Any = float("nan")
    p_guess: Any = None
    over_since_s: Any = float("inf")  # since when the own epoch exceeds the deadline (inf: it does not)
    over_min_s: Any = float("inf")  # the least own epoch since then: what persistent evidence supports
    watch_s: Any = float("-inf")  # convergence monitor: start of the current window (epoch)
    watch_deadline_s: Any = float("-inf")  # ... and the deadline then
    own_raise_s: Any = 0.0  # ... how much of the window's rise this UAV's own epoch made
    receding_s: Any = 0.0  # > 0: the deadline receded this much in the last window (not converging)
    receding_own_s: Any = 0.0  # ... of which this UAV's own raises

    @staticmethod
    def initial(n: int | None = None) -> LawState:
        if n is None:
            return LawState()
        import numpy as np

        return LawState(
            synced=np.zeros(n, bool),
            absorbing=np.zeros(n, bool),
            side=np.ones(n),
            in_d=np.zeros(n, bool),
            leaving_d=np.zeros(n, bool),
            deadline_s=np.full(n, NEG_INF),
            locked=np.zeros(n, bool),
            heard_s=np.full(n, np.inf),
            lock_deadline_s=np.full(n, NEG_INF),
            omega_act=np.zeros(n),
            omega_cmd=np.zeros(n),
            tick_s=np.full(n, np.nan),
            est_x=np.full(n, np.nan),
            est_y=np.full(n, np.nan),
            est_th=np.full(n, np.nan),
            p_guess=None,
            over_since_s=np.full(n, np.inf),
            over_min_s=np.full(n, np.inf),
            watch_s=np.full(n, -np.inf),
            watch_deadline_s=np.full(n, -np.inf),
            own_raise_s=np.zeros(n),
            receding_s=np.zeros(n),
            receding_own_s=np.zeros(n),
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
    p_d = bearing_for_length(r, v * t_d, rho, state.p_guess)  # (the last tick's bearing: the solver's start)
    omega_p = xp.clip(cfg.k_theta * wrap_pi(phi - sigma * p_d, xp), -wbar, wbar)
    use_opt = in_region(r, phi, rho) | synced
    omega = xp.where(use_opt, optimal_rate(r, phi, wbar, rho), omega_p)
    every_crossing = synced | True  # the paper counts any crossing (True, shaped like synced)
    return omega, t_own, replace(state, synced=synced, p_guess=p_d), every_crossing


def robust_step(obs: Obs, neighbour_max: Any, state: LawState, cfg: LawConfig) -> tuple[Any, Any, LawState, Any]:
    """The default law (see the module docstring). Broadcasts the team deadline epoch E.

    Five named stages, each a pure function of what the previous ones computed:

    ==================  ===============================================  =====================
    stage               code names                                       paper / units
    ==================  ===============================================  =====================
    1 predict the pose  ``_predict``: ex, ey, eth (filtered), x_p, y_p,   p_i, theta_i [m, rad]
                        theta_p (where this tick's command starts to act)
    1b price it         ``_priced``: the same on the measured coast only  p_i, theta_i [m, rad]
    2 feasible length   ``_feasible``: r, phi, in_d, length, gap          r_i, phi_i, D, L [m]
    3 team deadline     ``_team_deadline``: own_epoch, deadline           T_i, T_i^d as epochs [s]
    4 commit            ``_commit``: locked, lock_deadline, heard_s       (robust only) [s]
    5 steer             ``_steer``: need, p_d, omega                      v T^d, p_d, omega_i
                                                                          [m, rad, rad/s]
    ==================  ===============================================  =====================

    The believed response (``obs.lag_s``, ``obs.dead_s``: identified in flight) sets the
    prediction horizon and the pose filter's model; nothing else depends on it. The team
    deadline (stage 3) is priced at the pose coasted on the *measured* response
    (``obs.deadline_coast_s``, stage 1b): it is a sticky max, and a belief it took would stand.
    """
    xp = namespace(obs.x_m, neighbour_max)
    v, wbar = obs.speed_m_s, obs.wbar_rad_s
    rho = v / wbar
    lag = cfg.yaw_lag_s if obs.lag_s is None else obs.lag_s
    pred = _predict(obs, state, cfg, lag, xp)
    geo = _feasible(pred, obs, state, cfg, rho, xp)
    priced = geo if _priced_as_flown(obs, lag, xp) else _feasible(_priced(pred, obs, xp), obs, state, cfg, rho, xp)
    team = _team_deadline(pred, priced, obs, neighbour_max, state, cfg, rho, xp)
    com = _commit(pred, geo, team, obs, neighbour_max, state, cfg, xp)
    omega, p_d, absorbing = _steer(pred, geo, team, com, obs, state, cfg, rho, xp)
    mon = _monitor(team, com, obs, state, cfg, xp)
    new = LawState(
        synced=xp.abs(com["slack"]) < 0.05,
        absorbing=absorbing,
        side=geo["side"],
        in_d=geo["in_d"],
        leaving_d=geo["leaving"],
        deadline_s=team["deadline"],
        locked=com["locked"],
        heard_s=com["heard_s"],
        lock_deadline_s=com["lock_deadline"],
        omega_act=pred["w_a"],
        omega_cmd=omega,
        tick_s=pred["tick"],
        est_x=pred["ex"],
        est_y=pred["ey"],
        est_th=pred["eth"],
        p_guess=p_d,
        over_since_s=team["over_since"],
        over_min_s=team["over_min"],
        **mon,
    )
    return omega, team["deadline"], new, com["counts"]


def _predict(obs: Obs, state: LawState, cfg: LawConfig, lag: Any, xp: Any) -> dict:
    """Stage 1: filter the pose on the believed model; coast it to where this tick's command acts.

    The command acts after the dead time, through the lag, held for a period (half of it on
    average). Near the target the position prediction must not fly past it (L would jump to
    ~2 pi rho behind it): the horizon shrinks to half the remaining distance, and the predicted
    heading with it (a pose is one instant: position and heading of the same time).
    """
    v = obs.speed_m_s
    # The loop as it runs, not as configured: an overloaded computer ticks late, the last
    # command was held that long (the filter steps over it), and this one will be held about
    # as long as the loop's period (never less than the configured one). Believing 50 Hz
    # while ticking at 20 Hz, the filter lagged the vehicle and the gain cap allowed 2.5 times
    # its bound: the team spread 1.5 s (ring10). The period is the smoothed one: the horizon
    # moves the own epoch, and taken from each jittering tick (50-100 ms) it moved it up and
    # down tick by tick; the sticky max kept every rise (sim1_group4 at 20 Hz + 50 ms jitter:
    # 42 small raises, the team 0.5 s early on the edge of D, a loop, spread 1.19 s; smoothed:
    # 12 raises, spread 0.035 s).
    elapsed = cfg.dt_s if obs.period_s is None else obs.period_s
    dt_model = elapsed if elapsed > 0.0 else 1e-3
    tick = xp.where(
        state.tick_s == state.tick_s,
        state.tick_s + (elapsed - state.tick_s) * xp.minimum(1.0, dt_model / TICK_SMOOTH_S),
        elapsed,
    )
    hold = xp.maximum(cfg.dt_s, tick)
    ex, ey, eth, w_a = propagate(
        state.est_x, state.est_y, state.est_th, v * dt_model, state.omega_cmd, state.omega_act, dt_model, lag, xp
    )
    alpha = gain(dt_model, cfg.pose_filter_s)
    fresh = ex != ex  # NaN: first tick, take the measurement
    ex = xp.where(fresh, obs.x_m, blend(ex, obs.x_m, alpha))
    ey = xp.where(fresh, obs.y_m, blend(ey, obs.y_m, alpha))
    eth = xp.where(fresh, obs.theta_rad, blend(eth, obs.theta_rad, alpha, angle=True, xp=xp))
    coast = lag + obs.dead_s  # the rate now keeps acting this long before the new command does
    est = {"ex": ex, "ey": ey, "eth": eth, "w_a": w_a, "hold": hold, "tick": tick, "lag": lag}
    est.update(_coasted(est, coast, obs, xp))
    return est


def _coasted(est: dict, coast: Any, obs: Obs, xp: Any) -> dict:
    """The filtered pose ``est`` coasted ``coast`` s (and half a hold) on its modelled yaw rate."""
    v, ex, ey, eth, w_a = obs.speed_m_s, est["ex"], est["ey"], est["eth"], est["w_a"]
    r_now = xp.hypot(obs.xt_m - ex, obs.yt_m - ey)
    horizon = xp.minimum(coast + 0.5 * est["hold"], 0.5 * r_now / v)
    # The heading of the same instant as the position: turned for the horizon, at most the coast.
    # Turned for the whole coast at a position the shortened horizon had not yet reached, the
    # pose read as already aimed: a fast UAV (3.8 m/s, a 0.3 s lag, r < 2 v coast = 2.4 m) held
    # 0.4-0.7 rad/s where the arc to its target needed 1.2, passed it 0.2 m out and looped for
    # ever (Sim 2, 50 UAVs, plant lags 0.3 s: 42 of 50 arrived; 0.4 s: 22 of 50). That
    # over-counted turn was also all that damped the homing law on a slow loop (its ramp's gain
    # is now bounded in ``_steer``).
    truncated = horizon < coast + 0.5 * est["hold"]
    turn = xp.minimum(coast, horizon)
    theta_p = eth + turn * w_a
    theta_m = eth + 0.5 * turn * w_a
    x_p = ex + v * horizon * xp.cos(theta_m)
    y_p = ey + v * horizon * xp.sin(theta_m)
    return {"horizon": horizon, "x": x_p, "y": y_p, "theta": theta_p, "truncated": truncated}


def _coast_is_belief(obs: Obs, lag: Any, xp: Any) -> Any:
    """Per UAV: the coast flown (``lag`` + dead time) is not yet the measured one the deadline is
    priced on (the fit not yet trusted, or its priced coast still rising). False where nothing is
    identified (``obs.deadline_coast_s`` None: the told belief is all there is)."""
    c = obs.deadline_coast_s
    return False if c is None else xp.logical_not(xp.abs(c - (lag + obs.dead_s)) <= SAME_COAST_S)


def _priced_as_flown(obs: Obs, lag: Any, xp: Any) -> bool:
    """No separate pricing: none asked, or every UAV's fit trusted (the same coast as flown)."""
    return not xp.any(_coast_is_belief(obs, lag, xp))


def _priced(pred: dict, obs: Obs, xp: Any) -> dict:
    """Stage 1b: the pose the own epoch is priced at, coasted on the *measured* response only
    (``obs.deadline_coast_s``): the deadline is a sticky max and must not take a belief."""
    return {**pred, **_coasted(pred, obs.deadline_coast_s, obs, xp)}


def _feasible(pred: dict, obs: Obs, state: LawState, cfg: LawConfig, rho: Any, xp: Any) -> dict:
    """Stage 2: the shortest path from the predicted pose, on the branch the UAV flies.

    D membership with hysteresis (L jumps across its boundary). A UAV a hair inside D but still
    turning towards is priced on its arc, the continuation of CS, not on the CC loop the
    geometric test would pick (that mismatch was a livelock at r = 2 rho).

    *The exit is checked until the reversal is flown.* Leaving D is a prediction: at the pose
    the UAV will coast to, the target is ``region_hyst`` rho outside the circle it now turns
    on. The reversal then flies through the real response, and on a coast believed too short
    (the first fits of a 0.1 s loop read 0.05-0.06 s) the real turn runs on past the
    prediction; the sensitivity is rho per radian, 3 m at rho = 3 m. The final arc is flown at
    full rate, so what margin it starts with it keeps: 2-5 cm, and pose noise and a few cm of
    drift put the target inside and the UAV looped (SITL, ``sim1_group2`` on a 0.1 s plant with
    R = 1 cm: 5 of 37 flights, each raising the team's deadline 1.6-3.3 s; all 31 flights whose
    arc began 5 cm or more outside arrived). So while the coast is a belief, not yet what was
    measured (``obs.deadline_coast_s`` differs from it), the exit's test stays until the
    modelled rate is ``TURN_DONE`` of the new turn: a prediction that goes back inside the band
    takes the UAV back into D, to leave again on the fit the reversal has just taught. On a
    measured or a told coast the prediction is taken: it holds the modelled rate for the whole
    coast, which in a reversal is not exact (with a dead time the model leads the vehicle), and
    re-checked there a UAV told its exact response turned back on that wobble and missed its
    first pass (``tests/test_law_terminal.py``).
    """
    r, phi = heading_to_target(pred["x"], pred["y"], pred["theta"], obs.xt_m, obs.yt_m, xp)
    p = xp.abs(phi)
    margin = r - 2.0 * rho * xp.sin(p)  # < 0: the target is inside the circle the UAV turns on
    # How far inside: (rho^2 - |target - centre|^2) / 2 rho = -r margin / 2 rho ~ rho - |t - c|, in
    # metres at every range (margin itself grows as 1 / r for the same depth). The arc still
    # reaches the arrival disc while the depth is below R: deeper, a loop is needed. Entered as
    # soon as the arc misses the disc (a band there is an orbit that passes the disc for ever),
    # left once the target is ``region_hyst`` rho outside the circle (no chatter).
    depth = -r * margin / (2.0 * rho) - cfg.arrival_radius_m
    band = cfg.region_hyst * rho
    side = xp.where(phi > cfg.side_hyst_rad, 1.0, xp.where(phi < -cfg.side_hyst_rad, -1.0, state.side))
    provisional = _coast_is_belief(obs, pred["lag"], xp)  # the exit was predicted on a belief
    leaving = state.leaving_d & provisional & (side * pred["w_a"] < TURN_DONE * obs.wbar_rad_s)
    in_d = xp.where(state.in_d | leaving, depth > -band, depth > 0.0)
    leaving = (state.in_d | leaving) & xp.logical_not(in_d)
    length = path_length_as(r, phi, rho, in_d & (margin < 0.0), xp)
    near = r < 2.0 * rho  # on the low branch (r < 2 rho) a path stretches only to 2 rho p_b: the Schur gap
    low = near & xp.logical_not(in_d)
    gap_lo, gap_hi = length_gap(r, rho, xp)
    return {
        "r": r,
        "phi": phi,
        "p": p,
        "in_d": in_d,
        "leaving": leaving,
        "length": length,
        "near": near,
        "low": low,
        "gap_lo": gap_lo,
        "gap_hi": gap_hi,
        "top": xp.maximum(gap_lo, length),  # the longest low-branch path from here
        "side": side,
        "horizon": pred["horizon"],  # the time to the pose it is priced at
    }


def _team_deadline(
    pred: dict, geo: dict, obs: Obs, neighbour_max: Any, state: LawState, cfg: LawConfig, rho: Any, xp: Any
) -> dict:
    """Stage 3: the team deadline E, a sticky max of the neighbours' and this UAV's own epoch.

    The own epoch is the entry into the arrival disc (R / v before the centre), raised past the
    Schur gap when the deadline lies inside it (no path has such a length). It raises the
    deadline only on *persistent* evidence: it must exceed the deadline by the deadband for
    ``raise_persist_s``, and then raises it to the least own epoch since the last raise; while it
    stays over (a UAV that keeps falling behind) it raises every tick. A noisy or chattering
    estimate drops below the deadline within a few ticks of a raise and must persist again: its
    peaks never enter the sticky max. The first value (no deadline yet) is taken at once.
    """
    v, now = obs.speed_m_s, obs.now_s
    lead = cfg.arrival_radius_m
    horizon, length = geo["horizon"], geo["length"]
    own_epoch = now + horizon + (length - lead) / v
    base = xp.maximum(state.deadline_s, neighbour_max)
    above = own_epoch > base + cfg.raise_deadband_s
    cand = xp.maximum(base, xp.where(above, own_epoch, NEG_INF))
    need = v * (cand - now - horizon) + lead
    in_gap = geo["low"] & (geo["top"] + v * cfg.gap_tol_s < need) & (need < geo["gap_hi"])
    # A loop-sized raise must reach the whole team before anyone commits (it takes up to
    # settle_s to cross the graph): closer to the commit than that, part of the team would
    # arrive and the rest loop. Too late to take the team round: commit instead (stage 4).
    window = cfg.lock_T_s + cfg.settle_s + 2.0 * cfg.dt_s if cfg.lock_T_s > 0 else NEG_INF
    heard_before = state.heard_s < INF
    gap_too_late = in_gap & heard_before & (base - now < window)
    in_gap = in_gap & xp.logical_not(gap_too_late)
    own_epoch = xp.where(in_gap, now + horizon + (geo["gap_hi"] - lead) / v + 1e-6, own_epoch)
    # A locked UAV keeps its own epoch out (in the last instants the coast prediction can pass
    # the target and L jumps); it speaks again only once its deadline is ``unlock_s`` past.
    missed = state.locked & (now > state.lock_deadline_s + cfg.unlock_s)
    locked_prev = state.locked & xp.logical_not(missed)
    # A re-read pose (carried by its velocity, its heading not) is no evidence of being late:
    # under load each stale stretch raised the sticky deadline a little, and it never came down.
    over = (own_epoch > base + cfg.raise_deadband_s) & xp.logical_not(locked_prev)
    over = over & obs.fresh
    # Not over before, both are inf: the minima then start the stretch (since now, at this epoch).
    over_since = xp.where(over, xp.minimum(state.over_since_s, now), INF)
    over_min = xp.where(over, xp.minimum(state.over_min_s, own_epoch), INF)
    first = base == NEG_INF
    persistent = over & ((now - over_since >= cfg.raise_persist_s) | first)
    raised = xp.where(persistent, over_min, NEG_INF)  # the first value: over_min is this own epoch
    deadline = xp.maximum(base, raised)
    return {
        "deadline": deadline,
        "own_raise": xp.where(base > NEG_INF, xp.maximum(raised - base, 0.0), 0.0),
        "over_since": over_since,  # still over after a raise: a UAV that keeps falling behind raises at once
        "over_min": xp.where(persistent, INF, over_min),
        "gap_too_late": gap_too_late,
        "locked_prev": locked_prev,
        "heard_before": heard_before,
    }


def _commit(
    pred: dict, geo: dict, team: dict, obs: Obs, neighbour_max: Any, state: LawState, cfg: LawConfig, xp: Any
) -> dict:
    """Stage 4: commit (terminal lock) on the shared deadline, and whether a crossing counts.

    Once the team deadline is less than ``lock_T_s`` away (and the UAV is not late), it is
    frozen: no raise made or followed. The deadline is shared, so the team commits together.
    Never before the consensus has had time to bring the max from the far end of the graph
    (``settle_s`` after first hearing the team). Until a UAV has heard its team its deadline is
    only its own: no lock, no arrival. Once heard, always.
    """
    v, now, lead = obs.speed_m_s, obs.now_s, cfg.arrival_radius_m
    locked_prev, heard_before = team["locked_prev"], team["heard_before"]
    use = xp.where(locked_prev, state.lock_deadline_s, team["deadline"])
    to_go = pred["horizon"] + (geo["length"] - lead) / v
    slack = use - now - to_go  # > 0: early, must lose this much time
    heard = (neighbour_max > NEG_INF) | (not cfg.expect_peers) | heard_before
    heard_s = xp.where(heard & xp.logical_not(heard_before), now, state.heard_s)
    settled = now - heard_s >= cfg.settle_s
    due = ((use - now < cfg.lock_T_s) & (slack > -cfg.lock_slack_s)) if cfg.lock_T_s > 0 else False
    lock_now = (due | team["gap_too_late"]) & (xp.logical_not(locked_prev) & heard & settled)
    counts = ((use - now) <= (geo["length"] - lead) / v + cfg.count_tol_s) & (heard | locked_prev)
    return {
        "use": use,
        "slack": slack,
        "heard_s": heard_s,
        "locked": locked_prev | lock_now,
        "lock_deadline": xp.where(lock_now, use, state.lock_deadline_s),
        "counts": counts,
    }


def _steer(
    pred: dict, geo: dict, team: dict, com: dict, obs: Obs, state: LawState, cfg: LawConfig, rho: Any, xp: Any
) -> tuple[Any, Any, Any]:
    """Stage 5: the bearing p_d whose optimal path is the length left, and the yaw rate to hold it.

    omega = sat(omega_ff + k_eff * (phi - sigma * p_d)): the feed-forward equals omega* along the
    path, the P term opens the bearing of an early UAV. Four bounds:

    - *Committed* UAVs never stretch into the Schur gap and home along the optimal path.
    - *Only measurable slack is lost*: an early UAV opens its bearing once it is
      ``absorb_min_s`` early and keeps losing time until it is on time; below that it flies the
      optimal path (the bearing for a tiny excess length is a cube root: noise-driven chatter).
    - *Cliff guard*: on the low branch near p_b = asin(r / 2 rho) the bearing never opens
      further (the target would drop inside the turning circle: a forced loop).
    - *Holding pattern*: an early UAV loses time on a circle of ``loiter_radius_rho`` rho round
      its target, never by flying away: the bearing is capped at pi/2 (tangent) on the circle,
      less outside it (closing in), more inside. The cap falls away by itself when the length
      left fits a bearing below it: the UAV leaves the circle at the right moment.
    """
    v, wbar, now, hold = obs.speed_m_s, obs.wbar_rad_s, obs.now_s, pred["hold"]
    r, p, side, near, low = geo["r"], geo["p"], geo["side"], geo["near"], geo["low"]
    locked_prev = team["locked_prev"]
    need = v * (com["use"] - now - pred["horizon"] - cfg.margin_s) + cfg.arrival_radius_m
    need = xp.where(locked_prev & near, xp.minimum(need, geo["gap_lo"]), need)
    # Losing time starts only for slack above the pose's timing noise, and then goes on until the
    # UAV is on time: the bearing for an excess e is ~ e^(1/3), so +-1 mm of jitter about zero
    # (1-2 ms at these speeds) swung p_d between 0 and 0.05-0.08 rad, the yaw rate between 0 and
    # -wbar, tick after tick, on every UAV flying its optimal path (SITL).
    early_s = (need - geo["length"]) / v
    absorbing = xp.where(state.absorbing, early_s > 0.0, early_s > cfg.absorb_min_s)
    homing = locked_prev & (geo["length"] / v < cfg.home_T_s)
    optimal = homing | xp.logical_not(absorbing)
    need = xp.where(optimal, xp.minimum(need, geo["length"]), need)
    l_pi = length_behind(r, rho, xp)
    p_d = bearing_for_length(r, need, rho, state.p_guess, l_pi_m=l_pi, xp=xp)
    p_b = xp.arcsin(xp.clip(r / (2.0 * rho), 0.0, 1.0))
    cliff = low & (p_b - p < cfg.cliff_rad) & (need < geo["top"] + v * cfg.gap_tol_s)
    p_d = xp.where(cliff & (p < PI - p_b), xp.minimum(p_d, p), p_d)  # not on the high branch
    hold_r = cfg.loiter_radius_rho * rho
    p_cap = xp.clip(0.5 * PI + 0.5 * PI * (hold_r - r) / rho, 0.0, PI)
    capped = p_d > p_cap
    p_d = xp.where(capped, p_cap, p_d)
    reachable = (need < l_pi) | capped
    # The ramp is a gain too: homing, p_d is the predicted bearing itself and omega = wbar p_d /
    # width, 35 /s at wbar = 1.75 on a 0.05 rad ramp. Its slope is bounded as k_eff is (0.5 /
    # hold): at 20 Hz with jitter (holds of 50-110 ms) the unbounded ramp swung the yaw rate
    # between +-wbar round a 1 cm disc, and only the prediction's over-counted turn (see
    # ``_predict``) had damped it.
    width = cfg.ff_ramp_rad if cfg.dt_s <= 0.0 else xp.maximum(cfg.ff_ramp_rad, 2.0 * wbar * hold)
    ramp = xp.clip(p_d / width, 0.0, 1.0)
    omega_ff = xp.where(reachable, side * wbar * ramp, 0.0)
    k_eff = cfg.k_theta if cfg.dt_s <= 0.0 else xp.minimum(cfg.k_theta, 0.5 / hold)
    # The error is signed: the UAV aims at the bearing side * p_d. Written as side * (|phi| - p_d)
    # it has the wrong sign whenever phi is on the other side of a side kept by the hysteresis:
    # positive feedback until phi leaves the band, then a flip (SITL: +-0.7 rad/s bursts on
    # straight legs every second). Outside the band both forms are the same.
    omega_p = xp.clip(omega_ff + k_eff * wrap_pi(geo["phi"] - side * p_d, xp), -wbar, wbar)
    # The last metres: closer than the coast, the predicted pose is truncated (it must not fly
    # past the target) and the bearing loop steers on a pose the command cannot reach in time.
    # There the rate is the one whose lagged response passes through the target (``_last_metres``).
    last = optimal & xp.logical_not(geo["in_d"]) & pred["truncated"]
    if xp.any(last):  # only there (one UAV: most ticks skip it)
        u_last, ahead = _last_metres(pred, obs, wbar, xp)
        omega_p = xp.where(last & ahead, u_last, omega_p)
    return xp.where(geo["in_d"], -side * wbar, omega_p), p_d, absorbing


def _last_metres(pred: dict, obs: Obs, wbar: Any, xp: Any) -> tuple[Any, Any]:
    """The held yaw rate u whose lagged response takes the course through the target, from the
    filtered pose (small angles); and whether the target is ahead (where this holds).

    Over the time to go T = r / v the heading relative to the line of sight is -phi plus the
    turn; the rate is w_a for the dead time d, then u + (w_a - u) exp(-s' / tau). The lateral
    miss v (-phi T + int_0^T (T - s) rate(s) ds) is zero for
    u = (phi T - w_a (T^2 / 2 - B)) / B,  B = T'^2 / 2 - tau T' + tau^2 (1 - exp(-T' / tau)),
    T' = T - d: the zero-effort miss nulled by a constant command (for tau -> 0, u = 2 v phi / r,
    proportional navigation of gain 2). Once T' is shorter than a control period the command
    cannot act before the target: it holds the rate flown. (The optimal single-lag guidance
    gain, 3 and more, missed more 1 cm discs on the `px4` plant: 4 of 336 against 3.)
    """
    v = obs.speed_m_s
    r, phi = heading_to_target(pred["ex"], pred["ey"], pred["eth"], obs.xt_m, obs.yt_m, xp)
    t_go = r / v
    tau = xp.maximum(pred["lag"], 1e-3)
    t1 = xp.maximum(t_go - obs.dead_s, 0.0)
    b = 0.5 * t1 * t1 - tau * t1 + tau * tau * (1.0 - xp.exp(-t1 / tau))
    acts = t1 > pred["hold"]
    u = (phi * t_go - pred["w_a"] * (0.5 * t_go * t_go - b)) / xp.where(acts, xp.maximum(b, 1e-12), 1.0)
    return xp.clip(xp.where(acts, u, pred["w_a"]), -wbar, wbar), xp.abs(phi) < 0.5 * PI


def _monitor(team: dict, com: dict, obs: Obs, state: LawState, cfg: LawConfig, xp: Any) -> dict:
    """Convergence monitor: a team deadline that keeps receding is reported, not flown for ever.

    Over windows of ``converge_window_s``, the rise of the deadline is compared with the window:
    a converging team's deadline rises by a loop at most (a few s) and then holds; one that
    rises by most of the window keeps receding as fast as time passes (the team orbits).
    ``receding_s`` > 0 says so, with how much of it this UAV's own epoch raised
    (``receding_own_s``): the cause is here, or with the neighbours.
    """
    now, deadline = obs.now_s, team["deadline"]
    w = cfg.converge_window_s
    started = (state.watch_s > NEG_INF) & (state.watch_deadline_s > NEG_INF)
    own = state.own_raise_s + team["own_raise"]
    done = started & (now - state.watch_s >= w)
    rise = deadline - state.watch_deadline_s
    bad = (done & (rise > 0.8 * w)) if w > 0 else False
    settled = now - com["heard_s"] >= cfg.settle_s
    restart = (done | xp.logical_not(started)) & settled
    return {
        "watch_s": xp.where(restart, xp.where(deadline > NEG_INF, now, NEG_INF), state.watch_s),
        "watch_deadline_s": xp.where(restart, deadline, state.watch_deadline_s),
        "own_raise_s": xp.where(restart, 0.0, own),
        "receding_s": xp.where(bad, rise, xp.where(done, 0.0, state.receding_s)),
        "receding_own_s": xp.where(bad, own, xp.where(done, 0.0, state.receding_own_s)),
    }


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


BY_NEIGHBOURS = "raised by its neighbours"  # how a receding_cause ends when the cause is elsewhere


def receding_cause(receding_s: float, receding_own_s: float, window_s: float, steered_s: float = 0.0) -> str:
    """The one-line reason of a UAV whose monitor fired (``LawState.receding_s`` > 0).

    ``steered_s``: how long in that window the avoidance filter overrode the law's rate (the
    caller keeps it: the law does not know the filter). A deadline raised by a UAV that was
    being steered clear of its neighbours is the filter's doing, and the line says so."""
    who = (
        "raised by its own epoch (it cannot make the deadline)" if receding_own_s > 0.5 * receding_s else BY_NEIGHBOURS
    )
    line = f"not converging: the team deadline receded {receding_s:.1f} s in {window_s:g} s, {who}"
    if who != BY_NEIGHBOURS and steered_s > 0.0:
        line += f", steered clear of its neighbours for {steered_s:.1f} s of it"
    return line


LAWS = {"paper": paper_step, "robust": robust_step}


def step(obs: Obs, neighbour_max: Any, state: LawState, cfg: LawConfig) -> tuple[Any, Any, LawState, Any]:
    """Dispatch to the configured law."""
    return LAWS[cfg.law](obs, neighbour_max, state, cfg)
