"""Simulated mocap over real Zenoh sessions on loopback, and the wire formats' rejections."""

from __future__ import annotations

import asyncio
import json
import time

import pytest

from companion import protocol
from companion.io.zenoh_link import loopback, open_session, subscribe_to_loop
from sitl.fake_px4 import FakeConfig, FakePX4
from sitl.mocap import MocapPublisher, MocapSettings


def test_mocap_stream_rate_pose_latency_and_blackout() -> None:
    async def main():
        a = open_session(loopback(17551, [17552]))
        b = open_session(loopback(17552, [17551]))
        fake = FakePX4(FakeConfig(instance=33, gcs=False, start_enu=(1.5, -2.0, 0.7)))
        await fake.start()
        pub = MocapPublisher(fake, a, "m", 4, MocapSettings(rate_hz=100, latency_s=0.03))
        got: list[tuple[float, protocol.MocapPose]] = []
        loop = asyncio.get_running_loop()
        sub = subscribe_to_loop(
            b,
            protocol.key("m", "mocap", "*"),
            loop,
            lambda k, d: got.append((time.time(), protocol.decode_mocap(d, k)[0])),
        )
        await asyncio.sleep(0.5)  # let the sessions find each other
        pub.start()
        await asyncio.sleep(1.0)
        n1 = len(got)
        pub.blackout(0.5)
        await asyncio.sleep(0.5)
        n2 = len(got)
        await asyncio.sleep(0.5)
        await pub.stop()
        sub.undeclare()
        await fake.stop()
        a.close()
        b.close()
        assert 85 <= n1 <= 105  # 100 Hz
        assert n2 - n1 <= 5  # blackout (the few in flight at its start)
        assert len(got) - n2 >= 40  # resumed
        t, p = got[-1]
        assert (p.uav_id, p.x_m, p.y_m, p.z_m) == (4, 1.5, -2.0, 0.0)
        assert p.yaw_rad == pytest.approx(0.7)
        lat = sorted(t - q.stamp_s for t, q in got)
        assert 0.025 <= lat[len(lat) // 2] <= 0.06
        seqs = [q.seq for _, q in got]
        assert seqs == sorted(seqs)

    asyncio.run(main())


def test_peer_and_mocap_payloads_round_trip_and_reject() -> None:
    pv = protocol.PeerValue(3, 17, 1000.5, 1015.25, "robust", "fly", boot="b0", run="r1")
    k3 = protocol.key("m", "peer", 3)
    assert protocol.decode_peer(protocol.encode_peer(pv, "m"), k3)[0] == pv
    mp = protocol.MocapPose(2, 1, 5.0, 1.0, 2.0, 1.0, 0.3, "boot")
    assert protocol.decode_mocap(protocol.encode_mocap(mp, "m"), protocol.key("m", "mocap", 2))[0] == mp
    good = json.loads(protocol.encode_peer(pv, "m")[1:])

    def reason(obj_or_bytes, k=k3) -> str:
        if isinstance(obj_or_bytes, bytes):
            data = obj_or_bytes
        else:
            data = bytes([protocol.TAG_UNSIGNED]) + json.dumps(obj_or_bytes).encode()
        with pytest.raises(protocol.ProtocolError) as exc:
            protocol.decode_peer(data, k)
        return exc.value.reason

    assert reason(b"\xff\x00garbage") == "garbage"
    assert reason(b"\x01[1, 2]") == "garbage"
    assert reason(b"\x02" + b"s" * 64 + b"{no") == "garbage"
    assert reason(b"\x02short") == "garbage"
    assert reason(b"") == "garbage"
    assert reason(b"x" * (protocol.MAX_PAYLOAD + 1)) == "oversized"
    # schema 1 (bare, unsigned JSON) is refused by name, whatever it says
    assert reason(b'{"v":1,"id":3,"seq":1,"t":1.0,"val":1.0,"law":"robust","st":"fly"}') == "schema_v1"
    assert reason({**good, "v": 3}) == "schema_version"
    assert reason({**good, "val": "soon"}) == "schema"
    assert reason({**good, "boot": 7}) == "schema"
    assert reason({**good, "run": "r" * 40}) == "schema"
    nan = json.dumps({**good, "val": float("nan")}).encode()
    assert reason(b"\x01" + nan) == "non_finite"
    assert reason(b"\x01" + nan.replace(b"NaN", b"Infinity")) == "non_finite"
    assert reason(good, k=protocol.key("m", "peer", 4)) == "sender_mismatch"
    # position, velocity and yaw rate for collision avoidance: five finite, plausible numbers
    pv = (1.5, -2.0, 0.9, 0.1, -0.4)
    moving = protocol.PeerValue(3, 18, 1000.6, 1015.25, "robust", "fly", boot="b0", run="r1", pv=pv)
    assert protocol.decode_peer(protocol.encode_peer(moving, "m"), k3)[0] == moving
    assert reason({**good, "pv": [1.0, 2.0, 3.0, 0.0]}) == "schema"  # the yaw rate missing
    holding = protocol.PeerValue(3, 19, 1000.7, 1015.25, "robust", "fly", boot="b0", run="r1", pv=pv, yielding=True)
    assert protocol.decode_peer(protocol.encode_peer(holding, "m"), k3)[0] == holding
    assert b'"yd"' not in protocol.encode_peer(moving, "m")  # false is said by saying nothing
    assert reason({**good, "pv": list(pv), "yd": 1}) == "schema"  # a bool, not a number
    assert reason({**good, "yd": True}) == "schema"  # of a position it does not say
    assert reason({**good, "pv": [1.0, 2.0, True, 0.0, 0.0]}) == "schema"
    assert reason({**good, "pv": {"x": 1.0}}) == "schema"
    assert reason({**good, "pv": [1.0, 2.0, 300.0, 0.0, 0.0]}) == "implausible"
    assert reason({**good, "pv": [1e7, 2.0, 0.0, 0.0, 0.0]}) == "implausible"
    assert reason({**good, "pv": [1.0, 2.0, 0.0, 0.0, 25.0]}) == "implausible"  # 25 rad/s: no multicopter
    inf = json.dumps({**good, "pv": [1.0, float("inf"), 0.0, 0.0, 0.0]}).encode()
    assert reason(b"\x01" + inf) == "non_finite"
    with pytest.raises(protocol.ProtocolError):
        protocol.id_from_key("companion/v1/m/peer/abc")
    assert protocol.id_from_key(protocol.key("m", "peer", 12)) == 12
    assert protocol.kind_from_key(protocol.key("m", "mocap", 12)) == "mocap"
