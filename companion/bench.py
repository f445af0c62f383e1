"""``companion bench``: speed figures, printed, never asserted.

Targets (issue 2): closed-form L >= 1000x faster than the brute force; a scalar controller step
<= 20 us (median); the simulator >= 5e6 robot-steps/s at N = 10,000 on one core. The avoidance
filter has no target of its own: its figures say what turning it on costs, on the companion per
tick and in the simulator per robot-step.
"""

from __future__ import annotations

import math
import time

import numpy as np

from companion.config import Generator, MissionConfig, Sim, generate_uavs, with_overrides
from companion.core.dubins import path_length
from companion.core.law import LawConfig, LawState, Obs, step
from companion.harness import harness


def _rate(fn, n_items: int, min_time_s: float = 0.3) -> float:
    """Items per second of ``fn`` (repeated until ``min_time_s`` elapsed)."""
    reps, t0 = 0, time.perf_counter()
    while True:
        fn()
        reps += 1
        dt = time.perf_counter() - t0
        if dt >= min_time_s:
            return reps * n_items / dt


def bench_length(quick: bool) -> None:
    relaxed_length = harness("reference_dubins").relaxed_length

    rng = np.random.default_rng(0)
    n = 100_000
    r = rng.uniform(0.0, 10.0, n)
    phi = rng.uniform(-math.pi, math.pi, n)
    closed = _rate(lambda: path_length(r, phi, 1.0), n)
    scalar = _rate(lambda: path_length(3.0, 1.0, 1.0), 1)
    nb = 50 if quick else 200
    brute = _rate(lambda: relaxed_length(r[:nb], phi[:nb], 1.0), nb, min_time_s=0.5)
    print(f"relaxed Dubins L, closed form (numpy, 1e5 batch): {closed:12.3e} evals/s")
    print(f"relaxed Dubins L, closed form (scalar math):      {scalar:12.3e} evals/s")
    print(f"relaxed Dubins L, brute force (6-word x heading):  {brute:12.3e} evals/s")
    print(f"  speed-up closed/brute: {closed / brute:,.0f}x (target >= 1000x)")


def bench_step() -> None:
    for law in ("robust", "paper"):
        cfg = LawConfig(law=law, dt_s=0.02, yaw_lag_s=0.2)
        state = LawState()
        times = []
        now = 0.0
        x, y, th = 12.72, -1.59, 3.13
        for k in range(3000):
            obs = Obs(x, y, th, 0.0, -2.0, 0.8, 2.0, now, deadline_coast_s=0.2)  # a trusted fit, as most of a flight
            t0 = time.perf_counter()
            omega, value, state, _ = step(obs, 16.0 + now, state, cfg)
            times.append(time.perf_counter() - t0)
            th += float(omega) * 0.02
            x += 0.8 * 0.02 * math.cos(th)
            y += 0.8 * 0.02 * math.sin(th)
            now += 0.02
            if k == 0:
                times.clear()
        t = np.array(times) * 1e6
        print(
            f"scalar controller step ({law:6s}): median {np.median(t):6.1f} us, p99 {np.percentile(t, 99):6.1f} us"
            " (target median <= 20 us)"
        )


def bench_ident() -> None:
    """Per-tick cost of the two in-flight identifications for one UAV, in a turn (excited)."""
    from companion.core import ident, velocity_ident

    icfg, vcfg = ident.IdentConfig(), velocity_ident.VelocityIdentConfig()
    istate, vstate = ident.IdentState.initial(1, icfg), velocity_ident.VelocityIdentState.initial(1, vcfg)
    ti, tv, course, w_act = [], [], 0.0, 0.0
    for k in range(2000):
        w = 0.8 * math.sin(0.03 * k)
        w_act += (w - w_act) * 0.1
        course += w_act * 0.02
        t0 = time.perf_counter()
        istate = ident.update(istate, [course], [w], icfg)
        t1 = time.perf_counter()
        vstate = velocity_ident.update(
            vstate, [[math.cos(course), math.sin(course)]], [[math.cos(course + 0.1), math.sin(course + 0.1)]], vcfg
        )
        t2 = time.perf_counter()
        if k >= 100:
            ti.append(t1 - t0)
            tv.append(t2 - t1)
    print(
        f"identification per tick: course {np.median(ti) * 1e6:6.1f} us, velocity loop {np.median(tv) * 1e6:6.1f} us"
        " (median; both run every tick in flight)"
    )


