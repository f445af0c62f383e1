"""``companion``'s argument parser: every command, its options, description, examples and exit status.

Kept apart from the commands (``companion/cli.py``) so that what the command line *is* reads in
one place; ``build_parser`` takes the functions that run each command.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

DEFAULT_MISSION = "table1_set1.toml"
FAULT_MISSION = "sitl/ring5.toml"
REPLAY_MISSION = "sitl/table1_set1.toml"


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


def build_parser(handlers: dict[str, Callable], fault_names: list[str] | None = None) -> argparse.ArgumentParser:
    """The whole command line; ``handlers`` maps each command to the function that runs it."""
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
    s.add_argument(
        "--logs",
        metavar="DIR",
        help="write each UAV's flight log to DIR (uav<id>.csv, as `companion fly --log` writes it; up to 200 UAVs)",
    )
    s.set_defaults(func=handlers["sim"])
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
    f.set_defaults(func=handlers["fly"])
    from companion.io.mocap_systems import SYSTEMS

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
    mo.set_defaults(func=handlers["mocap"])
    fp = sub.add_parser(
        "fake-px4",
        help="a fake PX4 on MAVLink/UDP for SITL dry runs (its flags: companion fake-px4 --help)",
        add_help=False,
    )
    fp.set_defaults(func=handlers["fake_px4"])  # (main() hands it its own flags first)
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
    r.set_defaults(func=handlers["replay"])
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
    k.set_defaults(func=handlers["keys"])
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
    pl.set_defaults(func=handlers["plot"])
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
    zc.set_defaults(func=handlers["zenoh_config"])
    ro = _command(
        sub,
        "router",
        "run a Zenoh router from a JSON5 config (where zenohd is not installed)",
        "A Zenoh router in this process, until Ctrl-C.",
        ["companion router zenoh/router.json5"],
        "0 stopped",
    )
    ro.add_argument("config_file", metavar="FILE", help="e.g. the router.json5 of `companion zenoh-config`")
    ro.set_defaults(func=handlers["router"])
    b = _command(
        sub,
        "bench",
        "print speed figures (no pass/fail)",
        "The law, the geometry, the identification and the simulator per tick, at several team sizes.",
        ["companion bench --quick"],
        "0",
    )
    b.add_argument("--quick", action="store_true", help="smaller sizes and the law at 50 Hz only, for a smoke run")
    b.set_defaults(func=handlers["bench"])
    return p
