"""``companion replay``: a mission end to end in SITL, N fake PX4s + N ``companion fly`` processes.

Zenoh is wired on loopback with explicit endpoints (UAV index i listens on
``tcp/127.0.0.1:<flight.zenoh_port_base + i>`` and connects to all the others; no router, no
multicast). Every child is stopped on the way out, on success, on Ctrl-C, or when a child dies
(then the replay fails, says which child and why, and keeps the logs).

A run leaves the same evidence whichever way it ends: ``report.md``, the plots and
``summary.json`` in its output folder. A failed or interrupted one says why in one line
(``cause``) and how each UAV's flight ended (its last state change, from its log).
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.config import MissionConfig, load
from companion.core.dubins import heading_to_target, path_length
from companion.core.metrics import crossing_time, lower_bound, spread
from companion.io.flightlog import outcome, read_ticks, rejected
from companion.io.keys import make_team
from companion.io.plots import plot_flight_logs
from companion.report import flags

from .fake_px4 import FakeConfig
from .kinematic import Separation, add_room_to_hold
from .progress import ProgressView, read_progress

CONTROL_PORT_BASE = 14620  # fake instance i takes fault commands on UDP 127.0.0.1:14620+i


class ReplayError(RuntimeError):
    """A child died or the run could not complete; the message names the child.

    ``evidence`` is the failure summary that :func:`run_sitl` wrote (None before that).
    """

    evidence: dict | None = None


@dataclass(frozen=True)
class Action:
    """Something the fault runner does ``at_s`` seconds into the flight (first FLY row)."""

    at_s: float
    kind: str  # "kill" (the companion of UAV index ``index``), "fake" (a control command), "call"
    index: int = 0
    command: dict = field(default_factory=dict)
    call: Callable[[], None] | None = None  # kind "call": run on a thread of its own


@dataclass(frozen=True)
class Plan:
    """Extra arguments per UAV index, timed actions, and which UAVs may leave the mission."""

    fake_args: dict[int, tuple[str, ...]] = field(default_factory=dict)
    fly_args: dict[int, tuple[str, ...]] = field(default_factory=dict)
    actions: tuple[Action, ...] = ()
    may_leave: frozenset[int] = frozenset()  # indices whose companion may end without arriving


def stop_children_on_sigterm() -> None:
    """SIGTERM (systemctl stop, a CI timeout, ``kill``) as Ctrl-C: the runs' ``KeyboardInterrupt``
    path stops every child and writes the evidence, where the default would leave orphans."""
    import signal

    def interrupted(*_: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupted)


def mocap_plan(cfg: MissionConfig, port_offset: int = 0, rate_hz: float = 100.0) -> Plan:
    """Every UAV on motion capture, as in a lab: each fake autopilot has no GPS (``--vision``) and
    streams its true pose through the mocap bridge (``sitl.mocap``, the ``[mocap]`` frame, signed);
    each companion steers by it and forwards it to the autopilot's estimator."""
    base = cfg.flight.zenoh_port_base + port_offset
    fake = {
        i: ("--mocap-hz", str(rate_hz), "--vision", "--zenoh-connect", f"tcp/127.0.0.1:{base + i}", "--no-multicast")
        for i in range(cfg.n)
    }
    return Plan(fake_args=fake, fly_args={i: ("--pose", "mocap", "--forward-mocap") for i in range(cfg.n)})


MAVLINK_PORT_BASE = FakeConfig.port_base  # companion i listens on udp 14540+i, as for PX4 SITL
FAKE_PORT_BASE = FakeConfig.local_base  # fake instance i sends from udp 14580+i


def control_port(index: int, offset: int = 0) -> int:
    return CONTROL_PORT_BASE + offset + index


def _started(cfg: MissionConfig, out: Path) -> bool:
    for u in cfg.uavs:
        path = out / f"uav{u.id}.csv"
        if path.exists() and "-> fly" in path.read_text():
            return True
    return False


