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

from companion.config import ConfigError, MissionConfig, load

DEFAULT_MISSION = "table1_set1.toml"
FAULT_MISSION = "sitl/ring5.toml"
REPLAY_MISSION = "sitl/table1_set1.toml"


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
        "  uav   T0_s   t_arrive_s  r_at_first_m",
    ]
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
    from sitl.kinematic import report_md, run

    cfg: MissionConfig = load(resolve_config(args.config), args.set or [])
    if args.plots:  # before the flight: a directory we cannot write is bad input, not a crash after it
        try:
            Path(args.plots).mkdir(parents=True, exist_ok=True)
            probe = Path(args.plots) / ".companion-write-test"
            probe.write_text("")
            probe.unlink()
        except OSError as exc:
            print(f"companion sim: cannot write the plots to {args.plots}: {exc.strerror or exc}", file=sys.stderr)
            return 2
    result = run(cfg, record=bool(args.plots))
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
    if args.json:
        print(json.dumps(s))
    else:
        print(_human(s))
        for f in s.get("plots", []):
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
    from sitl.fake_px4.entry import main as fake_main

    try:
        fake_main(argv)
    except KeyboardInterrupt:
        return 130
    return 0


def cmd_faults(args: argparse.Namespace) -> int:
    from sitl.faults import catalogue, run_fault, summary_md, to_json
    from sitl.progress import ProgressView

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
    import signal

    def interrupted(*_: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupted)  # stop the children on SIGTERM too, as on Ctrl-C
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
    from sitl.kinematic import run
    from sitl.progress import ProgressView
    from sitl.replay import ReplayError, mocap_plan, run_sitl

    if args.list:
        return cmd_list(args)
    configs = [resolve_config(c, prefer="sitl/") for c in args.configs] or [resolve_config(None, REPLAY_MISSION)]
    rows, rc = [], 0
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
            except ReplayError as exc:
                view.close()
                print(f"companion replay: {name}: FAILED: {exc}", file=sys.stderr)
                print(f"  report: {out / 'report.md'} (plots and summary.json beside it)", file=sys.stderr)
                if args.json and exc.evidence is not None:
                    print(json.dumps(exc.evidence))
                return 1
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


