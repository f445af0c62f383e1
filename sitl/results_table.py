"""Regenerate the README's results table: both laws on the paper's scenarios, two conditions.

python -m sitl.results_table            # markdown to stdout
"""

from __future__ import annotations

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


def mismatch_sets(lag_s: float, belief: float | None) -> list[str]:
    """Disturbed, the plant flying ``lag_s`` (yaw rate and velocity), the belief a factor of it."""
    sets = [s for s in DISTURBED if not s.startswith(("plant.yaw", "plant.vel"))]
    sets += [f"plant.yaw_rate_lag_s={lag_s}", f"plant.velocity_lag_s={lag_s}"]
    if belief is not None:
        sets += [f"vehicle.yaw_rate_lag_s={belief * lag_s}", f"vehicle.velocity_lag_s={belief * lag_s}"]
    return sets


def _cell(s: dict) -> str:
    if s["t_first_s"] is None:
        return f"no arrival ({s['arrived']}/{s['n']})"
    return f"{s['arrived']}/{s['n']}, ratio {s['ratio']:.3f}, spread {s['spread_s']:.3f} s"


def main() -> None:
    for title, sets in CONDITIONS.items():
        print(f"\n**{title}**\n")
        print("| scenario | max T_i(0) [s] | robust law | paper's law |")
        print("|---|---|---|---|")
        for name in SIX:
            row = [name]
            for law in ("robust", "paper"):
                s = run(load(CONFIGS / f"{name}.toml", sets + [f"control.law={law}"]), record=False).summary
                if law == "robust":
                    row.append(f"{s['max_T0_s']:.4f}")
                row.append(_cell(s))
            print("| " + " | ".join(row) + " |")
    print(
        "\n**plant vs belief (disturbed, robust law; each cell: arrived, worst ratio, worst spread_s over the lags"
        f" {', '.join(f'{x:g}' for x in MISMATCH_LAGS_S)} s)**\n"
    )
    print("| scenario | " + " | ".join(BELIEFS) + " |")
    print("|---|" + "---|" * len(BELIEFS))
    for name in SIX:
        row = [name]
        for factor in BELIEFS.values():
            runs = [
                run(load(CONFIGS / f"{name}.toml", mismatch_sets(lag, factor)), record=False).summary
                for lag in MISMATCH_LAGS_S
            ]
            row.append(_worst(runs))
        print("| " + " | ".join(row) + " |")


def _worst(runs: list[dict]) -> str:
    arrived = sum(s["arrived"] for s in runs)
    total = sum(s["n"] for s in runs)
    ratios = [s["ratio"] for s in runs if s["ratio"] is not None]
    spreads = [s["spread_s"] for s in runs if s["spread_s"] is not None]
    if not ratios:
        return f"{arrived}/{total}"
    return f"{arrived}/{total}, ratio <= {max(ratios):.3f}, spread <= {max(spreads):.3f} s"


if __name__ == "__main__":
    main()
