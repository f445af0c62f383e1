"""Simulated mocap over real Zenoh sessions on loopback, and the wire formats' rejections."""

from __future__ import annotations

import asyncio
import json
import math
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
            lambda k, d: got.append((time.time(), protocol.decode_mocap(d, protocol.id_from_key(k)))),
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
    pv = protocol.PeerValue(3, 17, 1000.5, 1015.25, "robust", "fly")
    assert protocol.decode_peer(protocol.encode_peer(pv), 3) == pv
    mp = protocol.MocapPose(2, 1, 5.0, 1.0, 2.0, 1.0, 0.3)
    assert protocol.decode_mocap(protocol.encode_mocap(mp), 2) == mp
    good = json.loads(protocol.encode_peer(pv))

    def reason(obj_or_bytes, key_id=3) -> str:
        data = obj_or_bytes if isinstance(obj_or_bytes, bytes) else json.dumps(obj_or_bytes).encode()
        with pytest.raises(protocol.ProtocolError) as exc:
            protocol.decode_peer(data, key_id)
        return exc.value.reason

    assert reason(b"\xff\x00garbage") == "garbage"
    assert reason(b"[1, 2]") == "garbage"
    assert reason(b"x" * 600) == "oversized"
    assert reason({**good, "v": 2}) == "schema_version"
    assert reason({**good, "val": "soon"}) == "schema"
    assert reason(b'{"v":1,"id":3,"seq":1,"t":1.0,"val":NaN,"law":"robust","st":"fly"}') == "non_finite"
    assert reason(b'{"v":1,"id":3,"seq":1,"t":1.0,"val":Infinity,"law":"robust","st":"fly"}') == "non_finite"
    assert reason(good, key_id=4) == "sender_mismatch"
    with pytest.raises(protocol.ProtocolError):
        protocol.id_from_key("companion/v1/m/peer/abc")
    assert protocol.id_from_key(protocol.key("m", "peer", 12)) == 12
    assert math.isfinite(protocol.decode_peer(protocol.encode_peer(pv)).value)