def _spawn(args: list[str], log: Path) -> subprocess.Popen:
    f = log.open("w")
    return subprocess.Popen([sys.executable, *args], stdout=f, stderr=subprocess.STDOUT, start_new_session=True)


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    end = time.monotonic() + 10
    for p in procs:
        try:
            p.wait(max(0.1, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


def run_sitl(
    config: str,
    sets: list[str],
    out: Path,
    view: ProgressView | None = None,
    plan: Plan | None = None,
    port_offset: int = 0,
    connect: list[str] | tuple[str, ...] = (),
) -> dict:
    """Fly ``config`` in SITL; return the summary of ``companion sim --json`` with engine 'sitl'.

    The team's keys are made afresh in ``out/keys`` for every run (``comms.auth = "ed25519"``,
    the default), so a replay is authenticated end to end and no two runs share keys.
    ``port_offset`` shifts every local port (a second replay on the same machine); ``connect``
    adds Zenoh endpoints every companion connects to (e.g. another replay's).

    With a fault ``plan`` the UAVs in ``plan.may_leave`` may end without arriving (the summary
    is then over the others, and ``left`` lists them with their exit status). On failure
    (:class:`ReplayError`, whose ``evidence`` is then the failure summary) or interruption the
    report, plots and JSON are written all the same.
    """
    cfg = load(config, sets)
    try:
        s = _fly_all(cfg, config, sets, out, view, plan, port_offset, tuple(connect))
    except ReplayError as exc:
        exc.evidence = write_failure(cfg, out, str(exc))
        raise
    except KeyboardInterrupt:
        write_failure(cfg, out, "interrupted (Ctrl-C or SIGTERM): every child was stopped")
        raise
    _write_json(out, s)
    return s


def _fly_all(
    cfg: MissionConfig,
    config: str,
    sets: list[str],
    out: Path,
    view: ProgressView | None,
    plan: Plan | None,
    port_offset: int = 0,
    connect: tuple[str, ...] = (),
) -> dict:
    plan = plan or Plan()
    out.mkdir(parents=True, exist_ok=True)
    n = cfg.n
    base = cfg.flight.zenoh_port_base + port_offset
    set_args = [a for s in sets for a in ("--set", s)]
    key_args: list[str] = []
    if cfg.comms.auth != "none":
        make_team(cfg, out / "keys")
        key_args = ["--keys", str(out / "keys")]
    fakes, flies, names = [], [], {}
    threads: list[threading.Thread] = []
    done: list[dict] = []  # the actions carried out, with their wall-clock time (logs use it too)
    try:
        for i in range(n):
            p = _spawn(
                [
                    "-m",
                    "companion.cli",
                    "fake-px4",
                    "--instance",
                    str(i),
                    "--config",
                    config,
                    "--control-port",
                    str(control_port(i, port_offset)),
                    "--port-base",
                    str(MAVLINK_PORT_BASE + port_offset),
                    "--local-base",
                    str(FAKE_PORT_BASE + port_offset),
                    *key_args,
                    *set_args,
                    *plan.fake_args.get(i, ()),
                ],
                out / f"fake{i}.out",
            )
            fakes.append(p)
            names[p.pid] = f"fake_px4 instance {i}"
        for i, u in enumerate(cfg.uavs):
            zargs = ["--zenoh-listen", f"tcp/127.0.0.1:{base + i}", "--no-multicast"]
            for j in range(n):
                if j != i:
                    zargs += ["--zenoh-connect", f"tcp/127.0.0.1:{base + j}"]
            for e in connect:
                zargs += ["--zenoh-connect", e]
            p = _spawn(
                [
                    "-m",
                    "companion.cli",
                    "fly",
                    "--config",
                    config,
                    "--uav",
                    str(u.id),
                    "--connect",
                    f"udpin://0.0.0.0:{MAVLINK_PORT_BASE + port_offset + i}",
                    *zargs,
                    *key_args,
                    "--log",
                    str(out / f"uav{u.id}.csv"),
                    *set_args,
                    *plan.fly_args.get(i, ()),
                ],
                out / f"fly{u.id}.out",
            )
            flies.append(p)
            names[p.pid] = f"companion fly --uav {u.id}"
        next_progress = 0.0
        limit = time.monotonic() + cfg.flight.takeoff_timeout_s + cfg.flight.ready_timeout_s + cfg.flight.max_flight_s
        pending = sorted(plan.actions, key=lambda a: a.at_s)
        t_fly: float | None = None
        while any(p.poll() is None for p in flies):
            for p in fakes:
                if p.poll() is not None:
                    raise ReplayError(f"{names[p.pid]} died (exit {p.returncode}); see {out}/fake*.out")
            for i, p in enumerate(flies):
                if p.poll() not in (None, 0) and i not in plan.may_leave:
                    raise ReplayError(f"{names[p.pid]} failed (exit {p.returncode}); see {out}/fly*.out")
            if pending and t_fly is None and _started(cfg, out):
                t_fly = time.monotonic()
            while pending and t_fly is not None and time.monotonic() - t_fly >= pending[0].at_s:
                a = pending.pop(0)
                done.append({"at_s": a.at_s, "wall_s": time.time(), "kind": a.kind, "index": a.index})
                threads += _act(a, flies, view.note if view else None, port_offset)
            if time.monotonic() > limit:
                raise ReplayError("the flight did not finish in time")
            if view and time.monotonic() >= next_progress:
                next_progress = time.monotonic() + 1.0
                view.update(read_progress(cfg, out))
            time.sleep(0.2)
        bad = [names[p.pid] for i, p in enumerate(flies) if p.returncode != 0 and i not in plan.may_leave]
        if bad:
            raise ReplayError(f"{', '.join(bad)} did not arrive; see {out}")
        if pending:
            raise ReplayError(f"the flight ended before the fault at {pending[0].at_s} s was injected")
    finally:
        for t in threads:
            t.join(10)
        _stop(flies + fakes)
    arrived = [i for i, p in enumerate(flies) if p.returncode == 0]
    if not arrived:
        raise ReplayError(f"no UAV arrived; see {out}")
    s = summarise(cfg, [out / f"uav{cfg.uavs[i].id}.csv" for i in arrived], out, [cfg.uavs[i] for i in arrived])
    s["left"] = {cfg.uavs[i].id: flies[i].returncode for i in range(n) if i not in arrived}
    s["actions"] = done
    return s


def _act(a: Action, flies: list[subprocess.Popen], say, port_offset: int = 0) -> list[threading.Thread]:
    """Carry out one fault action now; a "call" runs on its own thread (returned, to join)."""
    from . import fake_control

    if say:
        say(f"fault at {a.at_s:.1f} s: {a.kind} {a.index} {a.command or ''}".rstrip())
    if a.kind == "kill":
        flies[a.index].kill()
    elif a.kind == "fake":
        reply = fake_control.send(control_port(a.index, port_offset), a.command)
        if not reply.get("ok"):
            raise ReplayError(f"fake_px4 instance {a.index} refused {a.command}: {reply.get('error')}")
    elif a.kind == "call" and a.call is not None:
        t = threading.Thread(target=a.call, daemon=True, name="fault-call")
        t.start()
        return [t]
    else:
        raise ReplayError(f"unknown fault action {a.kind!r}")
    return []


def timing(cfg: MissionConfig, logs: list[Path]) -> dict:
    """Setpoint-path timing measured in the flight logs (never assumed)."""
    period, pose_age, latency, peer_age = [], [], [], []
    for path in logs:
        d = read_ticks(path, peers=True)
        period += list(d["tick_period_s"][1:])
        pose_age += list(d["pose_age_s"])
        latency += list(d["pose_to_setpoint_s"])
        for k, v in d.items():
            if k.startswith("peer"):
                peer_age += list(v[np.isfinite(v)])
    target = 1.0 / cfg.control.rate_hz
    err = np.abs(np.array(period) - target)

    def pct(a: list[float], q: float) -> float:
        return float(np.percentile(a, q)) if a else float("nan")

    return {
        # ticks per second, not 1 / the median period: the loop keeps an absolute schedule, so a
        # wake-up late by e makes one period long and the next short, and with the lateness skewed
        # most periods are a little short (ring10 on CI: 60 % near 19.7 ms, a third near 20.7 ms,
        # the median 19.8 ms, "50.5 Hz" for a loop that ran 49.99). A burst still shows here.
        "rate_hz": float(len(period) / np.sum(period)) if period else float("nan"),
        "tick_error_p99_ms": pct(list(err), 99) * 1e3,
        "tick_error_median_ms": pct(list(err), 50) * 1e3,
        "pose_age_median_ms": pct(pose_age, 50) * 1e3,
        "pose_age_p99_ms": pct(pose_age, 99) * 1e3,
        "pose_to_setpoint_p99_ms": pct(latency, 99) * 1e3,
        "peer_age_median_ms": pct(peer_age, 50) * 1e3,
        "peer_age_p99_ms": pct(peer_age, 99) * 1e3,
    }


def comparison(cfg: MissionConfig) -> list[dict]:
    """The same mission in the kinematic simulator, robust and paper's law."""
    from companion.config import with_overrides

    from .kinematic import run

    out = []
    for law in ("robust", "paper"):
        s = run(with_overrides(cfg, control={"law": law}), record=False).summary
        out.append(
            {k: s[k] for k in ("engine", "law", "arrived", "n", "t_first_s", "ratio", "spread_m", "spread_s", "ok")}
        )
    return out


def first_entry(data: list[dict], radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Each UAV's entry time into its arrival disc, and every distance at the first entry.

    Measured: each logged r belongs to the pose's time (tick time - pose age); an entry is the
    interpolated crossing of R, not the tick that noticed it (up to 20 ms later).
    """
    t_meas = [d["t_epoch_s"] - d["pose_age_s"] for d in data]
    t_arr = np.array([crossing_time(tm, d["r_m"], radius_m) for tm, d in zip(t_meas, data, strict=True)])
    t_star = float(t_arr.min())
    dist = np.array([max(float(np.interp(t_star, tm, d["r_m"])), radius_m) for tm, d in zip(t_meas, data, strict=True)])
    dist[int(np.argmin(t_arr))] = radius_m
    return t_arr, dist


SEPARATION_DT_S = 0.01  # the logged poses (50 Hz) interpolated onto this grid for the separation


def separation(data: list[dict], safe_m: float) -> Separation:
    """How close the UAVs came, from their logs: every pose interpolated onto one time grid.

    The grid spans the first to the last logged tick of anyone; before its own first tick a
    UAV is where it started, after its last one where it stopped (hovering, then Hold), which is
    what ``np.interp`` holds at the ends. Each pose at its measurement time (tick - pose age).
    """
    sep = Separation(safe_m)
    t_meas = [d["t_epoch_s"] - d["pose_age_s"] for d in data]
    t0 = min(float(t[0]) for t in t_meas)
    t1 = max(float(t[-1]) for t in t_meas)
    for t in np.arange(t0, t1 + SEPARATION_DT_S, SEPARATION_DT_S):
        x = np.array([np.interp(t, tm, d["x_m"]) for tm, d in zip(t_meas, data, strict=True)])
        y = np.array([np.interp(t, tm, d["y_m"]) for tm, d in zip(t_meas, data, strict=True)])
        sep.update(float(t - t0), x, y)
    return sep


def summarise(cfg: MissionConfig, logs: list[Path], out: Path, uavs: list | None = None) -> dict:
    """The same metrics as the kinematic simulator, from the flight logs (true = logged pose).

    ``uavs`` (default: all of the mission) are the UAVs whose ``logs`` these are.
    """
    data = [read_ticks(p) for p in logs]
    team = list(uavs) if uavs is not None else list(cfg.uavs)
    t0 = min(d["t_epoch_s"][0] for d in data)
    t_arr, dist = first_entry(data, cfg.mission.arrival_radius_m)
    t_star = float(t_arr.min())
    every = cfg.uavs
    v = np.array([u.speed_m_s for u in every])
    rho = np.array([u.rho_m for u in every])
    r0, phi0 = heading_to_target(
        np.array([u.x_m for u in every]),
        np.array([u.y_m for u in every]),
        np.array([u.theta_rad for u in every]),
        np.array([u.target_x_m for u in every]),
        np.array([u.target_y_m for u in every]),
    )
    t0_each = dict(zip([u.id for u in every], path_length(r0, phi0, rho) / v, strict=True))
    max_t0, lb = lower_bound(r0, phi0, v, rho)
    s_m, s_s = spread(dist, np.array([u.speed_m_s for u in team]), cfg.mission.arrival_radius_m)
    arrived = len(data)
    summary = {
        "mission": cfg.mission.name,
        "law": cfg.control.law,
        "engine": "sitl",
        "n": cfg.n,
        "arrived": arrived,
        "fly_throughs": sum(p.read_text().count("fly-through") for p in logs),
        "t_first_s": t_star - t0,
        "t_last_s": float(t_arr.max()) - t0,
        "max_T0_s": max_t0,
        "lower_bound_s": lb,
        "ratio": (t_star - t0) / lb,
        "spread_m": s_m,
        "spread_s": s_s,
        "ok": bool(arrived == len(team) and s_s <= cfg.mission.spread_tolerance_s),
        "uavs": [
            {
                "id": u.id,
                "T0_s": float(t0_each[u.id]),
                "t_arrive_s": float(t_arr[i] - t0),
                "r_at_first_m": float(dist[i]),
            }
            for i, u in enumerate(team)
        ],
    }
    sep = separation(data, 2.0 * cfg.avoidance.disk_radius_m)
    summary.update(sep.summary(len(data)))
    summary["safe_separation_m"] = sep.safe_m
    if cfg.avoidance.enabled and sep.pairs:  # avoidance promised 2 r_c: a pair that came closer fails
        summary["ok"] = False
        summary["cause"] = f"{sep.pairs} pairs closer than 2 r_c = {sep.safe_m:g} m"
    summary["timing"] = timing(cfg, logs)
    summary["spread_tolerance_s"] = cfg.mission.spread_tolerance_s
    summary["rejected"] = rejected_by_uav(cfg, out)
    summary["kinematic"] = comparison(cfg)
    add_room_to_hold(summary, cfg)
    summary["flags"] = flags(summary)
    plots = plot_flight_logs([str(p) for p in logs], out, f"{cfg.mission.name} (SITL)", cfg.mission.arrival_radius_m)
    summary["plots"] = [str(p) for p in plots]
    (out / "report.md").write_text(report_md(summary))
    return summary


def report_md(s: dict) -> str:
    lines = [
        f"# Replay: {s['mission']} ({s['engine']}, {s['law']} law)",
        "",
        f"- first arrival t* = {s['t_first_s']:.3f} s, last {s['t_last_s']:.3f} s",
        f"- max T_i(0) = {s['max_T0_s']:.3f} s, lower bound {s['lower_bound_s']:.3f} s, ratio {s['ratio']:.4f}",
        f"- spread at t*: {s['spread_m']:.4f} m, {s['spread_s']:.4f} s -> {'OK' if s['ok'] else 'NOT OK'}",
        f"- closest two UAVs: {'-' if s['min_separation_m'] is None else format(s['min_separation_m'], '.3f')} m"
        f" apart; pairs closer than 2 r_c ="
        f" {s['safe_separation_m']:g} m: {s['pairs_closer_than_2rc']}",
        *(f"- **flag**: {x}" for x in s.get("flags", [])),
        "",
        "| UAV | T_i(0) [s] | arrival [s] | distance at t* [m] |",
        "|---|---|---|---|",
    ]
    for u in s["uavs"]:
        lines.append(f"| {u['id']} | {u['T0_s']:.3f} | {u['t_arrive_s']:.3f} | {u['r_at_first_m']:.4f} |")

    def f(v, nd=3):
        return "-" if v is None else f"{v:.{nd}f}"

    lines += [
        "",
        "## The same mission elsewhere",
        "",
        "| engine | law | arrived | t* [s] | ratio | spread [s] |",
        "|---|---|---|---|---|---|",
        f"| sitl | {s['law']} | {s['arrived']}/{s['n']} | {f(s['t_first_s'])} | {f(s['ratio'], 4)} |"
        f" {f(s['spread_s'], 4)} |",
    ]
    for k in s.get("kinematic", []):
        lines.append(
            f"| {k['engine']} | {k['law']} | {k['arrived']}/{k['n']} | {f(k['t_first_s'])} |"
            f" {f(k['ratio'], 4)} | {f(k['spread_s'], 4)} |"
        )
    lines += [
        "",
        "`sitl`: this run (fake PX4s, real MAVSDK and Zenoh). `kinematic robust`: the simulator on the"
        " same mission and plant, what the run should look like. `kinematic paper`: the paper's law as"
        " printed, which assumes the vehicle turns at once; with a lagging vehicle it often misses"
        " (`docs/paper-notes.md`).",
    ]
    t = s.get("timing")
    if t:
        lines += [
            "",
            "## Timing (measured in the flight logs)",
            "",
            f"- loop rate {t['rate_hz']:.2f} Hz; tick period error median {t['tick_error_median_ms']:.2f} ms,"
            f" p99 {t['tick_error_p99_ms']:.2f} ms (target <= 2 ms{'' if t['tick_error_p99_ms'] <= 2 else ': OVER'})",
            f"- pose age median {t['pose_age_median_ms']:.1f} ms, p99 {t['pose_age_p99_ms']:.1f} ms;"
            f" pose-to-setpoint p99 {t['pose_to_setpoint_p99_ms']:.1f} ms",
            f"- peer value age median {t['peer_age_median_ms']:.1f} ms, p99 {t['peer_age_p99_ms']:.1f} ms",
        ]
    lines += rejected_md(s.get("rejected", {}))
    lines += [""] + [f"![{Path(p).stem}]({Path(p).name})" for p in s.get("plots", [])]
    return "\n".join(lines) + "\n"


def rejected_by_uav(cfg: MissionConfig, out: Path) -> dict[str, dict[str, int]]:
    """Every companion's refused messages, by ``source.reason``, from its log (UAV id as a string)."""
    return {str(u.id): rejected(out / f"uav{u.id}.csv") for u in cfg.uavs}


def rejected_md(by_uav: dict[str, dict[str, int]]) -> list[str]:
    reasons = sorted({k for counts in by_uav.values() for k in counts})
    if not reasons:
        return ["", "## Rejected messages", "", "None: every message each companion received was accepted."]
    head = "| reason | " + " | ".join(f"UAV {u}" for u in by_uav) + " |"
    lines = ["", "## Rejected messages (counted by each companion)", "", head, "|---" * (len(by_uav) + 1) + "|"]
    for r in reasons:
        lines.append(f"| {r} | " + " | ".join(str(c.get(r, 0)) for c in by_uav.values()) + " |")
    return lines


def _write_json(out: Path, s: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(
        json.dumps(s, indent=1, default=lambda o: o.item() if hasattr(o, "item") else str(o))
    )


def write_failure(cfg: MissionConfig, out: Path, cause: str) -> dict:
    """The evidence of a run that did not complete: report.md, whatever plots the logs allow, summary.json.

    Nothing here may hide the cause: a plot that cannot be drawn (a log cut short) is named in
    the report, and the summary is written regardless.
    """
    out.mkdir(parents=True, exist_ok=True)
    logs = [out / f"uav{u.id}.csv" for u in cfg.uavs]
    ends = [outcome(p) for p in logs]
    flown = []
    for p in logs:
        try:
            read_ticks(p)
            flown.append(p)
        except (OSError, ValueError, KeyError):
            pass
    s: dict = {
        "mission": cfg.mission.name,
        "law": cfg.control.law,
        "engine": "sitl",
        "n": cfg.n,
        "arrived": sum(e.arrived for e in ends),
        "ok": False,
        "cause": cause,
        "uavs": [
            {"id": u.id, "state": e.state, "reason": e.reason, "arrived": e.arrived}
            for u, e in zip(cfg.uavs, ends, strict=True)
        ],
        "plots": [],
        "rejected": rejected_by_uav(cfg, out),
    }
    if flown:
        try:
            s["timing"] = timing(cfg, flown)
        except (ValueError, KeyError, IndexError) as exc:
            s["timing_error"] = str(exc)
        try:
            s["plots"] = [
                str(p)
                for p in plot_flight_logs(
                    [str(p) for p in flown], out, f"{cfg.mission.name} (FAILED)", cfg.mission.arrival_radius_m
                )
            ]
        except Exception as exc:  # noqa: BLE001 - a plot must not hide the cause
            s["plot_error"] = f"{type(exc).__name__}: {exc}"
    (out / "report.md").write_text(failure_md(s))
    _write_json(out, s)
    return s


def failure_md(s: dict) -> str:
    lines = [
        f"# Replay: {s['mission']} ({s['engine']}, {s['law']} law): FAILED",
        "",
        f"**Why:** {s['cause']}",
        "",
        f"{s['arrived']} of {s['n']} arrived.",
        "",
        "| UAV | last state | why | arrived |",
        "|---|---|---|---|",
    ]
    lines += [
        f"| {u['id']} | {u['state'] or '-'} | {u['reason']} | {'yes' if u['arrived'] else 'no'} |" for u in s["uavs"]
    ]
    lines += rejected_md(s.get("rejected", {}))
    if "plot_error" in s:
        lines += ["", f"Plots could not be drawn: {s['plot_error']}"]
    lines += [""] + [f"![{Path(p).stem}]({Path(p).name})" for p in s["plots"]]
    return "\n".join(lines) + "\n"