def bench_avoid(quick: bool) -> None:
    """The barrier filter's cost: one UAV's call per tick as the companion makes it (five
    neighbours and the arena's walls), and the simulator flying the crossing missions with it
    off and on (the filter runs for every UAV on every control tick that has a pair in range).

    The scalar case flies six UAVs straight through the middle of a 10 m arena (the crossing6
    geometry, nobody swerving), so the calls see the pairs come into range, conflict and part."""
    from companion.cli import resolve_config
    from companion.config import load
    from companion.core import cbf

    n, k_ticks, dt = 6, 600, 0.02
    ang = np.arange(n) * 2.0 * math.pi / n
    x0, y0, th = 4.0 * np.cos(ang), 4.0 * np.sin(ang), ang + math.pi + 0.05
    v = np.full(n, 0.7)
    times, infeasible = [], 0
    ccfg, walls = cbf.CbfConfig(), (-5.0, 5.0, -5.0, 5.0)
    for k in range(k_ticks):
        t = k * dt
        x, y = x0 + v * t * np.cos(th), y0 + v * t * np.sin(th)
        vx, vy = v * np.cos(th), v * np.sin(th)
        o = np.arange(1, n)
        t0 = time.perf_counter()
        res = cbf.filter_rate(
            np.array([0.3]), x[:1], y[:1], th[:1], v[:1], np.array([1.3]),
            x[o][None], y[o][None], vx[o][None], vy[o][None], np.ones((1, n - 1), bool),
            np.ones((1, n - 1), bool), np.zeros((1, n - 1)), 0.5, ccfg, cbf.horizon(np.array([10.0 - t]), ccfg),
            None, None, dt, np.array([False]), np.zeros((1, n - 1)), walls,
        )  # fmt: skip
        times.append(time.perf_counter() - t0)
        infeasible += int(res.infeasible[0])
    us = np.array(times[10:]) * 1e6
    print(
        f"avoidance filter, one UAV's tick (5 neighbours + walls): median {np.median(us):6.1f} us,"
        f" p99 {np.percentile(us, 99):6.1f} us ({infeasible} of {k_ticks} ticks infeasible)"
    )
    run = harness("kinematic").run
    for mission in ("crossing6",) if quick else ("crossing6", "crossing10"):
        for on in (False, True):
            cfg = load(resolve_config(mission), [f"avoidance.enabled={str(on).lower()}"])
            t0 = time.perf_counter()
            res = run(cfg, record=False)
            dt_s = time.perf_counter() - t0
            print(
                f"simulator {mission:10s} (avoidance {'on ' if on else 'off'}, the whole flight):"
                f" {res.robot_steps / dt_s:10.3e} robot-steps/s  ({res.steps} steps in {dt_s:.2f} s)"
            )


def bench_sim(quick: bool) -> None:
    run = harness("kinematic").run

    sizes, rates = ((50, 200), (50.0,)) if quick else ((50, 1000, 10_000), (50.0, 0.0))
    for n in sizes:
        for rate in rates:
            # Sim 2's density at every size (50 UAVs in a 10 m disc): 10,000 UAVs in a 10 m disc
            # would overlap a hundred neighbours each, which no team flies.
            gen = Generator(n=n, radius_m=10.0 * math.sqrt(n / 50))
            base = MissionConfig(uavs=generate_uavs(gen, 0), sim=Sim(dt_s=0.001, t_max_s=1.0, seed=0))
            cfg = with_overrides(base, control={"rate_hz": rate}, comms={"delay_s": 0.1, "loss": 0.3})
            t0 = time.perf_counter()
            res = run(cfg, record=False)
            dt = time.perf_counter() - t0
            law_at = "law at 50 Hz" if rate else "law every step"
            print(
                f"simulator N={n:>6} ({law_at:14s}, dt 1 ms): {res.robot_steps / dt:12.3e} robot-steps/s"
                f"  ({res.steps} steps in {dt:.2f} s)"
            )
    print("  target >= 5e6 robot-steps/s at N = 10,000 (Sim 2's density: the disc grows as sqrt(N))")


def bench_auth() -> None:
    """Per message: what a sender adds (encode + sign) and a receiver (parse + verify), in us."""
    from companion import auth, protocol

    k = auth.generate()
    pub = k.public_key().public_bytes_raw()
    team = auth.TeamKeys("m", {"uav2": pub})
    creds = auth.Credentials("ed25519", "uav2", team, k)
    msg = protocol.PeerValue(2, 1, 1.8e9, 1.8e9 + 20.0, "robust", "fly", None, "0123456789abcdef", "fedcba9876543210")
    key = protocol.key("m", "peer", 2)
    data = protocol.encode_peer(msg, "m", creds.sign, creds.team_id)

    def receive() -> None:
        _, sealed = protocol.decode_peer(data, key)
        auth.check(creds, sealed, "uav2")

    plain = protocol.encode_peer(msg, "m")
    send_us = 1e6 / _rate(lambda: protocol.encode_peer(msg, "m", creds.sign, creds.team_id), 1)
    recv_us = 1e6 / _rate(receive, 1)
    bare_us = 1e6 / _rate(lambda: protocol.decode_peer(plain, key), 1)
    print(f"peer message, encode + Ed25519 sign:   {send_us:7.1f} us  ({len(data)} bytes on the wire)")
    print(f"peer message, parse + Ed25519 verify:  {recv_us:7.1f} us  (parse alone {bare_us:.1f} us)")
    print("  verification runs on Zenoh's receive thread, only for messages that change something")


def run_all(quick: bool = False) -> None:
    bench_length(quick)
    bench_step()
    bench_ident()
    bench_auth()
    bench_avoid(quick)
    bench_sim(quick)
