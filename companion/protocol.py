"""Wire formats of the team: Zenoh key layout and payloads, versioned. Pure: bytes in, bytes out.

Key layout (``<mission>`` is ``[mission] name``, ``<id>`` the UAV id):

| key | payload | who publishes |
|---|---|---|
| ``companion/v1/<mission>/mocap/<id>`` | :class:`MocapPose` | the mocap system (or the fake PX4's simulated one) |
| ``companion/v1/<mission>/peer/<id>`` | :class:`PeerValue` | each companion, every control tick |
| ``companion/v1/<mission>/alive/<id>`` | (liveliness token) | each companion while it runs |

Payloads are compact UTF-8 JSON objects with a schema version ``v``. Decoding checks everything
and raises :class:`ProtocolError` with a short reason (counted by the receiver, never fatal).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

VERSION = 1
PREFIX = f"companion/v{VERSION}"
MAX_PAYLOAD = 512  # bytes; anything larger is rejected unread


class ProtocolError(ValueError):
    """A payload that must be rejected; ``reason`` is a short counter key."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def key(mission: str, kind: str, uav_id: int | str) -> str:
    return f"{PREFIX}/{mission}/{kind}/{uav_id}"


def id_from_key(k: str) -> int:
    try:
        return int(str(k).rsplit("/", 1)[1])
    except (IndexError, ValueError):
        raise ProtocolError("bad_key") from None


@dataclass(frozen=True)
class MocapPose:
    """A stamped pose in the world frame ENU (x east, y north, z up; yaw CCW from east)."""

    uav_id: int
    seq: int
    stamp_s: float  # wall-clock (synchronised) time of the measurement
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float


@dataclass(frozen=True)
class PeerValue:
    """What a companion tells its neighbours each tick: the value its law exchanges."""

    uav_id: int
    seq: int
    stamp_s: float
    value: float  # robust law: team deadline epoch [s]; paper's law: T_i [s]
    law: str
    state: str = "fly"  # "ready", "fly", "arrived", "withdrawn"
    # Optional ("ready" messages): per neighbour id, the smallest (receive - send) time this UAV
    # has seen from it. With the neighbour's own figure for us it gives the clock offset
    # (a_ij - a_ji) / 2 free of the transit time.
    ages: dict[int, float] | None = None


def _loads(data: bytes) -> dict:
    if not isinstance(data, (bytes, bytearray)) or len(data) > MAX_PAYLOAD:
        raise ProtocolError("oversized")
    try:
        obj = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise ProtocolError("garbage") from None
    if not isinstance(obj, dict):
        raise ProtocolError("garbage")
    if obj.get("v") != VERSION:
        raise ProtocolError("schema_version")
    return obj


def _num(obj: dict, name: str) -> float:
    v = obj.get(name)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ProtocolError("schema")
    if not math.isfinite(v):
        raise ProtocolError("non_finite")
    return float(v)


def _int(obj: dict, name: str) -> int:
    v = obj.get(name)
    if isinstance(v, bool) or not isinstance(v, int):
        raise ProtocolError("schema")
    return v


def encode_mocap(p: MocapPose) -> bytes:
    return json.dumps(
        {
            "v": VERSION,
            "id": p.uav_id,
            "seq": p.seq,
            "t": p.stamp_s,
            "x": p.x_m,
            "y": p.y_m,
            "z": p.z_m,
            "yaw": p.yaw_rad,
        },
        separators=(",", ":"),
    ).encode()


def decode_mocap(data: bytes, key_id: int | None = None) -> MocapPose:
    o = _loads(data)
    p = MocapPose(_int(o, "id"), _int(o, "seq"), _num(o, "t"), _num(o, "x"), _num(o, "y"), _num(o, "z"), _num(o, "yaw"))
    if key_id is not None and p.uav_id != key_id:
        raise ProtocolError("sender_mismatch")
    return p


MAX_AGES = 16  # entries of PeerValue.ages (a UAV's neighbours)


def encode_peer(p: PeerValue) -> bytes:
    obj = {"v": VERSION, "id": p.uav_id, "seq": p.seq, "t": p.stamp_s, "val": p.value, "law": p.law, "st": p.state}
    if p.ages:
        obj["ages"] = {str(k): round(v, 5) for k, v in sorted(p.ages.items())[:MAX_AGES]}
    return json.dumps(obj, separators=(",", ":")).encode()


def _ages(o: dict) -> dict[int, float] | None:
    raw = o.get("ages")
    if raw is None:
        return None
    if not isinstance(raw, dict) or len(raw) > MAX_AGES:
        raise ProtocolError("schema")
    out = {}
    for k, v in raw.items():
        if not (isinstance(k, str) and k.isdigit()) or isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ProtocolError("schema")
        if not math.isfinite(v):
            raise ProtocolError("non_finite")
        out[int(k)] = float(v)
    return out


def decode_peer(data: bytes, key_id: int | None = None) -> PeerValue:
    o = _loads(data)
    law, state = o.get("law"), o.get("st")
    if not isinstance(law, str) or not isinstance(state, str):
        raise ProtocolError("schema")
    p = PeerValue(_int(o, "id"), _int(o, "seq"), _num(o, "t"), _num(o, "val"), law, state, _ages(o))
    if key_id is not None and p.uav_id != key_id:
        raise ProtocolError("sender_mismatch")
    return p
