"""``companion fly`` end to end: two fake PX4 processes, two companion processes, real Zenoh on loopback."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.config import load

pytestmark = pytest.mark.sitl  # fake PX4s flown by real MAVSDK and Zenoh: minutes

ROOT = Path(__file__).resolve().parents[1]


def sitl_mission(tmp: Path) -> Path:
    """Table I set 1 with the quadrotor response the fake flies (0.2 s lags) and R = 5 cm."""
    text = (ROOT / "mission_configs" / "table1_set1.toml").read_text()
    for old, new in (
        ("[sim]\n", "[vehicle]\nyaw_rate_lag_s = 0.2\nvelocity_lag_s = 0.2\n\n[sim]\n"),  # the belief
        ("arrival_radius_m = 0.01", "arrival_radius_m = 0.05"),
    ):
        assert old in text
        text = text.replace(old, new)
    p = tmp / "set1_sitl.toml"
    p.write_text(text)
    return p


def read_log(path: Path) -> tuple[list[dict], list[str]]:
    rows, events = [], []
    with path.open() as f:
        for row in csv.DictReader(f):
            if row["event"]:
                events.append(row["event"])
            elif row["state"] == "fly":  # the ticks (takeoff and landing rows are pose only)
                rows.append(row)
    return rows, events


def test_two_companions_fly_table1_set1_and_arrive_together(tmp_path: Path) -> None:
    mission = sitl_mission(tmp_path)
    keys = tmp_path / "keys"
    made = subprocess.run(
        [sys.executable, "-m", "companion.cli", "keys", str(mission), "--out", str(keys)], cwd=ROOT, timeout=60
    )
    assert made.returncode == 0
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "sitl.fake_px4", "--instance", str(i), "--config", str(mission)],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        for i in (0, 1)
    ]
    flies = []
    try:
        for uav, me, other in ((1, 7460, 7461), (2, 7461, 7460)):
            flies.append(
                subprocess.Popen(
                    [
                        sys.executable,
                        "-m",
                        "companion.cli",
                        "fly",
                        "--config",
                        str(mission),
                        "--uav",
                        str(uav),
                        "--zenoh-listen",
                        f"tcp/127.0.0.1:{me}",
                        "--zenoh-connect",
                        f"tcp/127.0.0.1:{other}",
                        "--no-multicast",
                        "--log",
                        str(tmp_path / f"uav{uav}.csv"),
                        "--keys",
                        str(keys),
                    ],
                    cwd=ROOT,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.STDOUT,
                    text=True,
                )
            )
        outs = [p.communicate(timeout=120)[0] for p in flies]
        assert [p.returncode for p in flies] == [0, 0], outs
    finally:
        for p in flies + procs:
            if p.poll() is None:
                p.terminate()
                p.wait(10)
    logs = [read_log(tmp_path / f"uav{u}.csv") for u in (1, 2)]
    cfg = load(mission)
    for u, (rows, events) in zip(cfg.uavs, logs, strict=True):
        # the log says whose it is and where it goes; times since the start; no nan or inf text
        assert {r["uav"] for r in rows} == {str(u.id)}
        assert float(rows[0]["target_x_m"]) == pytest.approx(u.target_x_m) and rows[0]["target_y_m"]
        flight = np.array([float(r["t_flight_s"]) for r in rows])
        assert 0.0 <= flight[0] < 0.1 and np.all(np.diff(flight) > 0)
        left = np.array([float(r["time_to_deadline_s"]) for r in rows])
        # the team deadline, known within half a second (the first tick may not have heard the peer
        # yet), counts down to the arrival
        assert left[:25].max() == pytest.approx(15.9, abs=1.5) and abs(left[-1]) < 0.3
        text = (tmp_path / f"uav{u.id}.csv").read_text()
        assert "nan" not in text and "inf" not in text
        with (tmp_path / f"uav{u.id}.csv").open() as f:
            every = list(csv.DictReader(f))
        climb = [float(r["z_m"]) for r in every if r["state"] == "takeoff" and not r["event"]]
        assert len(climb) >= 5 and climb[-1] - climb[0] > 0.5  # the takeoff is logged, rising
        landing = [r for r in every if r["state"] == "arrived" and not r["event"] and r["z_m"]]
        assert landing and float(landing[-1]["z_m"]) < float(landing[0]["z_m"])  # so is the landing
        states = [e for e in events if e.startswith("state")]
        assert [s.split(":")[0] for s in states] == [
            "state connect -> preflight",
            "state preflight -> arm",
            "state arm -> takeoff",
            "state takeoff -> ready",
            "state ready -> fly",
            "state fly -> arrived",
            "state arrived -> done",
        ]
        period = np.array([float(r["tick_period_s"]) for r in rows[1:]])
        assert abs(np.median(period) - 0.02) < 0.003  # 50 Hz held
        ages = np.array([float(r["pose_age_s"]) for r in rows])
        assert np.percentile(ages, 99) < 0.05  # a fresh pose (100 Hz telemetry) at nearly every tick
        # A stall of the shared 2-core machine may age one pose (133 ms seen once in CI); past
        # flight.pose_timeout_s (0.3 s) the companion must say so and hover: behaviour, not a timing.
        assert ages.max() <= 0.3 or any(e.startswith("pose stale") for e in events)
    # |r1 - r2| at the first arrival (the other UAV's r interpolated at that instant)
    t_arr = [float(rows[-1]["t_epoch_s"]) for rows, _ in logs]
    first = int(np.argmin(t_arr))
    t_star = t_arr[first]
    r_first = float(logs[first][0][-1]["r_m"])
    other = logs[1 - first][0]
    t_o = np.array([float(r["t_epoch_s"]) for r in other])
    r_o = np.array([float(r["r_m"]) for r in other])
    r_other = float(np.interp(t_star, t_o, r_o))
    assert abs(r_other - r_first) <= 0.05, (r_first, r_other)
    assert t_star - float(logs[first][0][0]["t_epoch_s"]) == pytest.approx(15.9, abs=1.5)  # ~ max T_i(0)
    # the paper's Fig. 10 from the two logs
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "companion.cli",
            "plot",
            str(tmp_path / "uav1.csv"),
            str(tmp_path / "uav2.csv"),
            "--out",
            str(tmp_path / "fig10"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    for name in ("trajectories", "virtual_time", "control"):
        assert (tmp_path / "fig10" / f"{name}.png").stat().st_size > 10_000
