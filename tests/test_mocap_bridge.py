"""The motion-capture bridge: frames, screening, and the mock system end to end over real Zenoh."""

from __future__ import annotations

import asyncio
import math
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from companion import protocol
from companion.auth import MOCAP
from companion.config import ConfigError, from_dict, load
from companion.core.mocap_frame import AXES, FrameMap, matrix_to_quat, quat_to_matrix, to_system, to_world
from companion.core.pose_screen import PoseScreen, ScreenConfig
from companion.io import mocap_bridge as mb
from companion.io.keys import credentials, make_team
from companion.io.mocap_source import MocapSource
from companion.io.zenoh_link import loopback, open_session, subscribe_to_loop

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("axes", sorted(AXES))
def test_frame_map_round_trips_and_is_a_rotation(axes: str) -> None:
    rng = np.random.default_rng(3)
    fm = FrameMap(axes, tuple(rng.normal(size=3)), float(rng.uniform(-3, 3)))
    p, yaw = rng.normal(size=(40, 3)), rng.uniform(-math.pi, math.pi, 40)
    ps, qs = to_system(fm, p, yaw)
    assert np.allclose(np.linalg.det(quat_to_matrix(qs)), 1.0)
    p2, yaw2 = to_world(fm, ps, qs)
    assert np.allclose(p2, p) and np.allclose(np.angle(np.exp(1j * (yaw2 - yaw))), 0.0, atol=1e-9)
    q = rng.normal(size=(40, 4))
    q = q / np.linalg.norm(q, axis=1, keepdims=True) * np.sign(q[:, :1])
    assert np.allclose(matrix_to_quat(quat_to_matrix(q)), q)


def test_optitrack_y_up_and_ned_land_where_a_person_expects() -> None:
    # Motive (Y up): a body 3 m toward the viewer (+Z), 2 m up, 1 m right -> ENU (1, -3, 2).
    p, _ = to_world(FrameMap("y_up"), np.array([[1.0, 2.0, 3.0]]), np.array([[1.0, 0, 0, 0]]))
    assert np.allclose(p, [[1.0, -3.0, 2.0]])
    # A Y-up body turned +90 degrees about the up axis (Y) has its nose on -Z: ENU north (+y).
    half = math.radians(90) / 2
    _, yaw = to_world(FrameMap("y_up"), np.zeros((1, 3)), np.array([[math.cos(half), 0, math.sin(half), 0]]))
    assert yaw[0] == pytest.approx(math.pi / 2)
    # NED: 1 m north, 2 m east, 3 m down -> ENU (2, 1, -3); nose east (NED yaw 90 deg) -> ENU yaw 0.
    p, yaw = to_world(FrameMap("ned"), np.array([[1.0, 2.0, 3.0]]), np.array([[math.cos(half), 0, 0, math.sin(half)]]))
    assert np.allclose(p, [[2.0, 1.0, -3.0]]) and yaw[0] == pytest.approx(0.0, abs=1e-12)
    # origin then yaw offset: the mission origin at mocap (1, 1, 0), its x axis the mocap's y.
    p, yaw = to_world(
        FrameMap("z_up", (1.0, 1.0, 0.0), -math.pi / 2), np.array([[1.0, 3.0, 0.5]]), np.array([[1.0, 0, 0, 0]])
    )
    assert np.allclose(p, [[2.0, 0.0, 0.5]]) and yaw[0] == pytest.approx(-math.pi / 2)
    with pytest.raises(ValueError, match="axes"):
        FrameMap("x_up")


def test_screen_rejects_missing_nan_frozen_and_jumps_and_takes_a_body_back() -> None:
    s = PoseScreen(2, ScreenConfig(max_speed_m_s=2.0, jump_margin_m=0.1, frozen_s=0.25))
    q = np.array([[1.0, 0, 0, 0]] * 2)
    both = np.array([True, True])

    def frame(t: float, p0, p1, present=both):
        return list(s.check(t, np.array([p0, p1], dtype=float), q, np.array(present)))

    assert frame(0.0, [0, 0, 0], [5, 5, 0]) == ["", ""]
    assert frame(0.01, [0.01, 0, 0], [5, 5, 0]) == ["", ""]  # still a fresh value (0.01 s)
    assert frame(0.02, [0.02, 0, 0], [5, 5, 0], [True, False]) == ["", "missing"]
    assert frame(0.03, [np.nan, 0, 0], [5, 5, 0.001]) == ["nan", ""]
    assert frame(0.04, [3.0, 0, 0], [5, 5, 0.001]) == ["jump", ""]  # 3 m in 0.02 s
    assert frame(0.30, [0.05, 0, 0], [5, 5, 0.001]) == ["", "frozen"]  # bit-identical since 0.03 s
    assert frame(0.31, [0.06, 0, 0], [5, 5, 0.002]) == ["", ""]  # it moves again: a measurement
    # After an occlusion the allowance grows: 1.5 m away 1 s later is where a 2 m/s vehicle can be.
    assert frame(1.31, [1.5, 0, 0], [5, 5, 0.003]) == ["", ""]
    static = PoseScreen(1, ScreenConfig(frozen_s=0.25, static=True))
    for t in np.arange(0.0, 1.0, 0.01):
        assert static.check(t, np.zeros((1, 3)), q[:1], np.array([True]))[0] == ""


