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
- *Only what the noise cannot fake teaches.* The command is computed from the measured course,
  so in closed loop a measurement's noise is in both the command and the measured change that
  scores it: the change looks as if it answered at once. Where the candidates' predictions
  differ by less than the noise of one measured change (a holding circle's noise-driven
  chatter), that correlation is all a period says, and it says "fast": 10 s on a holding
  circle walked a 0.4 s lag down to 0.23 s. So a period teaches only when the candidates
  disagree by more than the residual of the model flown (RMS, forgotten as the cost is).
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
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np

from companion.core import xp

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
    min_evidence: int = 5  # the prior stands until this many excited periods (two parameters: two read 1.2 s for 0.2)
    trust_evidence: int = 25  # the team deadline is priced on the fit only from this many (``deadline_coast_s``)
    coast_rise_s: float = 0.5  # the priced coast rises to the fit over this long (falls at once)


COST_DTYPE = np.float32
"""The bank's cost (and its scoring temporaries) in single precision: the scoring is a few passes
over N x 105 numbers, at 10,000 UAVs the simulator's largest cost, and half the bytes are ~10 %
of a simulated second. A cost is a forgotten sum of some 400 squared course errors; candidates
that matter differ in it by 1e-3 or more relative, far above float32's 6e-8. The models run in
double precision; their predicted changes (at most wbar x dt, 0.04 rad) and the measured change
are rounded to single precision only to be compared: 4e-9 rad, against the 2e-4 rad by which
candidates must disagree to teach anything (``excitation_rad``)."""

