"""Relaxed Dubins geometry: shortest curvature-bounded path to a point, terminal heading free.

Polar state of a UAV relative to its target: distance ``r_m`` and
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

import numpy as np

from companion.core.xp import namespace, scalar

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
    r, phi, rho = xp.asarray(r_m), xp.asarray(phi_rad), xp.asarray(rho_m)
    return path_length_as(r, phi, rho, in_region(r, phi, rho))


def path_length_as(r_m: Any, phi_rad: Any, rho_m: Any, inside: Any, xp: Any = None) -> Any:
    """L on the branch a controller has chosen: CC where ``inside``, else CS (continued by its
    arc 2 rho p just inside D; CC is not continuous across the boundary, CS is). A law with
    hysteresis on entering D prices the path it flies, not the one the geometric test picks.
    (``xp``: the namespace, when the caller has it.)"""
    xp = xp or namespace(r_m, phi_rad, rho_m)
    p = xp.abs(phi_rad)
    if xp is scalar:  # one branch only: half the work on the companion's hot path
        if r_m <= 0.0:
            return 0.0
        return _length_cc(r_m, p, rho_m, xp) if inside else _length_cs(r_m, p, rho_m, xp)
    r, p, rho, inside = np.broadcast_arrays(r_m, p, rho_m, inside)
    if r.size <= PER_ELEMENT_MAX:
        return _per_element(path_length_as, r, p, rho, inside)
    if r.ndim == 1 and r.size >= SUBSET_MIN:  # each branch on its own elements (few are inside D)
        length = _length_cs(r, p, rho, xp)
        cc = np.nonzero(inside)[0]
        if cc.size:
            length[cc] = _length_cc(r[cc], p[cc], rho[cc], xp)
    else:
        length = xp.where(inside, _length_cc(r, p, rho, xp), _length_cs(r, p, rho, xp))
    return xp.where(r > 0.0, length, 0.0)


SUBSET_MIN = 64  # from this many elements the CC branch is evaluated on its own elements only


def length_behind(r_m: Any, rho_m: Any, xp: Any = None) -> Any:
    """L(r, pi; rho): the target straight behind. Half a turn and a bit more on the left circle,
    then the tangent, whose length is r (the circle's centre is rho abeam, the target r behind)."""
    xp = xp or namespace(r_m, rho_m)
    return rho_m * (PI + 2.0 * xp.arctan2(rho_m, r_m)) + r_m


def length_gap(r_m: Any, rho_m: Any, xp: Any = None) -> tuple[Any, Any]:
    """Schur gap (lo, hi) of path lengths no path from distance r can have; lo == hi if none."""
    xp = xp or namespace(r_m, rho_m)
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


def _newton_update(r: Any, target: Any, rho: Any, x: Any, a: Any, b: Any, tol_m: float, xp: Any) -> tuple:
    """One safeguarded Newton step on g(p) = sqrt(L - r) - sqrt(target - r).

    L - r grows like p^2 near p = 0, so Newton on L itself crawls there; its square root is
    nearly linear in p and Newton converges in a few steps everywhere on the branch.
    """
    f, df = _cs_with_slope(r, x, rho, xp)
    f = f - target
    done = xp.logical_or(xp.abs(f) <= tol_m, (b - a) <= 1e-15)
    a = xp.where(f < 0.0, x, a)
    b = xp.where(f > 0.0, x, b)
    d = xp.sqrt(xp.maximum(f + target - r, 1e-300))
    g = d - xp.sqrt(xp.maximum(target - r, 0.0))
    dg = df / (2.0 * d)
    newton = x - g / xp.where(dg > 1e-12, dg, 1e-12)
    bad = xp.logical_or(xp.logical_or(newton <= a, newton >= b), dg <= 1e-12)
    x = xp.where(done, x, xp.where(bad, 0.5 * (a + b), newton))
    return x, a, b, done


def bearing_for_length(
    r_m: Any,
    length_m: Any,
    rho_m: Any,
    guess_rad: Any = None,
    tol_m: float = 1e-10,
    l_pi_m: Any = None,
    xp: Any = None,
) -> Any:
    """|phi| in [0, pi] on the curvature-feasible branch with L(r, |phi|) = length.

    Below r it returns 0 (fly straight), above L(r, pi) it returns pi (fly away); inside the
    Schur gap it returns pi - p_b. Newton on the bracketed branch with a bisection fallback
    (never leaves the branch); a ``guess_rad`` from the previous tick saves iterations, and a
    caller that has L(r, pi) already passes it as ``l_pi_m``.
    """
    xp = xp or namespace(r_m, length_m, rho_m)
    if xp is scalar:  # the clamped ends (below) first, without the rest: most of a flight's ticks
        l_pi_m = length_behind(r_m, rho_m, xp) if l_pi_m is None else l_pi_m  # (kept for below)
        if length_m <= r_m or length_m >= l_pi_m:
            return 0.0 if length_m <= r_m else PI
    elif np.size(r_m) * np.size(length_m) * np.size(rho_m) <= PER_ELEMENT_MAX:
        return _per_element(bearing_for_length, r_m, length_m, rho_m, guess_rad, tol_m, l_pi_m)
    r = xp.asarray(r_m)
    target = xp.asarray(length_m)
    rho = xp.asarray(rho_m)
    l_pi = length_behind(r, rho, xp) if l_pi_m is None else l_pi_m
    near = r < 2.0 * rho
    pb = xp.where(near, xp.arcsin(xp.clip(r / (2.0 * rho), 0.0, 1.0)), HALF_PI)
    gap_lo = xp.where(near, 2.0 * rho * pb, l_pi)
    gap_hi = xp.where(near, 2.0 * rho * (PI - pb), l_pi)
    low_branch = target <= gap_lo
    a = xp.where(low_branch, 0.0 * r, xp.where(near, PI - pb, 0.0 * r))
    b = xp.where(low_branch, xp.where(near, pb, PI + 0.0 * r), PI + 0.0 * r)
    x = 0.5 * (a + b) if guess_rad is None else xp.clip(xp.asarray(guess_rad), a, b)
    # Clamped cases need no iteration: below r, beyond L(r, pi), inside the gap.
    solve = xp.logical_and(xp.logical_and(target > r, target < l_pi), xp.logical_or(low_branch, target >= gap_hi))
    if xp is scalar:
        for _ in range(60 if solve else 0):
            x, a, b, done = _newton_update(r, target, rho, x, a, b, tol_m, xp)
            if done:
                break
    else:
        # Iterate only the elements still unconverged: a few slow ones must not cost 10,000.
        x = x + 0.0 * r
        a, b = a + 0.0 * r, b + 0.0 * r
        todo = np.nonzero(np.broadcast_to(solve, x.shape).ravel())[0]
        rr, tt, hh = (np.broadcast_to(v, x.shape).ravel() for v in (r, target, rho))
        xf, af, bf = x.ravel().copy(), a.ravel().copy(), b.ravel().copy()
        for _ in range(60):
            xi, ai, bi, done = _newton_update(rr[todo], tt[todo], hh[todo], xf[todo], af[todo], bf[todo], tol_m, xp)
            xf[todo], af[todo], bf[todo] = xi, ai, bi
            todo = todo[~done]
            if todo.size == 0:
                break
        x = xf.reshape(x.shape)
    p = xp.where(xp.logical_and(gap_lo < target, target < gap_hi), PI - pb, x)
    p = xp.where(target <= r, 0.0, p)
    return xp.where(target >= l_pi, PI, p)


PER_ELEMENT_MAX = 8  # up to this many UAVs L and its inverse run the scalar path per UAV: a tenth of numpy's calls


def _per_element(fn: Any, *args: Any) -> np.ndarray:
    """``fn`` on plain floats, element by element, over the broadcast arrays (``None`` passed as is).

    A numpy call costs about a microsecond whatever its size; L is some forty of them and the
    inverse's bracketed Newton thirty an iteration, so for the two to five UAVs of a paper
    scenario the scalar path, one UAV at a time, is several times faster, with the same arithmetic.
    """
    given = [i for i, a in enumerate(args) if a is not None and not isinstance(a, float)]
    shaped = np.broadcast_arrays(*(np.asarray(args[i], dtype=float) for i in given))
    out = np.empty(shaped[0].shape)
    flat = [a.ravel() for a in shaped]
    call = list(args)
    for k in range(out.size):
        for i, a in zip(given, flat, strict=True):
            call[i] = float(a[k])
        out.flat[k] = fn(*call)
    return out


def heading_to_target(x_m: Any, y_m: Any, theta_rad: Any, xt_m: Any, yt_m: Any, xp: Any = None) -> tuple[Any, Any]:
    """Polar state (r_m, phi_rad) of a pose relative to its target, ENU."""
    xp = xp or namespace(x_m, y_m, theta_rad, xt_m, yt_m)
    dx = xt_m - x_m
    dy = yt_m - y_m
    r = xp.hypot(dx, dy)
    phi = xp.mod(xp.arctan2(dy, dx) - theta_rad + PI, TWO_PI) - PI
    phi = xp.where(phi == -PI, PI, phi)
    return r, phi
