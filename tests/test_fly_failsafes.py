"""Each failsafe of ``companion fly``, triggered for real: the UAV ends safe and the log says why.

Fake PX4s and companion nodes run in one process (real MAVSDK over UDP, real Zenoh on
loopback), so the test can pull the faults' levers while they fly.
"""

from __future__ import annotations

import asyncio
import csv
import time
from pathlib import Path

import pytest

from companion.auth import MOCAP
from companion.config import load
from companion.io.flightlog import read_events
from companion.io.keys import credentials, make_team
from companion.io.zenoh_link import loopback, open_session
from companion.node import Node, NodeOptions
from sitl import px4
from sitl.fake_px4 import FakePX4, Faults, config_for_instance
from sitl.mocap import MocapPublisher

pytestmark = pytest.mark.sitl  # fake PX4s flown by real MAVSDK and Zenoh: minutes

ROOT = Path(__file__).resolve().parents[1]
BASE = (ROOT / "mission_configs" / "table1_set1.toml").read_text()


def mission(tmp: Path, uavs: int = 1, extra: str = "") -> Path:
    text = BASE.replace("yaw_rate_lag_s = 0.0", "yaw_rate_lag_s = 0.2").replace(
        "velocity_lag_s = 0.0", "velocity_lag_s = 0.2"
    )
    text = text.replace("arrival_radius_m = 0.01", "arrival_radius_m = 0.05")
    if uavs == 1:
        text = text[: text.index("[[uav]]\nid = 2")]
    text = text.replace("[avoidance]", extra + "\n[avoidance]") if extra else text
    text = text.replace("[comms]\n", '[comms]\nkeys_dir = "keys"\n')  # signed, as flown
    p = tmp / "m.toml"
    p.write_text(text)
    make_team(load(p), tmp / "keys")
    return p


def events(log: Path) -> list[str]:
    return [e.text for e in read_events(log)]


async def fly_one(
    tmp: Path,
    instance: int,
    *,
    faults: Faults | None = None,
    extra: str = "",
    during=None,
    pose: str = "autopilot",
    **node_kw,
) -> tuple[Node, FakePX4, int]:
    path = mission(tmp, extra=extra)
    cfg = load(path)
    fcfg = _fake_cfg(instance, 0, path)
    fcfg.vision = pose == "mocap"  # EKF2 on mocap: the companion must forward it or PX4 won't arm
    fake = FakePX4(fcfg, faults)
    await fake.start()
    port = 7470 + instance
    pub = session = None
    if pose == "mocap":
        session = open_session(loopback(port + 20, [port]))
        pub = MocapPublisher(fake, session, cfg.mission.name, 1, creds=credentials(cfg, MOCAP), cfg=cfg)
        pub.start()
    node = Node(
        NodeOptions(
            cfg,
            1,
            f"udpin://0.0.0.0:{14540 + instance}",
            loopback(port, [port + 20]),
            str(tmp / "uav1.csv"),
            pose,
            **node_kw,
        )
    )
    task = asyncio.create_task(node.run())
    try:
        if during is not None:
            await during(node, fake, pub)
        rc = await asyncio.wait_for(task, 60)
        await asyncio.sleep(0.3)
    finally:
        if pub is not None:
            await pub.stop()
            session.close()
        await fake.stop()
    return node, fake, rc


def _fake_cfg(instance: int, uav_index: int, path: Path):
    """UAV #uav_index's start pose, on the ports of ``instance`` (kept apart from other tests)."""
    cfg = config_for_instance(uav_index, str(path), gcs=False)
    cfg.instance = instance
    return cfg


async def wait_state(node: Node, state: str, timeout_s: float = 30.0) -> None:
    end = time.monotonic() + timeout_s
    while node.state.value != state:
        assert time.monotonic() < end, f"never reached {state}: {node.events[-3:]}"
        await asyncio.sleep(0.05)


def test_pose_lost_means_hold(tmp_path: Path) -> None:
    async def during(node, fake, pub):
        await wait_state(node, "fly")
        await asyncio.sleep(1.0)
        pub.blackout(3.0)

    node, fake, rc = asyncio.run(fly_one(tmp_path, 34, during=during, pose="mocap", forward_mocap=True))
    assert node.mocap.forwarded > 50  # it armed at all only because the pose reached PX4's EKF
    assert rc == 1 and node.result.startswith("aborted: pose lost")
    # The same mocap fed PX4's EKF, which dead-reckons for EKF2_NOAID_TOUT (5 s): at the abort
    # (1.8 s) its position is still valid, so PX4 takes Hold.
    assert fake.mode == px4.HOLD
    log = events(tmp_path / "uav1.csv")
    assert any("pose lost" in e for e in log)
    assert "setpoints stopped, Hold commanded" in log, log[-5:]


def test_watchdog_holds_a_stalled_loop_within_half_a_second(tmp_path: Path) -> None:
    node, fake, rc = asyncio.run(fly_one(tmp_path, 35, stall_at_s=1.5, stall_for_s=2.0))
    assert rc == 1 and "watchdog" in node.result
    t_hold = [t for t, m, why in fake.mode_log if m == "AUTO.LOITER" and why == "command"][-1]
    last_sp = max(t for t in fake.setpoint_times if t < t_hold)
    assert t_hold - last_sp <= 0.5  # watchdog_s = 0.4, checked every 20 ms
    assert fake.mode == px4.HOLD
    ev = events(tmp_path / "uav1.csv")
    assert any(e.startswith("watchdog: no setpoint") for e in ev)


