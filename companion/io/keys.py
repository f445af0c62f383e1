"""Team key files: made by ``companion keys``, read by ``companion fly`` and the mocap publisher.

A key directory holds:

- ``team.pub.toml``: the mission name and every principal's public key (``uav<id>``, ``mocap``),
  base64. Public: every companion computer and the mocap host get a copy.
- ``<principal>.key``: one private key each, PEM (PKCS#8, unencrypted), mode 0600. Each
  computer gets its own only: ``uav2.key`` goes on UAV 2's companion, ``mocap.key`` on the
  mocap host. A private key readable by group or others is refused (as ssh does).

Where a process finds the directory: ``--keys DIR``, else ``comms.keys_dir`` (relative to the
mission file), else it refuses to start unless ``comms.auth = "none"``.
"""

from __future__ import annotations

import os
from pathlib import Path

from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from companion.auth import MOCAP, NONE, Credentials, TeamKeys, b64, generate, uav_principal, unb64
from companion.config import ConfigError, MissionConfig, read_toml

TABLE = "team.pub.toml"


def _raw_public(k: Ed25519PrivateKey) -> bytes:
    return k.public_key().public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)


def principals(cfg: MissionConfig) -> list[str]:
    return [*(uav_principal(u.id) for u in cfg.uavs), MOCAP]


def make_team(cfg: MissionConfig, out: Path) -> list[Path]:
    """Fresh keys for every member and the mocap publisher; return the files written."""
    out.mkdir(parents=True, exist_ok=True)
    files, public = [], {}
    for name in principals(cfg):
        k = generate()
        public[name] = _raw_public(k)
        path = out / f"{name}.key"
        pem = k.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        )
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(pem)
        path.chmod(0o600)
        files.append(path)
    team = TeamKeys(cfg.mission.name, public)
    lines = [
        f"# companion team keys of mission {cfg.mission.name!r}: public, copy to every companion computer",
        f"# fingerprint {team.fingerprint}",
        f"mission = {cfg.mission.name!r}".replace("'", '"'),
        "",
        "[keys]",
        *(f'{name} = "{b64(raw)}"' for name, raw in public.items()),
        "",
    ]
    table = out / TABLE
    table.write_text("\n".join(lines))
    return [table, *files]


def load_team(path: Path, cfg: MissionConfig) -> TeamKeys:
    """The key table, checked against the mission: its name and every principal present."""
    data = read_toml(path, "no team key table (make one with `companion keys MISSION --out DIR`)")
    if data.get("mission") != cfg.mission.name:
        raise ConfigError(f"{path}: keys of mission {data.get('mission')!r}, not {cfg.mission.name!r}")
    keys = data.get("keys")
    if not isinstance(keys, dict):
        raise ConfigError(f"{path}: no [keys] table")
    missing = [p for p in principals(cfg) if p not in keys]
    if missing:
        raise ConfigError(f"{path}: no key for {', '.join(missing)}")
    try:
        public = {name: unb64(str(v), f"{path}: keys.{name}") for name, v in keys.items()}
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    return TeamKeys(cfg.mission.name, public)


def load_private(path: Path) -> Ed25519PrivateKey:
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise ConfigError(f"{path}: no private key here (each computer needs its own)") from None
    if mode & 0o077:
        raise ConfigError(f"{path}: readable by others (mode {mode & 0o777:o}); chmod 600 {path}")
    try:
        k = serialization.load_pem_private_key(path.read_bytes(), password=None)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{path}: not a PEM private key ({exc})") from None
    if not isinstance(k, Ed25519PrivateKey):
        raise ConfigError(f"{path}: not an Ed25519 key")
    return k


def keys_dir(cfg: MissionConfig, given: str | None) -> Path | None:
    """``--keys`` as given, else ``comms.keys_dir`` relative to the mission file, else None."""
    if given:
        return Path(given)
    if cfg.comms.keys_dir:
        p = Path(cfg.comms.keys_dir)
        return p if p.is_absolute() else Path(cfg.source).resolve().parent / p
    return None


def credentials(cfg: MissionConfig, principal: str, given_dir: str | None = None) -> Credentials:
    """This process's credentials, or a :class:`ConfigError` saying what is missing and how to make it."""
    if cfg.comms.auth == "none":
        return NONE
    d = keys_dir(cfg, given_dir)
    if d is None:
        raise ConfigError(
            "comms.auth: the team signs its messages and no keys were given: make them with"
            " `companion keys MISSION --out DIR` and pass --keys DIR (or set comms.keys_dir);"
            ' comms.auth = "none" flies unauthenticated'
        )
    team = load_team(d / TABLE, cfg)
    private = load_private(d / f"{principal}.key")
    if _raw_public(private) != team.public[principal]:
        raise ConfigError(f"{d / (principal + '.key')}: not the key {TABLE} names for {principal}")
    return Credentials("ed25519", principal, team, private)
