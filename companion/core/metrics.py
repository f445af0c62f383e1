"""How simultaneous an arrival was, and the best any law could do.

All from the true state. At the first counted arrival, with d_i the distance of UAV i to its
target and R the arrival radius: spread_m = max_i d_i - R (two UAVs: the paper's |r1 - r2|) and
spread_s = max_i max(0, d_i - R) / v_i, how long the last UAV still needs flying straight.
"""

from __future__ import annotations

import numpy as np

from companion.core.dubins import length_gap, path_length


def crossing_time(t_s: np.ndarray, r_m: np.ndarray, radius_m: float) -> float:
    """When a sampled distance last entered the arrival disc, interpolated between samples.

    ``t_s`` are the measurement times (a flight log's tick time minus the pose age; a repeated
    sample has the same time and is skipped), ``r_m`` the distances; the last sample is inside
    (or just outside, when the arrival was judged on the pose carried to the tick).
    The tick that notices an arrival comes up to a period after it: 20 ms is 2 cm at 1 m/s.
    """
    t, idx = np.unique(np.asarray(t_s, dtype=float), return_index=True)
    r = np.asarray(r_m, dtype=float)[idx]
    if r[-1] > radius_m:  # judged inside on the pose carried to the tick: extrapolate the last segment
        closing = r[-2] - r[-1] if len(r) > 1 else 0.0
        return float(t[-1] + (r[-1] - radius_m) * (t[-1] - t[-2]) / closing) if closing > 0 else float(t[-1])
    k = len(r) - 1
    while k > 0 and r[k - 1] <= radius_m:
        k -= 1
    if k == 0:
        return float(t[0])
    a, b = k - 1, k
    return float(t[a] + (r[a] - radius_m) / (r[a] - r[b]) * (t[b] - t[a]))


def pass_distance_m(x0_m: float, y0_m: float, x1_m: float, y1_m: float, xt_m: float, yt_m: float) -> float:
    """How close the straight move from (x0, y0) to (x1, y1) came to the target (xt, yt).

    A UAV at 3 m/s moves 6 cm per 50 Hz tick: judged at the ticks alone, a 1 cm disc is
    crossed unseen in most passes. Judged on the segment between two ticks, it is not.
    """
    dx, dy = x1_m - x0_m, y1_m - y0_m
    seg2 = dx * dx + dy * dy
    s = 0.0 if seg2 <= 0.0 else min(1.0, max(0.0, ((xt_m - x0_m) * dx + (yt_m - y0_m) * dy) / seg2))
    return float(np.hypot(xt_m - (x0_m + s * dx), yt_m - (y0_m + s * dy)))


def spread(dist_m: np.ndarray, speed_m_s: np.ndarray, radius_m: float) -> tuple[float, float]:
    """(spread_m, spread_s) at the first arrival."""
    out = np.maximum(dist_m - radius_m, 0.0)  # inside the disc is no spread (never negative)
    return float(np.max(out)), float(np.max(out / speed_m_s))


def lower_bound(r_m: np.ndarray, phi_rad: np.ndarray, speed_m_s: np.ndarray, rho_m: np.ndarray) -> tuple[float, float]:
    """(max_i T_i(0), that time raised past every UAV's Schur gap).

    No UAV can arrive at a time inside its gap, so while some UAV's gap holds the candidate
    time, the candidate moves to the gap's upper end (repeated until none holds it).
    """
    t0 = path_length(r_m, phi_rad, rho_m) / speed_m_s
    t = float(np.max(t0))
    lo, hi = length_gap(r_m, rho_m)
    lo_t, hi_t = lo / speed_m_s, hi / speed_m_s
    on_low_branch = t0 <= lo_t + 1e-12  # the gap binds only a UAV that could be early
    for _ in range(len(t0) + 1):
        holding = on_low_branch & (lo_t < t) & (t < hi_t)
        if not holding.any():
            break
        t = float(np.max(hi_t[holding]))
    return float(np.max(t0)), t


def close_pairs(x_m: np.ndarray, y_m: np.ndarray, within_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every pair (i < j) closer than ``within_m``, with its distance: strips, then a sweep on x.

    The plane is cut into strips 2 ``within_m`` high, twice, the second cut shifted by
    ``within_m``: a pair less than ``within_m`` apart in y lies in one strip of at least one
    cut. Sorted by (strip, x), each UAV is compared with the next ones in its strip while they
    are within ``within_m`` in x; the second cut keeps only the pairs the first one had split,
    so none is found twice. O(N log N + the pairs so compared): 10,000 UAVs at Sim 2's density
    in 8 ms (a sweep on x alone compared each with every UAV of a 2 m slice of the disc, some
    90 of them: 31 ms), where the full distance matrix would take 800 MB.
    """
    x, y = np.asarray(x_m, float), np.asarray(y_m, float)
    strip_m = 2.0 * within_m
    first = np.floor(y / strip_m)
    ii, jj, dd = [], [], []
    for shift_m in (0.0, within_m):
        strip = first if shift_m == 0.0 else np.floor((y + shift_m) / strip_m)
        order = np.lexsort((x, strip))
        xs, ys, ss, fs = x[order], y[order], strip[order], first[order]
        cand = np.arange(len(xs) - 1)  # who may still have a partner k places on
        for k in range(1, len(xs)):
            cand = cand[cand + k < len(xs)]
            cand = cand[(ss[cand + k] == ss[cand]) & (xs[cand + k] - xs[cand] < within_m)]
            if cand.size == 0:
                break  # (sorted by x within a strip: nobody further on is within reach either)
            pick = cand if shift_m == 0.0 else cand[fs[cand + k] != fs[cand]]
            d = np.hypot(xs[pick + k] - xs[pick], ys[pick + k] - ys[pick])
            near = d < within_m
            a, b = order[pick[near]], order[pick[near] + k]
            ii.append(np.minimum(a, b))
            jj.append(np.maximum(a, b))
            dd.append(d[near])
    if not ii:
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0)
    return np.concatenate(ii), np.concatenate(jj), np.concatenate(dd)


def holding_overlaps(
    x_m: np.ndarray, y_m: np.ndarray, hold_radius_m: np.ndarray, keep_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pairs of targets (i < j) without room for both holding patterns: (i, j, d_m, need_m).

    A constant-speed UAV with time to lose cannot stop: it waits on a circle of
    ``hold_radius_m`` round its target (the law's holding pattern). Two UAVs waiting at once,
    each the centre of a disk, stay apart without a single swerve only if their targets are
    ``need_m = hold_i + hold_j + keep_m`` apart. Closer, the two circles meet: the filter makes
    the pair negotiate every lap, each swerve costs the swerver time, its raise gives the whole
    team more time to lose, and the team circles on (crossing missions with targets 3 m apart and
    circles of 2.5 m: 20 UAVs ended `not converging` in most seeds; 6.1 m apart, they arrive).
    """
    hold = np.asarray(hold_radius_m, float)
    if hold.size < 2:
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0), np.zeros(0)
    i, j, d = close_pairs(x_m, y_m, 2.0 * float(hold.max()) + keep_m)
    need = hold[i] + hold[j] + keep_m
    short = d < need - 1e-9
    return i[short], j[short], d[short], need[short]
