"""Online identification of the velocity loop: how the velocity vector follows its setpoint.

A multicopter told a body-frame velocity moves along its *velocity*, which the autopilot's
velocity loop drives towards the setpoint. PX4's is a PID on the velocity error
(``src/modules/mc_pos_control/PositionControl/PositionControl.cpp``, ``_velocityControl``:
acceleration = P e + I integral(e) - D dv/dt), so its response is

    G(s) = (1 + tau_i s) / (tau tau_i s^2 + tau_i s + 1),   tau = (1 + D) / P,  tau_i = P / I

a fast lag tau (0.67 s with the default gains) and an integral that, over tau_i (4.5 s),
takes over whatever acceleration the setpoint keeps asking for; with no integral (tau_i
infinite) it is a first-order lag tau. The setpoint's lead (:mod:`companion.core.setpoint`)
inverts G, so it needs both; told nothing, the companion measures them.

Method: an output-error model bank, as :mod:`companion.core.ident` does for the course. Each
candidate (tau, tau_i) on a grid is the model above, driven by the world-frame setpoints the
companion sent (the body setpoint turned by the measured yaw), started from the first measured
velocity and driven by the setpoints alone; its squared distance to the measured velocity is
summed with a forgetting factor. Measurement noise adds the same cost to every candidate, so it
does not bias the estimate (a least-squares slope of the velocity change on the setpoint error
does: the noise enters both, and pulls tau towards 0 by half at 1 cm/s). Only periods in which
the candidates disagree by more than ``excitation_m_s`` teach (a turn, a speed change: a steady
straight line says nothing), and the prior decides a tie through a penalty on log(tau) and on
1 / tau_i, proportional to the best candidate's own error (a loop with tau near 0 follows its
setpoint whatever its integral: there every row scores alike and the prior, none, stands). A
candidate that drifts (wind, a loop the model does not describe) is pulled back to the
measurement with ``pull_s``, so the bank scores the short-term response, not an accumulated
offset.

Inputs and outputs: m/s, s, 1/s; any world frame. Arrays of N UAVs (the companion calls it with
N = 1). Pure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from companion.core.ident import on_period, refine_on_grid

TAUS_S = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.6, 0.7, 0.8, 1.0, 1.2)
TAUS = np.asarray(TAUS_S)
INTEGRAL_RATES_1_S = (0.0, 0.125, 0.25, 0.5)
"""1 / tau_i of the grid's integral times: none (a first-order loop), 8, 4 and 2 s."""
TAU_K = np.tile(TAUS, len(INTEGRAL_RATES_1_S))  # (K,) each candidate's tau, integral-time major
RATE_K = np.repeat(np.asarray(INTEGRAL_RATES_1_S), len(TAUS_S))  # (K,) ... and its 1 / tau_i
TAU_FLOOR_S = 1e-3  # tau = 0 is stepped as this (the exact transition of a vanishing lag)
N_FIRST = len(TAUS_S)  # the first candidates have no integral: their z stays 0 and is not kept
DTYPE = np.float32
"""The bank in single precision: at 10,000 UAVs x 60 candidates its passes over memory are the
cost, and a velocity to 1e-7 relative is far below any measurement (the pull keeps it there)."""


@dataclass(frozen=True)
class VelocityIdentConfig:
    dt_s: float = 0.02  # control period
    prior_lag_s: float = 0.2  # belief before any evidence
    prior_integral_1_s: float = 0.0  # ... and of 1 / tau_i (0: no integral)
    prior_weight: float = 0.05  # penalty per (log-lag unit)^2, relative to the best error
    memory_s: float = 8.0  # forgetting time constant, counted over excited periods only
    excitation_m_s: float = 2e-3  # candidates disagreeing by less than this teach nothing
    pull_s: float = 1.0  # each candidate is pulled towards the measured velocity with this time constant
    min_evidence: int = 8  # the prior stands until this many excited periods
    integral_evidence: int = 100  # ... and "no integral" until this many (see _estimate)
    attitude_lag_s: float = 0.0  # the tilt's lag over (1 + D), led in the setpoint; believed, not identified


