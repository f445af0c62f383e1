"""Regenerate the README's results table: both laws on the paper's scenarios, two conditions.

python -m sitl.results_table            # markdown to stdout
"""

from __future__ import annotations

from pathlib import Path

from companion.config import load
from sitl.kinematic import run

CONFIGS = Path(__file__).resolve().parents[1] / "mission_configs"
SIX = ["sim1_group1", "sim1_group2", "sim1_group3", "sim1_group4", "table1_set1", "table1_set2"]
# The flight-like condition of ALGORITHM.md (what an earlier robust prototype was measured in).
DISTURBED = [
    "control.rate_hz=50",
    "comms.delay_s=0.1",
    "comms.jitter_s=0.02",
    "comms.loss=0.3",
    "vehicle.yaw_rate_lag_s=0.2",
    "vehicle.velocity_lag_s=0.2",
    "vehicle.pose_noise_m=0.01",
    "vehicle.heading_noise_rad=0.005",
    "mission.arrival_radius_m=0.05",
]
IDEAL = ["control.rate_hz=0", "sim.dt_s=0.001", "comms.delay_s=0", "comms.loss=0"]
CONDITIONS = {
    "ideal (law every 1 ms step, no delay, R = 1 cm)": IDEAL,
    "disturbed (50 Hz, 0.1 s delay + 20 ms jitter, 30 % loss, 0.2 s yaw and speed lag, 1 cm / 0.005 rad noise,"
    " R = 5 cm)": DISTURBED,
}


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


if __name__ == "__main__":
    main()
