"""``companion`` command line: sim, fly, mocap, fake-px4, replay, keys, plot, zenoh-config, router, bench.

Exit status: 0 when the mission is ok, 1 when it is not, 2 on bad input (config, arguments).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from importlib import resources
from pathlib import Path

from companion import cli_parser
from companion.cli_parser import DEFAULT_MISSION, FAULT_MISSION, REPLAY_MISSION
from companion.config import ConfigError, MissionConfig, load
from companion.harness import harness


def _fmt(v: object, nd: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def _human(summary: dict) -> str:
    s = summary
    lines = [
        f"mission {s['mission']}  law {s['law']}  engine {s['engine']}  n {s['n']}",
        f"  arrived {s['arrived']}/{s['n']}  fly-throughs {s['fly_throughs']}"
        f"  first arrival t* = {_fmt(s['t_first_s'])} s  last = {_fmt(s['t_last_s'])} s",
        f"  max T_i(0) = {_fmt(s['max_T0_s'])} s  lower bound = {_fmt(s['lower_bound_s'])} s"
        f"  ratio = {_fmt(s['ratio'], 4)}",
        f"  spread at t*: {_fmt(s['spread_m'], 4)} m, {_fmt(s['spread_s'], 4)} s  ->  {'OK' if s['ok'] else 'NOT OK'}",
    ]
    if s.get("min_separation_m") is not None and s.get("safe_separation_m") is not None:
        lines.append(  # the figure a lab's hardware depends on, avoidance or not
            f"  closest pair {_fmt(s['min_separation_m'])} m (2 r_c = {s['safe_separation_m']:g} m):"
            f" {s.get('pairs_closer_than_2rc', 0)} pairs closer"
        )
    av = s.get("avoidance")
    if av:
        share = av["steered_s"] / av["flown_s"] if av["flown_s"] > 0 else 0.0
        stuck = f", {av['infeasible_ticks']} UAV-ticks with no rate meeting every constraint"
        lines.append(
            f"  avoidance {av['method']}: steered {av['steered_s']:.1f} of {av['flown_s']:.1f} UAV-seconds flown"
            f" ({100 * share:.0f} %)" + (stuck if av["method"] == "cbf" else "")
        )
    if s.get("cause"):
        lines.append(f"  why: {s['cause']}")
    elif s.get("crowded_holds"):
        lines.append(f"  room to hold: {s['crowded_holds']} target pairs too close for both holding circles")
    lines.append("  uav   T0_s   t_arrive_s  r_at_first_m")
    for u in s["uavs"][:20]:
        lines.append(
            f"  {u['id']:>3}  {_fmt(u['T0_s']):>7}  {_fmt(u['t_arrive_s']):>9}  {_fmt(u['r_at_first_m'], 4):>10}"
        )
    if len(s["uavs"]) > 20:
        lines.append(f"  ... {len(s['uavs']) - 20} more (use --json)")
    lines += [f"  FLAG: {x}" for x in s.get("flags", [])]
    return "\n".join(lines)


def _shipped_dir():
    """The shipped missions: the checkout's mission_configs/, or the installed package's copy."""
    local = Path(__file__).resolve().parent.parent / "mission_configs"
    return local if local.is_dir() else resources.files("companion.missions")


def resolve_config(path: str | None, default: str = DEFAULT_MISSION, prefer: str = "") -> str:
    """A path as given; else a shipped mission by name (``sim1_group2``, ``sitl/ring5.toml``;
    ``prefer="sitl/"`` looks there first); nothing given: ``default`` (works from an installed wheel)."""
    name = path or default
    if path and Path(path).exists():
        return path
    shipped = _shipped_dir()
    for candidate in (f"{prefer}{name}", f"{prefer}{name}.toml", name, f"{name}.toml"):
        if shipped.joinpath(candidate).is_file():
            return str(shipped.joinpath(candidate))
    return path or str(shipped.joinpath(default))


def shipped_missions() -> list[tuple[str, str]]:
    """(name, first comment line) of every shipped mission: top level for `companion sim`,
    ``sitl/`` for `companion replay` (they believe the fake PX4's lags)."""
    out = []
    root = _shipped_dir()
    for sub in ("", "sitl"):
        folder = root.joinpath(sub) if sub else root
        for f in sorted(folder.iterdir(), key=lambda x: x.name):
            if f.name.endswith(".toml"):
                first = next(iter(f.read_text().splitlines()), "")
                out.append((f"{sub}/{f.name}" if sub else f.name, first.lstrip("# ").strip()))
    return out


def cmd_list(_: argparse.Namespace) -> int:
    print("shipped missions (give the name, or the path under mission_configs/):")
    for name, what in shipped_missions():
        print(f"  {name:28s} {what[:88]}")
    print("top level: for `companion sim`; sitl/: for `companion replay` (they believe the fake PX4's 0.2 s lags)")
    return 0


def cmd_sim(args: argparse.Namespace) -> int:
    if args.list:
        return cmd_list(args)
    kinematic = harness("kinematic")
    report_md, run = kinematic.report_md, kinematic.run

    cfg: MissionConfig = load(resolve_config(args.config), args.set or [])
    # Before the flight: a directory we cannot write is bad input, not a crash after it.
    for what, where in (("plots", args.plots), ("flight logs", args.logs)):
        if where:
            try:
                Path(where).mkdir(parents=True, exist_ok=True)
                probe = Path(where) / ".companion-write-test"
                probe.write_text("")
                probe.unlink()
            except OSError as exc:
                print(f"companion sim: cannot write the {what} to {where}: {exc.strerror or exc}", file=sys.stderr)
                return 2
    if args.logs and len(cfg.uavs) > kinematic.LOGS_MAX_N:
        print(
            f"companion sim: --logs: at most {kinematic.LOGS_MAX_N} UAVs, this mission has {len(cfg.uavs)}",
            file=sys.stderr,
        )
        return 2
    result = run(cfg, record=bool(args.plots), logs_dir=args.logs)
    s = result.summary
    if args.plots:
        import numpy as np

        from companion.io.plots import write_mission_plots

        h = result.history.arrays()
        targets = np.array([[u.target_x_m, u.target_y_m] for u in cfg.uavs])
        files = write_mission_plots(
            args.plots,
            h["t_s"],
            h["x_m"],
            h["y_m"],
            h["T_s"],
            h["r_m"],
            h["omega"],
            targets,
            [u.id for u in cfg.uavs],
            s["t_first_s"],
            f"{cfg.mission.name} ({cfg.control.law})",
            radius_m=cfg.mission.arrival_radius_m,
            t_last=s["t_last_s"],
            arrived=[u["t_arrive_s"] is not None for u in s["uavs"]],
        )
        s["plots"] = [str(f) for f in files]
        # The evidence, whichever way the run went: the plots, the report and the JSON together.
        (Path(args.plots) / "report.md").write_text(report_md(s))
        (Path(args.plots) / "summary.json").write_text(json.dumps(s, indent=1))
        s["plots"] += [str(Path(args.plots) / "report.md"), str(Path(args.plots) / "summary.json")]
    if args.logs:
        s["logs"] = [str(Path(args.logs) / f"uav{a.id}.csv") for a in cfg.uavs]
    if args.json:
        print(json.dumps(s))
    else:
        print(_human(s))
        for f in s.get("plots", []) + s.get("logs", []):
            print(f"  wrote {f}")
    return 0 if s["ok"] else 1


def cmd_fly(args: argparse.Namespace) -> int:
    import asyncio
    import logging
    import time

    from companion.io.zenoh_link import ZenohSettings
    from companion.node import Node, NodeOptions

    if not args.config:
        print("companion fly: which mission? give MISSION (or --config MISSION), as on every UAV", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    cfg = load(resolve_config(args.config), args.set or [])
    idx = cfg.index_of(args.uav)
    url = args.connect or f"udpin://0.0.0.0:{14540 + idx}"
    zs = ZenohSettings(
        listen=tuple(args.zenoh_listen),
        connect=tuple(args.zenoh_connect),
        multicast=False if args.no_multicast else None,
        config_file=args.zenoh_config,
    )
    log_path = args.log.replace("{start}", time.strftime("%Y%m%d-%H%M%S")) if args.log else None
    opts = NodeOptions(cfg, args.uav, url, zs, log_path, args.pose, args.forward_mocap, keys_dir=args.keys)
    if args.fault_clock_offset:
        from companion import clock

        clock.set_offset(args.fault_clock_offset)
    if args.fault_stall:
        at_s, _, for_s = args.fault_stall.partition(":")
        opts.stall_at_s, opts.stall_for_s = float(at_s), float(for_s or 2.0)
    node = Node(opts)
    try:
        rc = asyncio.run(node.run())
    except KeyboardInterrupt:
        node.result, rc = f"stopped by a signal in state {node.state.value}", 130
    print(f"companion fly: uav {args.uav}: {node.result}")
    return rc


def _mock_body(text: str, axes: str) -> tuple[str, tuple, tuple]:
    """``NAME=X,Y,Z[,YAW_DEG]`` in the mocap system's own frame, the yaw about its vertical axis
    (Y for ``y_up``, Z otherwise: up for ``z_up``, down for ``ned`` as NED headings go)."""
    name, _, nums = text.partition("=")
    try:
        v = [float(x) for x in nums.split(",")]
        if not name or len(v) not in (3, 4):
            raise ValueError
    except ValueError:
        raise ConfigError(f"--mock-body {text!r}: expected NAME=X,Y,Z[,YAW_DEG]") from None
    half = math.radians(v[3] if len(v) == 4 else 0.0) / 2
    c, s = math.cos(half), math.sin(half)
    return name, tuple(v[:3]), (c, 0.0, s, 0.0) if axes == "y_up" else (c, 0.0, 0.0, s)


def cmd_mocap(args: argparse.Namespace) -> int:
    import threading

    from companion.auth import MOCAP
    from companion.io import mocap_bridge as mb
    from companion.io.keys import credentials
    from companion.io.zenoh_link import ZenohSettings, open_session

    cfg = load(resolve_config(args.config), args.set or [])
    system = mb.SYSTEMS[args.system]
    if system.needs_host and not args.host:
        print(f"companion mocap: --host is needed for {system.name} (the mocap server's address)", file=sys.stderr)
        return 2
    mock = None
    if system.name == "mock":
        given = [_mock_body(t, cfg.mocap.axes) for t in args.mock_body]
        mock = {n: (p, q) for n, p, q in given} if given else mb.mock_bodies_at_starts(cfg)
    creds = credentials(cfg, MOCAP, args.keys)
    zs = ZenohSettings(
        listen=tuple(args.zenoh_listen),
        connect=tuple(args.zenoh_connect),
        multicast=False if args.no_multicast else None,
        config_file=args.zenoh_config,
    )
    try:
        mc = mb.connect(system, args.host, mock)
    except RuntimeError as exc:
        print(f"companion mocap: {exc}", file=sys.stderr)
        return 1
    session = open_session(zs)
    publisher = mb.PosePublisher(session, cfg.mission.name, [u.id for u in cfg.uavs], creds)
    bridge = mb.MocapBridge.for_mission(cfg, publisher, static=system.static, rate_hz=args.rate_hz)
    stop = threading.Event()
    try:
        if args.check:
            mb.run(mc, bridge, duration_s=1.0, status_every_s=math.inf)
            print("\n".join(bridge.check_lines(cfg)))
        else:
            print(f"companion mocap: {system.name} -> {len(cfg.uavs)} UAV keys of mission {cfg.mission.name!r}")
            mb.run(mc, bridge, duration_s=args.duration_s or math.inf, stop=stop)
    except KeyboardInterrupt:
        print("companion mocap: stopped")
    finally:
        publisher.close()
        session.close()
    return 0


def cmd_fake_px4(argv: list[str]) -> int:
    """Its flags are the fake's own (``sitl.fake_px4.entry``): handed over unparsed."""
    fake_main = harness("fake_px4.entry").main

    try:
        fake_main(argv)
    except KeyboardInterrupt:
        return 130
    return 0


def cmd_faults(args: argparse.Namespace) -> int:
    faults = harness("faults")
    catalogue, run_fault, summary_md, to_json = faults.catalogue, faults.run_fault, faults.summary_md, faults.to_json
    ProgressView = harness("progress").ProgressView

    if len(args.configs) > 1:
        print("companion replay --faults: one mission at most (default: the shipped sitl/ring5.toml)", file=sys.stderr)
        return 2
    config = resolve_config(args.configs[0] if args.configs else None, FAULT_MISSION)
    known = catalogue(load(config, args.set or []))
    names = list(known) if args.faults == "all" else args.faults.split(",")
    unknown = [n for n in names if n not in known]
    if unknown:
        print(
            f"companion replay --faults: unknown {', '.join(unknown)} (choose from all, {', '.join(known)})",
            file=sys.stderr,
        )
        return 2
    say = sys.stderr if args.json else sys.stdout
    rows = []
    for name in names:
        print(f"fault {name}: {known[name].what}", file=say, flush=True)
        view = ProgressView(say, f"fault {name}")
        try:
            row = run_fault(name, config, args.set or [], Path(args.out) / name, view)
        finally:
            view.close()
        rows.append(row)
        print(to_json(row) if args.json else f"  -> {'survived' if row['survived'] else 'NOT survived'}", flush=True)
    table = summary_md(rows)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "faults.md").write_text("# Fault suite\n\n" + table)
    if not args.json:
        print("\n" + table + f"\nwritten to {Path(args.out) / 'faults.md'}")
    return 0 if all(r["survived"] for r in rows) else 1


def cmd_replay(args: argparse.Namespace) -> int:
    harness("replay").stop_children_on_sigterm()
    try:
        if args.faults:
            return cmd_faults(args)
        return _replay(args)
    except KeyboardInterrupt:
        print(
            f"companion replay: interrupted; every child stopped; logs, report.md and summary.json kept in {args.out}",
            file=sys.stderr,
        )
        return 130


def _replay(args: argparse.Namespace) -> int:
    run = harness("kinematic").run
    ProgressView = harness("progress").ProgressView
    replay = harness("replay")
    ReplayError, mocap_plan, run_sitl = replay.ReplayError, replay.mocap_plan, replay.run_sitl

    if args.list:
        return cmd_list(args)
    configs = [resolve_config(c, prefer="sitl/") for c in args.configs] or [resolve_config(None, REPLAY_MISSION)]
    rows, rc, failed = [], 0, []
    for config in configs:
        name = Path(config).stem
        out = Path(args.out) / name
        if args.engine == "kinematic":
            s = run(load(config, args.set or []), record=False).summary
        else:
            view = ProgressView(sys.stderr if args.json else sys.stdout, f"replay {name}")
            try:
                plan = mocap_plan(load(config, args.set or []), args.port_offset) if args.pose == "mocap" else None
                s = run_sitl(
                    config,
                    args.set or [],
                    out,
                    view,
                    plan,
                    port_offset=args.port_offset,
                    connect=args.zenoh_connect,
                )
            except ReplayError as exc:  # this mission's evidence is written; the others still fly
                view.close()
                print(f"companion replay: {name}: FAILED: {exc}", file=sys.stderr)
                print(f"  report: {out / 'report.md'} (plots and summary.json beside it)", file=sys.stderr)
                if args.json and exc.evidence is not None:
                    print(json.dumps(exc.evidence))
                failed.append(name)
                rc = 1
                continue
            finally:
                view.close()
        rows.append(s)
        rc = max(rc, 0 if s["ok"] else 1)
        if args.json:
            print(json.dumps(s))
        else:
            print(_human(s))
            if args.engine == "sitl":
                t = s["timing"]
                print(
                    f"  timing: {t['rate_hz']:.1f} Hz, tick error p99 {t['tick_error_p99_ms']:.2f} ms,"
                    f" pose age p99 {t['pose_age_p99_ms']:.1f} ms, peer age p99 {t['peer_age_p99_ms']:.0f} ms"
                )
                print(f"  report: {out / 'report.md'}")
    if len(rows) > 1 and not args.json:
        print("\nmission               engine     arrived  ratio   spread_s  ok")
        for s in rows:
            print(
                f"{s['mission']:<20}  {s['engine']:<9}  {s['arrived']}/{s['n']:<5}  {_fmt(s['ratio'], 3):>6}"
                f"  {_fmt(s['spread_s'], 4):>8}  {s['ok']}"
            )
    if len(configs) > 1 and (failed or rc):
        bad = failed + [s["mission"] for s in rows if not s["ok"]]
        print(f"companion replay: {len(bad)} of {len(configs)} missions failed: {', '.join(bad)}", file=sys.stderr)
    return rc


def cmd_keys(args: argparse.Namespace) -> int:
    from companion.io.keys import make_team

    cfg = load(resolve_config(args.config), args.set or [])
    out = Path(args.out)
    if (out / "team.pub.toml").exists() and not args.force:
        print(f"companion keys: {out} already holds a team's keys (--force makes new ones)", file=sys.stderr)
        return 2
    files = make_team(cfg, out)
    for f in files:
        print(f"wrote {f}{' (private, 0600)' if f.suffix == '.key' else ''}")
    print(
        f"copy {files[0].name} to every companion computer and the mocap host; each uav<id>.key to UAV <id>'s"
        " companion only, mocap.key to the mocap host only; then `companion fly --keys DIR ...`"
    )
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from companion.io.flightlog import header_problem
    from companion.io.plots import plot_flight_logs

    for path in args.logs:
        if problem := header_problem(path):
            print(f"companion plot: {problem}", file=sys.stderr)
            return 2
    try:
        files = plot_flight_logs(args.logs, args.out, args.title, args.arrival_radius_m)
    except (OSError, ValueError, KeyError) as exc:
        print(f"companion plot: {exc}", file=sys.stderr)
        return 2
    for f in files:
        print(f"wrote {f}")
    return 0


def cmd_zenoh_config(args: argparse.Namespace) -> int:
    from companion.io.zenoh_secure import write_team

    cfg = load(resolve_config(args.config), args.set or [])
    for p in (args.ca, args.cert, args.key):
        if not Path(p).is_file():
            print(f"companion zenoh-config: no such file: {p}", file=sys.stderr)
            return 2
    files = write_team(cfg, Path(args.out), Path(args.ca), Path(args.cert), Path(args.key), args.listen, args.connect)
    for f in files:
        print(f"wrote {f}")
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    """A Zenoh router from a JSON5 config, for hosts without zenohd (the same router inside)."""
    import signal
    import threading

    import zenoh

    zenoh.init_log_from_env_or("warn")
    try:
        session = zenoh.open(zenoh.Config.from_file(args.config_file))
    except zenoh.ZError as exc:
        print(f"companion router: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"companion router: {session.zid()} up ({args.config_file})", flush=True)
    stop.wait()
    session.close()
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from companion.bench import run_all

    run_all(quick=args.quick)
    return 0


HANDLERS = {
    "bench": cmd_bench,
    "fly": cmd_fly,
    "keys": cmd_keys,
    "mocap": cmd_mocap,
    "plot": cmd_plot,
    "replay": cmd_replay,
    "router": cmd_router,
    "sim": cmd_sim,
    "zenoh_config": cmd_zenoh_config,
    "fake_px4": lambda _args: cmd_fake_px4([]),  # (main() hands it its own flags first)
}


def build_parser(fault_names: list[str] | None = None) -> argparse.ArgumentParser:
    return cli_parser.build_parser(HANDLERS, fault_names)


def _fault_names() -> list[str]:
    """The fault suite's names, for `companion replay --help` only (the flight program never imports sitl)."""
    try:
        catalogue = harness("faults").catalogue

        return list(catalogue(load(resolve_config(None, FAULT_MISSION))))
    except Exception:  # noqa: BLE001 - help text only
        return []


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["fake-px4"]:
        return cmd_fake_px4(argv[1:])
    parser = build_parser(_fault_names() if argv[:1] == ["replay"] and ("-h" in argv or "--help" in argv) else None)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: 2 on bad arguments, 0 on --help
        return int(exc.code or 0)
    if hasattr(args, "mission"):  # MISSION or --config, one of them
        if args.mission and args.config and args.mission != args.config:
            print(
                f"companion {args.command}: two missions given ({args.mission}, --config {args.config})",
                file=sys.stderr,
            )
            return 2
        args.config = args.config or args.mission
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"companion: config error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `companion ... | head`: the reader left; not an error of ours
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
