"""Run a FakePX4 on its own event loop in a thread, for tests that talk to it with blocking sockets."""

from __future__ import annotations

import asyncio
import threading

from sitl.fake_px4 import FakeConfig, FakePX4, Faults


class FakeInThread:
    def __init__(self, cfg: FakeConfig, faults: Faults | None = None) -> None:
        self.fake = FakePX4(cfg, faults)
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)

    def __enter__(self) -> FakePX4:
        self.thread.start()
        asyncio.run_coroutine_threadsafe(self.fake.start(), self.loop).result(5)
        return self.fake

    def call(self, fn, *args) -> None:
        self.loop.call_soon_threadsafe(fn, *args)

    def __exit__(self, *exc) -> None:
        asyncio.run_coroutine_threadsafe(self.fake.stop(), self.loop).result(5)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(5)
        self.loop.close()
