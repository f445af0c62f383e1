"""What a run's figures mean for the user: one-line flags for everything out of bounds (pure).

Read by every report (``companion sim``, ``replay``, their JSON ``flags``): a figure that
misses its target is said, not left for the reader to compare.
"""

from __future__ import annotations

TICK_ERROR_TARGET_MS = 2.0  # a 50 Hz loop's tick should land within 2 ms of its period
RATIO_FLAG = 1.5  # the team took this many times its lower bound: it waited (loops) a lot


def flags(s: dict) -> list[str]:
    """Every figure of summary ``s`` that is out of bounds, one line each ([] when none)."""
    out = []
    if s.get("arrived") is not None and s.get("n") and s["arrived"] < s["n"]:
        out.append(f"{s['n'] - s['arrived']} of {s['n']} UAVs did not arrive")
    tol = s.get("spread_tolerance_s")
    if s.get("spread_s") is not None and tol is not None and s["spread_s"] > tol:
        out.append(f"arrival spread {s['spread_s']:.3f} s is over the tolerance {tol:g} s")
    if s.get("ratio") is not None and s["ratio"] > RATIO_FLAG:
        out.append(f"ratio {s['ratio']:.2f}: the team took {s['ratio']:.2f} times its lower bound (it went round)")
    pairs, safe = s.get("pairs_closer_than_2rc"), s.get("safe_separation_m")
    if pairs and safe:
        sep = s.get("min_separation_m")
        out.append(f"{pairs} pairs came closer than 2 r_c = {safe:g} m (min {sep:.3f} m): their disks touched")
    t = s.get("timing") or {}
    p99 = t.get("tick_error_p99_ms")
    if p99 is not None and p99 == p99 and p99 > TICK_ERROR_TARGET_MS:
        out.append(f"tick error p99 {p99:.1f} ms is over its {TICK_ERROR_TARGET_MS:g} ms target (a loaded machine)")
    if s.get("left_arena"):
        out.append(f"left the arena: {s['left_arena']}")
    return out
