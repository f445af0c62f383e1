"""Vectorised kinematic swarm simulator: N unicycles, the real core law, a lossy delayed network.

It calls exactly the functions the companion calls (``companion.core.law.step``, the consensus
max, avoidance); only the world around them is simulated:

- unicycle kinematics integrated exactly over each step (constant rate: an arc), with
  first-order yaw-rate and speed lags integrated exactly too;
- the law runs at ``control.rate_hz`` (0: every step) and its command is held in between;
- each directed link delays messages by ``delay_s`` + U(0, ``jitter_s``), drops them with
  probability ``loss``; a receiver keeps the freshest; values older than the peer timeout
  are ignored;
- the law sees the pose through Gaussian noise (``pose_noise_m``, ``heading_noise_rad``);
- UAVs start at their speed (the SITL engine starts them from hover).

A UAV whose law counts a crossing of the arrival radius has arrived: it stops (hovers) and stops
broadcasting; its neighbours forget it after the peer timeout. The run ends when all have arrived or at ``t_max_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from companion.config import MissionConfig, cbf_config, ident_config, law_config, velocity_ident_config
from companion.core import avoidance, cbf, consensus, ident, velocity_ident
from companion.core.dubins import heading_to_target, path_length
from companion.core.law import BY_NEIGHBOURS, LawState, Obs, receding_cause, step
from companion.core.metrics import close_pairs, lower_bound, spread
from companion.core.setpoint import body_to_world, shape
from companion.report import flags

from .plant import Plant, plant_params, reported_roll_p, reported_velocity_gains


@dataclass
class History:
    t_s: list[float] = field(default_factory=list)
    x_m: list[np.ndarray] = field(default_factory=list)
    y_m: list[np.ndarray] = field(default_factory=list)
    T_s: list[np.ndarray] = field(default_factory=list)
    r_m: list[np.ndarray] = field(default_factory=list)
    omega: list[np.ndarray] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(getattr(self, k)) for k in ("t_s", "x_m", "y_m", "T_s", "r_m", "omega")}


@dataclass
class SimResult:
    summary: dict
    history: History | None
    steps: int
    robot_steps: int


class _Network:
    """Directed links with a delay line; per-link freshest received value."""

    def __init__(self, cfg: MissionConfig, dt_s: float, rng: np.random.Generator) -> None:
        pairs = cfg.edge_list()
        src = [a for a, b in pairs] + [b for a, b in pairs]
        dst = [b for a, b in pairs] + [a for a, b in pairs]
        self.src = np.asarray(src, dtype=np.int64)
        self.dst = np.asarray(dst, dtype=np.int64)
        e = len(self.src)
        k = cfg.comms
        self.delay_s, self.jitter_s, self.loss = k.delay_s, k.jitter_s, k.loss
        self.timeout_s = k.peer_timeout_s
        self.dt = dt_s
        self.slots = int(math.ceil((k.delay_s + k.jitter_s) / dt_s)) + 3
        self.buf_val = np.full((self.slots, e), -np.inf)
        self.buf_stamp = np.full((self.slots, e), -np.inf)
        self.val = np.full(e, -np.inf)
        self.stamp = np.full(e, -np.inf)
        self.received = np.full(e, -np.inf)
        self.busy = [False] * self.slots  # a slot some message lands in
        self.rng = rng
        self.sent = 0
        self.lost = 0

    def deliver(self, step_i: int, now_s: float) -> None:
        s = step_i % self.slots
        if not self.busy[s]:  # nothing lands in this step's slot (most steps: messages leave at ticks)
            return
        self.busy[s] = False
        fresh = self.buf_stamp[s] > self.stamp
        if np.count_nonzero(fresh):  # (ndarray.any costs 3x on a few links; this runs every step)
            self.val[fresh] = self.buf_val[s, fresh]
            self.stamp[fresh] = self.buf_stamp[s, fresh]
            self.received[fresh] = now_s
        self.buf_val[s] = -np.inf
        self.buf_stamp[s] = -np.inf

    def send(self, step_i: int, now_s: float, values: np.ndarray, senders: np.ndarray) -> None:
        """Each UAV in ``senders`` (mask) broadcasts ``values`` to its out-links."""
        on = senders[self.src]
        e = int(on.sum())
        if e == 0:
            return
        idx = np.nonzero(on)[0]
        keep = self.rng.random(e) >= self.loss if self.loss > 0 else np.ones(e, bool)
        self.sent += e
        self.lost += int(e - keep.sum())
        idx = idx[keep]
        lat = np.full(len(idx), self.delay_s)
        if self.jitter_s > 0:
            lat += self.rng.random(len(idx)) * self.jitter_s
        steps = np.maximum(1, np.ceil(lat / self.dt - 1e-9).astype(np.int64))
        slot = (step_i + steps) % self.slots
        newer = now_s > self.buf_stamp[slot, idx]
        slot, idx = slot[newer], idx[newer]
        self.buf_val[slot, idx] = values[self.src[idx]]
        self.buf_stamp[slot, idx] = now_s
        for q in np.unique(slot).tolist():
            self.busy[q] = True

    def neighbour_max(self, n: int, now_s: float) -> np.ndarray:
        return consensus.edge_max(np.full(n, -np.inf), self.dst, self.val, self.received, now_s, self.timeout_s)


def run(
    cfg: MissionConfig, record: bool = True, max_samples: int = 4000, logs_dir: str | Path | None = None
) -> SimResult:
    """Fly the mission in the kinematic world; returns the summary of ``companion sim --json``.

    The world flies ``[plant]``; the law sees the pose through ``plant.pose_noise_m`` and the
    course (direction of travel) through ``plant.heading_noise_rad``, and believes what
    ``[vehicle]`` and the identification say. A UAV that leaves the arena or whose team
    deadline keeps receding stops there (hovers) with its reason, as ``companion fly`` would.
    ``logs_dir``: each UAV's flight log there (``uav<id>.csv``, the companion's schema, one row
    a control tick), at most ``LOGS_MAX_N`` UAVs.
    """
    u = cfg.uavs
    n = len(u)
    dt = cfg.sim.dt_s
    rng = np.random.default_rng(cfg.sim.seed)
    x0 = np.array([a.x_m for a in u])
    y0 = np.array([a.y_m for a in u])
    th0 = np.array([a.theta_rad for a in u])
    v_cmd = np.array([a.speed_m_s for a in u])
    wbar = np.array([a.max_yaw_rate_rad_s for a in u])
    xt = np.array([a.target_x_m for a in u])
    yt = np.array([a.target_y_m for a in u])
    rho = v_cmd / wbar
    plant = Plant(plant_params(cfg.plant), x0, y0, th0, v_cmd, seed=cfg.sim.seed + 1)
    w_cmd = np.zeros(n)
    fwd, left = v_cmd.copy(), np.zeros(n)
    slow = (np.zeros(n), np.zeros(n))  # the turn's acceleration the velocity loop's integral supplies (setpoint)
    w_nose_prev = None  # the nose's rate a tick ago (its change: the attitude's lead)
    drop = cbf.DropBack.none(n)  # the avoidance filter's drop-back state
    trim = np.zeros(n)  # the forward-speed trim (setpoint.speed_trim): the companion holds the speed it plans on
    lcfg = law_config(cfg)
    icfg = ident_config(cfg)
    istate = ident.IdentState.initial(n, icfg)
    # the autopilot's own loop, as `companion fly` reads it
    vcfg = velocity_ident_config(cfg, reported_velocity_gains(cfg.plant), reported_roll_p(cfg.plant))
    vstate = velocity_ident.VelocityIdentState.initial(n, vcfg)
    state = LawState.initial(n)
    net = _Network(cfg, dt, rng)
    radius = cfg.mission.arrival_radius_m
    radius2 = radius * radius
    noise = cfg.plant
    av = cfg.avoidance
    ccfg = cbf_config(cfg)
    cbf_reach = 2.0 * av.disk_radius_m + ccfg.margin_m + 2.0 * float(np.max(v_cmd)) * ccfg.range_s
    sep_stats = Separation(2.0 * av.disk_radius_m)
    box = cfg.arena_box()
    every = max(1, int(round(1.0 / (cfg.control.rate_hz * dt)))) if cfg.control.rate_hz > 0 else 1
    # The loop as it really ticks (plant.loop_rate_hz: an overloaded companion), which the
    # companion measures: the law and the identifiers take the time since the last tick.
    # plant.loop_jitter_s: each tick a further uniform 0..jitter late (a loaded host's scheduler).
    late = (cfg.plant.loop_rate_hz > 0 or cfg.plant.loop_jitter_s > 0) and cfg.control.rate_hz > 0
    if late and cfg.plant.loop_rate_hz > 0:
        every = max(1, int(round(1.0 / (cfg.plant.loop_rate_hz * dt))))
    jitter_steps = int(round(cfg.plant.loop_jitter_s / dt)) if late else 0
    tick_rng = np.random.default_rng(cfg.sim.seed + 1)  # its own stream: the others' draws stay as they were
    period_s = every * dt if late else None
    # plant.loop_latency_s: each UAV's new setpoint reaches the plant 0..latency after its tick's
    # pose (the companion's compute and link under load), before the next tick; until then the
    # last one flies.
    latency_steps = int(round(cfg.plant.loop_latency_s / dt)) if cfg.control.rate_hz > 0 else 0
    apply_k = None  # (N,) the step each UAV's pending setpoint applies at (None: nothing pending)
    fwd_held = left_held = np.zeros(n)  # the setpoint sent last (set at the first tick, step 0)
    flying: tuple = ()  # with a latency: (forward, left, yaw rate) in force until each new one arrives
    tick_k, next_tick_k = -every, 0  # the last tick's step and the next one's

    r0, phi0 = heading_to_target(x0, y0, th0, xt, yt)
    t0_each = path_length(r0, phi0, rho) / v_cmd
    max_t0, lb = lower_bound(r0, phi0, v_cmd, rho)

    active = np.ones(n, bool)
    reason = [""] * n
    steered_s = np.zeros(n)  # how long the filter overrode each one's rate in its monitor's window
    steered_total_s = np.zeros(n)  # ... in the whole flight
    infeasible_ticks = 0  # UAV-ticks on which no rate met every constraint (cbf)
    flown_s = 0.0  # UAV-seconds commanded (the control ticks of the UAVs still flying)
    inside = np.hypot(x0 - xt, y0 - yt) <= radius
    counts = np.zeros(n, bool)
    t_arrive = np.full(n, np.nan)
    fly_throughs = 0
    t_first = None
    d_first = None
    steps_total = int(math.ceil(cfg.sim.t_max_s / dt))
    hist = History() if record else None
    rec_every = max(1, steps_total // max_samples)
    robot_steps = 0
    sep_every = 1 if n <= 1000 else every  # separation every step (each control tick for huge teams)
    logs = _Logs(logs_dir, cfg) if logs_dir is not None else None
    k = 0
    for k in range(steps_total):
        now = k * dt
        net.deliver(k, now)
        if k == next_tick_k:
            if late:  # the loop as it ticked: the time since the last tick, the next one drawn
                period_s = (k - tick_k) * dt
                next_tick_k = k + every + (int(tick_rng.integers(0, jitter_steps + 1)) if jitter_steps else 0)
            else:
                next_tick_k = k + every
            tick_k = k
            hold_s = every * dt if period_s is None else period_s
            xm, ym, thm = plant.p1, plant.p2, plant.course_rad()
            if noise.pose_noise_m > 0:
                xm = xm + rng.normal(0.0, noise.pose_noise_m, n)
                ym = ym + rng.normal(0.0, noise.pose_noise_m, n)
            if noise.heading_noise_rad > 0:
                thm = thm + rng.normal(0.0, noise.heading_noise_rad, n)
            if cfg.control.identify:
                istate = ident.update(istate, thm, w_cmd, icfg, elapsed_s=period_s)
            obs = Obs(xm, ym, thm, xt, yt, v_cmd, wbar, now, istate.lag_s, istate.dead_s, period_s=period_s)
            if cfg.control.identify:  # otherwise the belief is all there is: the deadline takes it
                obs.deadline_coast_s = ident.deadline_coast_s(istate, icfg)
            nmax = net.neighbour_max(n, now)
            omega, value, new_state, cnt = step(obs, nmax, state, lcfg)
            if av.enabled and av.method == "paper":
                trig = avoidance.triggered(xm, ym, thm, v_cmd, rho, av.disk_radius_m, av.trigger_distance_m, active)
                steered_total_s += np.where(trig & active & (omega != wbar), hold_s, 0.0)
                omega = np.where(trig, wbar, omega)
            elif av.enabled:
                horizon = cbf.horizon(new_state.deadline_s - now, ccfg)
                omega, drop, steered, stuck = _safe_rate(
                    omega,
                    xm,
                    ym,
                    thm,
                    plant,
                    v_cmd,
                    wbar,
                    active,
                    av.disk_radius_m,
                    ccfg,
                    cbf_reach,
                    horizon,
                    drop,
                    hold_s,
                    np.broadcast_to(new_state.absorbing, (n,)),
                    None if box is None else box.walls_m,
                )
                steered = np.where(steered, hold_s, 0.0)
                steered_s += steered
                steered_total_s += steered
                infeasible_ticks += int(np.count_nonzero(stuck))
            if av.enabled:  # the law's model of the vehicle follows the rate that was sent
                new_state = replace(new_state, omega_cmd=omega)
                flown_s += hold_s * int(np.count_nonzero(active))
            # Arrived UAVs keep their memory and their last broadcast, and stop commanding.
            window_before = state.watch_s
            state = _merge(state, new_state, active)
            receding = active & (np.broadcast_to(state.receding_s, (n,)) > 0)
            for i in np.nonzero(receding)[0]:
                reason[i] = receding_cause(
                    float(state.receding_s[i]), float(state.receding_own_s[i]), lcfg.converge_window_s, steered_s[i]
                )
            steered_s = np.where(np.broadcast_to(state.watch_s != window_before, (n,)), 0.0, steered_s)
            active &= ~receding
            if apply_k is not None:  # what flies until each UAV's new setpoint arrives
                flying = _flying(k, apply_k, flying, (fwd_held, left_held, w_cmd))
            w_cmd = np.where(active, omega, 0.0)
            counts = np.broadcast_to(cnt, (n,)) & active
            net.send(k, now, np.broadcast_to(value, (n,)), active)
            # The setpoint as the companion sends it: led by the nose's measured rate (the gyro)
            # and the identified velocity lag (setpoint.body_velocity), held for the period.
            w_nose = plant.rate.copy()
            # its change per second over the tick (the attitude's lead, setpoint.body_velocity)
            w_dot = np.zeros(n) if w_nose_prev is None else (w_nose - w_nose_prev) / hold_s
            w_nose_prev = w_nose
            c = cfg.control
            fwd, left, trim, slow = shape(
                trim,
                slow,
                v_cmd,
                np.hypot(plant.v1, plant.v2),
                w_nose,
                plant.yaw,
                hold_s,
                vstate.lag_s,
                vstate.integral_1_s,
                c.speed_hold_s,
                c.speed_trim_max,
                active,
                vcfg.attitude_lag_s,
                w_dot,
            )
            fwd_held, left_held = _held(active, fwd, left)  # until the next tick, or until a UAV stops
            if latency_steps:
                if apply_k is None:
                    flying = (fwd_held, left_held, w_cmd)
                # (at most until the next tick: a loop does not tick again before it has sent)
                apply_k = k + np.minimum(tick_rng.integers(0, latency_steps + 1, n), next_tick_k - k - 1)
            if cfg.control.identify:
                yaw_mid = plant.yaw + 0.5 * hold_s * w_nose  # the autopilot turns it with the nose
                sp1, sp2 = body_to_world(fwd_held, left_held, yaw_mid)
                v_now, sp_now = np.stack([plant.v1, plant.v2], axis=1), np.stack([sp1, sp2], axis=1)
                vstate = velocity_ident.update(vstate, v_now, sp_now, vcfg, elapsed_s=period_s)
            if logs is not None:
                logs.tick(
                    now,
                    active,
                    t_arrive,
                    reason,
                    plant,
                    xm,
                    ym,
                    value,
                    nmax,
                    w_cmd,
                    fwd_held,
                    left_held,
                    hold_s,
                    istate,
                    vstate,
                )
        # The plant flies the held setpoint; stopped UAVs hover.
        if apply_k is not None:
            f_fwd, f_left, f_w = _flying(k, apply_k, flying, (fwd_held, left_held, w_cmd))
            plant.step(dt, np.where(active, f_fwd, 0.0), np.where(active, f_left, 0.0), f_w)
        else:
            plant.step(dt, fwd_held, left_held, w_cmd)
        x, y = plant.p1, plant.p2
        robot_steps += np.count_nonzero(active)
        t = now + dt
        if box is not None:
            out = active & ~box.contains(x, y)
            if np.count_nonzero(out):
                for i in np.nonzero(out)[0]:
                    reason[i] = f"left the arena at ({x[i]:.2f}, {y[i]:.2f}) m, t = {t:.2f} s"
                active &= ~out
                fwd_held, left_held = _held(active, fwd, left)
        d2 = (x - xt) ** 2 + (y - yt) ** 2
        was_inside, inside = inside, d2 <= radius2
        now_in = inside & active
        arrive = now_in & counts
        if np.count_nonzero(now_in):  # (most steps nobody is inside: the rest is skipped)
            fly_throughs += int((now_in & ~was_inside & ~counts).sum())
        if np.count_nonzero(arrive):
            if t_first is None:
                t_first = t
                d_first = np.sqrt(d2)
            t_arrive[arrive] = t
            for i in np.nonzero(arrive)[0]:
                reason[i] = "arrived"
            active &= ~arrive
            fwd_held, left_held = _held(active, fwd, left)
        if n > 1 and k % sep_every == 0:
            sep_stats.update(t, x, y)
        if record and k % rec_every == 0:
            th = plant.course_rad()
            r_true, phi_true = heading_to_target(x, y, th, xt, yt)
            hist.t_s.append(t)
            hist.x_m.append(x.copy())
            hist.y_m.append(y.copy())
            hist.T_s.append(path_length(r_true, phi_true, rho) / v_cmd)
            hist.r_m.append(r_true)
            hist.omega.append(plant.rate.copy())
        if not np.count_nonzero(active):
            break
    t_end = (k + 1) * dt
    for i in range(n):
        if not reason[i]:
            reason[i] = f"no arrival by sim.t_max_s = {cfg.sim.t_max_s:g} s"
    if logs is not None:
        logs.close(t_end, t_arrive, reason)
    arrived = int(np.isfinite(t_arrive).sum())
    if t_first is not None:
        s_m, s_s = spread(d_first, v_cmd, radius)
        ratio = t_first / lb
    else:
        s_m = s_s = ratio = None
    left = sum(r.startswith("left the arena") for r in reason)
    ok = arrived == n and s_s is not None and s_s <= cfg.mission.spread_tolerance_s and left == 0
    summary = {
        "mission": cfg.mission.name,
        "law": cfg.control.law,
        "engine": "kinematic",
        "n": n,
        "arrived": arrived,
        "fly_throughs": fly_throughs,
        "t_first_s": t_first,
        "t_last_s": float(np.nanmax(t_arrive)) if arrived else t_end,
        "max_T0_s": max_t0,
        "lower_bound_s": lb,
        "ratio": ratio,
        "spread_m": s_m,
        "spread_s": s_s,
        "ok": bool(ok),
        "cause": failure_cause(reason, s_s, cfg.mission.spread_tolerance_s, [a.id for a in u]),
        "left_arena": left,
        "plant": cfg.plant.model,
        "messages_sent": net.sent,
        "messages_lost": net.lost,
        "uavs": [
            {
                "id": a.id,
                "T0_s": float(t0_each[i]),
                "t_arrive_s": None if np.isnan(t_arrive[i]) else float(t_arrive[i]),
                "r_at_first_m": None if d_first is None else float(d_first[i]),
                "reason": reason[i],
                "lag_s": float(istate.lag_s[i]),
                "velocity_lag_s": float(vstate.lag_s[i]),
                "velocity_integral_1_s": float(vstate.integral_1_s[i]),
                "dead_s": float(istate.dead_s[i]),
            }
            for i, a in enumerate(u)
        ],
    }
    summary.update(sep_stats.summary(len(u)))
    summary["safe_separation_m"] = sep_stats.safe_m
    summary["spread_tolerance_s"] = cfg.mission.spread_tolerance_s
    if av.enabled and sep_stats.pairs:
        summary["ok"] = False
        if not summary["cause"] or summary["cause"] == "ok":
            summary["cause"] = f"{sep_stats.pairs} pairs closer than 2 r_c = {sep_stats.safe_m:g} m"
    if av.enabled:  # how much the filter (or the paper's rule) flew instead of the law
        summary["avoidance"] = {
            "method": av.method,
            "steered_s": float(steered_total_s.sum()),
            "flown_s": flown_s,
            "infeasible_ticks": infeasible_ticks,
        }
    add_room_to_hold(summary, cfg)
    summary["flags"] = flags(summary)
    return SimResult(summary, hist, k + 1, robot_steps)


LOGS_MAX_N = 200  # flight logs for teams up to this size (a row per UAV and tick is Python's pace)
LOG_MODE = "OFFBOARD"  # the flight mode the logs show: the simulated vehicle flies the companion's setpoints


class _Logs:
    """Each UAV's flight log (:class:`companion.io.flightlog.FlightLog`), written as the simulator
    flies: a tick row per control tick while it flies, and its end as the companion logs it
    (``state fly -> arrived: ...``, or ``fly -> abort: <reason>``), so every tool that reads a
    companion's log reads these. Times: the flight clock as the epoch (the start is 0)."""

    def __init__(self, logs_dir: str | Path, cfg: MissionConfig) -> None:
        from companion.io.flightlog import FlightLog

        if len(cfg.uavs) > LOGS_MAX_N:
            raise ValueError(f"flight logs: at most {LOGS_MAX_N} UAVs, this mission has {len(cfg.uavs)}")
        self.altitude_m = cfg.mission.altitude_m
        self.logs = []
        for a in cfg.uavs:
            log = FlightLog(
                Path(logs_dir) / f"uav{a.id}.csv",
                [],
                (a.target_x_m, a.target_y_m, a.speed_m_s, a.max_yaw_rate_rad_s),
                uav_id=a.id,
                law=cfg.control.law,
            )
            log.start_epoch_s = 0.0
            log.event(0.0, "fly", "state ready -> fly: start (kinematic simulator)", LOG_MODE)
            self.logs.append(log)
        self.flying = np.ones(len(cfg.uavs), bool)

    def _end(self, i: int, t_s: float, reason: str) -> None:
        to = "arrived" if reason == "arrived" else "abort"
        text = f"state fly -> {to}: {'within the arrival radius' if to == 'arrived' else reason}"
        self.logs[i].event(t_s, to, text, LOG_MODE)
        self.flying[i] = False

    def tick(self, now, active, t_arrive, reason, plant, xm, ym, value, nmax, omega, fwd, left, hold_s, istate, vstate):
        """One control tick: the ends of those that stopped since the last, a row for each flying."""
        for i in np.nonzero(self.flying & ~active)[0]:
            self._end(int(i), float(t_arrive[i]) if np.isfinite(t_arrive[i]) else now, reason[i])
        n = len(self.logs)
        value, nmax = np.broadcast_to(value, (n,)), np.broadcast_to(nmax, (n,))
        lag, dead, vlag, vint = (
            np.broadcast_to(a, (n,)) for a in (istate.lag_s, istate.dead_s, vstate.lag_s, vstate.integral_1_s)
        )
        for i in np.nonzero(active)[0]:
            pose = SimpleNamespace(
                x_m=float(xm[i]), y_m=float(ym[i]), z_m=self.altitude_m, theta_rad=float(plant.yaw[i])
            )
            r = math.hypot(self.logs[i].target[0] - pose.x_m, self.logs[i].target[1] - pose.y_m)
            self.logs[i].row(
                now,
                pose,
                r,
                float(value[i]),
                float(nmax[i]),
                float(omega[i]),
                float(fwd[i]),
                0.0,
                LOG_MODE,
                "fly",
                {},
                hold_s,
                0.0,
                0.0,
                left=float(left[i]),
                lag_s=float(lag[i]),
                velocity_lag_s=float(vlag[i]),
                dead_s=float(dead[i]),
                velocity_integral_1_s=float(vint[i]),
            )

    def close(self, t_end: float, t_arrive: np.ndarray, reason: list[str]) -> None:
        for i in np.nonzero(self.flying)[0]:
            self._end(int(i), float(t_arrive[i]) if np.isfinite(t_arrive[i]) else t_end, reason[i])
        for log in self.logs:
            log.close()


