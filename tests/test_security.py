"""Issue 6 security: TLS + user/password + ACL for a team, with a real Zenoh router on loopback.

Certificates are made here (a throw-away CA and a router certificate for 127.0.0.1); the router
is ``companion router`` on the configs ``companion zenoh-config`` writes for ring5.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from companion.cli import main
from companion.io.zenoh_link import ZenohSettings, open_session

ROOT = Path(__file__).resolve().parents[1]
PORT = 7497
MISSION = "ring5"


def make_certs(d: Path) -> tuple[Path, Path, Path]:
    now = datetime.datetime.now(datetime.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "companion test CA")])
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(hours=1))
        .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
        .sign(ca_key, hashes.SHA256())
    )
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "localhost")]))
        .issuer_name(ca_name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(hours=1))
        .add_extension(
            x509.SubjectAlternativeName([x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
            critical=False,
        )
        .sign(ca_key, hashes.SHA256())
    )
    paths = d / "ca.pem", d / "router.pem", d / "router.key"
    paths[0].write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    paths[1].write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    paths[2].write_bytes(
        key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    )
    return paths


@pytest.fixture
def team(tmp_path: Path):
    ca, cert, key = make_certs(tmp_path)
    out = tmp_path / "zenoh"
    rc = main(
        [
            "zenoh-config",
            str(ROOT / "mission_configs" / "sitl" / "ring5.toml"),
            "--ca",
            str(ca),
            "--cert",
            str(cert),
            "--key",
            str(key),
            "--listen",
            f"tls/127.0.0.1:{PORT}",
            "--connect",
            f"tls/127.0.0.1:{PORT}",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    log = (tmp_path / "router.log").open("w")
    env = dict(os.environ, RUST_LOG="warn,zenoh::net::routing::interceptor::access_control=trace")
    router = subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "router", str(out / "router.json5")],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
    )
    try:
        deadline = time.monotonic() + 15
        while "up (" not in (tmp_path / "router.log").read_text():
            assert router.poll() is None and time.monotonic() < deadline, (tmp_path / "router.log").read_text()
            time.sleep(0.1)
        yield out, tmp_path / "router.log", ca
    finally:
        router.terminate()
        router.wait(10)
        log.close()


def member(out: Path, user: str) -> zenoh.Session:
    return open_session(ZenohSettings(config_file=str(out / f"{user}.json5")))


def key(kind: str, uav: int | str) -> str:
    return f"companion/v1/{MISSION}/{kind}/{uav}"


def test_only_members_publish_and_only_under_their_own_key(team) -> None:
    out, router_log, ca = team
    got: list[tuple[str, bytes]] = []
    uav1 = member(out, "uav1")
    uav1.declare_subscriber(key("peer", "*"), lambda s: got.append((str(s.key_expr), s.payload.to_bytes())))
    uav2 = member(out, "uav2")
    time.sleep(1.0)
    uav2.put(key("peer", 2), b"own value")  # allowed
    uav2.put(key("peer", 5), b"forged: uav2 speaking as uav5")  # another UAV's key: denied
    uav2.put(key("peer", 99), b"no such member")  # denied
    uav2.put(key("mocap", 1), b"fake mocap")  # only the mocap user may
    time.sleep(1.0)
    assert got == [(key("peer", 2), b"own value")]

    # Outsiders cannot even connect: wrong password, no credentials, a CA they do not trust.
    creds = json.loads((out / "uav2.json5").read_text())
    wrong = json.loads(json.dumps(creds))
    wrong["transport"]["auth"]["usrpwd"]["password"] = "guess"
    anonymous = json.loads(json.dumps(creds))
    del anonymous["transport"]["auth"]
    plain_tcp = {"mode": "client", "connect": {"endpoints": [f"tcp/127.0.0.1:{PORT}"]}}
    untrusted = json.loads(json.dumps(creds))
    del untrusted["transport"]["link"]["tls"]["root_ca_certificate"]
    for name, conf in [("wrong", wrong), ("anonymous", anonymous), ("tcp", plain_tcp), ("untrusted", untrusted)]:
        path = out / f"intruder_{name}.json5"
        path.write_text(json.dumps(conf))
        with pytest.raises(zenoh.ZError):
            s = open_session(ZenohSettings(config_file=str(path), extra={"connect/timeout_ms": 2000}))
            s.put(key("peer", 1), b"intruder")
            s.close()
    time.sleep(0.5)
    assert got == [(key("peer", 2), b"own value")]  # nothing injected

    # The attempts are visible: the router's ACL log names the denied keys.
    text = router_log.read_text()
    assert f"unauthorized to Put (ingress) on {key('peer', 5)}" in text
    assert f"unauthorized to Put (ingress) on {key('mocap', 1)}" in text
    uav1.close()
    uav2.close()


def test_zenoh_config_refuses_missing_certificates(tmp_path: Path) -> None:
    rc = main(["zenoh-config", "--ca", "nope.pem", "--cert", "x", "--key", "y", "--out", str(tmp_path)])
    assert rc == 2
