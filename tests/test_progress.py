"""The replay's live view: tail-reading the growing flight logs, plain lines or a rich table."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from companion.config import load
from sitl.progress import TAIL_BYTES, ProgressView, UavProgress, format_line, read_progress

ROOT = Path(__file__).resolve().parents[1]
HEADER = "t_epoch_s,x_m,y_m,z_m,theta_rad,r_m,phi_rad,T_s,value_s,flight_mode,state,event\n"


def _row(t: float, r: str, T: str, state: str = "fly", event: str = "") -> str:
    return f"{t:.3f},1,2,1,0,{r},0,{T},5,OFFBOARD,{state},{event}\n"


def test_progress_reads_the_newest_complete_tick_from_the_tail(tmp_path: Path) -> None:
    cfg = load(ROOT / "mission_configs" / "table1_set1.toml")
    big = HEADER + "".join(_row(i * 0.02, f"{9 - i * 0.001:.3f}", f"{9 - i * 0.001:.3f}") for i in range(2000))
    assert len(big) > 3 * TAIL_BYTES  # only the tail is read
    big += _row(41.0, "", "", "fly", "peer 2 joined").replace("OFFBOARD", "")  # an event row: no r, no mode
    big += "41.02,1,2,1,0,0.7"  # half written by the companion at this instant
    (tmp_path / "uav1.csv").write_text(big)
    rows = read_progress(cfg, tmp_path)
    assert rows[0] == UavProgress(1, "fly", 7.001, 7.001, "OFFBOARD")
    assert rows[1] == UavProgress(2)  # no log yet
    assert format_line(rows) == "1:fly r=7.00 T=7.00 left=- OFFBOARD | 2:start r=- T=- left=-"
    (tmp_path / "uav2.csv").write_text(HEADER)  # header only: still starting
    assert read_progress(cfg, tmp_path)[1].state == "start"


def test_progress_view_plain_lines_off_a_terminal_and_a_table_on_one() -> None:
    plain = io.StringIO()
    v = ProgressView(plain)  # a StringIO is not a terminal
    v.update([UavProgress(1, "fly", 3.5, 3.6, "OFFBOARD", 3.4, 2.0)])
    v.note("fault at 3.0 s: kill 1")
    assert plain.getvalue() == "  t=2.0s 1:fly r=3.50 T=3.60 left=3.40 OFFBOARD\n  fault at 3.0 s: kill 1\n"
    live = io.StringIO()
    v = ProgressView(live, "replay set1", live=True)
    v.update([UavProgress(1, "fly", 3.5, 3.6, "OFFBOARD"), UavProgress(2)])
    v.update([UavProgress(1, "arrived", 0.04, 0.0, "OFFBOARD"), UavProgress(2, "abort")])
    v.close()
    v.close()  # idempotent
    out = live.getvalue()
    assert "replay set1" in out and "r (m)" in out and "T_i (s)" in out
    assert "arrived" in out and "0.04" in out and "abort" in out


def test_the_view_shows_elapsed_time_time_to_deadline_and_the_mode_after_arrival(tmp_path: Path) -> None:
    """From a log the companion's own writer makes: after the arrival the mode is PX4's new one."""
    from companion.io.flightlog import FlightLog

    class Pose:
        x_m, y_m, z_m, theta_rad = 12.0, -1.0, 1.0, 3.1

    cfg = load(ROOT / "mission_configs" / "table1_set1.toml")
    log = FlightLog(tmp_path / "uav1.csv", [2], (0.0, -2.0, 1.0, 1.0), 1)
    log.start_epoch_s = 1000.0
    for k in range(50):
        t = 1000.0 + 0.02 * k
        log.row(t, Pose(), 12.0, 1016.0, 1016.5, 0.0, 1.0, 0.0, "OFFBOARD", "fly", {2: 0.01}, 0.02, 0.01, 0.01)
    log.event(1001.0, "arrived", "state fly -> arrived: within R", "OFFBOARD")
    log.event(1001.1, "arrived", "after the arrival: Land commanded", "LAND")
    log.close()
    p = read_progress(cfg, tmp_path)[0]
    assert p.state == "arrived" and p.mode == "LAND"  # not a stale OFFBOARD
    assert p.to_deadline_s == pytest.approx(1016.5 - 1000.98, abs=1e-3)  # the later of the two values
    assert p.flight_s == pytest.approx(1.1)
    assert format_line([p]).startswith("t=1.1s 1:arrived")
