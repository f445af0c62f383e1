"""Zenoh security for a team: TLS, user/password authentication and an access-control list.

``companion zenoh-config MISSION --ca --cert --key --out DIR`` writes, from the mission's UAV ids:

- ``router.json5``: a router (``zenohd -c router.json5``, or ``companion router router.json5``
  where no zenohd is installed) listening on TLS, authenticating every session against
  ``credentials.txt`` and enforcing the ACL below;
- ``uav<id>.json5``: each companion's client config (``companion fly --zenoh-config``), with
  its own user ``uav<id>`` and password; ``mocap.json5`` for the motion-capture publisher;
- ``credentials.txt``: ``user:password`` lines (random passwords unless given). Keep it secret.

The ACL denies by default. Every member may subscribe to the mission's keys and be sent its
messages; user ``uav<id>`` may publish only ``peer/<id>`` and hold only ``alive/<id>``; user
``mocap`` may publish only ``mocap/*``. A session without valid credentials, or one that does not
trust the CA, cannot connect at all; a member that publishes under another UAV's key is dropped
by the router, and the router's log shows it (``RUST_LOG=zenoh::net::routing::interceptor=trace``:
"unauthorized to Put (ingress) on ...").
"""

from __future__ import annotations

import json
import secrets
from pathlib import Path

from companion import protocol
from companion.config import MissionConfig

READ = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]


def acl(cfg: MissionConfig) -> dict:
    m = cfg.mission.name
    team = f"{protocol.PREFIX}/{m}/**"
    rules = [
        {"id": "read", "permission": "allow", "flows": ["ingress", "egress"], "messages": READ, "key_exprs": [team]},
        {
            "id": "deliver",
            "permission": "allow",
            "flows": ["egress"],
            "messages": ["put", "liveliness_token"],
            "key_exprs": [team],
        },
        {
            "id": "publish-mocap",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["put"],
            "key_exprs": [protocol.key(m, "mocap", "*")],
        },
    ]
    subjects = [{"id": "mocap", "usernames": ["mocap"]}]
    policies = [{"rules": ["read", "deliver", "publish-mocap"], "subjects": ["mocap"]}]
    for u in cfg.uavs:
        rules.append(
            {
                "id": f"publish-{u.id}",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["put", "liveliness_token"],
                "key_exprs": [protocol.key(m, "peer", u.id), protocol.key(m, "alive", u.id)],
            }
        )
        subjects.append({"id": f"uav{u.id}", "usernames": [f"uav{u.id}"]})
        policies.append({"rules": ["read", "deliver", f"publish-{u.id}"], "subjects": [f"uav{u.id}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def router_config(cfg: MissionConfig, listen: str, ca: Path, cert: Path, key: Path, credentials: Path) -> dict:
    return {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "auth": {"usrpwd": {"dictionary_file": str(credentials)}},
            "link": {
                "tls": {
                    "root_ca_certificate": str(ca),
                    "listen_certificate": str(cert),
                    "listen_private_key": str(key),
                }
            },
        },
        "access_control": acl(cfg),
    }


def client_config(connect: str, ca: Path, user: str, password: str) -> dict:
    return {
        "mode": "client",
        "connect": {"endpoints": [connect]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "auth": {"usrpwd": {"user": user, "password": password}},
            "link": {"tls": {"root_ca_certificate": str(ca)}},
        },
    }


def write_team(
    cfg: MissionConfig,
    out: Path,
    ca: Path,
    cert: Path,
    key: Path,
    listen: str = "tls/0.0.0.0:7447",
    connect: str = "tls/localhost:7447",
    passwords: dict[str, str] | None = None,
) -> list[Path]:
    """Write router, per-UAV and mocap configs plus the credentials file; return their paths."""
    out.mkdir(parents=True, exist_ok=True)
    users = ["mocap", *(f"uav{u.id}" for u in cfg.uavs)]
    pw = {u: (passwords or {}).get(u) or secrets.token_urlsafe(18) for u in users}
    creds = out / "credentials.txt"
    creds.write_text("".join(f"{u}:{pw[u]}\n" for u in users))
    creds.chmod(0o600)
    ca, cert, key = (Path(p).resolve() for p in (ca, cert, key))
    files = [creds]
    router = out / "router.json5"
    router.write_text(json.dumps(router_config(cfg, listen, ca, cert, key, creds.resolve()), indent=2))
    files.append(router)
    for u in users:
        p = out / f"{u}.json5"
        p.write_text(json.dumps(client_config(connect, ca, u, pw[u]), indent=2))
        p.chmod(0o600)
        files.append(p)
    return files