def _flying(k: int, apply_k: np.ndarray, old: tuple, new: tuple) -> tuple:
    """(forward, left, yaw rate) the plant flies at step ``k``: each UAV's ``new`` setpoint from its
    ``apply_k`` on, the ``old`` one before (plant.loop_latency_s)."""
    due = k >= apply_k
    return tuple(np.where(due, a_new, a_old) for a_old, a_new in zip(old, new, strict=True))


def _held(active: np.ndarray, fwd_m_s: np.ndarray, left_m_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The body setpoint the plant flies until the next tick: stopped UAVs hover (zero)."""
    return np.where(active, fwd_m_s, 0.0), np.where(active, left_m_s, 0.0)


FULL_PAIRS_N = 200  # up to this many UAVs the distance matrix is cheaper than close_pairs


@dataclass
class Separation:
    """How close the UAVs came: the minimum over the flight and every pair whose disks touched.

    Checked at every simulation step, exactly, with a Verlet list: the pairs within
    ``2 * safe_m`` are found (``close_pairs``: strips and a sweep) only when some UAV has moved more than
    ``safe_m / 2`` since the last search; a pair left out was more than ``2 * safe_m`` apart
    then and, each having moved less than ``safe_m / 2``, is still more than ``safe_m`` apart.
    Between searches only the listed pairs are measured, in numpy, and each listed pair's
    closest approach is kept beside the list; it joins the table of touching pairs (``keys``,
    ``best``) when the list is searched again or read. (Searching every step and keeping the
    pairs in a dict took 5 of the 6 s of a 1,000-UAV second; merging every step's touching pairs
    into the sorted table took a quarter of a 50-UAV Sim-2 run, whose UAVs fly through each other.)
    The minimum is exact whenever some pair is within ``2 * safe_m``; when none is, it is the
    minimum at the searches.
    """

    safe_m: float  # 2 r_c
    min_m: float = math.inf
    _keys: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # i * N + j, sorted (merged)
    _best: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))  # per key: d, t, x_i, y_i, x_j, y_j
    _ci: np.ndarray | None = None  # the listed pairs (i < j) and where everyone stood when listed
    _cj: np.ndarray | None = None
    _at: tuple[np.ndarray, np.ndarray] | None = None
    _n: int = 0
    _list_d: np.ndarray = field(default_factory=lambda: np.zeros(0))  # per listed pair: its closest (inf: not touched)
    _list_row: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))  # ... and its row as in ``best``

    @property
    def keys(self) -> np.ndarray:
        self._flush()
        return self._keys

    @property
    def best(self) -> np.ndarray:
        self._flush()
        return self._best

    @property
    def pairs(self) -> int:
        """How many pairs came closer than 2 r_c."""
        return len(self.keys)

    def _flush(self) -> None:
        """The listed pairs' closest approaches into the table (each pair's closest; the first on a tie)."""
        touched = np.isfinite(self._list_d)
        if not np.count_nonzero(touched):
            return
        k = self._ci[touched].astype(np.int64) * self._n + self._cj[touched]
        rows = self._list_row[touched]
        self._list_d = np.full(len(self._list_d), np.inf)
        if len(self._keys):
            pos = np.searchsorted(self._keys, k)
            known = self._keys[np.minimum(pos, len(self._keys) - 1)] == k
        else:
            pos, known = np.zeros(k.shape, np.int64), np.zeros(k.shape, bool)
        closer = known.copy()
        closer[known] = rows[known, 0] < self._best[pos[known], 0]
        self._best[pos[closer]] = rows[closer]
        new = ~known
        if new.any():
            keys = np.concatenate([self._keys, k[new]])
            order = np.argsort(keys, kind="stable")
            self._keys, self._best = keys[order], np.concatenate([self._best, rows[new]])[order]

    def _list(self, x: np.ndarray, y: np.ndarray) -> None:
        self._flush()
        n, reach = len(x), 2.0 * self.safe_m
        if n <= FULL_PAIRS_N:
            iu, ju = np.triu_indices(n, 1)
            dd = np.hypot(x[iu] - x[ju], y[iu] - y[ju])
            if dd.size:
                self.min_m = min(self.min_m, float(dd.min()))
            near = dd < reach
            self._ci, self._cj = iu[near], ju[near]
        else:
            self._ci, self._cj, dd = close_pairs(x, y, reach)
            if not dd.size:  # nobody within 2 safe_m: the minimum is further, look within 4
                _, _, dd = close_pairs(x, y, 2.0 * reach)
            if dd.size:
                self.min_m = min(self.min_m, float(dd.min()))
        self._at = (x.copy(), y.copy())
        self._n = n
        self._list_d = np.full(len(self._ci), np.inf)
        self._list_row = np.zeros((len(self._ci), 6))

    def update(self, t: float, x: np.ndarray, y: np.ndarray) -> None:
        n = len(x)
        if self._at is None or len(self._at[0]) != n:
            self._list(x, y)
        else:
            moved2 = (x - self._at[0]) ** 2 + (y - self._at[1]) ** 2
            if moved2.max() > (0.5 * self.safe_m) ** 2:
                self._list(x, y)
        i, j = self._ci, self._cj
        if not i.size:
            return
        d = np.hypot(x[i] - x[j], y[i] - y[j])
        self.min_m = min(self.min_m, float(d.min()))
        closer = d < np.minimum(self._list_d, self.safe_m)  # touching, and closer than this pair was
        if not np.count_nonzero(closer):
            return
        q = np.nonzero(closer)[0]
        iq, jq = i[q], j[q]
        self._list_d[q] = d[q]
        row = self._list_row
        row[q, 0], row[q, 1] = d[q], t
        row[q, 2], row[q, 3], row[q, 4], row[q, 5] = x[iq], y[iq], x[jq], y[jq]

    def summary(self, n: int) -> dict:
        """The figures, with the 50 closest pairs (``n``: the team size the keys were made with)."""
        first = np.argsort(self.best[:, 0], kind="stable")[:50]
        return {
            "min_separation_m": None if math.isinf(self.min_m) else self.min_m,
            "pairs_closer_than_2rc": self.pairs,
            "close_pairs": [
                {
                    "i": int(self.keys[q] // n),
                    "j": int(self.keys[q] % n),
                    "d_m": float(self.best[q, 0]),
                    "t_s": float(self.best[q, 1]),
                    "xy_i": [float(v) for v in self.best[q, 2:4]],
                    "xy_j": [float(v) for v in self.best[q, 4:6]],
                }
                for q in first
            ],
        }


def _safe_rate(
    omega: np.ndarray,
    xm: np.ndarray,
    ym: np.ndarray,
    thm: np.ndarray,
    plant: Plant,
    v_cmd: np.ndarray,
    wbar: np.ndarray,
    active: np.ndarray,
    disk_m: float,
    ccfg: cbf.CbfConfig,
    reach_m: float,
    horizon_s: np.ndarray,
    drop: cbf.DropBack,
    period_s: float,
    yielding: np.ndarray,
    walls_m: tuple[float, float, float, float] | None,
) -> tuple[np.ndarray, cbf.DropBack, np.ndarray, np.ndarray]:
    """The law's rates through the barrier filter, every UAV seeing the others within reach; where
    the filter changed the law's rate, and where no rate met every constraint (flying UAVs only).
    ``drop``: the filter's drop-back state, returned for the next tick (none where not flying);
    ``period_s`` the time since the last tick; ``yielding``: the UAVs the law has losing time;
    ``walls_m``: the arena (None: none), whose walls the filter keeps clear of too."""
    i, j, _ = close_pairs(xm, ym, reach_m)
    if i.size == 0 and walls_m is None:
        none = np.zeros(len(xm), bool)
        return omega, cbf.DropBack.none(len(xm)), none, none
    idx, valid = cbf.slots(len(xm), i, j)
    vx, vy = plant.v1, plant.v2
    safe, changed, infeasible, new = cbf.filter_rate(
        omega,
        xm,
        ym,
        thm,
        v_cmd,
        wbar,
        xm[idx],
        ym[idx],
        vx[idx],
        vy[idx],
        valid,
        active[idx],
        np.zeros(idx.shape),
        disk_m,
        ccfg,
        horizon_s,
        drop,
        idx,
        period_s,
        yielding,
        plant.rate[idx],  # each one's turn as it says it: the nose's measured rate, as the companion says it
        walls_m,
        np.asarray(yielding, bool)[idx],  # ... and its time to lose, as it says it
    )
    flying = cbf.DropBack(
        np.where(active, new.sign, 0.0), np.where(active, new.partner, -1), np.where(active, new.held_s, 0.0)
    )
    return np.where(active, safe, omega), flying, changed & active, infeasible & active


def add_room_to_hold(summary: dict, cfg: MissionConfig) -> None:
    """``crowded_holds`` (target pairs without room for both holding circles, with avoidance on)
    and, for a run that is not ok, the one line on them appended to its cause: the first thing
    to change when an early team waited in its own way (:meth:`MissionConfig.room_to_hold`)."""
    pairs = cfg.crowded_holds()
    summary["crowded_holds"] = len(pairs)
    note = cfg.room_to_hold(pairs)
    if note and not summary["ok"]:
        summary["cause"] = f"{summary['cause']}; {note}" if summary.get("cause") else note


def failure_cause(reasons: list[str], spread_s: float | None, tolerance_s: float, ids: list[int]) -> str:
    """One line: why the mission is not ok ('' when it is). The UAVs whose reason is their own
    come first: of a team that stopped `not converging`, the one that kept raising the deadline
    is the cause, the rest say "raised by its neighbours"."""
    bad = [(i, r) for i, r in zip(ids, reasons, strict=True) if r != "arrived"]
    bad.sort(key=lambda b: b[1].endswith(BY_NEIGHBOURS))  # stable: in id order otherwise
    if bad:
        head = "; ".join(f"UAV {i}: {r}" for i, r in bad[:3])
        return head + (f"; and {len(bad) - 3} more" if len(bad) > 3 else "")
    if spread_s is not None and spread_s > tolerance_s:
        return f"spread {spread_s:.3f} s over mission.spread_tolerance_s = {tolerance_s:g} s"
    return ""


def _merge(old: LawState, new: LawState, active: np.ndarray) -> LawState:
    """Take the new law state for active UAVs only."""
    out = {}
    for f in fields(LawState):
        a, b = getattr(new, f.name), getattr(old, f.name)
        out[f.name] = a if a is None or b is None else np.where(active, a, b)
    return LawState(**out)


def report_md(s: dict) -> str:
    """``companion sim --plots DIR``'s report.md: the verdict in one line, then every UAV's outcome."""

    def f(v: float | None, nd: int = 3) -> str:
        return "-" if v is None else f"{v:.{nd}f}"

    verdict = "OK" if s["ok"] else f"FAILED: {s['cause']}"
    lines = [
        f"# {s['mission']} ({s['engine']}, {s['law']} law): {verdict}",
        "",
        f"- arrived {s['arrived']}/{s['n']}; first arrival t* = {f(s['t_first_s'])} s, last {f(s['t_last_s'])} s",
        f"- lower bound {f(s['lower_bound_s'])} s, ratio {f(s['ratio'], 4)}; spread {f(s['spread_s'], 4)} s",
        f"- plant {s['plant']}; left the arena: {s['left_arena']}",
        *(f"- **flag**: {x}" for x in s.get("flags", [])),
        "",
        "| UAV | T_i(0) [s] | arrival [s] | distance at t* [m] | identified lag [s] | outcome |",
        "|---|---|---|---|---|---|",
    ]
    for u in s["uavs"]:
        lines.append(
            f"| {u['id']} | {u['T0_s']:.3f} | {f(u['t_arrive_s'])} | {f(u['r_at_first_m'], 4)} | {u['lag_s']:.3f} |"
            f" {u['reason']} |"
        )
    lines += [""] + [f"![{Path(p).stem}]({Path(p).name})" for p in s.get("plots", [])]
    return "\n".join(lines) + "\n"
