"""Independent brute force for the relaxed Dubins length: the oracle of the tests and the bench.

A standard six-word Dubins solver (LSL, RSR, LSR, RSL, RLR, LRL; Shkel & Lumelsky's closed
forms) gives the shortest path to a *pose*; the relaxed length is its minimum over the terminal
heading: a grid over headings, then golden-section refinement of every word around its best
grid heading. Each word's length is unimodal near its minimum, so the refinement reaches the
solver's own precision (~1e-9 m). Nothing here is shared with ``companion``.
"""

from __future__ import annotations

import numpy as np

TAU = 2.0 * np.pi


def _m(a: np.ndarray) -> np.ndarray:
    return np.mod(a, TAU)


def word_lengths(d: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Normalised lengths (t + p + q) of the six words, shape (6, ...); inf where infeasible."""
    sa, sb, ca, cb = np.sin(a), np.sin(b), np.cos(a), np.cos(b)
    cab = np.cos(a - b)
    out = np.full((6,) + np.broadcast(d, a, b).shape, np.inf)
    with np.errstate(invalid="ignore"):
        # LSL
        tmp = 2 + d * d - 2 * cab + 2 * d * (sa - sb)
        th = np.arctan2(cb - ca, d + sa - sb)
        ok = tmp >= -1e-9
        out[0] = np.where(ok, _m(-a + th) + np.sqrt(np.maximum(tmp, 0)) + _m(b - th), np.inf)
        # RSR
        tmp = 2 + d * d - 2 * cab + 2 * d * (sb - sa)
        th = np.arctan2(ca - cb, d - sa + sb)
        ok = tmp >= -1e-9
        out[1] = np.where(ok, _m(a - th) + np.sqrt(np.maximum(tmp, 0)) + _m(-b + th), np.inf)
        # LSR
        tmp = -2 + d * d + 2 * cab + 2 * d * (sa + sb)
        p = np.sqrt(np.maximum(tmp, 0))
        th = np.arctan2(-ca - cb, d + sa + sb) - np.arctan2(-2.0, p)
        out[2] = np.where(tmp >= -1e-9, _m(-a + th) + p + _m(-b + th), np.inf)
        # RSL
        tmp = d * d - 2 + 2 * cab - 2 * d * (sa + sb)
        p = np.sqrt(np.maximum(tmp, 0))
        th = np.arctan2(ca + cb, d - sa - sb) - np.arctan2(2.0, p)
        out[3] = np.where(tmp >= -1e-9, _m(a - th) + p + _m(b - th), np.inf)
        # RLR
        tmp = (6 - d * d + 2 * cab + 2 * d * (sa - sb)) / 8
        ok = np.abs(tmp) <= 1 + 1e-9
        p = _m(TAU - np.arccos(np.clip(tmp, -1, 1)))
        t = _m(a - np.arctan2(ca - cb, d - sa + sb) + p / 2)
        out[4] = np.where(ok, t + p + _m(a - b - t + p), np.inf)
        # LRL
        tmp = (6 - d * d + 2 * cab + 2 * d * (sb - sa)) / 8
        ok = np.abs(tmp) <= 1 + 1e-9
        p = _m(TAU - np.arccos(np.clip(tmp, -1, 1)))
        t = _m(-a - np.arctan2(ca - cb, d + sa - sb) + p / 2)
        out[5] = np.where(ok, t + p + _m(b - a - t + p), np.inf)
    return out


def pose_lengths(r: np.ndarray, phi: np.ndarray, rho: np.ndarray, th1: np.ndarray) -> np.ndarray:
    """Six word lengths in metres from pose (0, 0, heading 0) to (r cos phi, r sin phi, th1)."""
    d = r / rho
    a = _m(-phi)  # start heading minus the direction of the goal
    b = _m(th1 - phi)
    return word_lengths(d, a, b) * rho


def relaxed_length(r, phi, rho, n_grid: int = 720, iters: int = 90) -> np.ndarray:
    """min over terminal heading of the six-word Dubins length (brute force)."""
    r, phi, rho = (np.atleast_1d(np.asarray(x, dtype=float)) for x in np.broadcast_arrays(r, phi, rho))
    grid = np.linspace(0.0, TAU, n_grid, endpoint=False)
    lens = pose_lengths(r[:, None], phi[:, None], rho[:, None], grid[None, :])  # (6, n, g)
    best = np.full(r.shape, np.inf)
    step = TAU / n_grid
    gr = (np.sqrt(5.0) - 1.0) / 2.0
    for w in range(6):
        k = np.argmin(lens[w], axis=1)
        lo = grid[k] - step
        hi = grid[k] + step
        for _ in range(iters):  # golden section on word w
            x1 = hi - gr * (hi - lo)
            x2 = lo + gr * (hi - lo)
            f1 = pose_lengths(r, phi, rho, x1)[w]
            f2 = pose_lengths(r, phi, rho, x2)[w]
            left = f1 <= f2
            hi = np.where(left, x2, hi)
            lo = np.where(left, lo, x1)
        fw = np.minimum(pose_lengths(r, phi, rho, 0.5 * (lo + hi))[w], lens[w].min(axis=1))
        best = np.minimum(best, fw)
    return np.where(r > 0, best, 0.0)
