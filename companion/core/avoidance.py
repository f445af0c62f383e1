"""The paper's trigger-based collision avoidance (Sim 3), pure and vectorised over pairs.

Each UAV is a disk of radius r_c. A pair (i, j) triggers when all three hold:

1. they are close: |p_i - p_j| < d_s, with d_s above sqrt(2 rho_i r_c + r_c^2) +
   sqrt(2 rho_j r_c + r_c^2) (the distance a UAV needs to turn clear of a disk);
2. they approach: (p_i - p_j) . (v_i - v_j) < 0;
3. a collision is predicted: the heading ray of one meets the other's safety circle of radius
   r_s = 2 r_c, or the two heading rays cross.

Both then turn in the agreed direction at full rate (left, omega = +wbar). The check is O(N^2):
meant for the few UAVs that share airspace, not for 10,000.
"""

from __future__ import annotations

import numpy as np


def trigger_distance(rho_m: np.ndarray, disk_radius_m: float, factor: float = 1.1) -> np.ndarray:
    """Pairwise d_s: the paper's lower bound times ``factor``."""
    need = np.sqrt(2.0 * rho_m * disk_radius_m + disk_radius_m**2)
    return factor * (need[:, None] + need[None, :])


def _ray_hits_circle(p: np.ndarray, s: np.ndarray, radius: float) -> np.ndarray:
    """[i, j]: the ray from p_i along s_i meets the circle of ``radius`` around p_j."""
    d = p[None, :, :] - p[:, None, :]  # p_j - p_i
    lam = np.einsum("ijk,ik->ij", d, s)
    dist2 = np.einsum("ijk,ijk->ij", d, d)
    perp2 = dist2 - lam**2
    return (dist2 <= radius**2) | ((lam > 0.0) & (perp2 <= radius**2))


def _rays_cross(p: np.ndarray, s: np.ndarray) -> np.ndarray:
    d = p[None, :, :] - p[:, None, :]
    denom = s[:, None, 0] * s[None, :, 1] - s[:, None, 1] * s[None, :, 0]
    safe = np.where(np.abs(denom) > 1e-12, denom, 1.0)
    lam = (d[..., 0] * s[None, :, 1] - d[..., 1] * s[None, :, 0]) / safe
    mu = (d[..., 0] * s[:, None, 1] - d[..., 1] * s[:, None, 0]) / safe
    return (np.abs(denom) > 1e-12) & (lam >= 0.0) & (mu >= 0.0)


def triggered(
    x_m: np.ndarray,
    y_m: np.ndarray,
    theta_rad: np.ndarray,
    speed_m_s: np.ndarray,
    rho_m: np.ndarray,
    disk_radius_m: float,
    trigger_distance_m: float = 0.0,
    active: np.ndarray | None = None,
) -> np.ndarray:
    """Per-UAV mask: this UAV is in at least one triggered pair and must turn left at wbar."""
    n = len(x_m)
    if n < 2:
        return np.zeros(n, bool)
    p = np.stack([x_m, y_m], axis=1)
    s = np.stack([np.cos(theta_rad), np.sin(theta_rad)], axis=1)
    vel = s * np.asarray(speed_m_s)[:, None]
    d_s = trigger_distance(np.asarray(rho_m), disk_radius_m) if trigger_distance_m <= 0 else trigger_distance_m
    diff = p[:, None, :] - p[None, :, :]
    dist = np.hypot(diff[..., 0], diff[..., 1])
    close = dist < d_s
    approach = np.einsum("ijk,ijk->ij", diff, vel[:, None, :] - vel[None, :, :]) < 0.0
    r_s = 2.0 * disk_radius_m
    hit = _ray_hits_circle(p, s, r_s)
    predicted = hit | hit.T | _rays_cross(p, s)
    pair = close & approach & predicted
    np.fill_diagonal(pair, False)
    if active is not None:
        pair &= active[:, None] & active[None, :]
    return pair.any(axis=1)
