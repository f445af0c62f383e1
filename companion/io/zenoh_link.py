"""Zenoh adapter: open a session from explicit settings, hand samples to asyncio safely.

Zenoh 1.x Python has no asyncio API: subscriber callbacks run on Zenoh's threads. Samples are
passed to the event loop with ``loop.call_soon_threadsafe`` and the consumer keeps only the
newest per sender, so a slow loop never reads a stale queue.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh


@dataclass(frozen=True)
class ZenohSettings:
    """Explicit endpoints (``tcp/127.0.0.1:PORT``) and/or multicast scouting.

    With ``config_file`` (a JSON5 Zenoh config: TLS, credentials, router), the file decides
    everything these fields leave at ``None`` / empty; without it: peer mode, multicast on.
    """

    mode: str | None = None
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast: bool | None = None
    config_file: str | None = None
    extra: dict = field(default_factory=dict)  # json5 key -> python value, inserted as is

    def to_config(self) -> zenoh.Config:
        cfg = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        mode = self.mode or (None if self.config_file else "peer")
        if mode:
            cfg.insert_json5("mode", json.dumps(mode))
        if self.listen:
            cfg.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        if self.connect:
            cfg.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        multicast = self.multicast if self.multicast is not None else (None if self.config_file else True)
        if multicast is not None:
            cfg.insert_json5("scouting/multicast/enabled", json.dumps(multicast))
        for k, v in self.extra.items():
            cfg.insert_json5(k, json.dumps(v))
        return cfg


def loopback(port: int, peers: list[int]) -> ZenohSettings:
    """Test and replay wiring: listen on 127.0.0.1:port, connect to the other ports, no multicast."""
    return ZenohSettings(
        listen=(f"tcp/127.0.0.1:{port}",),
        connect=tuple(f"tcp/127.0.0.1:{p}" for p in peers if p != port),
        multicast=False,
    )


def open_session(settings: ZenohSettings) -> zenoh.Session:
    return zenoh.open(settings.to_config())


def subscribe_to_loop(
    session: zenoh.Session,
    key_expr: str,
    loop: asyncio.AbstractEventLoop,
    handler: Callable[..., None],
    prepare: Callable[[str, bytes], Any] | None = None,
) -> zenoh.Subscriber:
    """Subscribe; ``handler(key, payload)`` runs on the event loop thread.

    With ``prepare``, ``prepare(key, payload)`` runs first on Zenoh's thread (parsing, signature
    checks: work kept off the control loop) and ``handler`` gets its result alone; a result of
    None (a message that changes nothing here) never wakes the event loop.
    """

    def on_sample(sample: zenoh.Sample) -> None:
        k, data = str(sample.key_expr), sample.payload.to_bytes()
        try:
            if prepare is None:
                loop.call_soon_threadsafe(handler, k, data)
            elif (result := prepare(k, data)) is not None:  # None: nothing for the loop, do not wake it
                loop.call_soon_threadsafe(handler, result)
        except RuntimeError:  # loop closed while Zenoh still delivers: nothing to hand to
            pass

    return session.declare_subscriber(key_expr, on_sample)
