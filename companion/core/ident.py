"""Online identification of the turn response: what the vehicle does with the yaw rate it is told.

The law steers the *course* (the direction of travel) with a commanded yaw rate. Between the
two lie the autopilot's yaw-rate loop and, on a multicopter, its velocity loop (the velocity
vector follows the nose); neither is known to the user, neither is first order, and both change
with battery and wind. The law needs only a first-order-plus-dead-time (FOPDT) summary of it,
``course rate = lag(tau_s) of the command, delayed by dead_s``, to predict where its commands
start to act and to bound its gain.

Method: an output-error model bank. Each candidate (tau, dead) on a fixed grid is driven by the
commands alone (never by the measurements, so measurement noise does not bias it) and predicts
the course change of every control period; each candidate's squared prediction error is summed
with a forgetting factor. The estimate is the candidate of least error, refined between grid
points by a parabola. Two rules keep it honest:

- *Only excitation teaches.* A period in which the candidates' predictions agree (a steady
  turn, a straight line) says nothing about the lag; it neither adds error nor forgets old
  evidence, so what a turn taught survives a long straight.
- *The prior decides a tie.* The belief (``[vehicle]``, or the default) enters as a penalty
  proportional to the best candidate's own error: with no evidence the prior wins, with clear
  evidence the data does.

Inputs: the measured course (rad, any frame, the law's ENU), the command that was held over the
period ending now (rad/s), the period (s). Units in names. Arrays of N UAVs (numpy only: the bank
is N x candidates; the companion calls it with N = 1). A candidate with dead time d is the
zero-dead-time candidate of its lag delayed by d periods, so only the lags are stepped and
their last predictions kept (:class:`IdentState`); the bank's arithmetic is N x lags, its
scoring N x lags x dead times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

TAUS_S = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.6, 0.7, 0.8, 1.0, 1.2)
DEAD_TICKS = (0, 1, 2, 3, 4, 5, 6)


@dataclass(frozen=True)
class IdentConfig:
    """How the turn response is identified."""

    dt_s: float = 0.02  # the control period the bank is stepped at
    prior_lag_s: float = 0.3  # belief before any evidence
    prior_dead_s: float = 0.0
    memory_s: float = 8.0  # forgetting time constant, counted over excited periods only
    prior_weight: float = 0.05  # penalty per (log-lag unit)^2, relative to the best error
    excitation_rad: float = 2e-4  # candidates disagreeing by less than this per period: no evidence
    min_evidence: int = 1  # the prior stands until this many excited periods


@dataclass
class IdentState:
    """The model bank of N UAVs (arrays).

    A candidate with dead time d is the zero-dead-time candidate of the same lag delayed by d
    periods (both start at rest), so only the T zero-dead-time filters are stepped and their
    last D predictions kept in a ring: the bank's cost is N x D x T, its arithmetic N x T.
    """

    rate: np.ndarray  # (N, T) each lag's modelled course rate, no dead time [rad/s]
    past: tuple[np.ndarray, ...]  # ring of D slots (N, T): the last D periods' predicted course changes [rad]
    head: int  # the ring slot of the newest period
    span: tuple[tuple[np.ndarray, np.ndarray], ...]  # per slot (N,) the least and greatest change over the lags
    cost: np.ndarray  # (N, D, T) forgotten sum of squared course errors per (dead time, lag) [rad^2]
    course_prev: np.ndarray  # (N,) last measured course [rad] (NaN: none yet)
    lag_s: np.ndarray  # (N,) current estimate of tau
    dead_s: np.ndarray  # (N,) current estimate of the dead time
    evidence: np.ndarray  # (N,) excited periods seen

    @staticmethod
    def initial(n: int, cfg: IdentConfig) -> IdentState:
        t, d = len(TAUS_S), len(DEAD_TICKS)
        return IdentState(
            rate=np.zeros((n, t)),
            past=tuple(np.zeros((n, t)) for _ in range(d)),
            head=0,
            span=tuple((np.zeros(n), np.zeros(n)) for _ in range(d)),
            cost=np.zeros((n, d, t)),
            course_prev=np.full(n, np.nan),
            lag_s=np.full(n, cfg.prior_lag_s),
            dead_s=np.full(n, cfg.prior_dead_s),
            evidence=np.zeros(n, dtype=np.int64),
        )


TAUS = np.asarray(TAUS_S)
assert DEAD_TICKS == tuple(range(len(DEAD_TICKS)))  # the command history is indexed by dead ticks


@lru_cache(maxsize=8)
def _penalty(cfg: IdentConfig) -> np.ndarray:
    """(D, T) prior penalty shape: squared log distance of the lag, dead time in lag units."""
    eps = 0.05
    taus = TAUS[None, :]
    dead = np.asarray(DEAD_TICKS)[:, None] * cfg.dt_s
    lag_term = np.log((taus + eps) / (cfg.prior_lag_s + eps)) ** 2
    dead_term = np.log((dead + eps) / (cfg.prior_dead_s + eps)) ** 2
    return lag_term + 0.5 * dead_term


@lru_cache(maxsize=8)
def _decay(dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(1, T) per-period decay of each lag (0 for tau = 0), and its integral over the period."""
    a = np.exp(-dt_s / np.maximum(TAUS, 1e-9))
    keep = np.where(TAUS > 0, TAUS * (1.0 - a), 0.0)
    return a[None, :], keep[None, :]


