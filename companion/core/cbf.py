"""Collision avoidance as a safety filter on the yaw rate: a collision-cone control barrier function.

Each UAV is a constant-speed, turn-rate-limited car (speed v, |omega| <= wbar). For a pair with
relative position p = p_j - p_i, relative velocity u = v_j - v_i and a safety distance r (two
disk radii, 2 r_c, plus a margin), the barrier is the squared miss distance over a horizon tau:

    t* = clip(-<p, u> / |u|^2, 0, tau),   m = p + u t*,   h = |m|^2 - r^2

h >= 0 says the pair, flying straight, will not come closer than r within tau seconds: the
collision cone of Chakravarthy & Ghose (1998) truncated at tau, as the velocity obstacles of
ORCA are (van den Berg et al. 2011), used as a control barrier function in the manner of Tayal
et al. ("Control barrier functions in dynamic UAVs for kinematic obstacle avoidance: a collision
cone approach", ACC 2024). Untruncated, the cone forbids pointing at anybody at any distance:
an early UAV could not turn into its holding circle beside a hovering one and flew off. h has
relative degree one in the turn rates: with a_i = omega_i v_i n_i (n_i the left normal of UAV
i's heading),

    dh/dt = 2 <m, u> + 2 t* <m, a_j - a_i>

and the barrier condition dh/dt >= -gamma h is linear in omega_i (the turn's effect weighed at
least ``min_lookahead_s`` ahead: at t* = 0 it would vanish). Each UAV enforces all of it
(ORCA's reciprocal halves fail as soon as the neighbour is held by a third UAV: measured, the
crossing missions came 2x closer):

    -2 t* v_i <m, n_i> omega_i >= -(2 <m, u> + gamma h)

and the filtered rate is the one closest to the law's among those that satisfy every
constraint and the rate limit: a one-dimensional QP solved exactly (an interval).

Right of way, deterministic, so that symmetric encounters do not deadlock. It decides only the
berth: the give-way UAV keeps 2 r_c + margin, the stand-on one only 2 r_c (:func:`stands_on`),
so it may close into the other's margin and so pushes it aside, and the promise (2 r_c) still
binds both. First by slack: where one of the pair has time to lose (the law has it losing time,
``yielding``, which each UAV says with its position) and the other has none, the one with none
stands on, whatever the geometry; its every swerve is late arrival, which raises the team's
deadline for all. Measured on 160 disturbed crossing missions (crossing6/10/20 x seeds 0-47,
``sim3_crossing`` x 0-15): all 160 whole instead of 159 (crossing20 seed 47: the team's slowest
UAV, pushed round by three early ones, looped and raised the deadline 8 s), the same 157 with
no pair under 2 r_c, the mean ratio 1.025 instead of 1.040 and the worst 1.21 instead of 1.30.
Where both or neither have time to lose, by the geometry, after the sea's rules:
- head-on and crossing: both give way, and where the constraint gives no direction (exactly
  head-on, the gradient vanishes) both turn right (clockwise), as ships do (COLREG rule 14);
- overtaking (the other is ahead within +-67.5 deg of our heading and we are behind it): the
  overtaker gives way, the overtaken stands on (rule 13). The overtaken one once ignored the
  pair altogether; an overtaker squeezed by a third UAV on its other side could not give way and
  closed to 0.66 m on it (crossing20 seed 1);
- abreast (the same way, neither overtaking): the one that has the other on its right gives
  way (rule 15), the other stands on. With equal berths a pair side by side, each wanting to
  turn towards a target beyond the other, was held parallel for ever (both at their barrier,
  straight ahead the rate closest to the law's);
- a neighbour that does not take part (arrived, hovering, stopped, withdrawn, or known only by a
  stale prediction) is an obstacle: we give way, with the margin widened by its age.

Dropping back (:func:`drop_back`), the one manoeuvre with a memory. Through a response lag of 0.2 s
the stand-on UAV's push no longer moves the give-way one aside: a pair abreast about 1 m apart,
each wanting to turn towards a target beyond the other, flew side by side for 17 s until one left
the arena (measured, ``sim3_crossing``). A barrier only says what not to do now, and a give-way UAV
that turned away only on the ticks its turn was forbidden alternated tick by tick, which through
the lag is flying straight on. So a give-way UAV going the same way as another (abreast with it on
its right, or overtaking it) within ``drop_back_m`` whose law's turn towards the other that pair's
constraint has forbidden for ``drop_back_after_s`` turns away at full rate, and keeps turning away
until it is behind the ones it turns from: while the UAV whose block started it, within the pair
test's reach, or any neighbour within ``drop_back_m`` on the side it turns from, is not yet a
safety distance ahead of it along its own heading (turning in, it would cut into the other's disc,
not cross its wake); then it flies the law again and crosses the other's wake, or, still beside it,
starts again. The wait keeps the passing blocks of a crossing from starting it (at once, the
six-UAV crossing mission took 1.57 x its lower bound; 1.05 after 0.2 s). Measured on the way there
(crossing missions of 6-20 UAVs): kept only for the neighbours within ``drop_back_m``, a give-way
UAV abreast of the one that blocked it stopped dropping back as soon as it was 1.6 m off, turned
in, was blocked again, and so wove beside it until the deadline receded (`not converging`,
crossing20 seed 22); kept for those on both sides, a UAV turned away into one on the other side,
flew straight for 12 s (the turn forbidden) and penned the team's slowest UAV in (crossing20 seed
1); kept for the one that started it alone, two crossing6 missions of 16 did not converge; ended
once the other had it in its stern sector (112.5 deg off its bow, still abreast), a pair after a
right-angle crossing flew on side by side 1 m apart (the tests). It is a nominal rate, not a
command: the constraints still bind it. The caller keeps the state (:class:`DropBack`); a caller
that keeps none gets the filter without it.

The horizon tau ends at the team's deadline (:func:`horizon`): the team stops there, and flown on
straight past their targets, two arriving UAVs look like a collision that will never happen.

Who swerves wide: a UAV with time to lose (the law has it in its holding pattern,
``yielding``) keeps ``yield_margin_m`` more from every cooperative neighbour, so it swerves
earlier and wider and the other, on the team's critical path, is pushed less. Measured without
it, on the six-UAV crossing mission: its slowest UAV, pushed round in the middle by the five
early ones, raised the deadline 0.03 s a tick for 2.5 s, and the deadline receded 18 s. The
wider berth needs no message (each knows its own slack); the right of way by slack needs the
other's, said with its position.

The neighbour's turn: its said turn rate omega_j (the companion says its yaw rate, measured
where the autopilot reports it: its course rate in a steady turn) enters dh/dt through a_j (the
``2 t* <m, a_j>`` term, weighed like the own turn at least ``min_lookahead_s`` ahead, moved to
the right-hand side), so a neighbour on its holding circle is seen turning round it, not flying
straight off it across the others' paths. Except abreast: there only a turn that tightens the
constraint counts. The give-way's turn away is its drop-back, which ends once it is behind; the
stand-on, counting on it, turned in and the two closed when it ended (the tests' abreast pair on
a 0.2 s lag: 0.79 m with the turn counted in full, 2 r_c or more with only the tightening part).
Measured on the kinematic simulator, 32 disturbed crossing missions (6, 10, 20 UAVs and
``sim3_crossing`` x 8 seeds): with straight-on neighbours assumed 25 arrived whole and 16 with
no pair under 2 r_c; with the said turns 25 and 19, and crossing10 in its own condition at
ratio 1.19 instead of 1.60.

The arena's walls (``walls_m``): each is the UAV's mirror image, an obstacle that flies the
UAV's reflected velocity (:func:`mirrors`), so the same barrier keeps half the safety distance
from the wall; where no rate meets every constraint the wall comes first (it
is always due: see "Limits"). Leaving the arena is a failure, and a swerve is where it would
start: a UAV that a neighbour pushes along a wall, or a roundabout's right turn taken beside
one (squeezed between a wall and a head-on neighbour, the turn took a UAV out to x = 6.1 m in
the tests).

Limits: a constant-speed vehicle cannot stop, and the rate limit bounds what it can do. Where
the constraints cannot all be met (``infeasible``) what decides is whether one of them is due:
the pair, flown straight, inside its safety distance within ``min_lookahead_s`` (the time a
turn needs to act; :func:`urgency`; a wall is always due), or one that leads: due that long
before the next one.

- Nothing due: the roundabout. Squeezed between neighbours on both sides (one pair's
  constraint asks for a turn left, another's for a turn right), the UAV turns right at full
  rate, as a tie does: in a symmetric crossing all of them are squeezed at once, and turning
  each the way that violates its constraints least turned two into each other (0.61 m through
  a 0.2 s response lag, 0.23 m at 0.3 s; the four of them all turning right make a roundabout
  and keep 1.11 m). Short only of rate (every constraint asks the same way), it turns at full
  rate that way (the least violation).
- Something due: the constraints are met one by one, the most urgent first, each narrowing the
  interval of rates, until one would empty it; the rate is the end of the interval nearest to
  that one. The roundabout alone let a far neighbour decide: an urgent pair short of rate (turn
  left at full rate), and a far one at the edge of the pair test, satisfied straight on, entering
  and leaving the set tick by tick; each time it made the UAV "squeezed", and the turn flipped
  between full left and full right, which through a 0.2 s lag is flying straight on (crossing6
  seed 12: two UAVs at 0.06 m; 1.02 m now). Met most urgent first everywhere, the far ones
  decided too little: a UAV between two neighbours both about 2 s off turned against the law
  and the roundabout towards the one a tenth of a second nearer, and the crossings cost time
  (128 six-UAV crossing missions: 65 met every figure instead of 81, against 88 with the
  two cases). The one that leads is met first too: squeezed between a neighbour 1.2 s off and
  another 2.0 s off, a UAV turned right round the roundabout, against the nearer one, for the
  0.66 s until that one was due, and then no rate kept the pair apart (crossing6 seed 13:
  0.88 m; 1.10 m now). A turn's time is what it takes to meet one before the other matters.

From far enough apart (each needs about sqrt(2 rho r + r^2) to turn clear) a pair always can;
packed tighter, no filter can promise it.

Pure and vectorised: one UAV with a few neighbours on the companion, N UAVs with K neighbour
slots each in the simulator, the same function.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from companion.core import xp

OVERTAKE_COS = math.cos(math.radians(67.5))  # COLREG's overtaking sector: 22.5 deg abaft the beam
TIE_TOL = 0.05  # |gradient| below this fraction of |q| v: no direction of its own, turn right


@dataclass(frozen=True)
class CbfConfig:
    """Tuning of the filter (all in SI units; defaults for quadrotors at 0.5-2 m/s)."""

    gamma_per_s: float = 1.0  # how fast h [m^2] may fall towards 0, per second (larger: later, harder swerves)
    margin_m: float = 0.1  # added to 2 r_c: the sampled loop and the response lag eat into it
    stale_after_s: float = 0.5  # a neighbour's state older than this is a prediction: an obstacle
    stale_growth_m_s: float = 1.0  # and the margin grows by (age - stale_after_s) x this
    range_s: float = 2.0  # tau: the horizon of the miss distance (pairs that could meet within it)
    min_lookahead_s: float = 0.5  # the time a turn needs to act: its effect on the miss distance is weighed at least
    # this far ahead, and where the constraints conflict, one due sooner is met first (module docstring, "Limits")
    drop_back_m: float = 1.6  # a give-way UAV (same way) closer than this, held off its turn, drops back (0: never)
    drop_back_after_s: float = 0.2  # ... once held off this long without a break
    yield_margin_m: float = 0.2  # added to the margin of a UAV with time to lose (see "Who swerves wide")


def _encounter(
    px: np.ndarray, py: np.ndarray, heading_i: np.ndarray, heading_j: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(overtaking, overtaken, abreast, j on i's left) for ``p = p_j - p_i`` and the two headings.

    Overtaking: j is ahead of i within +-67.5 deg of i's heading, i behind j likewise, the two
    going the same way; overtaken the mirror. Any other pair going the same way is abreast.
    """
    d = np.hypot(px, py) + 1e-12
    ci, si = np.cos(heading_i), np.sin(heading_i)
    cj, sj = np.cos(heading_j), np.sin(heading_j)
    along_i, along_j = (px * ci + py * si) / d, (px * cj + py * sj) / d
    same_way = ci * cj + si * sj > OVERTAKE_COS
    overtaking = (along_i > OVERTAKE_COS) & (along_j > OVERTAKE_COS) & same_way
    # the mirror: j is in i's stern sector and i in j's bow sector. (Read as "j a hair behind",
    # two UAVs abreast were each the other's overtaken one: both stood on and flew into each other.)
    overtaken = (-along_i > OVERTAKE_COS) & (-along_j > OVERTAKE_COS) & same_way
    abreast = same_way & ~overtaking & ~overtaken
    return overtaking, overtaken, abreast, ci * py - si * px > 0.0


