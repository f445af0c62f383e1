"""Relaxed Dubins geometry: shortest curvature-bounded path to a point, terminal heading free.

Polar state of a UAV relative to its target (ALGORITHM.md conventions): distance ``r_m`` and
bearing ``phi_rad = wrap(atan2(y_d - y, x_d - x) - theta)`` in (-pi, pi]; ``phi > 0`` means the
target is on the left. ``rho_m`` is the minimum turn radius v / wbar. Everything is mirror
symmetric, so the formulas use ``p = |phi|`` and a left turn towards the target.

- Outside the open curvature-constrained region D = {r < 2 rho sin p} the path is CS: turn
  towards the target on the left circle (centre (0, rho) in the body frame), then fly the
  tangent. The arc angle comes from atan2 (the paper's arccos form loses ~1e-8 m near p = 0).
- Inside D the target lies inside the turning circle and the path is CC: turn away on the right
  circle, then towards on a circle tangent to it that passes through the target. Both tangent
  circles are built and the shorter total is kept, which is eq. (18) without its branch rules.
- On the boundary r = 2 rho sin p a single arc of 2 p reaches the target: L = 2 rho p. The paper
  prints D closed, which puts the boundary on the CC branch, about 2 pi rho too long.

``bearing_for_length`` inverts L on the curvature-feasible branch (Theorem 1). For r >= 2 rho,
L(r, .) increases on [0, pi]. For r < 2 rho the feasible bearings are [0, p_b] and
[pi - p_b, pi], p_b = asin(r / 2 rho), and lengths inside (2 rho p_b, 2 rho (pi - p_b)) have no
preimage: no curvature-bounded path from this position has such a length (the Schur gap). The
inverse then returns pi - p_b, the smallest bearing whose length is at least the target, and
``length_gap`` lets a caller see the gap and move its deadline past it.

All functions take scalars (fast ``math`` path) or numpy arrays (broadcasting).
"""

from __future__ import annotations

from typing import Any

from companion.core.xp import namespace

TWO_PI = 6.283185307179586
HALF_PI = 1.5707963267948966
PI = 3.141592653589793


def in_region(r_m: Any, phi_rad: Any, rho_m: Any) -> Any:
    """True where (r, phi) lies in the open curvature-constrained region D."""
    xp = namespace(r_m, phi_rad, rho_m)
    return r_m < 2.0 * rho_m * xp.sin(xp.abs(phi_rad))


def _length_cs(r: Any, p: Any, rho: Any, xp: Any) -> Any:
    """Turn-towards-then-straight length, valid for r >= 2 rho sin p, p in [0, pi]."""
    sp = xp.sin(p)
    t = xp.sqrt(xp.maximum(r * (r - 2.0 * rho * sp), 0.0))
    psi = xp.arctan2(r * sp - rho, r * xp.cos(p)) + xp.arctan2(rho, t)
    psi = xp.where(p < HALF_PI, xp.maximum(psi, 0.0), xp.mod(psi, TWO_PI))
    return rho * psi + t


def _length_cc(r: Any, p: Any, rho: Any, xp: Any) -> Any:
    """Turn-away-then-towards length, valid inside D (rho <= |T - c1| <= 3 rho)."""
    tx = r * xp.cos(p)
    ty = r * xp.sin(p) + rho  # target relative to the right circle's centre c1 = (0, -rho)
    s = xp.maximum(xp.hypot(tx, ty), 1e-300)
    nu = xp.arctan2(ty, tx)
    alpha = xp.arccos(xp.clip((3.0 * rho * rho + s * s) / (4.0 * rho * s), -1.0, 1.0))
    best = None
    for mu in (nu - alpha, nu + alpha):  # direction c1 -> c2 of the two tangent circles
        th1 = xp.mod(HALF_PI - mu, TWO_PI)  # clockwise arc on c1 from the UAV to the contact
        kappa = xp.arctan2(ty - 2.0 * rho * xp.sin(mu), tx - 2.0 * rho * xp.cos(mu))
        th2 = xp.mod(kappa - mu - PI, TWO_PI)  # counter-clockwise arc on c2 to the target
        total = th1 + th2
        best = total if best is None else xp.minimum(best, total)
    return rho * best


def path_length(r_m: Any, phi_rad: Any, rho_m: Any) -> Any:
    """Relaxed Dubins length L(r, phi; rho) in metres (paper eqs. 17-18, corrected)."""
    xp = namespace(r_m, phi_rad, rho_m)
    r = xp.asarray(r_m)
    p = xp.abs(xp.asarray(phi_rad))
    rho = xp.asarray(rho_m)
    inside = r < 2.0 * rho * xp.sin(p)
    length = xp.where(inside, _length_cc(r, p, rho, xp), _length_cs(r, p, rho, xp))
    return xp.where(r > 0.0, length, 0.0)


