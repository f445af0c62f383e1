"""Flight log: one CSV per UAV, a header, one row per control tick, and event rows.

Columns (ENU, SI): wall time, pose, r, phi, T_i, the exchanged value (deadline epoch or T),
the neighbours' max, omega, the identified course and velocity-loop lags, the setpoint
(forward, left, down), flight mode, lifecycle state, each neighbour's age, and the
setpoint-path timing: tick period, pose age at the tick, pose-to-setpoint latency. Event rows
have only ``t_s``, ``state`` and ``event`` filled.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

from companion.core.dubins import heading_to_target
from companion.core.law import virtual_time

COLUMNS = [
    "t_s",
    "x_m",
    "y_m",
    "z_m",
    "theta_rad",
    "r_m",
    "phi_rad",
    "T_s",
    "value_s",
    "neighbour_max_s",
    "omega_rad_s",
    "lag_s",
    "velocity_lag_s",
    "sp_forward_m_s",
    "sp_left_m_s",
    "sp_down_m_s",
    "flight_mode",
    "state",
    "tick_period_s",
    "pose_age_s",
    "pose_to_setpoint_s",
    "event",
]


class FlightLog:
    def __init__(self, path: str | Path, neighbours: list[int], target: tuple[float, float, float, float]) -> None:
        """``target`` = (x_m, y_m, speed_m_s, max_yaw_rate_rad_s) of this UAV, for phi and T."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.neighbours = neighbours
        self.f = self.path.open("w", newline="")
        self.w = csv.writer(self.f)
        self.header = COLUMNS + [f"peer{j}_age_s" for j in neighbours]
        self.w.writerow(self.header)
        self.target = target

    def row(
        self,
        t,
        pose,
        r,
        value,
        nmax,
        omega,
        fwd,
        down,
        mode,
        state,
        ages,
        period,
        pose_age,
        latency,
        left=0.0,
        lag_s=float("nan"),
        velocity_lag_s=float("nan"),
    ):
        xt, yt, v, wbar = self.target
        _, phi = heading_to_target(pose.x_m, pose.y_m, pose.theta_rad, xt, yt)
        T = virtual_time(r, phi, v, wbar)
        self.w.writerow(
            [
                f"{t:.4f}",
                f"{pose.x_m:.4f}",
                f"{pose.y_m:.4f}",
                f"{pose.z_m:.4f}",
                f"{pose.theta_rad:.5f}",
                f"{r:.4f}",
                f"{phi:.5f}",
                f"{T:.4f}",
                f"{value:.4f}",
                f"{nmax:.4f}",
                f"{omega:.5f}",
                f"{lag_s:.4f}" if lag_s == lag_s else "",
                f"{velocity_lag_s:.4f}" if velocity_lag_s == velocity_lag_s else "",
                f"{fwd:.3f}",
                f"{left:.3f}",
                f"{down:.3f}",
                mode,
                state,
                f"{period:.5f}",
                f"{pose_age:.5f}",
                f"{latency:.5f}",
                "",
            ]
            + [f"{ages[j]:.3f}" if j in ages else "" for j in self.neighbours]
        )

    def event(self, t: float, state: str, text: str) -> None:
        i = COLUMNS.index("state")
        self.w.writerow([f"{t:.4f}"] + [""] * (i - 1) + [state, "", "", "", text] + [""] * len(self.neighbours))
        self.f.flush()

    def close(self) -> None:
        self.f.close()


@dataclass(frozen=True)
class Outcome:
    """How one flight ended, read from its log."""

    state: str  # the last lifecycle state ('' when nothing was logged)
    reason: str  # why it changed last: the text after ``state A -> B:``; or why there is no log
    arrived: bool  # it went ``fly -> arrived`` at some point


def outcome(path: str | Path) -> Outcome:
    """The companion writes an event for every state change; the last one says how it ended."""
    p = Path(path)
    if not p.exists():
        return Outcome("", "no flight log was written", False)
    state, why, arrived = "", "no state change logged", False
    with p.open(newline="") as f:
        for row in csv.DictReader(f):
            ev = row.get("event") or ""
            if ev.startswith("state ") and "->" in ev:
                head, _, reason = ev.partition(": ")
                state = head.rsplit("-> ", 1)[-1].strip()
                why = reason or head
                arrived = arrived or state == "arrived"
    return Outcome(state, why, arrived)


REJECTED_EVENT = "rejected messages: "  # the node's last words: every message it refused, by reason


def rejected(path: str | Path) -> dict[str, int]:
    """What the companion refused, by ``source.reason`` (its ``rejected messages`` event; {} if none)."""
    import ast

    p = Path(path)
    if not p.exists():
        return {}
    out: dict[str, int] = {}
    with p.open(newline="") as f:
        for row in csv.DictReader(f):
            ev = row.get("event") or ""
            if ev.startswith(REJECTED_EVENT):
                try:
                    counts = ast.literal_eval(ev.removeprefix(REJECTED_EVENT))
                except (ValueError, SyntaxError):
                    continue
                for k, v in counts.items():
                    out[k] = out.get(k, 0) + int(v)
    return out
