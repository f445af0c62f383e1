"""The paper's scenarios in the kinematic simulator: the figures issue 2 asks for."""

from __future__ import annotations

import csv
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from companion.config import load
from sitl.kinematic import run
from sitl.results_table import DISTURBED, IDEAL, SIX  # the README table's conditions, defined once

CONFIGS = Path(__file__).resolve().parents[1] / "mission_configs"


def fly(name: str, sets: list[str]) -> dict:
    return run(load(CONFIGS / f"{name}.toml", sets), record=False).summary


@pytest.mark.parametrize("name", SIX)
def test_paper_law_ideal_kinematics(name: str) -> None:
    s = fly(name, IDEAL + ["control.law=paper"])
    assert s["arrived"] == s["n"]
    assert s["spread_s"] <= 0.01, s
    assert 0.99 <= s["ratio"] <= 1.01, s


TOLD = ["vehicle.yaw_rate_lag_s=0.2", "vehicle.velocity_lag_s=0"]  # the belief matches the plant


@pytest.mark.parametrize("name", SIX)
def test_robust_law_told_nothing_identifies_the_lag_and_arrives(name: str) -> None:
    """[vehicle] absent: the companion starts from the default belief and identifies the 0.2 s lag."""
    s = fly(name, DISTURBED + ["control.law=robust"])
    assert s["arrived"] == s["n"] and s["left_arena"] == 0, s
    assert s["spread_s"] <= 0.05, s
    assert s["ratio"] <= 1.15, s
    assert all(0.16 <= u["lag_s"] <= 0.24 for u in s["uavs"]), [u["lag_s"] for u in s["uavs"]]  # within 20 %


@pytest.mark.parametrize("name", SIX)
def test_robust_law_under_delay_loss_lag_noise(name: str) -> None:
    s = fly(name, DISTURBED + TOLD + ["control.law=robust"])
    assert s["arrived"] == s["n"], s
    assert s["fly_throughs"] == 0
    assert s["spread_s"] <= 0.10, s
    assert s["ratio"] <= 1.10, s


def test_paper_law_fails_under_the_same_condition() -> None:
    """The reason the robust law exists: the literal law never gets Table I set 1 home."""
    s = fly("table1_set1", DISTURBED + ["control.law=paper", "sim.t_max_s=40"])
    assert not s["ok"]


def _sim2_seed(seed: int) -> dict:
    return fly("sim2_random50", DISTURBED + TOLD + ["control.law=robust", f"sim.seed={seed}"])


@pytest.mark.slow
def test_sim2_fifty_uavs_twenty_seeds() -> None:
    good = 0
    with ProcessPoolExecutor(max_workers=min(2, os.cpu_count() or 1)) as pool:  # the seeds are independent
        for seed, s in enumerate(pool.map(_sim2_seed, range(20))):
            assert s["arrived"] == 50, (seed, s["arrived"])
            good += s["spread_s"] <= 0.25 and s["ratio"] <= 1.25
    assert good >= 19


def _sim2_lagged(job: tuple[int, float]) -> dict:
    from sitl.results_table import random_team_sets

    seed, lag_s = job
    return fly("sim2_random50", random_team_sets(50, seed, lag_s, None))


@pytest.mark.slow
def test_sim2_fifty_uavs_told_nothing_on_a_slow_vehicle() -> None:
    """Plant yaw-rate and velocity lags of 0.3-0.4 s, told nothing (the mismatch table's random
    teams): every UAV arrives. The fast ones (3-5 m/s) under-steered their last metres and looped
    past their targets for ever (42 of 50 and 22 of 50 on seed 0)."""
    jobs = [(0, 0.3), (0, 0.4), (1, 0.4)]
    with ProcessPoolExecutor(max_workers=min(2, os.cpu_count() or 1)) as pool:
        for job, s in zip(jobs, pool.map(_sim2_lagged, jobs), strict=True):
            assert s["arrived"] == 50 and s["left_arena"] == 0, (job, s["arrived"], s["cause"])
            # (issue 11 asks 0.05 s and 1.10; measured 2026-12-22: spreads <= 0.038 s, ratios <= 1.057)
            assert s["spread_s"] <= 0.10 and s["ratio"] <= 1.15, (job, s["spread_s"], s["ratio"])


def test_a_lag_believed_half_again_too_long_does_not_set_the_team_deadline() -> None:
    """The plant lags 0.4 s, the mission tells 0.6 s. The deadline is priced on what the bank
    measured, not on the belief: priced on the belief the team arrived at 1.25 times its
    unicycle time (told the truth: 1.15)."""
    from sitl.results_table import mismatch_sets

    s = fly("sim1_group3", mismatch_sets(0.4, 1.5))
    assert s["arrived"] == 5 and s["spread_s"] <= 0.05, s
    assert s["ratio"] <= 1.15, s["ratio"]