def stands_on(
    px: np.ndarray,
    py: np.ndarray,
    heading_i: np.ndarray,
    heading_j: np.ndarray,
    cooperative: np.ndarray,
    encounter: tuple[np.ndarray, ...] | None = None,
    yielding_i: np.ndarray | None = None,
    yielding_j: np.ndarray | None = None,
) -> np.ndarray:
    """True where this UAV stands on (keeps only 2 r_c; module docstring, "Right of way"): the
    other has time to lose and this one has none; or, where both or neither have, by the
    geometry: it is being overtaken, or abreast with the other on its left (the other, which has
    this one on its right, gives way).

    ``px, py`` = p_j - p_i (N, K); headings of i (N, 1) and j (N, K); ``cooperative`` (N, K): the
    neighbour runs the same filter now; ``encounter``: :func:`_encounter` of these, if the caller
    has it already; ``yielding_i`` (N,), ``yielding_j`` (N, K): who has time to lose (None: the
    geometry alone).
    """
    _, overtaken, abreast, j_on_left = encounter or _encounter(px, py, heading_i, heading_j)
    geometry = cooperative & ((abreast & j_on_left) | overtaken)
    if yielding_i is None or yielding_j is None:
        return geometry
    yj = np.asarray(yielding_j, bool)
    return np.where(cooperative & (np.asarray(yielding_i, bool)[:, None] != yj), yj, geometry)


