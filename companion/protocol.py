"""Wire formats of the team: Zenoh key layout and payloads, versioned. Pure: bytes in, bytes out.

Key layout (``<mission>`` is ``[mission] name``, ``<id>`` the UAV id):

| key | payload | who publishes |
|---|---|---|
| ``companion/v1/<mission>/mocap/<id>`` | :class:`MocapPose` | the mocap system (or the fake PX4's simulated one) |
| ``companion/v1/<mission>/peer/<id>`` | :class:`PeerValue` | each companion, every control tick |
| ``companion/v1/<mission>/alive/<id>`` | (liveliness token) | each companion while it runs |

The key layout is version 1 (unchanged); payloads are schema version 2. A payload is one tag
byte, then (tag ``0x02``, signed) a 64-byte Ed25519 signature, then the body: a compact UTF-8
JSON object. Tag ``0x01`` is an unsigned body (``comms.auth = "none"``). The signature covers
``DOMAIN + key + NUL + body`` (:func:`signed_part`), so the sender's id (the key), the
sequence, the stamp, the team fingerprint, the boot and run ids and the value are all inside it.
A schema-1 payload (bare JSON, unsigned) is refused as ``schema_v1``.

Body fields common to both payloads: ``v`` (2), ``team`` (the key table's fingerprint, "" when
unauthenticated), ``boot`` (random per process: tells a restarted or stale process from the
live one), ``id``, ``seq``, ``t`` (wall-clock stamp, s). Peer messages add ``run`` (the run
agreed at the start, "" before it), ``val``, ``law``, ``st`` and optionally ``ages`` and ``pv``
(the sender's position, velocity and turn rate at ``t``, world ENU
``[x_m, y_m, vx_m_s, vy_m_s, w_rad_s]``, w counter-clockwise positive: what collision avoidance
needs of the traffic) and, with it, ``yd`` (true: the sender has time to lose, so it gives way to
one that has none; absent: false).

Decoding checks everything and raises :class:`ProtocolError` with a short reason (counted by the
receiver, never fatal). Whether a signature is good is :mod:`companion.auth`'s business.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass

VERSION = 2
PREFIX = "companion/v1"  # the key layout's version
MAX_PAYLOAD = 1024  # bytes; anything larger is rejected unread
TAG_UNSIGNED, TAG_SIGNED = 0x01, 0x02
SIGNATURE_BYTES = 64
DOMAIN = b"companion/2\0"  # what a signature is for: nothing else signed with these keys can pass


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


def kind_from_key(k: str) -> str:
    """``peer``, ``mocap`` or ``alive``: the part before the id."""
    parts = str(k).rsplit("/", 2)
    if len(parts) < 3:
        raise ProtocolError("bad_key")
    return parts[1]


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
    boot: str = ""  # the publisher process's random id (a restarted publisher starts a new sequence)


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
    boot: str = ""  # the sender process's random id, fixed for its life
    run: str = ""  # the run agreed at the start ("" before it): another run's messages are refused
    # Optional: the sender's position, velocity and yaw rate at stamp_s, world ENU
    # (x_m, y_m, vx_m_s, vy_m_s, w_rad_s), for the neighbours' collision avoidance (companion.core.cbf).
    pv: tuple[float, float, float, float, float] | None = None
    # With pv: the sender has time to lose (its law is losing it), so it gives way (companion.core.cbf).
    yielding: bool = False


@dataclass(frozen=True)
class Sealed:
    """A payload taken apart: the parsed body and what its signature (if any) must cover."""

    obj: dict
    signed: bytes  # DOMAIN + key + NUL + body
    signature: bytes | None  # None: unsigned

    @property
    def team(self) -> str:
        t = self.obj.get("team", "")
        return t if isinstance(t, str) else ""


Signer = Callable[[bytes], "bytes | None"]


def signed_part(key_expr: str, body: bytes) -> bytes:
    return DOMAIN + key_expr.encode() + b"\0" + body


def seal(key_expr: str, obj: dict, sign: Signer | None = None) -> bytes:
    """Body to bytes, signed with ``sign`` (None or returning None: unsigned)."""
    body = json.dumps(obj, separators=(",", ":")).encode()
    sig = sign(signed_part(key_expr, body)) if sign is not None else None
    if sig is None:
        return bytes([TAG_UNSIGNED]) + body
    return bytes([TAG_SIGNED]) + sig + body


def unseal(key_expr: str, data: bytes) -> Sealed:
    """Take a payload apart; format errors only (the signature is checked by the receiver)."""
    if not isinstance(data, (bytes, bytearray)) or len(data) > MAX_PAYLOAD:
        raise ProtocolError("oversized")
    data = bytes(data)
    if not data:
        raise ProtocolError("garbage")
    tag = data[0]
    if tag == TAG_SIGNED:
        if len(data) < 1 + SIGNATURE_BYTES + 2:
            raise ProtocolError("garbage")
        sig, body = data[1 : 1 + SIGNATURE_BYTES], data[1 + SIGNATURE_BYTES :]
    elif tag == TAG_UNSIGNED:
        sig, body = None, data[1:]
    elif tag == ord("{"):
        try:
            old = json.loads(data)
        except (UnicodeDecodeError, json.JSONDecodeError):
            raise ProtocolError("garbage") from None
        raise ProtocolError("schema_v1" if isinstance(old, dict) and old.get("v") == 1 else "garbage")
    else:
        raise ProtocolError("garbage")
    try:
        obj = json.loads(body)
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise ProtocolError("garbage") from None
    if not isinstance(obj, dict):
        raise ProtocolError("garbage")
    if obj.get("v") != VERSION:
        raise ProtocolError("schema_version")
    return Sealed(obj, signed_part(key_expr, body), sig)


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


def _str(obj: dict, name: str, max_len: int = 32) -> str:
    v = obj.get(name, "")
    if not isinstance(v, str) or len(v) > max_len:
        raise ProtocolError("schema")
    return v


def _header(team: str, boot: str, uav_id: int, seq: int, stamp_s: float) -> dict:
    """The fields every payload starts with (all inside the signature)."""
    return {"v": VERSION, "team": team, "boot": boot, "id": uav_id, "seq": seq, "t": stamp_s}


def encode_mocap(p: MocapPose, mission: str, sign: Signer | None = None, team: str = "") -> bytes:
    pose = {"x": p.x_m, "y": p.y_m, "z": p.z_m, "yaw": p.yaw_rad}
    obj = {**_header(team, p.boot, p.uav_id, p.seq, p.stamp_s), **pose}
    return seal(key(mission, "mocap", p.uav_id), obj, sign)


def mocap_from(sealed: Sealed, key_id: int | None = None) -> MocapPose:
    o = sealed.obj
    p = MocapPose(
        _int(o, "id"),
        _int(o, "seq"),
        _num(o, "t"),
        _num(o, "x"),
        _num(o, "y"),
        _num(o, "z"),
        _num(o, "yaw"),
        _str(o, "boot"),
    )
    if key_id is not None and p.uav_id != key_id:
        raise ProtocolError("sender_mismatch")
    return p


def decode_mocap(data: bytes, key_expr: str) -> tuple[MocapPose, Sealed]:
    """Parse a mocap payload put on ``key_expr`` (its id must match the key's)."""
    sealed = unseal(key_expr, data)
    return mocap_from(sealed, id_from_key(key_expr)), sealed


MAX_AGES = 16  # entries of PeerValue.ages (a UAV's neighbours)


def encode_peer(p: PeerValue, mission: str, sign: Signer | None = None, team: str = "") -> bytes:
    obj = {
        **_header(team, p.boot, p.uav_id, p.seq, p.stamp_s),
        "run": p.run,
        "val": p.value,
        "law": p.law,
        "st": p.state,
    }
    if p.ages:
        obj["ages"] = {str(k): round(v, 5) for k, v in sorted(p.ages.items())[:MAX_AGES]}
    if p.pv is not None:
        obj["pv"] = [round(float(z), 4) for z in p.pv]
        if p.yielding:
            obj["yd"] = True
    return seal(key(mission, "peer", p.uav_id), obj, sign)


MAX_POSITION_M = 1e5  # |x|, |y| of a plausible position in the mission frame
MAX_SPEED_M_S = 100.0  # |v| of a plausible multicopter
MAX_TURN_RAD_S = 20.0  # |w| likewise (PX4's MC_YAWRATE_MAX defaults to 200 deg/s, 3.5 rad/s)


def _pv(o: dict) -> tuple[float, float, float, float, float] | None:
    raw = o.get("pv")
    if raw is None:
        return None
    if not isinstance(raw, list) or len(raw) != 5:
        raise ProtocolError("schema")
    if any(isinstance(z, bool) or not isinstance(z, (int, float)) for z in raw):
        raise ProtocolError("schema")
    if not all(math.isfinite(z) for z in raw):
        raise ProtocolError("non_finite")
    x, y, vx, vy, w = (float(z) for z in raw)
    if max(abs(x), abs(y)) > MAX_POSITION_M or math.hypot(vx, vy) > MAX_SPEED_M_S or abs(w) > MAX_TURN_RAD_S:
        raise ProtocolError("implausible")
    return (x, y, vx, vy, w)


def _yielding(o: dict) -> bool:
    raw = o.get("yd", False)
    if not isinstance(raw, bool) or (raw and "pv" not in o):  # said only of a position it also says
        raise ProtocolError("schema")
    return raw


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


def peer_from(sealed: Sealed, key_id: int | None = None) -> PeerValue:
    o = sealed.obj
    law, state = o.get("law"), o.get("st")
    if not isinstance(law, str) or not isinstance(state, str):
        raise ProtocolError("schema")
    p = PeerValue(
        _int(o, "id"),
        _int(o, "seq"),
        _num(o, "t"),
        _num(o, "val"),
        law,
        state,
        _ages(o),
        _str(o, "boot"),
        _str(o, "run"),
        _pv(o),
        _yielding(o),
    )
    if key_id is not None and p.uav_id != key_id:
        raise ProtocolError("sender_mismatch")
    return p


def decode_peer(data: bytes, key_expr: str) -> tuple[PeerValue, Sealed]:
    """Parse a peer payload put on ``key_expr`` (its id must match the key's)."""
    sealed = unseal(key_expr, data)
    return peer_from(sealed, id_from_key(key_expr)), sealed
