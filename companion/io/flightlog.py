"""The flight log: its schema, its writer and its readers, in one place (every tool reads it here).

One CSV per UAV: a header, one row per control tick (state ``fly``), pose rows while it takes
off and lands (pose and mode only, every 0.1-0.2 s), and event rows. Columns, in
order (ENU, SI; clocks named: ``_epoch_s`` is the team's synchronised wall clock as Unix time,
``_s`` alone is a duration):

=======================  ===========================================================================
``t_epoch_s``            when the row was written
``t_flight_s``           seconds since the team's agreed start (empty before it)
``uav``                  this UAV's id
``state``, ``flight_mode``  the companion's lifecycle state; PX4's mode at the tick
``x_m`` ... ``theta_rad``   the pose the tick steered by (``theta_rad``: yaw, CCW from east)
``target_x_m/_y_m``      this UAV's target
``r_m``, ``phi_rad``, ``T_s``  distance and bearing to it, the virtual time (shortest path / speed)
``value_epoch_s``        this UAV's exchanged value as an arrival epoch (robust law: the deadline it
                         holds; paper law: now + its T_i)
``neighbour_max_epoch_s``  the same for the neighbours' max (empty: no neighbour heard)
``time_to_deadline_s``   the team deadline (the larger of the two) minus now
``omega_rad_s``          the commanded yaw rate
``lag_s``, ``dead_s``, ``velocity_lag_s``  the identified course lag and dead time, velocity-loop lag
``velocity_integral_1_s``  ... and 1 / the velocity loop's integral time (0: none, a first-order loop)
``sp_*_m_s``             the body-velocity setpoint sent (forward, left, down: trimmed and led)
``tick_period_s``, ``pose_age_s``, ``pose_to_setpoint_s``  the setpoint path's timing
``event_code``, ``event``  event rows only: a code of :data:`EVENT_CODES` and the text
``peer<j>_age_s``        each neighbour's message age (never negative: clock offsets are checked
                         and logged before the start)
=======================  ===========================================================================

A number that is not known is an empty cell, never ``nan`` or ``-inf``.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.core.dubins import heading_to_target
from companion.core.law import virtual_time

COLUMNS = [
    "t_epoch_s",
    "t_flight_s",
    "uav",
    "state",
    "flight_mode",
    "x_m",
    "y_m",
    "z_m",
    "theta_rad",
    "target_x_m",
    "target_y_m",
    "r_m",
    "phi_rad",
    "T_s",
    "value_epoch_s",
    "neighbour_max_epoch_s",
    "time_to_deadline_s",
    "omega_rad_s",
    "lag_s",
    "dead_s",
    "velocity_lag_s",
    "velocity_integral_1_s",
    "sp_forward_m_s",
    "sp_left_m_s",
    "sp_down_m_s",
    "tick_period_s",
    "pose_age_s",
    "pose_to_setpoint_s",
    "event_code",
    "event",
]
TICK_COLUMNS = [c for c in COLUMNS if c not in ("state", "flight_mode", "event_code", "event")]

REJECTED_EVENT = "rejected messages: "  # the node's last words: every message it refused, by reason (JSON)

#: event codes by the text an event starts with (first match); the readers select by code.
EVENT_CODES: tuple[tuple[str, str], ...] = (
    ("state ", "state"),  # "state A -> B: why"
    (REJECTED_EVENT, "rejected"),
    ("pose stale", "pose_stale"),
    ("pose back", "pose_back"),
    ("pose lost", "pose_lost"),
    ("peer ", "peer"),  # liveliness, silence, clock offsets of one peer
    ("team ", "team"),  # splits, deadline
    ("clock ", "clock"),
    ("fault injection", "fault"),
    ("flight mode ", "mode"),  # PX4's mode changed (after the arrival: Hold, Land)
    ("warning", "warning"),
    ("not converging", "not_converging"),
    ("avoidance", "avoidance"),  # the barrier filter took over the yaw rate, or let it go
    ("setpoints stopped", "hold"),  # the abort's Hold: commanded, or refused (PX4's failsafe has it)
)
WARNING_CODES = frozenset({"pose_stale", "pose_lost", "warning", "not_converging", "fault", "clock"})


def event_code(text: str) -> str:
    """The code of an event text (``note`` when none of :data:`EVENT_CODES` matches)."""
    return next((code for prefix, code in EVENT_CODES if text.startswith(prefix)), "note")


def _num(v: float, nd: int) -> str:
    return f"{v:.{nd}f}" if isinstance(v, (int, float)) and math.isfinite(v) else ""


class FlightLog:
    def __init__(
        self,
        path: str | Path,
        neighbours: list[int],
        target: tuple[float, float, float, float],
        uav_id: int = 0,
        law: str = "robust",
    ) -> None:
        """``target`` = (x_m, y_m, speed_m_s, max_yaw_rate_rad_s) of this UAV, for phi and T;
        ``law`` says what the exchanged value is (robust: a deadline epoch; paper: T_i)."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.neighbours = neighbours
        self.f = self.path.open("w", newline="")
        self.w = csv.writer(self.f)
        self.header = COLUMNS + [f"peer{j}_age_s" for j in neighbours]
        self.w.writerow(self.header)
        self.target = target
        self.uav_id = uav_id
        self.law = law
        self.start_epoch_s: float | None = None  # the agreed start, once known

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
        dead_s=float("nan"),
        velocity_integral_1_s=float("nan"),
    ):
        xt, yt, v, wbar = self.target
        _, phi = heading_to_target(pose.x_m, pose.y_m, pose.theta_rad, xt, yt)
        T = virtual_time(r, phi, v, wbar)
        if self.law == "paper":  # values are virtual times: as epochs, now + T
            value, nmax = t + value, t + nmax
        deadline = max(value, nmax)
        since = t - self.start_epoch_s if self.start_epoch_s is not None else math.nan
        self.w.writerow(
            [
                f"{t:.4f}",
                _num(since, 4),
                self.uav_id,
                state,
                mode,
                f"{pose.x_m:.4f}",
                f"{pose.y_m:.4f}",
                f"{pose.z_m:.4f}",
                f"{pose.theta_rad:.5f}",
                f"{xt:.4f}",
                f"{yt:.4f}",
                f"{r:.4f}",
                f"{phi:.5f}",
                _num(T, 4),
                _num(value, 4),
                _num(nmax, 4),
                _num(deadline - t, 4),
                f"{omega:.5f}",
                _num(lag_s, 4),
                _num(dead_s, 4),
                _num(velocity_lag_s, 4),
                _num(velocity_integral_1_s, 4),
                f"{fwd:.3f}",
                f"{left:.3f}",
                f"{down:.3f}",
                f"{period:.5f}",
                f"{pose_age:.5f}",
                f"{latency:.5f}",
                "",
                "",
            ]
            + [f"{max(ages[j], 0.0):.3f}" if j in ages and math.isfinite(ages[j]) else "" for j in self.neighbours]
        )

    def _sparse(self, t: float, state: str, mode: str, **cells: object) -> None:
        """A row with only ``cells`` filled (besides time, UAV, state, mode and flight time)."""
        row = dict.fromkeys(COLUMNS, "")
        row.update(t_epoch_s=f"{t:.4f}", uav=self.uav_id, state=state, flight_mode=mode, **cells)
        if self.start_epoch_s is not None:
            row["t_flight_s"] = f"{t - self.start_epoch_s:.4f}"
        self.w.writerow([row[c] for c in COLUMNS] + [""] * len(self.neighbours))

    def pose_row(self, t: float, state: str, mode: str, pose) -> None:
        """A row outside the flight (takeoff, landing): the pose and the mode only, no law."""
        self._sparse(
            t,
            state,
            mode,
            x_m=f"{pose.x_m:.4f}",
            y_m=f"{pose.y_m:.4f}",
            z_m=f"{pose.z_m:.4f}",
            theta_rad=f"{pose.theta_rad:.5f}",
            target_x_m=f"{self.target[0]:.4f}",
            target_y_m=f"{self.target[1]:.4f}",
        )

    def event(self, t: float, state: str, text: str, mode: str = "") -> None:
        """An event row; ``mode``: PX4's flight mode then (empty when not known)."""
        self._sparse(t, state, mode, event_code=event_code(text), event=text)
        self.f.flush()

    def close(self) -> None:
        self.f.close()