class _Recorder:
    def __init__(self) -> None:
        self.poses: list[tuple[int, float, float, float, float, float, str]] = []

    def publish(self, uav_id, stamp, x, y, z, yaw):  # the PosePublisher interface
        self.poses.append((uav_id, stamp, x, y, z, yaw, ""))


def test_bridge_publishes_each_uav_in_the_mission_frame_at_the_capped_rate(tmp_path: Path) -> None:
    text = (ROOT / "mission_configs" / "table1_set1.toml").read_text()
    text += '\n[mocap]\naxes = "y_up"\norigin_x_m = 1.0\nlatency_s = 0.01\nrate_hz = 50.0\n'
    cfg_path = tmp_path / "m.toml"
    cfg_path.write_text(text.replace("[[uav]]\nid = 2\n", '[[uav]]\nid = 2\nmocap_body = "cf2"\n'))
    cfg = load(cfg_path)
    rec = _Recorder()
    bridge = mb.MocapBridge.for_mission(cfg, rec)  # type: ignore[arg-type]
    assert bridge.names == ["uav1", "cf2"]
    bodies = mb.mock_bodies_at_starts(cfg)
    assert set(bodies) == {"uav1", "cf2"}
    for k in range(100):  # 1 s of a 100 Hz system, with small noise
        t = 1000.0 + 0.01 * k
        noisy = {n: (np.asarray(p) + 1e-4 * np.sin(k + i), q) for i, (n, (p, q)) in enumerate(bodies.items())}
        bridge.frame({**noisy, "wand": ((0, 0, 0), (1, 0, 0, 0))}, t)
    by_id = {i: [p for p in rec.poses if p[0] == i] for i in (1, 2)}
    assert all(49 <= len(v) <= 51 for v in by_id.values())  # 50 Hz of a 100 Hz stream
    for u in cfg.uavs:
        _, stamp, x, y, z, yaw, _ = by_id[u.id][-1]
        assert (x, y, z) == pytest.approx((u.x_m, u.y_m, 0.0), abs=1e-3)
        assert math.remainder(yaw - u.theta_rad, math.tau) == pytest.approx(0.0, abs=1e-6)
        assert stamp == pytest.approx(1000.99 - 0.01)  # arrival minus the system's latency
    assert bridge.others == {"wand"}
    assert all(line.endswith("at its start") for line in bridge.check_lines(cfg)[:2])
    bridge.frame({"uav1": bodies["uav1"]}, 1001.0)
    assert bridge.rejected["cf2"]["missing"] == 1
    with pytest.raises(ConfigError, match="mocap_body"):
        d = tomllib.loads(text)
        d["uav"][0]["mocap_body"] = d["uav"][1]["mocap_body"] = "cf1"
        from_dict(d)


def _team(tmp: Path, extra: str = "") -> Path:
    text = (ROOT / "mission_configs" / "table1_set1.toml").read_text() + extra
    text = text.replace("[comms]\n", '[comms]\nkeys_dir = "keys"\n')
    p = tmp / "lab.toml"
    p.write_text(text)
    make_team(load(p), tmp / "keys")
    return p


