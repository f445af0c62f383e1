"""Regenerate the README's results tables: both laws on the paper's scenarios in two conditions, then
the robust law over plant lags x beliefs on those six and on random teams of 20 and 50.

python -m sitl.results_table            # markdown to stdout
python -m sitl.results_table --sitl     # the SITL plant x belief table (fake PX4s, ~30 min)
"""

from __future__ import annotations

import os
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from pathlib import Path

from companion.config import load

from .kinematic import run

CONFIGS = Path(__file__).resolve().parents[1] / "mission_configs"
SIX = ["sim1_group1", "sim1_group2", "sim1_group3", "sim1_group4", "table1_set1", "table1_set2"]
# The flight-like condition (what an earlier robust prototype was measured in).
DISTURBED = [
    "control.rate_hz=50",
    "comms.delay_s=0.1",
    "comms.jitter_s=0.02",
    "comms.loss=0.3",
    "plant.model=first_order",
    "plant.yaw_rate_lag_s=0.2",
    "plant.velocity_lag_s=0",
    "plant.pose_noise_m=0.01",
    "plant.heading_noise_rad=0.005",
    "mission.arrival_radius_m=0.05",
]  # the companion is told nothing of the vehicle ([vehicle] absent): it identifies the lags
IDEAL = [
    "control.rate_hz=0",
    "sim.dt_s=0.001",
    "comms.delay_s=0",
    "comms.loss=0",
    "plant.model=first_order",
    "plant.yaw_rate_lag_s=0",
    "plant.velocity_lag_s=0",
    "vehicle.yaw_rate_lag_s=0",
    "vehicle.velocity_lag_s=0",
    "control.identify=false",
]  # the paper's unicycle, and the companion knows it
CONDITIONS = {
    "ideal (the paper's unicycle, known; law every 1 ms step, no delay, R = 1 cm)": IDEAL,
    "disturbed (50 Hz, 0.1 s delay + 20 ms jitter, 30 % loss, plant 0.2 s yaw-rate lag, told nothing,"
    " 1 cm / 0.005 rad noise, R = 5 cm)": DISTURBED,
}
MISMATCH_LAGS_S = (0.1, 0.2, 0.3, 0.4)
BELIEFS = {"told nothing": None, "told -50 %": 0.5, "told +50 %": 1.5}
KNOWN = "known (told exactly, no identification)"  # the floor: what the law makes of the truth
RANDOM_TEAMS = {"random 20 UAVs": 20, "random 50 UAVs": 50}  # Sim 2's generator (10 m disc, 1-5 m/s)
RANDOM_SEEDS = (0, 1)


def mismatch_sets(lag_s: float, belief: float | str | None) -> list[str]:
    """Disturbed, the plant flying ``lag_s`` (yaw rate and velocity), the belief a factor of it
    (``KNOWN``: the truth, and nothing identified)."""
    sets = [s for s in DISTURBED if not s.startswith(("plant.yaw", "plant.vel"))]
    sets += [f"plant.yaw_rate_lag_s={lag_s}", f"plant.velocity_lag_s={lag_s}"]
    if belief == KNOWN:
        return sets + [f"vehicle.yaw_rate_lag_s={lag_s}", f"vehicle.velocity_lag_s={lag_s}", "control.identify=false"]
    if belief is not None:
        sets += [f"vehicle.yaw_rate_lag_s={belief * lag_s}", f"vehicle.velocity_lag_s={belief * lag_s}"]
    return sets


def _cell(s: dict) -> str:
    if s["t_first_s"] is None:
        return f"no arrival ({s['arrived']}/{s['n']})"
    return f"{s['arrived']}/{s['n']}, ratio {s['ratio']:.3f}, spread {s['spread_s']:.3f} s"


def _fly(job: tuple[str, tuple[str, ...]]) -> dict:
    name, sets = job
    return run(load(CONFIGS / f"{name}.toml", list(sets)), record=False).summary


def _summaries(jobs: list[tuple[str, list[str]]]) -> list[dict]:
    """Each (mission, sets) flown, in order, on the host's cores (the runs are independent)."""
    with ProcessPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        return list(pool.map(_fly, [(name, tuple(sets)) for name, sets in jobs]))


