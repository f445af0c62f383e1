"""Regenerate the README's avoidance table: crossing missions, avoidance off / paper / cbf.

python -m sitl.avoidance_table [--seeds 3] [--sizes 6,10,20,50]     # markdown to stdout
"""

from __future__ import annotations

import argparse
from pathlib import Path

from companion.config import load

from .kinematic import run
from .results_table import DISTURBED

CONFIGS = Path(__file__).resolve().parents[1] / "mission_configs"
METHODS = {
    "off": ["avoidance.enabled=false"],
    "paper": ["avoidance.enabled=true", "avoidance.method=paper"],
    "cbf": ["avoidance.enabled=true", "avoidance.method=cbf"],
}


def cell(rows: list[dict]) -> str:
    """Over the seeds: arrived, min separation, ratio, spread_s (worst of each)."""
    n = rows[0]["n"]
    arrived = min(r["arrived"] for r in rows)
    sep = min(r["min_separation_m"] for r in rows)
    ratios = [r["ratio"] for r in rows if r["ratio"] is not None]
    spreads = [r["spread_s"] for r in rows if r["spread_s"] is not None]
    close = max(r["pairs_closer_than_2rc"] for r in rows)
    ratio = f"{max(ratios):.2f}" if ratios else "-"
    spread = f"{max(spreads):.3f}" if spreads else "-"
    return f"{arrived}/{n}, {sep:.2f} m ({close} pairs), {ratio}, {spread} s"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m sitl.avoidance_table")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--sizes", default="6,10,20,50")
    a = p.parse_args(argv)
    print("| UAVs | avoidance off | paper's rule | barrier filter (cbf) |\n|---|---|---|---|")
    for n in (int(x) for x in a.sizes.split(",")):
        cells = []
        for sets in METHODS.values():
            rows = [
                run(load(CONFIGS / f"crossing{n}.toml", [*DISTURBED, *sets, f"sim.seed={seed}"]), record=False).summary
                for seed in range(a.seeds)
            ]
            cells.append(cell(rows))
        print(f"| {n} | " + " | ".join(cells) + " |", flush=True)
    print(
        f"\nEach cell, worst over {a.seeds} seeds: arrived, minimum separation (pairs closer than 2 r_c = 1 m),"
        " ratio t*/lower bound, spread_s. Disturbed condition (as the results above)."
    )


if __name__ == "__main__":
    main()