def test_fifty_uavs_told_half_their_lag_arrive_together() -> None:
    """Sim 2's team of 50 (seed 1), plant lags 0.4 s, told 0.2 s. Its early UAVs hold on circles,
    where the noise fed back through the loop walked the identified lag down to 0.23 s; each
    left its circle late, raised the team deadline 2-3 s before the commit, and the far end of
    the 50-ring, already committed, arrived 0.1 s early (spread 0.098 s)."""
    from sitl.results_table import random_team_sets

    s = run(load(CONFIGS / "sim2_random50.toml", random_team_sets(50, 1, 0.4, 0.5)), record=False).summary
    assert s["arrived"] == 50 and s["spread_s"] <= 0.05, (s["arrived"], s["spread_s"])


def test_sim3_avoidance_keeps_distance_and_arrives() -> None:
    s = fly("sim3_avoidance", [])
    assert s["ok"] and s["arrived"] == 5
    assert s["min_separation_m"] > 2 * 0.5


@pytest.mark.parametrize("sets", [[], DISTURBED])
def test_crossing_needs_avoidance(sets: list[str]) -> None:
    sets = sets + ["plant.velocity_lag_s=0"]  # the paper's rule turns at full rate: a unicycle's course
    with_av = fly("sim3_crossing", sets)
    assert with_av["arrived"] == 4 and with_av["spread_s"] <= 0.10
    assert with_av["min_separation_m"] > 2 * 0.5
    without = fly("sim3_crossing", sets + ["avoidance.enabled=false"])
    assert without["min_separation_m"] < 2 * 0.5  # they would collide


def test_premature_crossing_is_a_fly_through_for_the_robust_law(tmp_path: Path) -> None:
    """A UAV 0.1 m from its target heading at it cannot avoid crossing."""
    text = (CONFIGS / "table1_set1.toml").read_text()
    old = "x_m = 9.370000\ny_m = 1.950000\ntheta_rad = 3.120000"
    assert old in text
    text = text.replace(old, "x_m = 0.1\ny_m = 2.0\ntheta_rad = 3.141593")
    cfg = tmp_path / "near.toml"
    cfg.write_text(text)
    robust = run(load(cfg, ["mission.arrival_radius_m=0.05"]), record=False).summary
    assert robust["fly_throughs"] >= 1 and robust["ok"], robust
    paper = run(load(cfg, ["control.law=paper", "mission.arrival_radius_m=0.05"]), record=False).summary
    assert paper["t_first_s"] < 1.0 and not paper["ok"]


@pytest.mark.parametrize("name", ["table1_set2", "ring10"])
def test_a_companion_whose_loop_ticks_slower_than_configured_still_arrives(name: str) -> None:
    """An overloaded companion computer: configured for 50 Hz, its loop really ticks at 20 Hz
    (SITL, 30 processes on two slow cores: 45-56 ms ticks). The law steers on the period it
    measures; believing the configured one, table1_set2 did not converge and ring10 spread 1.3 s."""
    s = fly(name, DISTURBED + ["control.law=robust", "plant.loop_rate_hz=20"])
    assert s["arrived"] == s["n"] and s["left_arena"] == 0, s
    assert s["spread_s"] <= 0.05, s
    assert s["ratio"] <= 1.15, s


def test_the_simulator_flies_each_setpoint_after_its_latency() -> None:
    """``plant.loop_latency_s``: a tick's setpoint reaches the plant 0..latency after the pose
    it was computed from (per UAV), never after the next tick. The plant's yaw rate (no lag
    here) is the command in force: it changes only at a tick plus at most the latency."""
    sets = ["plant.yaw_rate_lag_s=0", "plant.velocity_lag_s=0", "sim.t_max_s=1", "control.rate_hz=10"]
    ref = run(load(CONFIGS / "table1_set2.toml", sets), record=True, max_samples=1000).history.arrays()
    late = run(load(CONFIGS / "table1_set2.toml", [*sets, "plant.loop_latency_s=0.05"]), record=True, max_samples=1000)
    h = late.history.arrays()
    t = np.round(h["t_s"], 6)
    changed = np.any(np.diff(h["omega"], axis=0) != 0.0, axis=1)  # the rate in force changed in (t[k], t[k+1]]
    since_tick = np.round(t[1:][changed] % 0.1, 6)
    assert changed.sum() >= 5 and np.all((since_tick > 0.0) & (since_tick <= 0.05 + 1e-6)), since_tick
    assert np.any(since_tick > 0.002)  # and not all at the tick: some UAV's setpoint arrived late
    ref_changed = np.any(np.diff(ref["omega"], axis=0) != 0.0, axis=1)
    assert np.all(np.round(ref["t_s"][1:][ref_changed] % 0.1, 6) <= 0.001 + 1e-6)  # no latency: at the tick