def prior_from_gains(p_1_s: float, i_1_s2: float, d: float) -> tuple[float, float]:
    """(tau [s], 1 / tau_i [1/s]) of PX4's velocity PID from its gains: tau = (1 + D) / P,
    1 / tau_i = I / P (``MPC_XY_VEL_P_ACC``, ``_I_ACC``, ``_D_ACC``; the module docstring's G(s)).

    What an autopilot reports of its own loop is the best prior there is: identified from the
    first turns instead, the integral is not believed for the first ``integral_evidence``
    periods and its early fits run fast (1/2 to 1/3 /s for PX4's 0.22), so the first seconds fly
    on a lead the loop does not have. Measured (kinematic, the ``px4`` plant, told nothing): Sim-1
    group 2 2 of 5 arrive; the lead fed these values from the first tick, 5 of 5.
    """
    if not (p_1_s > 0.0 and i_1_s2 >= 0.0 and d >= 0.0):
        raise ValueError(f"velocity PID gains must be P > 0, I >= 0, D >= 0, got {p_1_s}, {i_1_s2}, {d}")
    return (1.0 + d) / p_1_s, i_1_s2 / p_1_s


def attitude_lag_from_gains(roll_p_1_s: float, d: float) -> float:
    """The attitude's lag as the velocity loop sees it [s]: tau_t / (1 + D), tau_t = 1 / ``MC_ROLL_P``.

    PX4's attitude loop is a P on the angle (``MC_ROLL_P``, desired rate per radian of error,
    ``src/modules/mc_att_control/mc_att_control_params.yaml``) over a rate loop much faster than
    it, so the tilt follows its setpoint as a first-order lag of 1 / ``MC_ROLL_P``; through the
    velocity PID's D term on the acceleration (``MPC_XY_VEL_D_ACC``) it acts as tau_t / (1 + D)
    (:mod:`companion.core.setpoint`). 0 for a gain that makes no loop.
    """
    return 1.0 / roll_p_1_s / (1.0 + max(d, 0.0)) if roll_p_1_s > 0.0 else 0.0


@dataclass
class VelocityIdentState:
    pred: np.ndarray  # (2, K, N) each candidate's predicted velocity [m/s] (NaN: not started), DTYPE
    integral: np.ndarray  # (2, K - N_FIRST, N) ... and its loop's integral, as a velocity [m/s], DTYPE
    cost: np.ndarray  # (K, N) forgotten sum of squared velocity errors [m^2/s^2], DTYPE
    s_prev: np.ndarray  # (2, N) setpoint held since the last tick [m/s]
    lag_s: np.ndarray  # (N,) the estimate of tau
    integral_1_s: np.ndarray  # (N,) ... and of 1 / tau_i (0: none)
    evidence: np.ndarray  # (N,) excited periods seen

    @staticmethod
    def initial(n: int, cfg: VelocityIdentConfig) -> VelocityIdentState:
        k = len(TAU_K)
        return VelocityIdentState(
            np.full((2, k, n), np.nan, dtype=DTYPE),
            np.zeros((2, k - N_FIRST, n), dtype=DTYPE),
            np.zeros((k, n), dtype=DTYPE),
            np.zeros((2, n), dtype=DTYPE),
            np.full(n, cfg.prior_lag_s),
            np.full(n, cfg.prior_integral_1_s),
            np.zeros(n, int),
        )