# ---- readers --------------------------------------------------------------------------------


def header_problem(path: str | Path) -> str | None:
    """Why ``path`` is not a flight log (None when it is one): for one-line errors."""
    p = Path(path)
    try:
        with p.open(newline="") as f:
            header = next(csv.reader(f), [])
    except FileNotFoundError:
        return f"{path}: no such file"
    except IsADirectoryError:
        return f"{path}: a directory, not a flight log"
    except (UnicodeDecodeError, csv.Error):
        return f"{path} is not a flight log (not text; `companion fly --log FILE` writes one)"
    except OSError as exc:
        return f"{path}: {exc.strerror or exc}"
    if header[:1] != ["t_epoch_s"] or "event" not in header:
        return f"{path} is not a flight log (no t_epoch_s ... event header; `companion fly --log FILE` writes one)"
    return None


def read_ticks(path: str | Path, peers: bool = False) -> dict[str, np.ndarray]:
    """The tick rows (state ``fly``) as float arrays by column (empty cells are NaN); with
    ``peers``, the ``peer<j>_age_s`` columns too."""
    with Path(path).open(newline="") as f:
        reader = csv.DictReader(f)
        cols = TICK_COLUMNS + ([c for c in reader.fieldnames or [] if c.startswith("peer")] if peers else [])
        data: dict[str, list[float]] = {c: [] for c in cols}
        for row in reader:
            if row["event"] or row["state"] != "fly":
                continue
            for c in cols:
                data[c].append(float(row[c]) if row[c] else math.nan)
    if not data["t_epoch_s"]:
        raise ValueError(f"{path}: no flight rows (state 'fly')")
    return {c: np.asarray(v) for c, v in data.items()}


