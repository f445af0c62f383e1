"""Online identification of the velocity loop: how fast the velocity vector follows its setpoint.

A multicopter told a body-frame velocity moves along its *velocity*, which the autopilot's
velocity loop drives towards the setpoint (PX4: a PID, roughly a first-order lag of 1 /
``MPC_XY_VEL_P_ACC``). Its time constant ``tau_v`` is what the setpoint's lead
(:mod:`companion.core.setpoint`) must equal for the course to follow the nose; told nothing, the
companion measures it.

Method: an output-error model bank, as :mod:`companion.core.ident` does for the course. Each
candidate tau on a grid is a first-order filter of the world-frame setpoints the companion
sent (the body setpoint turned by the measured yaw), started from the first measured velocity
and driven by the setpoints alone; its squared distance to the measured velocity is summed
with a forgetting factor. Measurement noise adds the same cost to every candidate, so it does
not bias the estimate (a least-squares slope of the velocity change on the setpoint error does:
the noise enters both, and pulls tau towards 0 by half at 1 cm/s). Only periods in which the
candidates disagree by more than ``excitation_m_s`` teach (a turn, a speed change: a steady
straight line says nothing), and the prior decides a tie through a penalty on log(tau)
proportional to the best candidate's own error. A candidate that drifts (wind, a loop the model
does not describe) is pulled back to the measurement with ``pull_s``, so the bank scores the
short-term response, not an accumulated offset.

Inputs and outputs: m/s, s; any world frame. Arrays of N UAVs (the companion calls it with
N = 1). Pure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.core.ident import on_period, refine_on_grid

TAUS_S = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.6, 0.7, 0.8, 1.0, 1.2)
TAUS = np.asarray(TAUS_S)


@dataclass(frozen=True)
class VelocityIdentConfig:
    dt_s: float = 0.02  # control period
    prior_lag_s: float = 0.2  # belief before any evidence
    prior_weight: float = 0.05  # penalty per (log-lag unit)^2, relative to the best error
    memory_s: float = 8.0  # forgetting time constant, counted over excited periods only
    excitation_m_s: float = 2e-3  # candidates disagreeing by less than this teach nothing
    pull_s: float = 1.0  # each candidate is pulled towards the measured velocity with this time constant
    min_evidence: int = 8  # the prior stands until this many excited periods


@dataclass
class VelocityIdentState:
    pred: np.ndarray  # (2, K, N) each candidate's predicted velocity [m/s] (NaN: not started)
    cost: np.ndarray  # (K, N) forgotten sum of squared velocity errors [m^2/s^2]
    s_prev: np.ndarray  # (2, N) setpoint held since the last tick [m/s]
    lag_s: np.ndarray  # (N,) the estimate of tau_v
    evidence: np.ndarray  # (N,) excited periods seen

    @staticmethod
    def initial(n: int, cfg: VelocityIdentConfig) -> VelocityIdentState:
        k = len(TAUS_S)
        return VelocityIdentState(
            np.full((2, k, n), np.nan),
            np.zeros((k, n)),
            np.zeros((2, n)),
            np.full(n, cfg.prior_lag_s),
            np.zeros(n, int),
        )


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
    v = np.asarray(v_m_s, dtype=float).reshape(-1, 2).T  # (2, N)
    if not fresh:
        v = np.full_like(v, np.nan)
    sp = np.ascontiguousarray(np.asarray(setpoint_m_s, dtype=float).reshape(-1, 2).T)
    a = np.exp(-dt / np.maximum(TAUS, 1e-9))[:, None]  # (K, 1) each candidate's decay over the tick
    started = np.isfinite(state.pred[0, 0])  # the first sample only starts the candidates
    measured = np.isfinite(v).all(axis=0)
    all_started, all_measured = bool(started.all()), bool(measured.all())  # the usual tick: no masks
    # (In place where it can: at 10,000 UAVs x 15 candidates the pass count is the cost.)
    prev = state.pred if all_started else np.where(started, state.pred, v[:, None, :])
    held = (state.s_prev if all_started else np.where(started, state.s_prev, v))[:, None, :]
    pred = prev - held
    pred *= a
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
        return VelocityIdentState(pred, state.cost, sp, state.lag_s, state.evidence)
    return VelocityIdentState(pred, cost, sp, _estimate(cost, evidence, cfg), evidence)


def _estimate(cost: np.ndarray, evidence: np.ndarray, cfg: VelocityIdentConfig) -> np.ndarray:
    """(N,) the least penalised lag of each UAV's cost (K, N)."""
    eps = 0.05
    penalty = np.log((TAUS + eps) / (cfg.prior_lag_s + eps)) ** 2
    j = (cfg.prior_weight * cost.min(axis=0)) * penalty[:, None]
    j += cost
    vertex = refine_on_grid(TAUS, j.T, j.argmin(axis=0))
    return np.where(evidence < cfg.min_evidence, cfg.prior_lag_s, vertex)


def restart(state: VelocityIdentState) -> VelocityIdentState:
    """After a hover (no setpoint of ours was flown): keep the evidence, restart the predictions."""
    return VelocityIdentState(
        np.full_like(state.pred, np.nan), state.cost, np.zeros_like(state.s_prev), state.lag_s, state.evidence
    )
