"""Who may speak for whom: the team's Ed25519 keys, signing and verifying the wire messages.

Every member has a key pair of its own, and so has the motion-capture publisher; the *principal*
of a message is fixed by its Zenoh key (``peer/<id>`` is ``uav<id>``, ``mocap/<id>`` is
``mocap``), so a member cannot speak for another member, nor an outsider for anybody. The public
keys of all principals form the team's key table; its fingerprint (16 hex digits of a SHA-256)
is carried in every message, which tells a second team on the same network (same mission name,
other keys) from a forger before any signature is checked.

What is signed (see :mod:`companion.protocol`): a domain tag, the Zenoh key the message was put
on, and the whole JSON body (schema version, team fingerprint, sender's boot id, run id,
sequence, stamp, value). A message re-sent on another key, or with one byte changed, fails.

Ed25519 (RFC 8032) through the ``cryptography`` library: deterministic signatures, 32-byte keys,
64-byte signatures; about 60 us to sign and 60-180 us to verify in Python on one core
(``companion bench`` measures it). Verification runs on Zenoh's receive thread, and only for
messages that would change something (:mod:`companion.io.peers`), never on the control tick.

Mode ``none`` (``comms.auth = "none"``) signs nothing and accepts anything well-formed: for a
bench with no keys at hand, never for a team that shares a network with anybody.
"""

from __future__ import annotations

import base64
import hashlib
from dataclasses import dataclass, field

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from companion.protocol import ProtocolError

MOCAP = "mocap"  # the motion-capture publisher's principal


def uav_principal(uav_id: int) -> str:
    return f"uav{uav_id}"


def fingerprint(public: dict[str, bytes]) -> str:
    """16 hex digits naming a key table: SHA-256 over its sorted principal/key pairs."""
    h = hashlib.sha256(b"companion-team-keys\0")
    for name in sorted(public):
        h.update(name.encode() + b"\0" + public[name])
    return h.hexdigest()[:16]


def b64(raw: bytes) -> str:
    return base64.b64encode(raw).decode()


def unb64(text: str, where: str) -> bytes:
    try:
        raw = base64.b64decode(text, validate=True)
    except (ValueError, TypeError):
        raise ValueError(f"{where}: not base64") from None
    if len(raw) != 32:
        raise ValueError(f"{where}: an Ed25519 public key is 32 bytes, got {len(raw)}")
    return raw


@dataclass(frozen=True)
class TeamKeys:
    """The team's public keys, by principal (``uav<id>``, ``mocap``), and their fingerprint."""

    mission: str
    public: dict[str, bytes]
    fingerprint: str = field(init=False)
    _verifiers: dict[str, Ed25519PublicKey] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "fingerprint", fingerprint(self.public))
        object.__setattr__(
            self, "_verifiers", {k: Ed25519PublicKey.from_public_bytes(v) for k, v in self.public.items()}
        )

    def verify(self, principal: str, signature: bytes, signed: bytes) -> None:
        """Raise :class:`ProtocolError` ``unknown_sender`` or ``bad_signature``."""
        v = self._verifiers.get(principal)
        if v is None:
            raise ProtocolError("unknown_sender")
        try:
            v.verify(signature, signed)
        except InvalidSignature:
            raise ProtocolError("bad_signature") from None


@dataclass(frozen=True)
class Credentials:
    """What one process holds: the team's key table and its own private key (mode ``none``: neither)."""

    mode: str = "none"
    principal: str = ""
    team: TeamKeys | None = None
    private: Ed25519PrivateKey | None = field(default=None, repr=False, compare=False)

    @property
    def signs(self) -> bool:
        return self.mode == "ed25519"

    @property
    def team_id(self) -> str:
        """The fingerprint carried in every message ("" unauthenticated)."""
        return self.team.fingerprint if self.team is not None else ""

    def sign(self, signed: bytes) -> bytes | None:
        return self.private.sign(signed) if self.private is not None else None


NONE = Credentials()


def generate() -> Ed25519PrivateKey:
    return Ed25519PrivateKey.generate()


def check(creds: Credentials, sealed, principal: str) -> None:
    """Accept a parsed message (:class:`companion.protocol.Sealed`) or raise :class:`ProtocolError`.

    ``other_run``: made for another key table (a second team on the network, same mission
    name); ``unsigned``: no signature where the team signs; then the signature itself
    (``unknown_sender``, ``bad_signature``). Mode ``none`` checks the team id only.
    """
    if sealed.team != creds.team_id:
        raise ProtocolError("other_run")
    if not creds.signs:
        return
    if sealed.signature is None:
        raise ProtocolError("unsigned")
    creds.team.verify(principal, sealed.signature, sealed.signed)