@lru_cache(maxsize=len(DEAD_TICKS))
def _order(head: int) -> tuple[int, ...]:
    """Ring slots by dead time: the slot of the period d ticks ago, for d = 0 .. D - 1."""
    return tuple((head - d) % len(DEAD_TICKS) for d in DEAD_TICKS)


MAX_GAP_PERIODS = 25  # a late tick steps the models through at most this many periods


def update(
    state: IdentState,
    course_rad: np.ndarray,
    omega_held: np.ndarray,
    cfg: IdentConfig,
    fresh: bool = True,
    periods: int = 1,
) -> IdentState:
    """One control period: the course measured now, the command held over the period that ended.

    ``fresh`` False: the pose is the sample an earlier tick already had (a loaded machine, a slow
    link). The models still step with the command, but nothing is scored, here nor on the next
    fresh sample (its change would span two periods): a repeated sample reads as "the course
    stopped" and taught a 0.06 s lag in SITL under load.

    ``periods`` > 1: the tick came late, that many periods after the last (the loop stalled).
    The command was held all along, so the models step through every period, and the course
    change, which spans them all, is not scored: read as one period it is several times what
    any slow candidate predicts, and taught 0.07 s for a 0.2 s loop after a 0.1 s stall.
    """
    if periods > 1:
        for _ in range(min(periods, MAX_GAP_PERIODS) - 1):
            state = update(state, course_rad, omega_held, cfg, fresh=False)
        fresh = False
    dt = cfg.dt_s
    a, keep = _decay(dt)
    u = np.asarray(omega_held, dtype=float)[:, None]  # (N, 1) the command held over the period
    w_u = state.rate - u
    step = w_u * keep
    step += u * dt  # (N, T) each lag's course change over the period, no dead time
    rate = w_u
    rate *= a
    rate += u
    head = (state.head + 1) % len(DEAD_TICKS)
    past = (*state.past[:head], step, *state.past[head + 1 :])  # the oldest slot gives way (no copy)
    span = (*state.span[:head], (step.min(axis=1), step.max(axis=1)), *state.span[head + 1 :])
    course = np.asarray(course_rad, dtype=float)
    if not fresh:
        course = np.full_like(course, np.nan)
    seen = np.isfinite(state.course_prev) & np.isfinite(course)
    if not seen.any():  # nothing to score: the models stepped, the evidence stands
        return IdentState(rate, past, head, span, state.cost, course, state.lag_s, state.dead_s, state.evidence)
    meas = np.where(seen, np.nan_to_num(course) - np.where(seen, state.course_prev, 0.0), 0.0)
    meas = (meas + math.pi) % (2.0 * math.pi) - math.pi  # the course change, wrapped to [-pi, pi)
    lo = np.min([lo_hi[0] for lo_hi in span], axis=0)  # the candidates' spread, from the ring's per-slot extremes
    hi = np.max([lo_hi[1] for lo_hi in span], axis=0)
    excited = seen & (hi - lo > cfg.excitation_rad)
    if not excited.any():
        return IdentState(rate, past, head, span, state.cost, course, state.lag_s, state.dead_s, state.evidence)
    lam = math.exp(-dt / cfg.memory_s)
    order = _order(head)  # each dead time's prediction is its lag's from d periods ago
    big = meas.shape[0] >= 256  # many UAVs: memory passes cost; few (the companion's one): numpy calls do
    if excited.all() and big:  # each (N, T) error slab added straight into the forgotten cost
        cost = state.cost * lam
        for d, k in enumerate(order):
            e = meas[:, None] - past[k]  # a period's change is far below pi
            e *= e
            cost[:, d, :] += e
    else:
        err2 = np.subtract(meas[:, None, None], np.stack([past[k] for k in order], axis=1))
        np.square(err2, out=err2)
        if excited.all():
            cost = state.cost * lam
            cost += err2
        else:
            cost = np.where(excited[:, None, None], lam * state.cost + err2, state.cost)
    evidence = state.evidence + excited
    lag, dead = _estimate(cost, evidence, cfg)
    return IdentState(rate, past, head, span, cost, course, lag, dead, evidence)