def test_companion_mocap_mock_publishes_signed_poses_on_each_uavs_key(tmp_path: Path) -> None:
    """The command as a lab runs it (a subprocess), heard by the companion's own mocap reader."""
    path = _team(tmp_path, '\n[mocap]\naxes = "y_up"\nyaw_offset_rad = 0.5\n')
    cfg = load(path)
    port = 17571
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "companion.cli",
            "mocap",
            str(path),
            "--system",
            "mock",
            "--duration-s",
            "6",
            "--mock-body",
            "uav1=1,2,3,90",
            "--mock-body",
            "uav2=-1,0.5,2",
            "--zenoh-listen",
            f"tcp/127.0.0.1:{port}",
            "--no-multicast",
        ],  # fmt: skip
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )

    async def listen() -> tuple[dict, dict, list]:
        session = open_session(loopback(port + 1, [port]))
        loop = asyncio.get_running_loop()
        creds = credentials(cfg, "uav1")
        sources = {u.id: MocapSource(None, cfg.mission.name, u.id, creds=creds) for u in cfg.uavs}
        arrivals: list[tuple[float, int]] = []

        def on(k: str, d: bytes) -> None:
            pose = protocol.decode_mocap(d, k)[0]
            arrivals.append((time.monotonic(), pose.uav_id, pose.seq))
            sources[pose.uav_id]._on_sample(k, d)

        sub = subscribe_to_loop(session, protocol.key(cfg.mission.name, "mocap", "*"), loop, on)
        await asyncio.sleep(4.5)
        sub.undeclare()
        session.close()
        return {i: s.latest for i, s in sources.items()}, {i: dict(s.rejected) for i, s in sources.items()}, arrivals

    latest, rejected, arrivals = asyncio.run(listen())
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert rejected == {1: {}, 2: {}}  # signed with the team's mocap key, sequences rising
    # y_up then a yaw offset of 0.5 rad: Motive (1, 2, 3) -> ENU (1, -3, 2) -> turned by 0.5 rad;
    # 90 degrees about Motive's up axis (Y) puts the nose on -Z: ENU north, + 0.5 rad.
    c, s = math.cos(0.5), math.sin(0.5)
    for uid, (x, y, z), yaw in ((1, (1.0, -3.0, 2.0), math.pi / 2 + 0.5), (2, (-1.0, -2.0, 0.5), 0.5)):
        p = latest[uid]
        assert (p.x_m, p.y_m, p.z_m) == pytest.approx((c * x - s * y, s * x + c * y, z), abs=1e-5)
        assert math.remainder(p.theta_rad - yaw, math.tau) == pytest.approx(0.0, abs=1e-5)
    for uid in (1, 2):
        heard = [(t, q) for t, i, q in arrivals if i == uid and t > arrivals[0][0] + 1.0]
        seqs = [q for _, q in heard]
        # Every pose the bridge published reached the reader, in order (how many frames a second
        # the mock system makes is the host's: 70 on a slow CI host, ~100 on a quiet one) ...
        assert len(seqs) > 10 and seqs == list(range(seqs[0], seqs[0] + len(seqs))), seqs[:20]
        # ... and never faster than the system's ~100 frames a second
        assert (len(heard) - 1) / (heard[-1][0] - heard[0][0]) <= 110
    assert "mocap: uav1 'uav1'" in out and "Hz age" in out  # the status line


def test_companion_mocap_refuses_what_it_cannot_run(tmp_path: Path) -> None:
    path = _team(tmp_path)
    run = lambda *a: subprocess.run([sys.executable, "-m", "companion.cli", "mocap", str(path), *a],  # noqa: E731
                                    capture_output=True, text=True, timeout=60)  # fmt: skip
    r = run("--system", "vicon")
    assert r.returncode == 2 and "--host is needed for vicon" in r.stderr
    r = run("--system", "mock", "--mock-body", "uav1=1,2")
    assert r.returncode == 2 and "NAME=X,Y,Z" in r.stderr
    r = run("--system", "mock", "--set", 'mocap.axes="x_up"')
    assert r.returncode == 2 and "mocap.axes" in r.stderr


@pytest.mark.sitl
def test_fly_on_the_bridges_mock_poses_arms_and_forwards_them(tmp_path: Path) -> None:
    """`companion fly --pose mocap --forward-mocap` against a fake PX4 without GPS: it can arm only
    because the bridge's poses reach PX4's estimator through the companion."""
    from companion.node import Node, NodeOptions
    from sitl.fake_px4 import FakePX4, config_for_instance

    path = _team(tmp_path)
    text = path.read_text()
    path.write_text(text[: text.index("[[uav]]\nid = 2")])
    cfg = load(path)

    async def main() -> tuple[Node, FakePX4, mb.MocapBridge]:
        fcfg = config_for_instance(0, str(path), gcs=False)
        fcfg.instance, fcfg.vision = 36, True
        fake = FakePX4(fcfg)
        await fake.start()
        session = open_session(loopback(7530, [7531]))
        publisher = mb.PosePublisher(session, cfg.mission.name, [1], credentials(cfg, MOCAP))
        bridge = mb.MocapBridge.for_mission(cfg, publisher, static=True)
        mc = mb.connect(mb.SYSTEMS["mock"], None, mb.mock_bodies_at_starts(cfg))
        stop = threading.Event()
        reader = threading.Thread(target=mb.run, args=(mc, bridge), kwargs={"stop": stop, "say": lambda s: None})
        reader.start()
        node = Node(NodeOptions(cfg, 1, "udpin://0.0.0.0:14576", loopback(7531, [7530]), None, "mocap", True))
        task = asyncio.create_task(node.run())
        try:
            end = time.monotonic() + 40
            # until the companion itself says armed (the fake's flag is set before MAVSDK's ack
            # reaches the companion: stopping at the flag cancelled it between the two)
            while "state arm -> takeoff: armed" not in node.events and time.monotonic() < end and not task.done():
                await asyncio.sleep(0.1)
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
            stop.set()
            reader.join(5)
            publisher.close()
            session.close()
            await fake.stop()
        return node, fake, bridge

    node, fake, bridge = asyncio.run(main())
    assert "state arm -> takeoff: armed" in node.events and fake.armed, node.events[-5:]
    assert bridge.published["uav1"] > 50 and node.mocap.rejected == {}
    assert node.mocap.forwarded > 10 and fake.counters.get("rejected:vision_nan", 0) == 0