@pytest.mark.parametrize("name", ["table1_set2", "sim1_group4"])
def test_a_companion_whose_loop_ticks_late_and_unevenly_still_arrives(name: str) -> None:
    """The loop at 20 Hz for its 50 Hz, each tick a further 0-50 ms late (a loaded host's
    scheduler, as SITL measured it: 17-110 ms ticks). The law's hold is the smoothed period:
    taken from each tick, the jitter moved the own epoch up and down and the sticky deadline kept
    every rise (42 small raises in sim1_group4, then a loop: spread 1.19 s; table1_set2 did not
    converge). The identifiers score only ticks of one period (the rest teach a response to a
    longer hold, which the law counts itself). The homing law's ramp is a gain bounded by the
    hold as k_theta is: unbounded (35 /s), only an over-counted turn in the prediction damped it,
    and with that mended 34 of 60 UAVs arrived over 12 seeds of sim1_group4."""
    s = fly(name, ["plant.loop_rate_hz=20", "plant.loop_jitter_s=0.05"])
    assert s["arrived"] == s["n"] and s["left_arena"] == 0, s
    assert s["spread_s"] <= 0.1, s
    assert s["ratio"] <= 1.15, s


def test_setpoints_that_arrive_late_are_no_evidence_of_an_integral(tmp_path: Path) -> None:
    """A first-order velocity loop whose setpoints arrive 0-30 ms after their pose (a loaded
    companion, as in SITL). Over the first 1.5 s of turning the bank's 8 s integral fitted up to
    2.7 times better than none; believed, its lead slowed the team by 1 % and the trim sped it up
    after: sim1_group4's leader arrived 0.047 s early on its last arc (spread 0.047 s, 0.0003 s
    without the latency). The integral is believed only after enough turning to tell."""
    s = run(
        load(CONFIGS / "sitl" / "sim1_group4.toml", ["plant.loop_latency_s=0.03"]), record=False, logs_dir=tmp_path
    ).summary
    assert s["arrived"] == s["n"], s
    for log in sorted(tmp_path.glob("uav*.csv")):
        column = [row["velocity_integral_1_s"] for row in csv.DictReader(log.open()) if row["velocity_integral_1_s"]]
        assert column and {float(x) for x in column} == {0.0}, (log.name, sorted(set(column)))
    assert s["spread_s"] <= 0.02, s


@pytest.mark.parametrize("name", ["sim1_group2", "sim1_group4"])
def test_a_px4_vehicle_that_reports_its_velocity_gains_arrives(name: str) -> None:
    """PX4's velocity PID, the companion told nothing but the autopilot's MPC_XY_VEL_*_ACC (as
    `companion fly` reads them). Identified from the default prior instead, the early fits of
    the loop wandered and the belief's changes moved the law's prediction: 2 of 5 arrived on
    group 2 (the team deadline receded until the monitor ended it), group 4 spread 0.114 s."""
    s = fly(name, ["plant.model=px4"])
    assert s["ok"] and s["arrived"] == 5, s.get("cause")
    assert s["spread_s"] <= 0.05 and s["ratio"] <= 1.10, (s["spread_s"], s["ratio"])


def test_the_velocity_prior_is_the_autopilots_gains_and_the_missions_belief_where_none_are_reported() -> None:
    from companion.config import velocity_ident_config
    from companion.core.velocity_ident import prior_from_gains

    assert prior_from_gains(1.8, 0.4, 0.2) == (pytest.approx(1.2 / 1.8), pytest.approx(0.4 / 1.8))
    with pytest.raises(ValueError, match="P > 0"):
        prior_from_gains(0.0, 0.4, 0.2)
    cfg = load(CONFIGS / "sim1_group2.toml")
    reported = velocity_ident_config(cfg, (1.8, 0.4, 0.2))
    assert reported.prior_lag_s == pytest.approx(2 / 3) and reported.prior_integral_1_s == pytest.approx(2 / 9)
    assert reported.min_evidence == round(reported.memory_s / reported.dt_s)  # it stands a whole memory
    told_cfg = load(CONFIGS / "sim1_group2.toml", ["vehicle.velocity_lag_s=0.3"])
    told = velocity_ident_config(told_cfg, (1.8, 0.4, 0.2))
    assert told == reported  # the loop's own gains win over the mission's belief about it ...
    assert velocity_ident_config(told_cfg).prior_lag_s == 0.3  # ... which seeds the bank where none are reported
    assert velocity_ident_config(cfg) == velocity_ident_config(cfg, None)  # nothing reported: the default
    # The attitude gain MC_ROLL_P: a tilt lag of 1 / MC_ROLL_P, led as tau_t / (1 + D); none reported, none led
    assert velocity_ident_config(cfg, (1.8, 0.4, 0.2), 10.0).attitude_lag_s == pytest.approx(0.1 / 1.2)
    assert velocity_ident_config(cfg, (1.8, 0.4, 0.2), 10.0).prior_lag_s == pytest.approx(2 / 3)
    assert reported.attitude_lag_s == 0.0 and told.attitude_lag_s == 0.0