LARGE_BANK = 256  # from this many UAVs the bank reuses its memory from tick to tick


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
    last D predictions kept in a ring: the bank's cost is D x T x N, its arithmetic T x N.

    The UAV axis is last (candidate-major): every pass of numpy runs along a contiguous row of
    UAVs, and the extremes over the candidates are reductions across rows, which numpy does
    elementwise. With the UAV axis first, each pass was 10,000 inner loops of 15 candidates
    (the scoring's subtraction alone 2 ms a tick at 10,000 UAVs).
    """

    rate: np.ndarray  # (T, N) each lag's modelled course rate, no dead time [rad/s]
    past: tuple[np.ndarray, ...]  # ring of D slots (T, N): the last D periods' predicted course changes [rad] (float32)
    head: int  # the ring slot of the newest period
    span: tuple[tuple[np.ndarray, np.ndarray], ...]  # per slot (N,) the least and greatest change over the lags
    cost: np.ndarray  # (D, T, N) forgotten sum of squared course errors per (dead time, lag) [rad^2], COST_DTYPE
    course_prev: np.ndarray  # (N,) last measured course [rad] (NaN: none yet)
    lag_s: np.ndarray  # (N,) current estimate of tau
    dead_s: np.ndarray  # (N,) current estimate of the dead time
    evidence: np.ndarray  # (N,) excited periods seen
    noise2: np.ndarray  # (N,) mean squared error of the model flown over the scored periods [rad^2]
    noise_w: np.ndarray  # (N,) the forgotten count of periods in that mean
    coast_s: np.ndarray  # (N,) the coast the team deadline is priced on (``deadline_coast_s``) [s]
    buffers: BankBuffers = field(default_factory=BankBuffers)  # shared along a run (large banks)
    carry_s: float = 0.0  # the clock's time past the models' (|carry| <= half a period): tick_periods

    @staticmethod
    def initial(n: int, cfg: IdentConfig) -> IdentState:
        t, d = len(TAUS_S), len(DEAD_TICKS)
        return IdentState(
            rate=np.zeros((t, n)),
            past=tuple(np.zeros((t, n), dtype=COST_DTYPE) for _ in range(d)),
            head=0,
            span=tuple((np.zeros(n), np.zeros(n)) for _ in range(d)),
            cost=np.zeros((d, t, n), dtype=COST_DTYPE),
            course_prev=np.full(n, np.nan),
            lag_s=np.full(n, cfg.prior_lag_s),
            dead_s=np.full(n, cfg.prior_dead_s),
            evidence=np.zeros(n, dtype=np.int64),
            noise2=np.zeros(n),
            noise_w=np.zeros(n),
            coast_s=np.zeros(n),
        )


TAUS = np.asarray(TAUS_S)
TAUS_MID = 0.5 * (TAUS[1:] + TAUS[:-1])  # a lag's nearest grid point: searchsorted on the midpoints
assert DEAD_TICKS == tuple(range(len(DEAD_TICKS)))  # the command history is indexed by dead ticks


@lru_cache(maxsize=8)
def _penalty(cfg: IdentConfig) -> np.ndarray:
    """(D, T, 1) prior penalty shape: squared log distance of the lag, dead time in lag units."""
    eps = 0.05
    taus = TAUS[None, :]
    dead = np.asarray(DEAD_TICKS)[:, None] * cfg.dt_s
    lag_term = np.log((taus + eps) / (cfg.prior_lag_s + eps)) ** 2
    dead_term = np.log((dead + eps) / (cfg.prior_dead_s + eps)) ** 2
    return (lag_term + 0.5 * dead_term)[:, :, None]


@lru_cache(maxsize=8)
def _decay(dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(T, 1) per-period decay of each lag (0 for tau = 0), and its integral over the period."""
    a = np.exp(-dt_s / np.maximum(TAUS, 1e-9))
    keep = np.where(TAUS > 0, TAUS * (1.0 - a), 0.0)
    return a[:, None], keep[:, None]


@lru_cache(maxsize=len(DEAD_TICKS))
def _order(head: int) -> tuple[int, ...]:
    """Ring slots by dead time: the slot of the period d ticks ago, for d = 0 .. D - 1."""
    return tuple((head - d) % len(DEAD_TICKS) for d in DEAD_TICKS)


MAX_GAP_PERIODS = 25  # a late tick steps the models through at most this many periods
ON_TIME_TOL = 0.25  # a tick this far (fraction of the period) off one period is not scored


def on_period(elapsed_s: float | None, dt_s: float) -> bool:
    """Whether a tick ``elapsed_s`` after the last came within ``ON_TIME_TOL`` of one period
    ``dt_s`` (None: the first tick, one period): the only ticks both identifiers score."""
    return elapsed_s is None or abs(elapsed_s - dt_s) <= ON_TIME_TOL * dt_s


def tick_periods(elapsed_s: float | None, carry_s: float, dt_s: float) -> tuple[int, float, bool]:
    """The whole periods a tick spans, the time model time then trails the clock by, and whether
    the tick is scored.

    The models step in whole periods of ``dt_s``; what is left over is carried to the next tick,
    so model time follows the clock within half a period however the loop ticks (a loaded
    computer ticked every 17-110 ms for a 20 ms period): the dead-time ring stays aligned with
    the commands. Only a tick within ``ON_TIME_TOL`` of one period is scored: what the bank
    identifies is the response to a command held one period, the law adds a longer hold itself
    (``law._predict``). Scored over several periods, the course's response to a setpoint held
    50-100 ms read 0.36 s + 0.10 s dead for 0.2 s, and the law, counting the hold twice, missed
    a 1 cm disc with every UAV (sim1_group4 at 20 Hz with jitter; 5 of 5 on the prior).
    ``None``: exactly one period.
    """
    if elapsed_s is None:
        return 1, carry_s, True
    total = carry_s + elapsed_s
    k = max(0, round(total / dt_s))
    return k, total - k * dt_s, k == 1 and on_period(elapsed_s, dt_s)


def _step(state: IdentState, u: np.ndarray, cfg: IdentConfig) -> IdentState:
    """Every lag's filter through one period of the held command ``u`` (1, N); the ring takes its
    predicted course change (and the change's extremes over the lags)."""
    a, keep = _decay(cfg.dt_s)
    w_u = state.rate - u
    step = w_u * keep
    step += u * cfg.dt_s  # (T, N) each lag's course change over the period, no dead time
    rate = w_u
    rate *= a
    rate += u
    head = (state.head + 1) % len(DEAD_TICKS)
    span = (*state.span[:head], (step.min(axis=0), step.max(axis=0)), *state.span[head + 1 :])
    step = step.astype(COST_DTYPE)  # (what the scoring reads: rounded once here, not once per dead time per tick)
    past = (*state.past[:head], step, *state.past[head + 1 :])  # the oldest slot gives way (no copy)
    return replace(state, rate=rate, past=past, head=head, span=span)


def update(
    state: IdentState,
    course_rad: np.ndarray,
    omega_held: np.ndarray,
    cfg: IdentConfig,
    fresh: bool = True,
    elapsed_s: float | None = None,
) -> IdentState:
    """One tick: the course measured now, the command held since the last tick, the time since it
    (:func:`_fit`), and the coast the team deadline is priced on after it (:func:`_priced_coast`)."""
    new = _fit(state, course_rad, omega_held, cfg, fresh, elapsed_s)
    return replace(new, coast_s=_priced_coast(new, cfg, cfg.dt_s if elapsed_s is None else elapsed_s))


def _fit(
    state: IdentState,
    course_rad: np.ndarray,
    omega_held: np.ndarray,
    cfg: IdentConfig,
    fresh: bool = True,
    elapsed_s: float | None = None,
) -> IdentState:
    """One tick: the course measured now, the command held since the last tick, the time since it.

    ``fresh`` False: the pose is the sample an earlier tick already had (a loaded machine, a slow
    link). The models still step with the command, but nothing is scored, here nor on the next
    fresh sample: a repeated sample reads as "the course stopped" and taught a 0.06 s lag in
    SITL under load.

    ``elapsed_s`` (None: one period, ``cfg.dt_s``): the loop as it really ticked. The command was
    held all along, so the models step through the whole periods the tick spans, the remainder
    carried (:func:`tick_periods`); a tick of one period is scored, its measured change read
    over the period. Stepped one period a tick whatever its length, the models drifted off the
    clock: a loop ticking at 22 Hz for its 50 Hz scored 20 periods in 40 s and read 0.27 s for
    0.2 s (tests/test_ident.py), in SITL 1.2 s from two.
    """
    k, carry, on_time = tick_periods(elapsed_s, state.carry_s, cfg.dt_s)
    course = np.asarray(course_rad, dtype=float)
    if not fresh:
        course = np.full_like(course, np.nan)
    if k == 0:  # sooner than half a period after the last: nothing to step, nothing to score
        return replace(state, carry_s=carry, course_prev=np.full_like(course, np.nan))
    u = np.asarray(omega_held, dtype=float)[None, :]  # (1, N) the command held over the tick
    for _ in range(min(k, MAX_GAP_PERIODS)):
        state = _step(state, u, cfg)
    seen = np.isfinite(state.course_prev) & np.isfinite(course) & on_time
    if not seen.any():  # nothing to score: the models stepped, the evidence stands
        return replace(state, course_prev=course, carry_s=carry)
    meas = np.where(seen, np.nan_to_num(course) - np.where(seen, state.course_prev, 0.0), 0.0)
    meas = (meas + math.pi) % (2.0 * math.pi) - math.pi  # the course change, wrapped to [-pi, pi)
    if elapsed_s is not None:  # the change over the tick, read over the period the models span
        meas *= cfg.dt_s / elapsed_s
    noise2, noise_w = _noise(state, meas, seen, cfg)
    stepped = replace(state, course_prev=course, carry_s=carry, noise2=noise2, noise_w=noise_w)
    lo = np.min([lo_hi[0] for lo_hi in state.span], axis=0)  # the candidates' spread, from the ring's per-slot extremes
    hi = np.max([lo_hi[1] for lo_hi in state.span], axis=0)
    excited = seen & (hi - lo > np.maximum(cfg.excitation_rad, np.sqrt(noise2)))
    if not excited.any():
        return stepped
    evidence = state.evidence + excited
    cost, lag, dead = _score(state, [state.past[j] for j in _order(state.head)], meas, excited, cfg)
    lag = np.where(evidence < cfg.min_evidence, cfg.prior_lag_s, lag)
    dead = np.where(evidence < cfg.min_evidence, cfg.prior_dead_s, dead)
    return replace(stepped, cost=cost, lag_s=lag, dead_s=dead, evidence=evidence)


def _noise(state: IdentState, meas: np.ndarray, seen: np.ndarray, cfg: IdentConfig) -> tuple[np.ndarray, np.ndarray]:
    """The mean squared error of the model flown (the grid candidate nearest the estimate) over
    the scored periods, forgotten over ``memory_s``: the noise of a measured change, and what
    the model does not explain."""
    n = meas.shape[0]
    lag_i = np.searchsorted(TAUS_MID, state.lag_s)  # the nearest grid lag
    dead_i = np.minimum((state.dead_s / cfg.dt_s + 0.5).astype(np.intp), len(DEAD_TICKS) - 1)
    order = _order(state.head)
    if n == 1:  # (the companion's case: no masks)
        pred = state.past[order[dead_i[0]]][lag_i, 0]
    else:
        pred, cols = np.empty(n), np.arange(n)
        for d in np.unique(dead_i):
            at = dead_i == d
            pred[at] = state.past[order[d]][lag_i[at], cols[at]]
    w = np.where(seen, _noise_forget(cfg.dt_s, cfg.memory_s) * state.noise_w + 1.0, state.noise_w)
    err2 = meas - pred
    err2 *= err2
    noise2 = np.where(seen, state.noise2 + (err2 - state.noise2) / np.maximum(w, 1.0), state.noise2)
    return noise2, w


@lru_cache(maxsize=8)
def _noise_forget(dt_s: float, memory_s: float) -> float:
    return math.exp(-dt_s / memory_s)


def deadline_coast_s(state: IdentState, cfg: IdentConfig) -> np.ndarray:
    """The coast (lag + dead time, s) the law may price its team deadline on: what was measured.

    The team deadline is a sticky max: a coast believed too long sets a deadline the team can
    never take back, one too short is raised as soon as the fit says so. So the deadline is
    priced on no coast until the bank has ``trust_evidence`` excited periods (its first fits
    wander: 0.5-1.1 s for a 0.1-0.2 s loop over the first five), on the fit after that. The
    steering flies the belief all along. Told +50 % of a 0.4 s lag, Sim-1 group 3 arrived 1.25
    times its unicycle time (told the truth: 1.15); priced on what is measured, 1.12.
    """
    return state.coast_s


def _priced_coast(state: IdentState, cfg: IdentConfig, elapsed_s: float) -> np.ndarray:
    """The priced coast after a tick: down to the fit at once, up to it over ``coast_rise_s``.

    A fit is a point on a flat cost while the evidence is thin, and it jumps: leaving its
    holding circle, a 3.6 m/s UAV's fit read 0.24, 0.30, 0.25 s on three ticks; priced on the
    0.30 the own epoch rose 0.04 s past the deadline for one tick and the sticky max kept it
    (a Sim-2 team 0.046 s apart). Too short a coast is safe (a UAV that is late says so in its
    next poses); too long is not. So the pricing follows a fall at once and a rise slowly.
    """
    fit = np.where(state.evidence < cfg.trust_evidence, 0.0, state.lag_s + state.dead_s)
    rise = min(1.0, max(elapsed_s, 0.0) / cfg.coast_rise_s) if cfg.coast_rise_s > 0 else 1.0
    return np.minimum(fit, state.coast_s + (fit - state.coast_s) * rise)


BLOCK_ROWS = 1024  # UAVs scored at a time: a block's bank (0.4 MB) and its temporaries stay in cache


def _score(
    state: IdentState,
    changes: list[np.ndarray],
    meas: np.ndarray,
    excited: np.ndarray,
    cfg: IdentConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The forgotten cost after this tick's errors, and each UAV's least penalised (lag, dead time).

    ``changes``: per dead time (T, N) each candidate's course change over the period.

    Block by block of ``BLOCK_ROWS`` UAVs: at 10,000 UAVs the bank is 8 MB, and each pass of
    numpy over all of it (the forgetting, the errors, the penalty, the argmin) went to memory;
    in blocks every pass after the first finds its data in cache. The unexcited keep their cost.
    """
    n = meas.shape[0]
    lam = math.exp(-cfg.dt_s / cfg.memory_s)
    every = bool(excited.all())
    forget = lam if every else np.where(excited, lam, 1.0).astype(COST_DTYPE)
    cost = state.buffers.swap(state.cost) if n >= LARGE_BANK else np.empty_like(state.cost)
    penalty = (cfg.prior_weight * _penalty(cfg)).astype(COST_DTYPE)  # (mixed precision is numpy's slow path)
    n_dead, n_lag = len(changes), changes[0].shape[0]
    lag, dead = np.empty(n), np.empty(n)
    for a in range(0, n, BLOCK_ROWS):
        b = min(n, a + BLOCK_ROWS)
        rows = slice(a, b)
        err2 = np.empty((n_dead, n_lag, b - a), dtype=COST_DTYPE)  # (D, T, m) by dead time
        m_rows = meas[rows].astype(COST_DTYPE)
        for d, c in enumerate(changes):  # (a period's change is far below pi: no wrap)
            np.subtract(m_rows, c[:, rows], out=err2[d])
        err2 *= err2
        if not every:
            err2 *= excited[rows]
        c = cost[:, :, rows]
        np.multiply(state.cost[:, :, rows], forget if every else forget[rows], out=c)
        c += err2
        best = c.min(axis=(0, 1))
        j = np.multiply(penalty, best, out=err2)
        j += c
        # The least (dead, lag), first in (dead, lag) order on a tie: the dead time whose best lag
        # is least, then that lag. (numpy's argmin across rows copies the block transposed: 4 ms a tick.)
        di = j.min(axis=1).argmin(axis=0)
        j_dead = j[di, :, np.arange(b - a)]  # (m, T) each UAV's row of its best dead time
        # Parabola through the neighbours on the lag axis (the grid is uneven: use the real abscissae).
        lag[rows] = refine_on_grid(TAUS, j_dead, j_dead.argmin(axis=1))
        dead[rows] = np.asarray(DEAD_TICKS)[di] * cfg.dt_s
    return cost, lag, dead


def refine_on_grid(grid: np.ndarray, cost: np.ndarray, best: np.ndarray) -> np.ndarray:
    """(N,) the minimum of each row of ``cost`` (N, K) on the uneven ``grid`` (K,), refined by the
    parabola through the best point ``best`` (N,) and its neighbours (clipped to them; the grid
    point itself at an edge or where the parabola opens downwards)."""
    lo, hi = xp.array.clip(best - 1, 0, len(grid) - 1), xp.array.clip(best + 1, 0, len(grid) - 1)
    rows = np.arange(cost.shape[0])
    y0, y1, y2 = cost[rows, lo], cost[rows, best], cost[rows, hi]
    x0, x1, x2 = grid[lo], grid[best], grid[hi]
    inner = (lo < best) & (best < hi)
    den = (x0 - x1) * (x0 - x2) * (x1 - x2)
    den = np.where(inner & (np.abs(den) > 1e-12), den, 1.0)
    pa = (x2 * (y1 - y0) + x1 * (y0 - y2) + x0 * (y2 - y1)) / den
    pb = (x2 * x2 * (y0 - y1) + x1 * x1 * (y2 - y0) + x0 * x0 * (y1 - y2)) / den
    vertex = np.where(inner & (pa > 0), -pb / (2.0 * np.where(pa > 0, pa, 1.0)), x1)
    return xp.array.clip(vertex, x0, x2)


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
        state.noise2,
        state.noise_w,
        state.coast_s,
        state.buffers,
        state.carry_s,
    )
