"""The wall clock of the team (synchronised by chrony): the one place it is read.

Deadline epochs, message stamps and log times all come from :func:`now_s`. ``set_offset`` shifts
it for fault injection only (``companion fly --fault-clock-offset``), to prove that a companion
whose clock is off is caught before it flies.
"""

from __future__ import annotations

import time

_offset_s = 0.0


def now_s() -> float:
    """Seconds since the Unix epoch, as this companion believes."""
    return time.time() + _offset_s


def set_offset(seconds: float) -> None:
    global _offset_s
    _offset_s = float(seconds)