@lru_cache(maxsize=8)
def transition(dt_s: float) -> np.ndarray:
    """(2, 2, K, 1): each candidate's exact step over ``dt_s`` of (v - s, z) for a held setpoint s.

    With e = s - v the loop is tau dv/dt = e + z, dz/dt = e / tau_i: A = [[-a, a], [-c, 0]],
    a = 1 / tau, c = 1 / tau_i, and exp(A t) = e^(m t) (cosh(q t) I + sinh(q t) / q (A - m I)),
    m = -a / 2, q = sqrt(m^2 - a c) (complex for a slow lag behind a fast integral), written as
    the sum of e^((m + q) t) and e^((m - q) t), which never overflow (Re(m +- q) <= 0).
    """
    a = 1.0 / np.maximum(TAU_K, TAU_FLOOR_S)
    c = RATE_K
    m = -0.5 * a
    q = np.sqrt((m * m - a * c).astype(complex))
    ep, em = np.exp((m + q) * dt_s), np.exp((m - q) * dt_s)
    small = np.abs(q) < 1e-9
    ch = 0.5 * (ep + em)
    sh = np.where(small, dt_s * np.exp(m * dt_s), (ep - em) / (2.0 * np.where(small, 1.0, q)))
    phi = np.empty((2, 2, len(a)))
    phi[0, 0] = (ch + sh * (-a - m)).real
    phi[0, 1] = (sh * a).real
    phi[1, 0] = (sh * -c).real
    phi[1, 1] = (ch - sh * m).real
    return phi[..., None].astype(DTYPE)


def update(
    state: VelocityIdentState,
    v_m_s: np.ndarray,
    setpoint_m_s: np.ndarray,
    cfg: VelocityIdentConfig,
    fresh: bool = True,
    elapsed_s: float | None = None,
) -> VelocityIdentState:
    """One period: the velocity measured now (N, 2) and the setpoint sent now, to hold until the next tick.

    ``fresh`` False (the sample an earlier tick already had): the candidates step with the
    setpoint, nothing is scored and nobody is pulled. ``elapsed_s`` (None: one period): the
    time the previous setpoint was held, as the loop really ticked; a first-order lag of a held
    input is stepped exactly over it (the decay over the span). Every fresh sample pulls the
    candidates, but only a tick of about one period is scored (``ident.on_period``): the body
    setpoint turns with the nose over the tick, and the world setpoint it is read as drifts off
    it on longer ones. A loop that never ticks within it (below ~16 Hz for 50 Hz) keeps the prior:
    no lead unless ``[vehicle] velocity_lag_s`` says otherwise (SITL, six companions on one core
    at 14.6 Hz; at 21 Hz it read 0.17-0.19 s for the fakes' 0.2 s).

    The bank is held candidate-major, (axis, candidate, UAV): every pass runs over a contiguous
    row of UAVs, and the extremes over the candidates are numpy's reduction across rows (at
    10,000 UAVs, with the UAV axis first, the same arithmetic took 2.3x as long).
    """
    dt = cfg.dt_s if elapsed_s is None else max(0.0, elapsed_s)
    on_time = on_period(elapsed_s, cfg.dt_s)
    v = np.asarray(v_m_s, dtype=DTYPE).reshape(-1, 2).T  # (2, N)
    if not fresh:
        v = np.full_like(v, np.nan)
    sp = np.ascontiguousarray(np.asarray(setpoint_m_s, dtype=DTYPE).reshape(-1, 2).T)
    phi = transition(dt)
    started = np.isfinite(state.pred[0, 0])  # the first sample only starts the candidates
    measured = np.isfinite(v).all(axis=0)
    all_started, all_measured = bool(started.all()), bool(measured.all())  # the usual tick: no masks
    # (In place where it can: at 10,000 UAVs x 60 candidates the pass count is the cost.)
    prev = state.pred if all_started else np.where(started, state.pred, v[:, None, :])
    held = (state.s_prev if all_started else np.where(started, state.s_prev, v))[:, None, :]
    z_prev = state.integral if all_started else np.where(started, state.integral, DTYPE(0.0))
    pred = prev - held  # (v - s, z) stepped by each candidate's exact transition, v in place
    z = phi[1, 0, N_FIRST:] * pred[:, N_FIRST:]
    z += phi[1, 1, N_FIRST:] * z_prev
    pred *= phi[0, 0]
    pred[:, N_FIRST:] += phi[0, 1, N_FIRST:] * z_prev
    pred += held  # where each candidate is now
    err = v[:, None, :] - pred
    if not all_measured:
        err = np.where(measured, err, 0.0)
    e2 = err[0] * err[0]
    e2 += err[1] * err[1]  # (K, N)
    spread = np.hypot(*(pred.max(axis=1) - pred.min(axis=1)))
    excited = started & measured & on_time & (spread > cfg.excitation_m_s)
    lam = math.exp(-dt / cfg.memory_s)
    if excited.all():
        cost = state.cost * lam
        cost += e2
    else:
        cost = np.where(excited, lam * state.cost + e2, state.cost)
    evidence = state.evidence + excited
    pull = 1.0 - math.exp(-dt / cfg.pull_s)
    err *= pull
    pred += err
    if not excited.any():  # nothing learnt: the estimate stands (the candidates were pulled)
        return VelocityIdentState(pred, z, state.cost, sp, state.lag_s, state.integral_1_s, state.evidence)
    lag, rate = _estimate(cost, evidence, cfg)
    return VelocityIdentState(pred, z, cost, sp, lag, rate, evidence)


