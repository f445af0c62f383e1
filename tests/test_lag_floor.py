"""The lagged vehicle's own floor (sitl.lag_floor) and the law against it."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.config import load
from sitl.kinematic import run
from sitl.lag_floor import fastest_arrival_s
from sitl.results_table import mismatch_sets

GROUP3 = Path(__file__).resolve().parents[1] / "mission_configs" / "sim1_group3.toml"


@pytest.mark.slow
def test_with_no_lag_the_floor_is_the_unicycles_time() -> None:
    cfg = load(GROUP3)
    t0 = run(
        load(GROUP3, ["plant.model=first_order", "plant.yaw_rate_lag_s=0", "plant.velocity_lag_s=0"]), record=False
    )
    u = cfg.uavs[0]  # the team's slowest (max T_i(0) = 3.826 s)
    t, _ = fastest_arrival_s(u, 0.0, 0.01)
    assert t == pytest.approx(t0.summary["max_T0_s"] - 0.01 / u.speed_m_s, abs=0.01)


@pytest.mark.slow
def test_a_vehicle_with_0_4_s_lags_cannot_reach_1_10_and_the_law_told_nothing_comes_within_1_percent_of_its_floor() -> (
    None
):
    """Sim-1 group 3 on equal 0.4 s lags (the mismatch table's worst cell): the unicycle bound
    is 3.826 s; no bang-bang-straight manoeuvre of this vehicle arrives before 1.13 x that, and
    the robust law, told nothing and identifying, arrives within 1 % of the vehicle's floor."""
    sets = mismatch_sets(0.4, None)
    s = run(load(GROUP3, sets), record=False).summary
    u = load(GROUP3).uavs[0]
    floor_s, _ = fastest_arrival_s(u, 0.4, 0.05)
    assert floor_s / s["max_T0_s"] > 1.12
    assert s["arrived"] == 5 and s["t_first_s"] <= 1.01 * floor_s, (s["t_first_s"], floor_s)
