"""Which motion-capture poses are good enough to steer by, vectorised over bodies.

A mocap system hands over a frame of rigid bodies; some of them are not measurements:

- ``missing``: the body is not in the frame (never defined, or dropped by the system);
- ``nan``: the system's way to say "occluded" (NaN position or orientation);
- ``frozen``: the same pose, bit for bit, for ``frozen_s`` or longer. Real measurements carry
  sensor noise; a held value (a driver that repeats the last pose of an occluded body) does not;
- ``jump``: farther from the last good pose than ``max_speed_m_s`` allows in the time since
  (plus ``jump_margin_m`` for noise): a body swap, a reflection, a mislabelled marker set.
  The allowance grows with the time since the last good pose, so a body seen again after an
  occlusion is taken once it is where a vehicle could have gone.

A rejected pose is not published: the companion then hovers through its pose timeout, which is
the safe reaction the whole team already knows. ``static`` (a mock system's fixed bodies) turns
the frozen test off, since there a constant pose is the measurement.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

REASONS = ("missing", "nan", "frozen", "jump")


@dataclass(frozen=True)
class ScreenConfig:
    max_speed_m_s: float = 5.0  # faster than any lab quadrotor: a pose that moved more is not the body
    jump_margin_m: float = 0.1  # noise and latency allowance added to the speed bound
    frozen_s: float = 0.25  # bit-identical for this long: a held value, not a measurement
    static: bool = False  # bodies that do not move by design (mock): no frozen test


class PoseScreen:
    """Screens frames of ``n`` bodies; keeps each body's last good pose and last raw values."""

    def __init__(self, n: int, cfg: ScreenConfig | None = None) -> None:
        self.cfg = cfg or ScreenConfig()
        self.good_pos_m = np.full((n, 3), np.nan)
        self.good_t_s = np.full(n, -np.inf)
        self._raw = np.full((n, 7), np.nan)
        self._raw_since_s = np.full(n, np.inf)

    def check(self, t_s: float, pos_m: np.ndarray, q_wxyz: np.ndarray, present: np.ndarray) -> np.ndarray:
        """One frame at time ``t_s``: positions (n, 3) in the world frame, the system's quaternions
        (n, 4), which bodies the frame has (n,). Returns (n,) reasons, ``""`` for a good pose; the
        good ones become the bodies' last good poses.
        """
        present = np.asarray(present, dtype=bool)
        raw = np.concatenate([np.asarray(pos_m, dtype=float), np.asarray(q_wxyz, dtype=float)], axis=1)
        reason = np.full(len(present), "", dtype=object)
        reason[~present] = "missing"
        finite = np.isfinite(raw).all(axis=1)
        reason[present & ~finite] = "nan"
        ok = present & finite
        same = ok & np.all(raw == self._raw, axis=1)
        self._raw_since_s = np.where(same, self._raw_since_s, t_s)
        self._raw = np.where(ok[:, None], raw, np.nan)  # a gap breaks the held-value run
        if not self.cfg.static:
            frozen = same & (t_s - self._raw_since_s >= self.cfg.frozen_s)
            reason[frozen] = "frozen"
        ok &= reason == ""
        dt = t_s - self.good_t_s
        allowed = self.cfg.max_speed_m_s * dt + self.cfg.jump_margin_m
        moved = np.linalg.norm(raw[:, :3] - self.good_pos_m, axis=1)
        jump = ok & np.isfinite(moved) & (moved > allowed)
        reason[jump] = "jump"
        ok &= ~jump
        self.good_pos_m[ok] = raw[ok, :3]
        self.good_t_s[ok] = t_s
        return reason
