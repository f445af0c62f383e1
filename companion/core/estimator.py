"""Pose filter for the control law: a complementary filter on the known unicycle model.

Mocap or EKF poses carry centimetre noise; the law differentiates nothing but its max over
epochs turns every positive noise spike into a permanent rise of the team deadline. Between
ticks the UAV moves as the law commanded (speed v, yaw rate through the first-order lag), so
the filter propagates its estimate with that model and pulls it towards each measurement by
``alpha = dt / (dt + tau_f)``: noise falls by about sqrt(alpha / (2 - alpha)), and the model keeps
the estimate from lagging the motion.
"""

from __future__ import annotations

from typing import Any

from companion.core.xp import wrap_pi


def blend(pred: Any, meas: Any, alpha: float, angle: bool = False, xp: Any = None) -> Any:
    """Complementary correction of a prediction towards a measurement."""
    if angle:
        return pred + alpha * wrap_pi(meas - pred, xp)
    return pred + alpha * (meas - pred)


def gain(dt_s: float, tau_f_s: float) -> float:
    """Correction gain for filter time constant tau_f (1: no filtering)."""
    if tau_f_s <= 0.0 or dt_s <= 0.0:
        return 1.0
    return dt_s / (dt_s + tau_f_s)
