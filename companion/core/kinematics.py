"""Unicycle kinematics (ENU): the one model of motion, used by the pose filter and the simulator."""

from __future__ import annotations

from typing import Any

from companion.core.xp import namespace


def propagate(
    x_m: Any,
    y_m: Any,
    theta_rad: Any,
    ds_m: Any,
    omega_cmd: Any,
    omega_act: Any,
    dt_s: float,
    lag_s: Any,
    xp: Any = None,
) -> tuple[Any, Any, Any, Any]:
    """Fly ``ds_m`` in ``dt_s`` with the yaw rate relaxing from omega_act to omega_cmd.

    Returns (x, y, theta, yaw rate at the end). The heading is exact for a first-order lag
    (time constant ``lag_s``, 0: none); the position follows the arc of the mean rate, which
    is exact when the rate is constant. (``xp``: the namespace, when the caller has it.)
    """
    xp = xp or namespace(x_m, omega_cmd, lag_s)
    lag = xp.maximum(lag_s, 1e-9)  # per UAV; 0 (no lag) is the limit, exp(-dt / 1e-9) = 0
    a = xp.exp(-dt_s / lag)
    dth = omega_cmd * dt_s + (omega_act - omega_cmd) * lag * (1.0 - a)
    w_end = omega_cmd + (omega_act - omega_cmd) * a
    # The chord of an arc of angle dth and length ds: ds sinc(dth / 2), along the mean heading.
    chord = ds_m * xp.sinc(0.5 * dth)
    mid = theta_rad + 0.5 * dth
    return x_m + chord * xp.cos(mid), y_m + chord * xp.sin(mid), theta_rad + dth, w_end