def main() -> None:
    for title, sets in CONDITIONS.items():
        print(f"\n**{title}**\n")
        print("| scenario | max T_i(0) [s] | robust law | paper's law |")
        print("|---|---|---|---|")
        laws = ("robust", "paper")
        done = iter(_summaries([(name, sets + [f"control.law={law}"]) for name in SIX for law in laws]))
        for name in SIX:
            robust, paper = next(done), next(done)
            print(f"| {name} | {robust['max_T0_s']:.4f} | {_cell(robust)} | {_cell(paper)} |")
    print(
        "\n**plant vs belief (disturbed, robust law; each cell: arrived, worst ratio, worst spread_s over the lags"
        f" {', '.join(f'{x:g}' for x in MISMATCH_LAGS_S)} s)**\n"
    )
    columns = [*BELIEFS.values(), KNOWN]
    print("| scenario | " + " | ".join([*BELIEFS, KNOWN]) + " |")
    print("|---|" + "---|" * len(columns))
    # Each row: its mission and a cell's flights, each a function of the belief giving its sets.
    rows = [(name, name, [partial(mismatch_sets, lag) for lag in MISMATCH_LAGS_S]) for name in SIX]
    seeds = ", ".join(map(str, RANDOM_SEEDS))
    for label, n in RANDOM_TEAMS.items():
        flights = [partial(random_team_sets, n, seed, lag) for lag in MISMATCH_LAGS_S for seed in RANDOM_SEEDS]
        rows.append((f"{label} (seeds {seeds})", "sim2_random50", flights))
    for label, mission, flights in rows:
        done = _summaries([(mission, sets_of(belief)) for belief in columns for sets_of in flights])
        k = len(flights)
        cells = [_worst(done[c * k : (c + 1) * k]) for c in range(len(columns))]
        print("| " + " | ".join([label, *cells]) + " |")


def random_team_sets(n: int, seed: int, lag_s: float, belief: float | str | None) -> list[str]:
    """Sim 2's random team of ``n`` in the mismatch condition (``mismatch_sets``), seeded."""
    return mismatch_sets(lag_s, belief) + [f"generator.n={n}", f"sim.seed={seed}"]


def _worst(runs: list[dict]) -> str:
    arrived = sum(s["arrived"] for s in runs)
    total = sum(s["n"] for s in runs)
    ratios = [s["ratio"] for s in runs if s["ratio"] is not None]
    spreads = [s["spread_s"] for s in runs if s["spread_s"] is not None]
    if not ratios:
        return f"{arrived}/{total}"
    return f"{arrived}/{total}, ratio <= {max(ratios):.3f}, spread <= {max(spreads):.3f} s"


# The SITL table: what the fakes fly (``--set plant.*``) x what the companions are told.
SITL_PLANTS = {
    "first order 0.1 s / 0.1 s": ["plant.yaw_rate_lag_s=0.1", "plant.velocity_lag_s=0.1"],
    "first order 0.2 s / 0.2 s (the default)": ["plant.yaw_rate_lag_s=0.2", "plant.velocity_lag_s=0.2"],
    "first order 0.3 s / 0.3 s": ["plant.yaw_rate_lag_s=0.3", "plant.velocity_lag_s=0.3"],
    "`px4` (velocity PID, tilt limit, yaw lag 0.2 s)": ["plant.model=px4", "plant.yaw_rate_lag_s=0.2"],
}
SITL_ORDER = ["table1_set1", "table1_set2", "sim1_group1", "sim1_group2", "sim1_group3", "sim1_group4"]


def sitl_belief_sets(plant_sets: list[str], belief: float | None) -> list[str]:
    """The companions told nothing (``None``) or a factor of the lags the plant's sets name."""
    if belief is None:
        return []
    lag = next(float(s.split("=")[1]) for s in plant_sets if s.startswith("plant.yaw_rate_lag_s="))
    return [f"vehicle.yaw_rate_lag_s={belief * lag:g}", f"vehicle.velocity_lag_s={belief * lag:g}"]


def sitl_main() -> None:
    """The paper's own files (R = 1 cm, ``[vehicle]`` absent) in SITL, one run per cell, in turn
    (each run is real time on every core)."""
    from .replay import ReplayError, run_sitl, stop_children_on_sigterm

    stop_children_on_sigterm()

    print("| plant the fakes fly | told | " + " | ".join(SITL_ORDER) + " |")
    print("|---|---|" + "---|" * len(SITL_ORDER))
    with tempfile.TemporaryDirectory() as tmp:
        for plant, plant_sets in SITL_PLANTS.items():
            for told, belief in BELIEFS.items():
                cells = []
                for name in SITL_ORDER:
                    sets = plant_sets + sitl_belief_sets(plant_sets, belief)
                    out = Path(tmp) / f"{len(cells)}"
                    try:
                        s = run_sitl(str(CONFIGS / f"{name}.toml"), sets, out)
                    except ReplayError as exc:
                        s = exc.evidence or {"arrived": 0, "n": 0, "t_first_s": None}
                    cells.append(_sitl_cell(s))
                print(f"| {plant} | {told.removeprefix('told ')} | " + " | ".join(cells) + " |", flush=True)


def _sitl_cell(s: dict) -> str:
    if s.get("t_first_s") is None or not s.get("arrived"):
        return f"**{s.get('arrived', 0)}/{s.get('n', '?')}**"
    bold = s["arrived"] < s["n"] or s["spread_s"] > 0.05 or s["ratio"] > 1.15
    text = f"{s['arrived']}/{s['n']}, {s['ratio']:.3f}, {s['spread_s']:.3f} s"
    return f"**{text}**" if bold else text


if __name__ == "__main__":
    sitl_main() if "--sitl" in sys.argv[1:] else main()
