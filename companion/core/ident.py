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
scoring N x lags x dead times, done in blocks of UAVs that stay in cache (:func:`_score`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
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


COST_DTYPE = np.float32
"""The bank's cost (and its scoring temporaries) in single precision: the scoring is a few passes
over N x 105 numbers, at 10,000 UAVs the simulator's largest cost, and half the bytes are ~10 %
of a simulated second. A cost is a forgotten sum of some 400 squared course errors; candidates
that matter differ in it by 1e-3 or more relative, far above float32's 6e-8 (the errors
themselves are formed in double precision from double-precision predictions)."""

LARGE_BANK = 256  # from this many UAVs the bank reuses its memory and reduces short axes column by column


@dataclass
class BankBuffers:
    """The memory a large bank (N >= ``LARGE_BANK``) reuses from tick to tick.

    At 10,000 UAVs the cost is 8 MB; a fresh array of that size each tick costs its page
    faults (0.2 s of a simulated second). So an update writes the new cost into ``spare`` and
    leaves the old cost as the next spare: the cost array of a large bank's state is
    overwritten by the update after next (the state before last is consumed; the last stands).
    """

    spare: np.ndarray | None = None  # the cost array of the state before the current one

    def swap(self, cost: np.ndarray) -> np.ndarray:
        """Memory for the next cost (the spare when it fits); ``cost`` becomes the spare."""
        out = self.spare
        if out is None or out.shape != cost.shape or out is cost:
            out = np.empty_like(cost)
        self.spare = cost
        return out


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
    cost: np.ndarray  # (N, D, T) forgotten sum of squared course errors per (dead time, lag) [rad^2], COST_DTYPE
    course_prev: np.ndarray  # (N,) last measured course [rad] (NaN: none yet)
    lag_s: np.ndarray  # (N,) current estimate of tau
    dead_s: np.ndarray  # (N,) current estimate of the dead time
    evidence: np.ndarray  # (N,) excited periods seen
    buffers: BankBuffers = field(default_factory=BankBuffers)  # shared along a run (large banks)

    @staticmethod
    def initial(n: int, cfg: IdentConfig) -> IdentState:
        t, d = len(TAUS_S), len(DEAD_TICKS)
        return IdentState(
            rate=np.zeros((n, t)),
            past=tuple(np.zeros((n, t)) for _ in range(d)),
            head=0,
            span=tuple((np.zeros(n), np.zeros(n)) for _ in range(d)),
            cost=np.zeros((n, d, t), dtype=COST_DTYPE),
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


def last_axis_extremes(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The least and greatest of ``a`` along its last (short, candidate) axis.

    numpy reduces a short contiguous axis one row at a time: for 10,000 rows of 15 candidates
    that is 6x slower than the 14 elementwise minimum/maximum passes over the columns done here.
    For a few rows (the companion's one) the plain reduction is fewer calls.
    """
    if a.shape[0] < LARGE_BANK:
        return a.min(axis=-1), a.max(axis=-1)
    lo = a[..., 0].copy()
    hi = lo.copy()
    for k in range(1, a.shape[-1]):
        col = a[..., k]
        np.minimum(lo, col, out=lo)
        np.maximum(hi, col, out=hi)
    return lo, hi


MAX_GAP_PERIODS = 25  # a late tick steps the models through at most this many periods
ON_TIME_TOL = 0.25  # a tick this far (fraction of the period) off its period is not scored


def tick_periods(elapsed_s: float | None, period_s: float) -> tuple[int, bool]:
    """How many whole periods a tick ``elapsed_s`` after the last one spans, and whether it came
    on time (within ``ON_TIME_TOL`` of one period): the identifiers model one fixed period, so a
    late tick is stepped through as whole periods and not scored. ``None``: the first tick."""
    ratio = 1.0 if elapsed_s is None else elapsed_s / period_s
    return max(1, round(ratio)), abs(ratio - 1.0) <= ON_TIME_TOL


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
    span = (*state.span[:head], last_axis_extremes(step), *state.span[head + 1 :])
    course = np.asarray(course_rad, dtype=float)
    if not fresh:
        course = np.full_like(course, np.nan)
    seen = np.isfinite(state.course_prev) & np.isfinite(course)
    if not seen.any():  # nothing to score: the models stepped, the evidence stands
        return IdentState(
            rate, past, head, span, state.cost, course, state.lag_s, state.dead_s, state.evidence, state.buffers
        )
    meas = np.where(seen, np.nan_to_num(course) - np.where(seen, state.course_prev, 0.0), 0.0)
    meas = (meas + math.pi) % (2.0 * math.pi) - math.pi  # the course change, wrapped to [-pi, pi)
    lo = np.min([lo_hi[0] for lo_hi in span], axis=0)  # the candidates' spread, from the ring's per-slot extremes
    hi = np.max([lo_hi[1] for lo_hi in span], axis=0)
    excited = seen & (hi - lo > cfg.excitation_rad)
    if not excited.any():
        return IdentState(
            rate, past, head, span, state.cost, course, state.lag_s, state.dead_s, state.evidence, state.buffers
        )
    order = _order(head)  # each dead time's prediction is its lag's from d periods ago
    evidence = state.evidence + excited
    cost, lag, dead = _score(state, past, order, meas, excited, cfg)
    lag = np.where(evidence < cfg.min_evidence, cfg.prior_lag_s, lag)
    dead = np.where(evidence < cfg.min_evidence, cfg.prior_dead_s, dead)
    return IdentState(rate, past, head, span, cost, course, lag, dead, evidence, state.buffers)


BLOCK_ROWS = 1024  # UAVs scored at a time: a block's bank (0.9 MB) and its temporaries stay in cache


def _score(
    state: IdentState,
    past: tuple[np.ndarray, ...],
    order: tuple[int, ...],
    meas: np.ndarray,
    excited: np.ndarray,
    cfg: IdentConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The forgotten cost after this period's errors, and each UAV's least penalised (lag, dead time).

    Block by block of ``BLOCK_ROWS`` UAVs: at 10,000 UAVs the bank is 8 MB, and each pass of
    numpy over all of it (the forgetting, the errors, the penalty, the argmin) went to memory;
    in blocks every pass after the first finds its data in cache. The unexcited keep their cost.
    """
    n = meas.shape[0]
    lam = math.exp(-cfg.dt_s / cfg.memory_s)
    every = bool(excited.all())
    forget = lam if every else np.where(excited, lam, 1.0).astype(COST_DTYPE)[:, None, None]
    cost = state.buffers.swap(state.cost) if n >= LARGE_BANK else np.empty_like(state.cost)
    penalty = cfg.prior_weight * _penalty(cfg)[None]
    lag, dead = np.empty(n), np.empty(n)
    for a in range(0, n, BLOCK_ROWS):
        b = min(n, a + BLOCK_ROWS)
        rows = slice(a, b)
        err2 = np.stack([past[k][rows] for k in order], axis=1, dtype=COST_DTYPE)  # (m, D, T) by dead time
        np.subtract(meas[rows, None, None], err2, out=err2)  # a period's change is far below pi
        err2 *= err2
        if not every:
            err2 *= excited[rows, None, None]
        c = cost[rows]
        np.multiply(state.cost[rows], forget if every else forget[rows], out=c)
        c += err2
        best = c.reshape(b - a, -1).min(axis=1)
        j = np.multiply(penalty, best[:, None, None], out=err2)
        j += c
        di, ti = np.unravel_index(j.reshape(b - a, -1).argmin(axis=1), j.shape[1:])
        # Parabola through the neighbours on the lag axis (the grid is uneven: use the real abscissae).
        lag[rows] = refine_on_grid(TAUS, j[np.arange(b - a), di, :], ti)
        dead[rows] = np.asarray(DEAD_TICKS)[di] * cfg.dt_s
    return cost, lag, dead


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
