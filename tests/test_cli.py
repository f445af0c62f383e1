"""The ``companion`` command as a user runs it (a real subprocess)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

CONFIGS = Path(__file__).resolve().parents[1] / "mission_configs"
KEYS = {
    "mission",
    "law",
    "engine",
    "n",
    "arrived",
    "fly_throughs",
    "t_first_s",
    "t_last_s",
    "max_T0_s",
    "lower_bound_s",
    "ratio",
    "spread_m",
    "spread_s",
    "ok",
    "uavs",
}


def companion(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "companion.cli", *args], capture_output=True, text=True, timeout=300)


def test_sim_json_is_exactly_one_object_and_plots(tmp_path: Path) -> None:
    p = companion("sim", str(CONFIGS / "table1_set2.toml"), "--json", "--plots", str(tmp_path))
    assert p.returncode == 0, p.stderr
    obj = json.loads(p.stdout)  # the whole of stdout is one JSON document
    assert KEYS <= set(obj)
    assert obj["engine"] == "kinematic" and obj["n"] == 2 and obj["ok"] is True
    assert {"id", "T0_s", "t_arrive_s", "r_at_first_m"} <= set(obj["uavs"][0])
    assert abs(obj["max_T0_s"] - 19.7690) < 1e-3  # the reference value of Table I set 2
    for name in ("trajectories", "virtual_time", "distance", "control"):
        png = tmp_path / f"{name}.png"
        assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_sim_default_mission_and_not_ok_exit_1() -> None:
    p = companion("sim")
    assert p.returncode == 0 and "table1_set1" in p.stdout and "OK" in p.stdout
    p = companion("sim", str(CONFIGS / "table1_set1.toml"), "--json", "--set", "sim.t_max_s=5")
    assert p.returncode == 1 and json.loads(p.stdout)["ok"] is False


def test_a_failed_sim_still_writes_its_report_plots_and_json(tmp_path: Path) -> None:
    p = companion("sim", str(CONFIGS / "table1_set1.toml"), "--set", "sim.t_max_s=5", "--plots", str(tmp_path))
    assert p.returncode == 1
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["ok"] is False and s["cause"].startswith("UAV 1: no arrival by sim.t_max_s = 5 s")
    report = (tmp_path / "report.md").read_text()
    assert f"FAILED: {s['cause']}" in report and "no arrival by" in report
    assert (tmp_path / "trajectories.png").stat().st_size > 10_000


def test_bench_prints_figures() -> None:
    p = companion("bench", "--quick")
    assert p.returncode == 0, p.stderr
    assert "evals/s" in p.stdout and "robot-steps/s" in p.stdout and "us" in p.stdout
