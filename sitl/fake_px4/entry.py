"""The fake PX4 as a process: ``companion fake-px4`` / ``python -m sitl.fake_px4``.

Wires one :class:`~sitl.fake_px4.fake.FakePX4` to its optional simulated mocap (``sitl.mocap``,
through the real mocap bridge) and its runtime fault channel (``sitl.fake_control``).
"""

from __future__ import annotations

import argparse
import asyncio
import signal

from .fake import FakeConfig, FakePX4, config_for_instance
from .link import Faults


async def _serve(
    cfg: FakeConfig, mocap: dict | None = None, control_port: int = 0, faults: Faults | None = None
) -> None:
    fake = FakePX4(cfg, faults)
    await fake.start()
    publisher = session = None
    if mocap is not None:
        from companion.io.zenoh_link import open_session

        from ..mocap import MocapPublisher, MocapSettings

        session = open_session(mocap["zenoh"])
        publisher = MocapPublisher(
            fake,
            session,
            mocap["mission"],
            mocap["uav_id"],
            MocapSettings(**mocap["settings"]),
            mocap["creds"],
            mocap["cfg"],
        )
        publisher.start()
    control = None
    if control_port:
        from .. import fake_control

        control = await fake_control.serve(fake, control_port, publisher)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    print(f"fake_px4: instance {cfg.instance} sysid {cfg.sysid} sending to udp {cfg.host}:{fake.remote[1]}", flush=True)
    await stop.wait()
    if control is not None:
        control.close()
    if publisher is not None:
        await publisher.stop()
        session.close()
    await fake.stop()


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="companion fake-px4", description="A fake PX4 on MAVLink/UDP.")
    p.add_argument("--instance", type=int, default=0)
    p.add_argument("--config", help="mission TOML: start pose of UAV #instance and the [plant] it flies")
    p.add_argument("--port-base", type=int, default=14540, help="the companion's UDP port is this + instance")
    p.add_argument("--local-base", type=int, default=14580, help="this fake's UDP port is this + instance")
    p.add_argument("--keys", metavar="DIR", help="the team's keys: the simulated mocap signs with mocap.key")
    p.add_argument("--vision", action="store_true", help="no GPS: local position only while vision arrives")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="mission override")
    p.add_argument("--mocap-hz", type=float, default=0.0, help="publish ground truth over Zenoh (0: off)")
    p.add_argument("--mocap-latency-s", type=float, default=0.0)
    p.add_argument("--mocap-noise-m", type=float, default=0.0)
    p.add_argument("--mocap-dropout", type=float, default=0.0)
    p.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT", help="e.g. tcp/127.0.0.1:7447")
    p.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--no-multicast", action="store_true", help="disable Zenoh multicast scouting")
    p.add_argument("--control-port", type=int, default=0, help="fault knobs over UDP 127.0.0.1:PORT (0: off)")
    p.add_argument("--refuse-offboard", action="store_true", help="fault: deny every switch to offboard")
    a = p.parse_args(argv)
    cfg = config_for_instance(
        a.instance, a.config, a.set, port_base=a.port_base, local_base=a.local_base, vision=a.vision
    )
    mocap = None
    if a.mocap_hz > 0:
        from companion.auth import MOCAP, NONE
        from companion.config import ConfigError, load
        from companion.io.keys import credentials
        from companion.io.zenoh_link import ZenohSettings

        mission = load(a.config, a.set) if a.config else None
        try:
            creds = credentials(mission, MOCAP, a.keys) if mission is not None else NONE
        except ConfigError as exc:
            raise SystemExit(f"fake_px4: {exc}") from None
        mocap = {
            "creds": creds,
            "zenoh": ZenohSettings(
                listen=tuple(a.zenoh_listen), connect=tuple(a.zenoh_connect), multicast=not a.no_multicast
            ),
            "cfg": mission,
            "mission": mission.mission.name if mission else "mission",
            "uav_id": mission.uavs[a.instance].id if mission else a.instance + 1,
            "settings": {
                "rate_hz": a.mocap_hz,
                "latency_s": a.mocap_latency_s,
                "noise_m": a.mocap_noise_m,
                "dropout": a.mocap_dropout,
            },
        }
    asyncio.run(_serve(cfg, mocap, a.control_port, Faults(refuse_offboard=a.refuse_offboard)))


if __name__ == "__main__":
    main()