class _Help(argparse.RawDescriptionHelpFormatter):
    """Descriptions and examples as written; an option's default shown where it has one."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        if d not in (None, False, [], argparse.SUPPRESS) and "default" not in text and action.option_strings:
            text += f" (default: {d})"
        return text


def _command(sub, name: str, summary: str, what: str, examples: list[str], exits: str, **kw):
    """A subcommand whose --help says what it does, shows examples and the exit status."""
    import textwrap

    epilog = "examples:\n" + "\n".join(f"  {e}" for e in examples) + f"\n\nexit status: {exits}"
    text = "\n".join(line if line.startswith(" ") else textwrap.fill(line, 92) for line in what.split("\n"))
    return sub.add_parser(name, help=summary, description=text, epilog=epilog, formatter_class=_Help, **kw)


def _mission(p, default: str | None = None) -> None:
    """The mission TOML, positional or as --config (both are accepted everywhere)."""
    shipped = f" (default: the shipped {default})" if default else ""
    p.add_argument("mission", nargs="?", metavar="MISSION", help=f"mission TOML{shipped}")
    p.add_argument("--config", metavar="MISSION", help="the same, as an option")


def _set(p) -> None:
    p.add_argument(
        "--set",
        action="append",
        metavar="SECTION.KEY=VALUE",
        help="override one config value, TOML syntax (repeatable), e.g. --set control.law=paper",
    )


def _zenoh(p) -> None:
    p.add_argument(
        "--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config (TLS, router: `companion zenoh-config`)"
    )
    p.add_argument(
        "--zenoh-listen", action="append", default=[], metavar="ENDPOINT", help="listen here, e.g. tcp/0.0.0.0:7447"
    )
    p.add_argument(
        "--zenoh-connect", action="append", default=[], metavar="ENDPOINT", help="connect here, e.g. tcp/10.0.0.5:7447"
    )
    p.add_argument("--no-multicast", action="store_true", help="no multicast scouting (explicit endpoints only)")


def build_parser(fault_names: list[str] | None = None) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="companion",
        description="Simultaneous arrival for PX4 quadrotor teams: every UAV reaches its target at the same\n"
        "instant, steering by max-consensus on virtual time. `companion COMMAND --help` for each command.",
        epilog="first five minutes:\n  companion replay            # the paper's Table I set 1 in SITL, report in"
        " out/replay\n  companion sim mission_configs/sim1_group2.toml --plots out/g2",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    s = _command(
        sub,
        "sim",
        "fly a mission in the vectorised kinematic simulator",
        "Flies every UAV of a mission as a Dubins car with the [plant] response, the same law and"
        " consensus as `companion fly`, and prints the arrival report.",
        [
            "companion sim mission_configs/sim1_group2.toml --plots out/g2",
            "companion sim mission_configs/table1_set2.toml --set control.law=paper --set comms.delay_s=0.1",
            "companion sim mission_configs/sim2_random50.toml --set sim.seed=7 --json",
        ],
        "0 the team arrived together, 1 it did not, 2 bad input",
    )
    _mission(s, DEFAULT_MISSION)
    _set(s)
    s.add_argument("--json", action="store_true", help="print one JSON object instead of the report")
    s.add_argument("--list", action="store_true", help="list the shipped missions and exit")
    s.add_argument("--plots", metavar="DIR", help="write PNG figures to DIR")
    s.set_defaults(func=cmd_sim)
    f = _command(
        sub,
        "fly",
        "the per-UAV companion: fly one UAV of a mission through MAVSDK",
        "Connects to its PX4, arms, takes off, agrees a start with its neighbours over Zenoh and streams"
        " body-velocity and yaw-rate setpoints until the team arrives together; any lost pose, peer or"
        " loop ends in Hold. Run one per UAV, on its companion computer.",
        [
            "companion fly lab.toml --uav 3 --keys keys/ --connect serial:///dev/ttyAMA0:921600",
            "companion fly lab.toml --uav 1 --pose mocap --forward-mocap --keys keys/",
        ],
        "0 arrived, 1 aborted (the log's last rows say why), 2 bad input",
    )
    _mission(f)
    f.add_argument("--uav", type=int, required=True, help="this UAV's id in the mission")
    f.add_argument(
        "--connect",
        metavar="URL",
        help="MAVSDK URL (default udpin://0.0.0.0:14540+index, PX4 SITL's; e.g. serial:///dev/ttyAMA0:921600)",
    )
    f.add_argument(
        "--pose",
        choices=["autopilot", "mocap"],
        default="autopilot",
        help="steer by PX4's estimate, or by the mocap pose on Zenoh (`companion mocap`)",
    )
    f.add_argument("--forward-mocap", action="store_true", help="forward the mocap pose to PX4 (EKF2 vision)")
    _zenoh(f)
    f.add_argument(
        "--keys", metavar="DIR", help="the team's keys (team.pub.toml and this UAV's uav<id>.key; `companion keys`)"
    )
    f.add_argument("--log", help="flight log CSV path ({start} becomes the start time, e.g. uav3-{start}.csv)")
    f.add_argument(
        "--fault-stall", metavar="AT_S[:FOR_S]", help="fault injection (SITL): block the event loop FOR_S s at AT_S s"
    )
    _set(f)
    f.add_argument(
        "--fault-clock-offset", type=float, metavar="S", help="fault injection (SITL): this clock runs S seconds ahead"
    )
    f.set_defaults(func=cmd_fly)
    from companion.io.mocap_bridge import SYSTEMS

    mo = _command(
        sub,
        "mocap",
        "bridge a motion-capture system's rigid bodies to the team's mocap keys (signed, ENU)",
        "Reads rigid bodies through the motioncapture library, maps each UAV's body ([[uav]] mocap_body,"
        " default uav<id>) to the mission's ENU frame ([mocap] axes, origin, yaw offset), drops missing,"
        " occluded, frozen and jumping poses, signs each pose with the team's mocap key and publishes it"
        " for `companion fly --pose mocap`. Systems:\n" + "\n".join(f"  {s.name}: {s.note}" for s in SYSTEMS.values()),
        [
            "companion mocap lab.toml --system vicon --host 192.0.2.10 --keys keys/",
            "companion mocap lab.toml --system optitrack --host 192.0.2.11 --keys keys/ --check",
            "companion mocap lab.toml --system mock --keys keys/ --mock-body uav1=0,0,0,90",
        ],
        "0 stopped (Ctrl-C or --duration-s), 1 the system could not be reached, 2 bad input",
    )
    _mission(mo)
    mo.add_argument("--system", choices=sorted(SYSTEMS), required=True, help="the mocap system's type")
    mo.add_argument("--host", help="the mocap server's host name or address")
    mo.add_argument(
        "--mock-body",
        action="append",
        default=[],
        metavar="NAME=X,Y,Z[,YAW_DEG]",
        help="--system mock: a fixed body in the system's frame (none given: every UAV at its start)",
    )
    mo.add_argument("--rate-hz", type=float, help="publish each body at most this often (unset: [mocap] rate_hz)")
    mo.add_argument("--keys", metavar="DIR", help="the team's keys: signs with mocap.key (`companion keys`)")
    mo.add_argument("--check", action="store_true", help="print where each UAV's body is in the mission frame, exit")
    mo.add_argument("--duration-s", type=float, help="stop after this long (unset: until Ctrl-C)")
    _zenoh(mo)
    _set(mo)
    mo.set_defaults(func=cmd_mocap)
    fp = sub.add_parser(
        "fake-px4",
        help="a fake PX4 on MAVLink/UDP for SITL dry runs (its flags: companion fake-px4 --help)",
        add_help=False,
    )
    fp.set_defaults(func=lambda a: cmd_fake_px4([]))  # (main() hands it its own flags first)
    names = ", ".join(fault_names) if fault_names else "see `companion replay --faults all`"
    r = _command(
        sub,
        "replay",
        "run missions end to end in SITL (fake PX4s + companion processes)",
        "Starts one fake PX4 and one `companion fly` per UAV (Zenoh on loopback, fresh keys), shows each"
        " UAV live, and writes report.md, plots and summary.json per mission, also when a run fails.",
        [
            "companion replay",
            "companion replay mission_configs/sitl/sim1_group1.toml --pose mocap",
            "companion replay --faults kill_one,mocap_dropout",
            "companion replay mission_configs/sitl/table1_set1.toml --engine kinematic --json",
        ],
        "0 ok, 1 not ok or a child failed, 2 bad input, 130 interrupted (Ctrl-C)",
    )
    r.add_argument(
        "configs", nargs="*", metavar="MISSION", help=f"mission TOML files (default: the shipped {REPLAY_MISSION})"
    )
    r.add_argument(
        "--faults",
        metavar="NAME[,NAME]|all",
        help=f"run the fault-injection suite on the shipped {FAULT_MISSION}; names: {names}",
    )
    r.add_argument(
        "--engine",
        choices=["sitl", "kinematic"],
        default="sitl",
        help="sitl: fake PX4s and companion processes; kinematic: the simulator only (seconds)",
    )
    r.add_argument(
        "--pose",
        choices=["autopilot", "mocap"],
        default="autopilot",
        help="mocap: the fakes have no GPS and stream their pose through the mocap bridge (as in a lab)",
    )
    r.add_argument("--out", default="out/replay", help="report directory (one sub-directory per mission)")
    _set(r)
    r.add_argument("--json", action="store_true", help="one JSON object per mission")
    r.add_argument("--list", action="store_true", help="list the shipped missions and exit")
    r.add_argument(
        "--port-offset", type=int, default=0, help="shift every local port (MAVLink, Zenoh, control): a second replay"
    )
    r.add_argument(
        "--zenoh-connect", action="append", default=[], metavar="ENDPOINT", help="also connect every companion here"
    )
    r.set_defaults(func=cmd_replay)
    k = _command(
        sub,
        "keys",
        "make a team's Ed25519 keys (one per UAV, one for mocap, and the public table)",
        "Writes team.pub.toml (public: every computer gets it) and one private key per member,"
        " uav<id>.key and mocap.key (0600: each goes to its own computer only).",
        ["companion keys lab.toml --out keys/"],
        "0 written, 2 bad input or keys already in --out (without --force)",
    )
    _mission(k)
    k.add_argument("--out", required=True, help="output directory (private keys are written 0600)")
    k.add_argument("--force", action="store_true", help="replace the keys already in --out")
    _set(k)
    k.set_defaults(func=cmd_keys)
    pl = _command(
        sub,
        "plot",
        "the paper's Fig. 10 from `companion fly` logs",
        "Trajectories, virtual times, commanded yaw rates and distances from the flight logs.",
        ["companion plot out/replay/table1_set1/uav*.csv --out plots/ --title 'Table I set 1'"],
        "0 written, 2 a log that is not a companion flight log",
    )
    pl.add_argument("logs", nargs="+", metavar="LOG", help="flight log CSVs, one per UAV")
    pl.add_argument("--out", default="plots", help="output directory")
    pl.add_argument("--title", default="flight", help="the figures' title")
    pl.add_argument(
        "--arrival-radius-m",
        type=float,
        metavar="R",
        help="the mission's arrival radius: draws the arrival discs and ends each curve at its UAV's arrival",
    )
    pl.set_defaults(func=cmd_plot)
    zc = _command(
        sub,
        "zenoh-config",
        "TLS + user/password + ACL Zenoh configs for a mission's team",
        "Writes router.json5, one uav<id>.json5 per UAV and mocap.json5: TLS to a router, a password per"
        " member, and an access list that lets each member write only its own keys.",
        ["companion zenoh-config lab.toml --ca ca.pem --cert router.pem --key router.key --out zenoh/"],
        "0 written, 2 a missing file or bad input",
    )
    _mission(zc)
    zc.add_argument("--ca", required=True, help="CA certificate (PEM) every member trusts")
    zc.add_argument("--cert", required=True, help="the router's certificate (PEM), signed by the CA")
    zc.add_argument("--key", required=True, help="the router's private key (PEM)")
    zc.add_argument("--listen", default="tls/0.0.0.0:7447", help="the router's endpoint")
    zc.add_argument("--connect", default="tls/localhost:7447", help="where the members reach the router")
    zc.add_argument("--out", default="zenoh", help="output directory")
    _set(zc)
    zc.set_defaults(func=cmd_zenoh_config)
    ro = _command(
        sub,
        "router",
        "run a Zenoh router from a JSON5 config (where zenohd is not installed)",
        "A Zenoh router in this process, until Ctrl-C.",
        ["companion router zenoh/router.json5"],
        "0 stopped",
    )
    ro.add_argument("config_file", metavar="FILE", help="e.g. the router.json5 of `companion zenoh-config`")
    ro.set_defaults(func=cmd_router)
    b = _command(
        sub,
        "bench",
        "print speed figures (no pass/fail)",
        "The law, the geometry, the identification and the simulator per tick, at several team sizes.",
        ["companion bench --quick"],
        "0",
    )
    b.add_argument("--quick", action="store_true", help="smaller sizes, for a smoke run")
    b.set_defaults(func=cmd_bench)
    return p


def _fault_names() -> list[str]:
    """The fault suite's names, for `companion replay --help` only (the flight program never imports sitl)."""
    try:
        from sitl.faults import catalogue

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