def test_pilot_takeover_stops_commanding_and_never_reenters_offboard(tmp_path: Path) -> None:
    async def during(node, fake, pub):
        await wait_state(node, "fly")
        await asyncio.sleep(1.5)
        fake.pilot_takeover()

    node, fake, rc = asyncio.run(fly_one(tmp_path, 36, during=during))
    assert rc == 1 and "pilot takeover" in node.result
    assert fake.mode == px4.POSCTL  # left as the pilot set it: no Hold, no offboard
    after = [m for t, m, why in fake.mode_log[[w for _, _, w in fake.mode_log].index("pilot takeover") :]]
    assert "OFFBOARD" not in after[1:]
    assert any("pilot takeover" in e for e in events(tmp_path / "uav1.csv"))


def test_offboard_refused_bounded_retries_then_abort(tmp_path: Path) -> None:
    node, fake, rc = asyncio.run(
        fly_one(
            tmp_path,
            37,
            faults=Faults(refuse_offboard=True),
            extra="[flight]\noffboard_retries = 3\nstart_delay_s = 4.0\n",
        )
    )
    assert rc == 1 and "offboard refused" in node.result
    ev = events(tmp_path / "uav1.csv")
    assert sum("offboard start refused" in e for e in ev) == 3
    assert fake.mode == px4.HOLD and "OFFBOARD" not in [m for _, m, _ in fake.mode_log]


def test_leaving_the_arena_means_hold(tmp_path: Path) -> None:
    arena = "[arena]\nenabled = true\nx_min_m = 11.0\nx_max_m = 14.5\ny_min_m = -4.0\ny_max_m = 1.0\nz_max_m = 3.0\n"
    node, fake, rc = asyncio.run(fly_one(tmp_path, 38, extra=arena))
    assert rc == 1 and "left the arena" in node.result
    assert fake.mode == px4.HOLD
    assert any("left the arena" in e for e in events(tmp_path / "uav1.csv"))


def test_a_lost_peer_leaves_the_consensus_and_the_other_still_arrives(tmp_path: Path) -> None:
    path = mission(tmp_path, uavs=2)
    cfg = load(path)

    async def main():
        fakes = [FakePX4(_fake_cfg(34 + k, k, path)) for k in (0, 1)]
        for f in fakes:
            await f.start()
        nodes = [
            Node(
                NodeOptions(
                    cfg,
                    k + 1,
                    f"udpin://0.0.0.0:{14574 + k}",
                    loopback(7490 + k, [7491 - k]),
                    str(tmp_path / f"uav{k + 1}.csv"),
                )
            )
            for k in (0, 1)
        ]
        tasks = [asyncio.create_task(n.run()) for n in nodes]
        try:
            await wait_state(nodes[1], "fly")
            await asyncio.sleep(2.0)
            tasks[1].cancel()  # the companion of UAV 2 dies
            rc = await asyncio.wait_for(tasks[0], 60)
        finally:
            for f in fakes:
                await f.stop()
        return nodes, rc

    nodes, rc = asyncio.run(main())
    assert rc == 0 and nodes[0].result == "arrived"
    ev = events(tmp_path / "uav1.csv")
    assert any("peer 2 liveliness lost" in e for e in ev)
    assert 2 not in nodes[0].peers.table.fresh(time.time())


def test_the_velocity_loop_prior_is_the_autopilots_own_gains(tmp_path: Path) -> None:
    """A fake flying PX4's velocity PID reports MPC_XY_VEL_*_ACC; the companion reads them at
    preflight, starts its velocity-loop identification from them and arrives; a velocity lag
    the mission believes is set aside for them, and said so. (A first-order fake reports none:
    the default prior, as every other test here flies.)"""
    extra = '[plant]\nmodel = "px4"\n[vehicle]\nvelocity_lag_s = 0.3\n'
    node, fake, rc = asyncio.run(fly_one(tmp_path, 39, extra=extra))
    assert fake.params["MPC_XY_VEL_P_ACC"].value == pytest.approx(1.8)
    assert node.velocity_gains == (pytest.approx(1.8), pytest.approx(0.4), pytest.approx(0.2))
    log = events(tmp_path / "uav1.csv")
    assert any(e.startswith("velocity loop: the autopilot's gains P 1.8, I 0.4, D 0.2") for e in log), log[:12]
    # ... and its attitude gain: the tilt's lag (the plant's 0.1 s) the setpoint leads, over 1 + D
    assert fake.params["MC_ROLL_P"].value == pytest.approx(10.0) and node.roll_p_1_s == pytest.approx(10.0)
    lead = "attitude loop: the autopilot's MC_ROLL_P 10: the setpoint leads a 0.083 s lag"
    assert any(e.startswith(lead) for e in log), log[:14]
    aside = "velocity loop: [vehicle] velocity_lag_s = 0.3 s set aside for the autopilot's own gains"
    assert any(e.startswith(aside) for e in log), log[:14]
    rows = csv.DictReader((tmp_path / "uav1.csv").open())
    lags = [float(row["velocity_lag_s"]) for row in rows if row["velocity_lag_s"]]
    assert lags and lags[0] == pytest.approx(2 / 3, abs=1e-3) and min(lags) > 0.5, lags[:5]  # the PID's, not 0.3
    assert rc == 0 and node.result.startswith("arrived"), node.result
