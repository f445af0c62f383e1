"""Max-consensus bookkeeping, pure: what a UAV knows of its neighbours' values.

Two views of one rule ("the team value is the max over myself and my fresh, plausible
neighbours"):

- :class:`NeighbourTable` is the companion's: one UAV, a few neighbours, each message checked
  (finite, within bounds, from the expected sender, newer sequence) and every rejection counted
  by reason, with ages and a staleness timeout.
- :func:`edge_max` is the simulator's: the same max over many UAVs at once, from per-edge
  arrays (receiver index, value, receive time), so 10,000 UAVs cost one numpy reduction.

Values are whatever the law exchanges: T_i in seconds for the paper's law, a predicted arrival
epoch in seconds for the robust law. Bounds are the caller's (see ``plausible_window``).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Neighbour:
    """One neighbour's freshest value. Times are on the caller's clock (the companion: the team's
    wall clock as epoch seconds; the simulator: its own time), the same as ``now_s``."""

    value: float
    stamp_s: float  # when the sender sent it
    seq: int
    received_s: float  # when it was accepted


@dataclass
class NeighbourTable:
    """Freshest accepted value per neighbour, with rejection counters by reason."""

    neighbours: frozenset[int]
    timeout_s: float
    entries: dict[int, Neighbour] = field(default_factory=dict)
    rejected: Counter = field(default_factory=Counter)
    withdrawn: set[int] = field(default_factory=set)

    def offer(
        self, sender: int, value: float, stamp_s: float, seq: int, now_s: float, lo: float, hi: float
    ) -> str | None:
        """Accept a message or return the reason it was rejected (and count it)."""
        reason = None
        if sender not in self.neighbours:
            reason = "not_a_neighbour"
        elif not (isinstance(value, (int, float)) and math.isfinite(value)):
            reason = "non_finite"
        elif not math.isfinite(stamp_s) or stamp_s > now_s + self.timeout_s:
            reason = "bad_stamp"
        elif not lo <= value <= hi:
            reason = "implausible"
        elif sender in self.entries and seq <= self.entries[sender].seq:
            reason = "replayed_or_reordered"
        if reason is not None:
            self.rejected[reason] += 1
            return reason
        self.entries[sender] = Neighbour(float(value), float(stamp_s), int(seq), now_s)
        self.withdrawn.discard(sender)
        return None

    def withdraw(self, sender: int) -> None:
        """A neighbour left the team (pilot takeover, liveliness lost): forget its value."""
        self.entries.pop(sender, None)
        self.withdrawn.add(sender)

    def fresh(self, now_s: float) -> dict[int, float]:
        return {k: e.value for k, e in self.entries.items() if now_s - e.received_s <= self.timeout_s}

    def ages(self, now_s: float) -> dict[int, float]:
        return {k: now_s - e.received_s for k, e in self.entries.items()}


def edge_max(
    own: np.ndarray,
    receiver: np.ndarray,
    value: np.ndarray,
    received_s: np.ndarray,
    now_s: float,
    timeout_s: float,
) -> np.ndarray:
    """Per-UAV max over itself and its fresh incoming edges (vectorised NeighbourTable)."""
    out = np.array(own, dtype=float, copy=True)
    fresh = (now_s - received_s) <= timeout_s
    np.maximum.at(out, receiver[fresh], value[fresh])
    return out