def _estimate(cost: np.ndarray, evidence: np.ndarray, cfg: VelocityIdentConfig) -> tuple[np.ndarray, np.ndarray]:
    """(N,) x 2: the least penalised candidate of each UAV's cost (K, N), its lag refined within
    its integral time's row of the grid.

    Until ``integral_evidence`` excited periods the integral time is the prior's (none unless the
    autopilot's gains or the mission say otherwise: :func:`prior_from_gains`), the lag refined in
    the grid's row nearest to it; only then may the data choose another. Over the first
    second or two of turning every candidate with the right short lag fits about alike, and a
    first-order loop whose setpoints arrive late (a loaded companion: 0-30 ms) fitted an 8 s
    integral up to 2.7 times better than no integral there (kinematic, sim1_group4), then 10-100
    times worse once the turn went on; the lead that inverts the spurious integral slowed the
    UAVs by 1 % and the trim that followed sped them up by 1.5 %: the team's leader, on its last
    arc, arrived 0.05 s early. PX4's PID fits its integral 5-20 times better from 1-2 s of
    turning on (the ``px4`` plant, the six paper scenarios)."""
    eps = 0.05
    penalty = np.log((TAU_K + eps) / (cfg.prior_lag_s + eps)) ** 2
    penalty += ((RATE_K - cfg.prior_integral_1_s) / INTEGRAL_RATES_1_S[1]) ** 2  # an integral needs clear evidence
    penalty = penalty.astype(DTYPE)
    j = (cfg.prior_weight * cost.min(axis=0)) * penalty[:, None]
    j += cost
    n = cost.shape[1]
    by_rate = j.reshape(len(INTEGRAL_RATES_1_S), N_FIRST, n)
    best = by_rate.min(axis=1)  # (rates, N)
    grid = np.asarray(INTEGRAL_RATES_1_S)
    prior_row = int(np.abs(grid - cfg.prior_integral_1_s).argmin())  # the row the prior's integral is nearest
    early = evidence < cfg.integral_evidence  # the integral time stays the prior's (none, unless told)
    best[:, early] = np.where(np.arange(len(grid))[:, None] == prior_row, best[:, early], np.inf)
    row = best.argmin(axis=0)  # (the first least on a tie, as a flat argmin: no integral first)
    rows = by_rate[row, :, np.arange(n)]  # (N, taus) the winning integral time's row
    vertex = refine_on_grid(TAUS, rows, rows.argmin(axis=1))
    young = evidence < cfg.min_evidence
    rate = np.where(early, cfg.prior_integral_1_s, grid[row])
    return np.where(young, cfg.prior_lag_s, vertex), np.where(young, cfg.prior_integral_1_s, rate)


def restart(state: VelocityIdentState) -> VelocityIdentState:
    """After a hover (no setpoint of ours was flown): keep the evidence, restart the predictions."""
    return VelocityIdentState(
        np.full_like(state.pred, np.nan),
        np.zeros_like(state.integral),
        state.cost,
        np.zeros_like(state.s_prev),
        state.lag_s,
        state.integral_1_s,
        state.evidence,
    )