def constraints(
    x_m: np.ndarray,
    y_m: np.ndarray,
    theta_rad: np.ndarray,
    speed_m_s: np.ndarray,
    ox_m: np.ndarray,
    oy_m: np.ndarray,
    ovx_m_s: np.ndarray,
    ovy_m_s: np.ndarray,
    safety_m: np.ndarray,
    valid: np.ndarray,
    cfg: CbfConfig,
    horizon_s: np.ndarray | None = None,
    omega_j_rad_s: np.ndarray | None = None,
    abreast: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The barrier constraints a omega_i >= b for each UAV (N) and neighbour slot (K).

    ``horizon_s`` (N,): how far ahead the pair's straight flight is looked at, at most
    ``cfg.range_s`` (see :func:`horizon`). ``omega_j_rad_s`` (N, K): the neighbours' course
    rates as they said them (None: all 0, straight on), counted in full except for ``abreast``
    pairs, where only a turn that tightens the constraint counts (module docstring, "The
    neighbour's turn"). Returns ``a, b, h`` (N, K); a slot that does not constrain has a = 0,
    b = -inf.
    """
    x, y, th, v = (np.asarray(z, float)[:, None] for z in (x_m, y_m, theta_rad, speed_m_s))
    vx, vy = v * np.cos(th), v * np.sin(th)
    px, py = ox_m - x, oy_m - y
    ux, uy = ovx_m_s - vx, ovy_m_s - vy
    u2 = np.maximum(ux * ux + uy * uy, 1e-12)
    tau = cfg.range_s if horizon_s is None else np.asarray(horizon_s, float)[:, None]
    t_star = xp.array.clip(-(px * ux + py * uy) / u2, 0.0, tau)  # closest approach, within the horizon
    mx, my = px + ux * t_star, py + uy * t_star
    h = mx * mx + my * my - safety_m * safety_m
    # dh/dt = 2 <m, u> + 2 t* <m, a_j - a_i>, a_i = omega_i v_i n_i
    nix, niy = -np.sin(th), np.cos(th)
    # A pair at its closest now (t* = 0: abreast, or just past) has a miss distance that turning
    # cannot change at first order: the constraint lost its direction and two UAVs abreast, each
    # turning towards a target beyond the other, closed to 0.83 m (tests/test_avoidance.py).
    # Weighed at least ``min_lookahead_s`` ahead, turning away from the other counts.
    t_grad = np.maximum(t_star, cfg.min_lookahead_s)
    a = -2.0 * t_grad * (mx * nix + my * niy) * v
    b = -(2.0 * (mx * ux + my * uy) + cfg.gamma_per_s * h)
    if omega_j_rad_s is not None:  # + 2 t <m, a_j>, a_j = omega_j v_j n_j, to the right-hand side
        turn_j = -2.0 * t_grad * omega_j_rad_s * (my * ovx_m_s - mx * ovy_m_s)
        if abreast is not None:
            turn_j = np.where(abreast, np.maximum(turn_j, 0.0), turn_j)
        b = b + turn_j
    # no direction of its own (exactly head-on or exactly overtaking): turn right
    scale = 2.0 * t_grad * safety_m * v
    tie = np.abs(a) < TIE_TOL * scale
    a = np.where(tie, -TIE_TOL * scale, a)
    near = px * px + py * py <= (safety_m + np.sqrt(u2) * tau) ** 2
    on = valid & near
    return np.where(on, a, 0.0), np.where(on, b, -np.inf), np.where(on, h, np.inf)


def urgency(px: np.ndarray, py: np.ndarray, ux: np.ndarray, uy: np.ndarray, safety_m: np.ndarray) -> np.ndarray:
    """How soon each pair, flown straight, comes within ``safety_m``: (|p| - r) / closing speed [s]
    (0 inside it, inf for a pair that is not closing). ``p = p_j - p_i``, ``u = v_j - v_i`` (N, K).

    Decides, where the constraints conflict, whether one of them must be met first (module
    docstring, "Limits").
    """
    d = np.hypot(px, py)
    closing = -(px * ux + py * uy) / np.maximum(d, 1e-12)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.maximum(d - safety_m, 0.0) / closing
    return np.where(closing > 1e-3, t, np.inf)


def solve(
    omega_nom: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    wbar: np.ndarray,
    urgency: np.ndarray | None = None,
    due_s: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The rate closest to ``omega_nom`` with a omega >= b for every slot and |omega| <= wbar.

    Exact for this one-dimensional QP: the feasible set is an interval. Where it is empty
    (``infeasible``; module docstring, "Limits") and some constraint is due within ``due_s``
    (``urgency`` (N, K) [s], :func:`urgency`; the walls' -inf), or due ``due_s`` before the
    next one, the constraints are met one by one, the most urgent first, each narrowing the
    interval, until one would empty it: the rate is then the end of the interval nearest to
    that one. Where none is due so soon (or
    ``urgency`` is None): squeezed, the constraints themselves conflict (one neighbour needs a
    turn left, another a turn right): right at full rate, the roundabout; otherwise only the
    rate limit is short: the rate limit that violates the constraints least (right on a tie).
    Returns ``(omega, infeasible)``.
    """
    wbar = np.asarray(wbar, float) * np.ones(a.shape[0])
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = b / a
    lo_c = np.max(np.where(a > 0, ratio, -np.inf), axis=1)  # the constraints' own interval
    hi_c = np.min(np.where(a < 0, ratio, np.inf), axis=1)
    lo, hi = np.maximum(lo_c, -wbar), np.minimum(hi_c, wbar)
    flat_bad = np.any((a == 0) & (b > 0), axis=1)  # a constraint no turn can help (counted only)
    ok = lo <= hi
    bad = np.flatnonzero(~ok)
    if bad.size:  # a few rows, a few slots each
        u = None if urgency is None else np.asarray(urgency, float)[bad]
        lo[bad], hi[bad] = _fallback(a[bad], b[bad], ratio[bad], wbar[bad], lo_c[bad] > hi_c[bad], u, due_s)
    omega = np.clip(np.asarray(omega_nom, float), lo, hi)
    return omega, ~ok | flat_bad


def _fallback(
    a: np.ndarray,
    b: np.ndarray,
    ratio: np.ndarray,
    wbar: np.ndarray,
    squeezed: np.ndarray,
    urgency: np.ndarray | None,
    due_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`solve`'s rates where no rate meets every constraint, as an interval ``(lo, hi)`` per row
    (the rows :func:`solve` passes: ``squeezed`` where the constraints themselves conflict)."""
    live = np.isfinite(b) & (a != 0.0)
    m = a.shape[0]
    # the roundabout: squeezed, right at full rate; short only of rate, the least violation
    left = np.where(live, a * wbar[:, None] - b, np.inf).min(axis=1)
    right = np.where(live, -a * wbar[:, None] - b, np.inf).min(axis=1)
    w = np.where(squeezed | (left <= right), -wbar, wbar)
    if urgency is None:
        return w, w
    u = np.where(live, urgency, np.inf)
    order = np.argsort(u, axis=1, kind="stable")  # the most urgent first
    ranked = np.take_along_axis(u, order, axis=1)
    first = ranked[:, 0]
    then = ranked[:, 1] if u.shape[1] > 1 else np.full(m, np.inf)
    due = (first <= due_s) | (np.isfinite(first) & (then >= first + due_s))  # due, or leads by a turn's time
    if not due.any():
        return w, w
    # each constraint, in that order, narrows the interval until one would empty it
    lo, hi, stop = -wbar.copy(), wbar.copy(), np.zeros(m, bool)
    idx = np.arange(m)
    for c in range(a.shape[1]):
        k = order[:, c]
        ak, rk = a[idx, k], ratio[idx, k]
        on = live[idx, k] & ~stop
        nl = np.where(on & (ak > 0), np.maximum(lo, rk), lo)
        nh = np.where(on & (ak < 0), np.minimum(hi, rk), hi)
        empty = on & (nl > nh)
        end = np.where(ak > 0, hi, lo)  # the end nearest to the constraint that would empty it
        lo, hi = np.where(empty, end, nl), np.where(empty, end, nh)
        stop |= empty
        if stop.all():  # every row has its rate: the rest cannot change it
            break
    return np.where(due, lo, w), np.where(due, hi, w)


def horizon(time_to_deadline_s: np.ndarray, cfg: CbfConfig) -> np.ndarray:
    """The look-ahead of the miss distance: ``cfg.range_s``, cut to the time left to the deadline.

    The team stops at its targets at the deadline (each holds, then lands). Flown on straight past
    it, two UAVs arriving at targets a few metres apart look like a collision a second later, and
    the filter turned one off its final approach (measured in SITL: it missed its 5 cm disc and
    flew a second lap). Past the deadline (late, or no deadline yet) the whole range applies.
    """
    t = np.asarray(time_to_deadline_s, float)
    return np.where(t > 0.0, np.minimum(t, cfg.range_s), cfg.range_s)


class Filtered(NamedTuple):
    """What :func:`filter_rate` returns, each (N,)."""

    omega: np.ndarray  # the safe yaw rate [rad/s]
    active: np.ndarray  # the filter changed the law's rate
    infeasible: np.ndarray  # no rate met every constraint: full rate, the least violating way
    drop_back: DropBack  # the drop-back's state, for the next tick


@dataclass(frozen=True)
class DropBack:
    """The drop-back's state (:func:`drop_back`), one entry per UAV, kept by the filter's caller."""

    sign: np.ndarray  # the turn away: +1 left, -1 right, 0 not dropping back
    partner: np.ndarray  # the caller's id of the UAV whose block started it (-1: none); for reports
    held_s: np.ndarray  # how long the law's turn has been held off so, without a break [s]

    @staticmethod
    def none(n: int) -> DropBack:
        return DropBack(np.zeros(n), np.full(n, -1, int), np.zeros(n))


def drop_back(
    state: DropBack,
    ids: np.ndarray,
    omega_nom: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    px: np.ndarray,
    py: np.ndarray,
    heading_j: np.ndarray,
    gives_way: np.ndarray,
    j_left: np.ndarray,
    cooperative: np.ndarray,
    wbar_rad_s: np.ndarray,
    cfg: CbfConfig,
    period_s: float,
    safety_m: np.ndarray,
) -> tuple[np.ndarray, DropBack]:
    """The drop-back manoeuvre (module docstring): ``(nominal rate, new state)``.

    ``state``: as this function last returned it; ``ids`` (N, K): the caller's id of the UAV in
    each neighbour slot (named in the state); ``a, b`` (N, K) the pair constraints of
    :func:`constraints`; ``gives_way`` (N, K) the pairs going the same way where this UAV gives way
    (where it does not stand on, :func:`stands_on`), ``j_left`` (N, K) from
    :func:`_encounter`; ``period_s`` the time since the last call; ``safety_m`` (N, K) the pairs'
    safety distances; the rest as in :func:`stands_on`. A UAV starts where such a neighbour within
    ``cfg.drop_back_m`` has forbidden the law's turn towards it (``a omega_nom < b``) for
    ``cfg.drop_back_after_s`` without a break (the nearest such one, the partner, names the
    direction, away from it), and keeps turning while the partner, within the pair test's reach
    (its constraint on), or any cooperative neighbour within ``cfg.drop_back_m`` on the side it
    turns from, is not yet its safety distance ahead of it along its own heading (``<p_j - p_i,
    h_j> < safety_m``). Where it has a sign, the nominal is the full rate that way.
    """
    dist = np.hypot(px, py)
    close = cooperative & (dist < cfg.drop_back_m)
    toward = np.where(j_left, 1.0, -1.0)  # the turn towards j
    nom = np.asarray(omega_nom, float)
    blocked = close & gives_way & (toward * nom[:, None] > 0.0) & (a * nom[:, None] < b)
    first = np.argmin(np.where(blocked, dist, np.inf), axis=1)[:, None]
    # not yet behind j: less than j's berth behind it along j's heading (turning in, it would cut
    # into j's disc, not cross its wake)
    not_behind = px * np.cos(heading_j) + py * np.sin(heading_j) < safety_m
    partner = cooperative & (ids == state.partner[:, None]) & np.isfinite(b)  # within the pair test's reach
    turned_from = np.where(j_left, state.sign[:, None] < 0.0, state.sign[:, None] > 0.0)
    keep = (state.sign != 0.0) & (((close & turned_from) | partner) & not_behind).any(axis=1)
    held = np.where(~keep & blocked.any(axis=1), state.held_s + period_s, 0.0)
    starts = held >= cfg.drop_back_after_s - 1e-9
    held = np.where(starts, 0.0, held)
    sign = np.where(keep, state.sign, np.where(starts, -np.take_along_axis(toward, first, axis=1)[:, 0], 0.0))
    partner = np.where(keep, state.partner, np.where(starts, np.take_along_axis(ids, first, axis=1)[:, 0], -1))
    return np.where(sign != 0.0, sign * np.asarray(wbar_rad_s, float), nom), DropBack(sign, partner, held)


def filter_rate(
    omega_nom: np.ndarray,
    x_m: np.ndarray,
    y_m: np.ndarray,
    theta_rad: np.ndarray,
    speed_m_s: np.ndarray,
    wbar_rad_s: np.ndarray,
    ox_m: np.ndarray,
    oy_m: np.ndarray,
    ovx_m_s: np.ndarray,
    ovy_m_s: np.ndarray,
    valid: np.ndarray,
    cooperative: np.ndarray,
    age_s: np.ndarray,
    disk_radius_m: float,
    cfg: CbfConfig = CbfConfig(),
    horizon_s: np.ndarray | None = None,
    drop_back_state: DropBack | None = None,
    ids: np.ndarray | None = None,
    period_s: float = 0.02,
    yielding: np.ndarray | None = None,
    omega_j_rad_s: np.ndarray | None = None,
    walls_m: tuple[float, float, float, float] | None = None,
    yielding_j: np.ndarray | None = None,
) -> Filtered:
    """The law's yaw rate, made safe. All neighbour arrays (N, K): positions and ENU velocities
    predicted to now, ``valid`` slots, ``cooperative`` (runs this filter now), ``age_s`` of the
    prediction; ``horizon_s`` (N,) from :func:`horizon` (None: ``cfg.range_s``);
    ``drop_back_state``: the state :func:`drop_back` returned last tick (None: no drop-back) and
    ``ids`` (N, K) the caller's id of the UAV in each slot (None: the slot's index), ``period_s``
    the time since the last call; ``yielding`` (N,) the UAVs with time to lose (the law's
    holding pattern: ``LawState.absorbing``), which keep ``cfg.yield_margin_m`` more from
    cooperative neighbours (None: none), and ``yielding_j`` (N, K) the neighbours' (as they said
    it; None: the right of way by geometry alone); ``omega_j_rad_s`` (N, K) the neighbours' said course
    rates, used for the cooperative ones (None: each assumed to fly straight on); ``walls_m``
    the arena (x min, x max, y min, y max; None: none), each wall a neighbour (:func:`mirrors`).
    Three stages: the pair constraints, the drop-back's nominal, the QP.
    """
    wall = None
    if walls_m is not None:  # four more slots: the walls' images, obstacles that take no share
        n, k = len(np.atleast_1d(x_m)), np.shape(ox_m)[1]
        wx, wy, wvx, wvy, w_valid = mirrors(x_m, y_m, theta_rad, speed_m_s, walls_m)
        cat = lambda a, b: np.concatenate([np.broadcast_to(a, (n, k)), b], axis=1)  # noqa: E731
        ox_m, oy_m, ovx_m_s, ovy_m_s, valid = (
            cat(a, b) for a, b in zip((ox_m, oy_m, ovx_m_s, ovy_m_s, valid), (wx, wy, wvx, wvy, w_valid), strict=True)
        )
        cooperative, age_s = cat(cooperative, np.zeros((n, 4), bool)), cat(age_s, np.zeros((n, 4)))
        ids = cat(np.broadcast_to(np.arange(k), (n, k)) if ids is None else ids, np.full((n, 4), -1))
        omega_j_rad_s = None if omega_j_rad_s is None else cat(omega_j_rad_s, np.zeros((n, 4)))
        yielding_j = None if yielding_j is None else cat(yielding_j, np.zeros((n, 4), bool))
        wall = np.zeros((n, k + 4), bool)
        wall[:, k:] = True
    omega_nom = np.asarray(omega_nom, float)
    th_i = np.asarray(theta_rad, float)[:, None]
    heading_j = np.arctan2(ovy_m_s, ovx_m_s)
    moving = np.hypot(ovx_m_s, ovy_m_s) > 0.05
    coop = cooperative & moving & (age_s < cfg.stale_after_s)
    px, py = ox_m - np.asarray(x_m)[:, None], oy_m - np.asarray(y_m)[:, None]
    enc = _encounter(px, py, th_i, heading_j)  # classified once: the stand-on, the drop-back
    overtaking, overtaken, abreast, j_left = enc
    stand = stands_on(px, py, th_i, heading_j, coop, enc, yielding, yielding_j)
    safety = 2.0 * disk_radius_m + cfg.margin_m + cfg.stale_growth_m_s * np.maximum(age_s - cfg.stale_after_s, 0.0)
    safety = np.where(stand, 2.0 * disk_radius_m, safety)
    if yielding is not None:  # time to lose: a wider berth (module docstring, "Who swerves wide")
        safety = safety + np.where(np.asarray(yielding, bool)[:, None] & coop, cfg.yield_margin_m, 0.0)
    turn_j = None if omega_j_rad_s is None else np.where(coop, omega_j_rad_s, 0.0)
    a, b, _ = constraints(
        x_m,
        y_m,
        theta_rad,
        speed_m_s,
        ox_m,
        oy_m,
        ovx_m_s,
        ovy_m_s,
        safety,
        valid,
        cfg,
        horizon_s,
        turn_j,
        abreast,
    )
    law = omega_nom
    state = DropBack.none(len(omega_nom))
    if drop_back_state is not None and cfg.drop_back_m > 0.0:
        ids = np.broadcast_to(np.arange(a.shape[1]), a.shape) if ids is None else np.asarray(ids)
        omega_nom, state = drop_back(
            drop_back_state,
            ids,
            omega_nom,
            a,
            b,
            px,
            py,
            heading_j,
            (overtaking | overtaken | abreast) & ~stand,  # the same way, and this one gives way
            j_left,
            coop & valid,
            wbar_rad_s,
            cfg,
            period_s,
            safety,
        )
    v_i = np.asarray(speed_m_s, float)[:, None]
    urgent = urgency(px, py, ovx_m_s - v_i * np.cos(th_i), ovy_m_s - v_i * np.sin(th_i), safety)
    if wall is not None:  # the walls come first: leaving the arena is a failure
        urgent = np.where(wall, -np.inf, urgent)
    omega, infeasible = solve(omega_nom, a, b, wbar_rad_s, urgent, cfg.min_lookahead_s)
    return Filtered(omega, np.abs(omega - law) > 1e-9, infeasible, state)


def mirrors(
    x_m: np.ndarray, y_m: np.ndarray, theta_rad: np.ndarray, speed_m_s: np.ndarray, walls_m: tuple
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each UAV's mirror images in the arena's four walls (x min, x max, y min, y max), as four
    neighbour slots: ``(x, y, vx, vy, valid)``, (N, 4); an infinite wall gives no image.

    An image flies the UAV's reflected velocity, so the pair's miss distance is twice the UAV's
    distance to the wall: the barrier that keeps 2 r_c + margin from a neighbour keeps half that
    from the wall, with the same horizon and limits. The image is not cooperative: the UAV
    always gives way to it. Without it the filter knows only
    neighbours, and a swerve beside a wall (a neighbour's push, a roundabout's turn right) takes
    the UAV out of the arena.
    """
    x, y = np.asarray(x_m, float), np.asarray(y_m, float)
    ones = np.ones(x.shape[0])
    vx = np.asarray(speed_m_s, float) * np.cos(theta_rad) * ones
    vy = np.asarray(speed_m_s, float) * np.sin(theta_rad) * ones
    x_lo, x_hi, y_lo, y_hi = walls_m
    wx = np.stack([2.0 * x_lo - x, 2.0 * x_hi - x, x, x], axis=1)
    wy = np.stack([y, y, 2.0 * y_lo - y, 2.0 * y_hi - y], axis=1)
    valid = np.isfinite(wx) & np.isfinite(wy)
    wvx = np.stack([-vx, -vx, vx, vx], axis=1)
    wvy = np.stack([vy, vy, -vy, -vy], axis=1)
    return np.where(valid, wx, 0.0), np.where(valid, wy, 0.0), wvx, wvy, valid


def slots(n: int, i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Neighbour slots from undirected pairs: ``(idx, valid)``, (N, K), idx[a, k] the k-th neighbour of a.

    The simulator finds the pairs within range (:func:`companion.core.metrics.close_pairs`) and
    gathers every neighbour array with ``idx``; the companion builds its single row from its peers.
    """
    src = np.concatenate([i, j]).astype(int)
    dst = np.concatenate([j, i]).astype(int)
    if src.size == 0:
        return np.zeros((n, 1), int), np.zeros((n, 1), bool)
    order = np.argsort(src, kind="stable")
    src, dst = src[order], dst[order]
    counts = np.bincount(src, minlength=n)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rank = np.arange(src.size) - start[src]
    k = int(counts.max())
    idx = np.zeros((n, k), int)
    valid = np.zeros((n, k), bool)
    idx[src, rank] = dst
    valid[src, rank] = True
    return idx, valid