def length_gap(r_m: Any, rho_m: Any) -> tuple[Any, Any]:
    """Schur gap (lo, hi) of path lengths no path from distance r can have; lo == hi if none."""
    xp = namespace(r_m, rho_m)
    near = r_m < 2.0 * rho_m
    pb = xp.arcsin(xp.clip(r_m / (2.0 * rho_m), 0.0, 1.0))
    lo = xp.where(near, 2.0 * rho_m * pb, r_m)
    hi = xp.where(near, 2.0 * rho_m * (PI - pb), r_m)
    return lo, hi


def _cs_with_slope(r: Any, p: Any, rho: Any, xp: Any) -> tuple[Any, Any]:
    """CS length and dL/dp (the proof of Theorem 1, via atan2 derivatives)."""
    sp = xp.sin(p)
    cp = xp.cos(p)
    t2 = xp.maximum(r * (r - 2.0 * rho * sp), 0.0)
    t = xp.sqrt(t2)
    psi = xp.arctan2(r * sp - rho, r * cp) + xp.arctan2(rho, t)
    psi = xp.where(p < HALF_PI, xp.maximum(psi, 0.0), xp.mod(psi, TWO_PI))
    s2 = t2 + rho * rho
    slope = (rho * r * (r - rho * sp) - r * rho * cp * t) / s2
    return rho * psi + t, slope


def bearing_for_length(r_m: Any, length_m: Any, rho_m: Any, guess_rad: Any = None, tol_m: float = 1e-10) -> Any:
    """|phi| in [0, pi] on the curvature-feasible branch with L(r, |phi|) = length.

    Below r it returns 0 (fly straight), above L(r, pi) it returns pi (fly away); inside the
    Schur gap it returns pi - p_b. Newton on the bracketed branch with a bisection fallback
    (never leaves the branch); a ``guess_rad`` from the previous tick saves iterations.
    """
    xp = namespace(r_m, length_m, rho_m)
    r = xp.asarray(r_m)
    target = xp.asarray(length_m)
    rho = xp.asarray(rho_m)
    near = r < 2.0 * rho
    pb = xp.where(near, xp.arcsin(xp.clip(r / (2.0 * rho), 0.0, 1.0)), HALF_PI)
    l_pi = path_length(r, PI + 0.0 * r, rho)
    gap_lo = xp.where(near, 2.0 * rho * pb, l_pi)
    gap_hi = xp.where(near, 2.0 * rho * (PI - pb), l_pi)
    low_branch = target <= gap_lo
    a = xp.where(low_branch, 0.0 * r, xp.where(near, PI - pb, 0.0 * r))
    b = xp.where(low_branch, xp.where(near, pb, PI + 0.0 * r), PI + 0.0 * r)
    x = 0.5 * (a + b) if guess_rad is None else xp.clip(xp.asarray(guess_rad), a, b)
    for _ in range(60):
        f, df = _cs_with_slope(r, x, rho, xp)
        f = f - target
        done = xp.abs(f) <= tol_m
        if xp.all(xp.logical_or(done, (b - a) <= 1e-15)):
            break
        a = xp.where(f < 0.0, x, a)
        b = xp.where(f > 0.0, x, b)
        newton = x - f / xp.where(df > 1e-12, df, 1e-12)
        bad = xp.logical_or(xp.logical_or(newton <= a, newton >= b), df <= 1e-12)
        x = xp.where(done, x, xp.where(bad, 0.5 * (a + b), newton))
    p = xp.where(xp.logical_and(gap_lo < target, target < gap_hi), PI - pb, x)
    p = xp.where(target <= r, 0.0, p)
    return xp.where(target >= l_pi, PI, p)


def heading_to_target(x_m: Any, y_m: Any, theta_rad: Any, xt_m: Any, yt_m: Any) -> tuple[Any, Any]:
    """Polar state (r_m, phi_rad) of a pose relative to its target, ENU."""
    xp = namespace(x_m, y_m, theta_rad, xt_m, yt_m)
    dx = xt_m - x_m
    dy = yt_m - y_m
    r = xp.hypot(dx, dy)
    phi = xp.mod(xp.arctan2(dy, dx) - theta_rad + PI, TWO_PI) - PI
    phi = xp.where(phi == -PI, PI, phi)
    return r, phi
