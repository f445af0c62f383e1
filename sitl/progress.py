"""The replay's live view: the flight's elapsed time; per UAV its lifecycle state, r, T_i, time to
the team deadline and flight mode (also after the arrival: Hold, Land), from the flight logs.

Only the tail of each log is read (the logs grow by 50 rows/s per UAV; rereading them whole every
second cost the 2-core machine the CPU the companions need). On a terminal a rich table is
redrawn in place; otherwise (CI, pipes, ``--json``) one plain line per update.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from companion.config import MissionConfig

TAIL_BYTES = 16384  # several rows of the widest log (10 peers): enough to find the newest tick


@dataclass(frozen=True)
class UavProgress:
    uav: int
    state: str = "start"
    r_m: float | None = None
    T_s: float | None = None
    mode: str = ""
    to_deadline_s: float | None = None  # the team deadline minus now, at the newest tick
    flight_s: float | None = None  # since the agreed start, at the newest row


def _tail_rows(path: Path) -> list[dict[str, str]]:
    with path.open("rb") as f:
        header = f.readline().decode(errors="replace")
        if not header.endswith("\n"):
            return []
        start = len(header)
        f.seek(0, io.SEEK_END)
        size = f.tell()
        f.seek(max(start, size - TAIL_BYTES))
        tail = f.read().decode(errors="replace")
    if size - TAIL_BYTES > start:  # started mid-row: drop the partial one
        tail = tail.split("\n", 1)[-1]
    if not tail.endswith("\n"):  # the writer's last row may be half written
        tail = tail.rsplit("\n", 1)[0] + "\n" if "\n" in tail else ""
    return list(csv.DictReader(io.StringIO(header + tail)))


def read_progress(cfg: MissionConfig, out: Path) -> list[UavProgress]:
    """The newest state of every UAV of ``cfg`` from its log in ``out`` (start if none yet)."""
    rows = []
    for u in cfg.uavs:
        path = out / f"uav{u.id}.csv"
        item = UavProgress(u.id)
        if path.exists():
            tail = _tail_rows(path)
            if tail:
                last = tail[-1]
                ticks = [x for x in tail if x.get("r_m")]
                r = T = left = None
                if ticks:
                    r, T = float(ticks[-1]["r_m"]), float(ticks[-1]["T_s"])
                    left = float(ticks[-1]["time_to_deadline_s"]) if ticks[-1].get("time_to_deadline_s") else None
                mode = next((x["flight_mode"] for x in reversed(tail) if x.get("flight_mode")), "")
                since = next((float(x["t_flight_s"]) for x in reversed(tail) if x.get("t_flight_s")), None)
                item = UavProgress(u.id, last.get("state") or "start", r, T, mode, left, since)
        rows.append(item)
    return rows


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def elapsed_s(rows: list[UavProgress]) -> float | None:
    """The flight's elapsed time: the newest ``t_flight_s`` of any UAV (None before the start)."""
    known = [p.flight_s for p in rows if p.flight_s is not None]
    return max(known) if known else None


def format_line(rows: list[UavProgress]) -> str:
    """One plain line: ``t=2.1s 1:fly r=3.58 T=3.62 left=3.60 OFFBOARD | 2:...``."""
    t = elapsed_s(rows)
    head = f"t={t:.1f}s " if t is not None else ""
    return head + " | ".join(
        f"{p.uav}:{p.state} r={_num(p.r_m)} T={_num(p.T_s)} left={_num(p.to_deadline_s)}"
        + (f" {p.mode}" if p.mode else "")
        for p in rows
    )


class ProgressView:
    """Where the updates go: a live rich table on a terminal, plain lines elsewhere."""

    def __init__(self, stream: TextIO, title: str = "", live: bool | None = None) -> None:
        self.stream = stream
        self.title = title
        self.live = stream.isatty() if live is None else live
        self._live = None

    def table(self, rows: list[UavProgress]):
        from rich.table import Table

        el = elapsed_s(rows)
        title = " ".join(x for x in (self.title, f"t = {el:.1f} s" if el is not None else "") if x)
        t = Table(title=title or None, title_justify="left")
        for col in ("UAV", "state", "r (m)", "T_i (s)", "to deadline (s)", "mode"):  # [..] would be rich markup
            t.add_column(col, justify="right" if col != "state" and col != "mode" else "left")
        for p in rows:
            style = {"arrived": "green", "done": "green", "abort": "red"}.get(p.state, "")
            t.add_row(str(p.uav), p.state, _num(p.r_m), _num(p.T_s), _num(p.to_deadline_s), p.mode, style=style)
        return t

    def update(self, rows: list[UavProgress]) -> None:
        if not self.live:
            print(f"  {format_line(rows)}", file=self.stream, flush=True)
            return
        if self._live is None:
            from rich.console import Console
            from rich.live import Live

            self._live = Live(self.table(rows), console=Console(file=self.stream), auto_refresh=False)
            self._live.start()
        self._live.update(self.table(rows), refresh=True)

    def note(self, text: str) -> None:
        """A one-off message (a fault injected, say): above the live table, or a plain line."""
        if self._live is not None:
            self._live.console.print(text)
        else:
            print(f"  {text}", file=self.stream, flush=True)

    def close(self) -> None:
        if self._live is not None:
            self._live.stop()
            self._live = None
