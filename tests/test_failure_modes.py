"""The four ways the robust law once failed on a vehicle it was not told about, each flown closed
loop in the kinematic simulator (the plant flies one response, the companion believes another):

- *chatter*: a P gain of 25 /s on a 0.2 s lag it did not know was a limit cycle at +-wbar;
- *ratchet*: the own epoch of that chattering UAV swung +-0.4 s and the sticky max kept every
  peak, the team deadline rising about 1 s per second;
- *flyaway*: an early UAV with a far deadline opened its bearing to pi and flew straight away
  (80 m out for a deadline 120 s away, in a lab 10 m wide);
- *not converging*: a team deadline that kept receding was flown until ``max_flight_s``.

Each test asserts the behaviour that replaced the failure, from the flight logs the companion's
schema writes (``sitl.kinematic.run(..., logs_dir=...)``).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from companion.config import load
from sitl.kinematic import run

CONFIGS = Path(__file__).resolve().parents[1] / "mission_configs"
# The fake's lags, the companion told there are none (the first failure: `[vehicle]` lags 0).
TOLD_WRONG = [
    "plant.model=first_order",
    "plant.yaw_rate_lag_s=0.2",
    "plant.velocity_lag_s=0.2",
    "vehicle.yaw_rate_lag_s=0",
    "vehicle.velocity_lag_s=0",
]


def _rows(log: Path) -> list[dict]:
    return [r for r in csv.DictReader(log.open()) if r["state"] == "fly" and r["omega_rad_s"]]


def _flips(log: Path, wbar: float) -> tuple[int, int]:
    """Full rate one way, then full rate the other within 0.2 s (10 ticks at 50 Hz); and the ticks."""
    omega = np.array([float(r["omega_rad_s"]) for r in _rows(log)])
    sat = np.sign(omega) * (np.abs(omega) >= 0.95 * wbar)
    flips = sum(1 for k in np.nonzero(sat)[0] if np.any(sat[k + 1 : k + 11] == -sat[k]))
    return flips, len(omega)


def _deadline_moves(log: Path) -> float:
    """How far the team deadline moved [s] once the first one was agreed (2 s into the flight)."""
    rows = _rows(log)
    deadline = np.array([float(r["t_flight_s"]) + float(r["time_to_deadline_s"]) for r in rows])
    t = np.array([float(r["t_flight_s"]) for r in rows])
    return float(np.ptp(deadline[t >= 2.0]))


def _two_uavs(tmp: Path, uav1: str, uav2: str, extra: str = "") -> Path:
    """A two-UAV mission (table1_set1's sections) with the given ``[[uav]]`` bodies."""
    head = (CONFIGS / "table1_set1.toml").read_text().split("[[uav]]")[0]
    p = tmp / "m.toml"
    p.write_text(head + extra + "\n[[uav]]\n" + uav1 + "\n[[uav]]\n" + uav2)
    return p


def test_an_unmodelled_lag_does_not_make_the_law_chatter_at_full_rate(tmp_path: Path) -> None:
    """Told lags of 0 on a plant of 0.2 s: the yaw rate is not slammed between +wbar and -wbar
    (the paper's law, the same flight: two thirds of its ticks are such flips)."""
    s = run(load(CONFIGS / "table1_set1.toml", TOLD_WRONG), record=False, logs_dir=tmp_path).summary
    assert s["arrived"] == 2 and s["spread_s"] <= 0.05, (s["arrived"], s["spread_s"], s["cause"])
    for name, wbar in (("uav1.csv", 2.0), ("uav2.csv", 1.0)):
        flips, ticks = _flips(tmp_path / name, wbar)
        assert flips <= 0.01 * ticks, (name, flips, ticks)
    paper = tmp_path / "paper"
    run(load(CONFIGS / "table1_set1.toml", [*TOLD_WRONG, "control.law=paper"]), record=False, logs_dir=paper)
    flips, ticks = _flips(paper / "uav1.csv", 2.0)
    assert flips > 0.3 * ticks, (flips, ticks)  # the check sees a limit cycle where there is one


def test_the_team_deadline_does_not_ratchet_on_a_noisy_own_epoch(tmp_path: Path) -> None:
    """The same flight: once the first deadline is agreed, the team deadline barely moves (it
    rose about 1 s per second when every peak of a noisy own epoch was kept: the paper's law
    here moves it by seconds)."""
    s = run(load(CONFIGS / "table1_set1.toml", TOLD_WRONG), record=False, logs_dir=tmp_path).summary
    assert s["arrived"] == 2, s["cause"]
    for name in ("uav1.csv", "uav2.csv"):
        assert _deadline_moves(tmp_path / name) < 0.3, name
    paper = tmp_path / "paper"
    run(load(CONFIGS / "table1_set1.toml", [*TOLD_WRONG, "control.law=paper"]), record=False, logs_dir=paper)
    assert _deadline_moves(paper / "uav2.csv") > 3.0


def test_an_early_uav_with_a_far_deadline_holds_near_its_target_not_away(tmp_path: Path) -> None:
    """A fast UAV 3 m from its target and a slow one 12 m from its own (a deadline ~60 s out):
    the fast one loses 55 s on a holding circle near its target, inside the arena, and both
    arrive together (the paper's p_d saturates at pi: straight away from the target)."""
    fast = "id = 1\nx_m = 0.0\ny_m = 0.0\ntheta_rad = 0.0\nspeed_m_s = 1.0\nmax_yaw_rate_rad_s = 2.0\n"
    fast += "target_x_m = 3.0\ntarget_y_m = 0.0\n"
    slow = "id = 2\nx_m = 0.0\ny_m = 6.0\ntheta_rad = 0.0\nspeed_m_s = 0.2\nmax_yaw_rate_rad_s = 1.0\n"
    slow += "target_x_m = 12.0\ntarget_y_m = 6.0\n"
    sets = ["sim.t_max_s=120", "mission.arrival_radius_m=0.05"]
    cfg = load(_two_uavs(tmp_path, fast, slow), sets)
    s = run(cfg, record=False, logs_dir=tmp_path).summary
    assert s["arrived"] == 2 and s["left_arena"] == 0 and s["spread_s"] <= 0.05, (s["spread_s"], s["cause"])
    assert s["t_first_s"] > 50.0  # the slow one's time: the fast one waited
    rows = _rows(tmp_path / "uav1.csv")
    far = max(math.hypot(float(r["x_m"]) - 3.0, float(r["y_m"])) for r in rows if float(r["t_flight_s"]) > 3.0)
    rho = 1.0 / 2.0
    assert far <= (cfg.control.loiter_radius_rho + 1.0) * rho, far  # on its holding circle, not away
    paper = tmp_path / "paper"  # the paper's law, no arena: it flies 30 m away and misses the deadline
    run(load(tmp_path / "m.toml", [*sets, "control.law=paper", "arena.enabled=false"]), record=False, logs_dir=paper)
    away = max(math.hypot(float(r["x_m"]) - 3.0, float(r["y_m"])) for r in _rows(paper / "uav1.csv"))
    assert away > 10.0, away


def test_a_deadline_that_keeps_receding_ends_the_flight_with_its_cause(tmp_path: Path) -> None:
    """Vehicles that turn at 0.5 rad/s where their companions believe 2 and 1 rad/s miss every
    approach (the target is inside the circle they really turn on): each pass the own epoch
    recedes as fast as time passes. The monitor ends the flight well before ``max_flight_s``,
    every UAV stopped with the cause (which one's epoch raised it), inside the arena, not ok."""
    sets = ["plant.model=first_order", "plant.yaw_rate_max_rad_s=0.5", "sim.t_max_s=120"]
    s = run(load(CONFIGS / "table1_set1.toml", sets), record=False, logs_dir=tmp_path).summary
    assert not s["ok"] and s["arrived"] == 0 and s["left_arena"] == 0, (s["arrived"], s["cause"])
    reasons = [u["reason"] for u in s["uavs"]]
    assert all(r.startswith("not converging: the team deadline receded") for r in reasons), reasons
    assert any(r.endswith("raised by its own epoch (it cannot make the deadline)") for r in reasons), reasons
    assert "not converging" in s["cause"], s["cause"]
    last = max(float(r["t_flight_s"]) for log in tmp_path.glob("uav*.csv") for r in _rows(log))
    assert last < 60.0, last  # stopped by the monitor, not flown to t_max


def test_a_deadline_raised_while_steered_clear_says_so(tmp_path: Path) -> None:
    """Two targets 0.6 m apart: the config check refuses them with avoidance on (they cannot both
    arrive); given the mission anyway, the simulator's filter holds a UAV off the other's target
    (or its hovering neighbour), the deadline recedes, and the line of each one whose own epoch
    raised it says how long it was steered clear (the one with time to lose gives way, so one of
    them may only follow; the first there may arrive)."""
    from dataclasses import replace

    a = "id = 1\nx_m = -3.0\ny_m = 0.0\ntheta_rad = 0.0\nspeed_m_s = 0.8\nmax_yaw_rate_rad_s = 1.6\n"
    a += "target_x_m = 0.3\ntarget_y_m = 0.0\n"
    b = "id = 2\nx_m = 3.0\ny_m = 0.5\ntheta_rad = 3.14159\nspeed_m_s = 0.8\nmax_yaw_rate_rad_s = 1.6\n"
    b += "target_x_m = -0.3\ntarget_y_m = 0.0\n"
    cfg = load(_two_uavs(tmp_path, a, b), ["sim.t_max_s=120"])
    cfg = replace(cfg, avoidance=replace(cfg.avoidance, enabled=True, method="cbf"))
    s = run(cfg, record=False).summary
    assert s["arrived"] < 2 and not s["ok"] and s["pairs_closer_than_2rc"] == 0, s["cause"]
    reasons = [u["reason"] for u in s["uavs"] if u["reason"] != "arrived"]
    assert reasons and all(r.startswith("not converging") for r in reasons), reasons
    own = [r for r in reasons if "raised by its own epoch" in r]
    assert own and all("raised by its neighbours" in r for r in reasons if r not in own), reasons
    steered = [float(r.split("steered clear of its neighbours for ")[1].split(" s")[0]) for r in own]
    assert all(3.0 <= t <= 15.0 for t in steered), reasons  # a share of the 15 s window, not all of the flight
    quiet = run(
        load(CONFIGS / "table1_set1.toml", ["plant.model=first_order", "plant.yaw_rate_max_rad_s=0.5"]), record=False
    )
    assert all("steered" not in u["reason"] for u in quiet.summary["uavs"])  # avoidance off: never said


def test_the_one_line_cause_names_the_uav_that_raised_the_deadline_first() -> None:
    """Of four UAVs stopped `not converging`, UAV 4's own epoch kept raising it: the summary's
    line leads with UAV 4, not with the three that only followed their neighbours."""
    from companion.core.law import receding_cause
    from sitl.kinematic import failure_cause

    theirs, own = receding_cause(14.0, 1.0, 15.0), receding_cause(14.0, 12.0, 15.0)
    line = failure_cause([theirs, theirs, theirs, own], None, 0.1, [1, 2, 3, 4])
    assert line.startswith(f"UAV 4: {own}; UAV 1: {theirs}"), line
    assert line.endswith("; and 1 more"), line


def test_a_team_without_room_to_hold_is_told_so_in_its_one_line_cause() -> None:
    """crossing10 with its targets 3 m apart (the holding circles of 2.5 rho meet, with the
    filter's berth): a run that is not ok ends its cause with the crowded pairs, closest first;
    the shipped spacing (6.1 m) has none, and its failed run (cut short) does not mention them."""
    dense = load(CONFIGS / "crossing10.toml", ["generator.min_spacing_m=3.0", "sim.t_max_s=15"])
    pairs = dense.crowded_holds()
    assert pairs and pairs[0][2] < pairs[0][3] and all(p[2] - p[3] >= pairs[0][2] - pairs[0][3] for p in pairs)
    s = run(dense, record=False).summary
    assert not s["ok"] and s["crowded_holds"] == len(pairs)
    a, b, d, _ = pairs[0]
    assert s["cause"].endswith(
        f"target pairs too close for both holding circles (closest: UAVs {a} and {b}, {d:.2f} m"
        f" apart where {pairs[0][3]:.2f} m keeps them clear)"
    ), s["cause"]
    spaced = load(CONFIGS / "crossing10.toml", ["sim.t_max_s=15"])
    assert spaced.crowded_holds() == []
    s = run(spaced, record=False).summary
    assert not s["ok"] and s["crowded_holds"] == 0 and "holding circles" not in s["cause"]
    off = load(CONFIGS / "crossing10.toml", ["generator.min_spacing_m=3.0", "avoidance.enabled=false"])
    assert off.crowded_holds() == []  # without avoidance nobody negotiates: the figure is the separation