@dataclass(frozen=True)
class Event:
    t_epoch_s: float
    state: str
    code: str  # one of EVENT_CODES' codes, or "note"
    text: str


def read_events(path: str | Path) -> list[Event]:
    """Every event row, in order ([] when there is no log)."""
    p = Path(path)
    if not p.exists():
        return []
    with p.open(newline="") as f:
        return [
            Event(float(r["t_epoch_s"]), r["state"], r["event_code"], r["event"])
            for r in csv.DictReader(f)
            if r["event"]
        ]


@dataclass(frozen=True)
class Outcome:
    """How one flight ended, read from its log."""

    state: str  # the last lifecycle state ('' when nothing was logged)
    reason: str  # why it changed last: the text after ``state A -> B:``; or why there is no log
    arrived: bool  # it went ``fly -> arrived`` at some point


def outcome(path: str | Path) -> Outcome:
    """The companion writes an event for every state change; the last one says how it ended."""
    if not Path(path).exists():
        return Outcome("", "no flight log was written", False)
    state, why, arrived = "", "no state change logged", False
    for e in read_events(path):
        if e.code == "state" and "->" in e.text:
            head, _, reason = e.text.partition(": ")
            state = head.rsplit("-> ", 1)[-1].strip()
            why = reason or head
            arrived = arrived or state == "arrived"
    return Outcome(state, why, arrived)


def rejected(path: str | Path) -> dict[str, int]:
    """What the companion refused, by ``source.reason`` (its ``rejected`` event; {} if none)."""
    out: dict[str, int] = {}
    for e in read_events(path):
        if e.code == "rejected":
            try:
                counts = json.loads(e.text.removeprefix(REJECTED_EVENT))
            except ValueError:
                continue
            for k, v in counts.items():
                out[k] = out.get(k, 0) + int(v)
    return out
