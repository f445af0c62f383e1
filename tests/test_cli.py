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


def test_bad_paths_get_one_line_and_exit_2(tmp_path: Path) -> None:
    """What a newcomer mistypes: one line that says what is wrong, exit status 2, no traceback."""
    png = tmp_path / "a.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)))
    cases = {
        str(CONFIGS / "table1_set1.toml"): "is not a flight log",
        str(png): "is not a flight log (not text",
        str(tmp_path / "missing.csv"): "no such file",
    }
    for path, says in cases.items():
        p = companion("plot", path, "--out", str(tmp_path))
        assert p.returncode == 2 and says in p.stderr and "Traceback" not in p.stderr, (path, p.stderr)
        assert len(p.stderr.strip().splitlines()) == 1, p.stderr
    p = companion("sim", "--plots", "/proc/nope")
    assert p.returncode == 2 and "cannot write the plots to /proc/nope" in p.stderr and "Traceback" not in p.stderr


def test_fly_without_an_autopilot_says_what_it_waits_for() -> None:
    p = companion(
        "fly", "--config", str(CONFIGS / "table1_set1.toml"), "--uav", "1", "--connect", "udpin://0.0.0.0:14598",
        "--no-multicast", "--zenoh-listen", "tcp/127.0.0.1:17698", "--set", 'comms.auth="none"',
    )  # fmt: skip
    assert p.returncode == 1, p.stderr
    waiting = p.stderr.index("waiting for an autopilot heartbeat on udpin://0.0.0.0:14598")
    assert p.stderr.index("no autopilot heartbeat on udpin://0.0.0.0:14598 within 10 s: is PX4") > waiting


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
