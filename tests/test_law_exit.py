"""The robust law's exit from the region D: checked until the reversal it starts is flown.

A UAV inside its turning circle's region D turns away; it leaves once, at the pose it will
coast to, the target is a band outside the circle it then turns on. On a coast believed too
short the real reversal runs on past that prediction and the final full-rate arc starts a few
centimetres outside the target, where noise and drift put it inside: a loop.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.config import load
from companion.core.law import LawConfig, LawState, Obs, _feasible
from companion.core.xp import scalar
from sitl.kinematic import run
from sitl.results_table import DISTURBED

CONFIGS = Path(__file__).resolve().parents[1] / "mission_configs"


def _geo(outside_m: float, state: LawState, w_a: float, coast_s: float | None = 0.0) -> dict:
    """The feasibility stage for a UAV at the origin heading +x (v = 1, wbar = 1: rho = 1 m), its
    target abeam on the right, ``outside_m`` outside the right turning circle; ``w_a`` its
    modelled yaw rate (ENU: > 0 left, away from the target); the believed coast 0.1 s, the
    measured one ``coast_s`` (0: not yet trusted; None: nothing identified, the belief is all)."""
    cfg = LawConfig(region_hyst=0.05)  # the band: 5 cm at rho = 1 m
    obs = Obs(0.0, 0.0, 0.0, 0.0, -(2.0 + outside_m), 1.0, 1.0, 0.0, lag_s=0.1, deadline_coast_s=coast_s)
    pred = {"x": 0.0, "y": 0.0, "theta": 0.0, "w_a": w_a, "lag": 0.1, "horizon": 0.0}
    return _feasible(pred, obs, state, cfg, 1.0, scalar)


def test_a_uav_that_has_just_left_d_goes_back_in_while_its_reversal_is_still_being_flown() -> None:
    # 3 cm outside: inside the band, so only the exit's test says "in D"
    assert not _geo(0.03, LawState(side=-1.0), w_a=-1.0)["in_d"]  # an ordinary UAV on its arc: out
    assert _geo(0.03, LawState(side=-1.0, in_d=True), w_a=1.0)["in_d"]  # still in: the hysteresis
    back = _geo(0.03, LawState(side=-1.0, leaving_d=True), w_a=0.5)  # left, still turning away
    assert back["in_d"] and not back["leaving"]
    done = _geo(0.03, LawState(side=-1.0, leaving_d=True), w_a=-0.95)  # the reversal is flown
    assert not done["in_d"] and not done["leaving"]
    left = _geo(0.08, LawState(side=-1.0, in_d=True), w_a=1.0)  # past the band: it leaves
    assert not left["in_d"] and left["leaving"]
    assert not _geo(0.08, LawState(side=-1.0, leaving_d=True), w_a=0.5)["in_d"]  # the prediction held


def test_an_exit_predicted_on_a_measured_or_told_coast_is_not_checked_again() -> None:
    """The coast measured (the fit trusted: the same as the belief) or told (nothing identified):
    the prediction is taken, and a wobble of the prediction during the reversal does not turn the
    UAV back (told its exact lag and dead time, such wobbles took a 3 m/s UAV past its disc)."""
    for coast_s in (0.1, None):
        assert not _geo(0.03, LawState(side=-1.0, leaving_d=True), w_a=0.5, coast_s=coast_s)["in_d"]


@pytest.mark.parametrize("seed", [2, 8, 9, 13, 15])
def test_the_fast_uav_of_sim1_group2_does_not_loop_on_a_fast_loop_with_a_1_cm_disc(seed: int) -> None:
    """Sim 1 group 2 on a 0.1 s plant, told nothing, R = 1 cm: its 3 m/s UAV (rho = 3 m) leaves D
    on the identification's first fits (0.05-0.06 s for 0.12 s). Exiting on the prediction alone,
    these seeds looped and took 1.15-1.20 times the lower bound."""
    sets = [*DISTURBED, "plant.yaw_rate_lag_s=0.1", "plant.velocity_lag_s=0.1", "mission.arrival_radius_m=0.01"]
    s = run(load(CONFIGS / "sim1_group2.toml", [*sets, f"sim.seed={seed}"]), record=False).summary
    assert s["arrived"] == s["n"] == 5, s
    assert s["ratio"] <= 1.03 and s["spread_s"] <= 0.05, s