def _estimate(cost: np.ndarray, evidence: np.ndarray, cfg: IdentConfig) -> tuple[np.ndarray, np.ndarray]:
    n = cost.shape[0]
    best = cost.reshape(n, -1).min(axis=1)
    j = cost + cfg.prior_weight * best[:, None, None] * _penalty(cfg)[None]
    flat = j.reshape(n, -1).argmin(axis=1)
    di, ti = np.unravel_index(flat, j.shape[1:])
    # Parabola through the neighbours on the lag axis (the grid is uneven: use the real abscissae).
    lag = refine_on_grid(TAUS, j[np.arange(n), di, :], ti)
    dead = np.asarray(DEAD_TICKS)[di] * cfg.dt_s
    none = evidence < cfg.min_evidence
    return np.where(none, cfg.prior_lag_s, lag), np.where(none, cfg.prior_dead_s, dead)


def refine_on_grid(grid: np.ndarray, cost: np.ndarray, best: np.ndarray) -> np.ndarray:
    """(N,) the minimum of each row of ``cost`` (N, K) on the uneven ``grid`` (K,), refined by the
    parabola through the best point ``best`` (N,) and its neighbours (clipped to them; the grid
    point itself at an edge or where the parabola opens downwards)."""
    lo, hi = np.clip(best - 1, 0, len(grid) - 1), np.clip(best + 1, 0, len(grid) - 1)
    rows = np.arange(cost.shape[0])
    y0, y1, y2 = cost[rows, lo], cost[rows, best], cost[rows, hi]
    x0, x1, x2 = grid[lo], grid[best], grid[hi]
    inner = (lo < best) & (best < hi)
    den = (x0 - x1) * (x0 - x2) * (x1 - x2)
    den = np.where(inner & (np.abs(den) > 1e-12), den, 1.0)
    pa = (x2 * (y1 - y0) + x1 * (y0 - y2) + x0 * (y2 - y1)) / den
    pb = (x2 * x2 * (y0 - y1) + x1 * x1 * (y2 - y0) + x0 * x0 * (y1 - y2)) / den
    vertex = np.where(inner & (pa > 0), -pb / (2.0 * np.where(pa > 0, pa, 1.0)), x1)
    return np.clip(vertex, x0, x2)


def restart(state: IdentState) -> IdentState:
    """After a hover (the vehicle did not fly the commands): keep the evidence, forget the course."""
    return IdentState(
        np.zeros_like(state.rate),
        tuple(np.zeros_like(p) for p in state.past),
        state.head,
        tuple((np.zeros_like(a), np.zeros_like(b)) for a, b in state.span),
        state.cost,
        np.full_like(state.course_prev, np.nan),
        state.lag_s,
        state.dead_s,
        state.evidence,
    )
