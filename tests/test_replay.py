"""``companion replay`` in SITL: fake PX4 and companion processes, Zenoh on loopback."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.sitl  # fake PX4s flown by real MAVSDK and Zenoh: minutes

ROOT = Path(__file__).resolve().parents[1]
SITL = [
    "--set",
    "vehicle.yaw_rate_lag_s=0.2",
    "--set",
    "vehicle.velocity_lag_s=0.2",
    "--set",
    "mission.arrival_radius_m=0.05",
]


def pgrep(pattern: str) -> list[str]:
    p = subprocess.run(["pgrep", "-f", pattern], capture_output=True, text=True)
    return p.stdout.split()


def replay_json(*args: str, timeout_s: float) -> list[dict]:
    """Run ``companion replay ... --json``; one summary object per mission."""
    p = subprocess.run(
        [sys.executable, "-m", "companion.cli", "replay", *args, "--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
    rows = [json.loads(line) for line in p.stdout.strip().splitlines() if line.startswith("{")]
    # which mission failed and why, before the log's tail (several missions run in one call)
    verdicts = [f"{s.get('mission')}: ok={s.get('ok')} {s.get('cause', '')}" for s in rows]
    assert p.returncode == 0, "\n".join(verdicts) + "\n" + p.stderr[-3000:]
    return rows


def test_replay_table1_set1_in_sitl(tmp_path: Path) -> None:
    cfg = tmp_path / "set1.toml"  # a private copy: its path tells this test's children apart
    cfg.write_text((ROOT / "mission_configs" / "table1_set1.toml").read_text())
    (s,) = replay_json(str(cfg), "--out", str(tmp_path), *SITL, timeout_s=240)
    assert s["engine"] == "sitl" and s["arrived"] == 2 and s["ok"]
    assert abs(s["spread_m"]) <= 0.05 and s["ratio"] <= 1.05, s
    report = (tmp_path / "set1" / "report.md").read_text()
    assert "| 1 |" in report and "trajectories.png" in report and "p99" in report
    assert json.loads((tmp_path / "set1" / "summary.json").read_text())["ok"] is True
    t = s["timing"]
    assert 45 < t["rate_hz"] < 55 and t["tick_error_p99_ms"] >= 0 and t["peer_age_p99_ms"] > 0  # measured
    assert [k["law"] for k in s["kinematic"]] == ["robust", "paper"]
    assert not pgrep(str(cfg))  # every child stopped


def test_replay_on_mocap_through_the_bridge_in_a_y_up_frame(tmp_path: Path) -> None:
    """Every fake without GPS, its truth streamed in OptiTrack's Y-up frame turned 0.3 rad, through
    the bridge's code; the companions steer by it and forward it (PX4 arms only on it)."""
    cfg = tmp_path / "lab.toml"
    cfg.write_text((ROOT / "mission_configs" / "sitl" / "table1_set1.toml").read_text())
    frame = ("--set", 'mocap.axes="y_up"', "--set", "mocap.yaw_offset_rad=0.3", "--set", "mocap.origin_x_m=2.0")
    (s,) = replay_json(str(cfg), "--out", str(tmp_path), "--pose", "mocap", *frame, timeout_s=240)
    assert s["arrived"] == 2 and s["spread_s"] <= 0.10 and s["ratio"] <= 1.05, s
    for u in (1, 2):
        log = (tmp_path / "lab" / f"uav{u}.csv").read_text()
        assert "mocap." not in log.split("rejected messages:")[-1].split("\n")[0]  # none refused
    assert not pgrep(str(cfg))


def test_a_child_killed_mid_replay_fails_the_replay_and_leaves_nothing(tmp_path: Path) -> None:
    cfg = tmp_path / "kill.toml"
    cfg.write_text((ROOT / "mission_configs" / "table1_set1.toml").read_text())
    p = subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "replay", str(cfg), "--out", str(tmp_path), *SITL],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    victim = []
    end = time.monotonic() + 60
    while not victim and time.monotonic() < end:
        time.sleep(0.5)
        if (tmp_path / "kill" / "uav2.csv").exists() and "ready -> fly" in (tmp_path / "kill" / "uav2.csv").read_text():
            victim = pgrep(f"fly --config {cfg} --uav 2")
    assert victim, "the flight never started"
    subprocess.run(["kill", "-9", *victim])
    _, err = p.communicate(timeout=60)
    assert p.returncode == 1
    assert "companion fly --uav 2" in err and "FAILED" in err
    time.sleep(0.5)
    assert not pgrep(str(cfg))  # no orphans
    assert (tmp_path / "kill" / "uav1.csv").exists()  # logs kept
    # ... and the evidence: a report that says why in one line, the plots, the JSON
    report = (tmp_path / "kill" / "report.md").read_text()
    assert "FAILED" in report and "**Why:** companion fly --uav 2 failed" in report
    s = json.loads((tmp_path / "kill" / "summary.json").read_text())
    assert s["ok"] is False and "companion fly --uav 2" in s["cause"]
    assert {u["id"]: u["state"] for u in s["uavs"]}[2] == "fly"  # killed in flight: no later state
    assert s["plots"] and all(Path(p).exists() for p in s["plots"])


def test_sitl_paper_scenarios_arrive_together(tmp_path: Path) -> None:
    """Table I set 2, the four Sim-1 groups and Sim 3 in SITL: 5 fakes + 5 companions on 2 cores."""
    names = ["table1_set2", "sim1_group1", "sim1_group2", "sim1_group3", "sim1_group4", "sim3_avoidance"]
    configs = [str(ROOT / "mission_configs" / "sitl" / f"{n}.toml") for n in names]
    results = {s["mission"]: s for s in replay_json(*configs, "--out", str(tmp_path), timeout_s=900)}
    assert sorted(results) == sorted(names)
    for name, s in results.items():
        assert s["arrived"] == s["n"] and s["spread_s"] <= 0.10, (name, s["spread_s"])
        assert s["timing"]["tick_error_p99_ms"] == s["timing"]["tick_error_p99_ms"]  # measured (not NaN)
    # Table I set 2 (the figure): |r1 - r2| <= 0.05 m at the first arrival, ratio <= 1.05.
    assert abs(results["table1_set2"]["spread_m"]) <= 0.05 and results["table1_set2"]["ratio"] <= 1.05


def test_ring10_ten_companions_on_two_cores_arrive_together(tmp_path: Path) -> None:
    """10 fakes + 10 companions (20 processes on 2 cores): no loop.

    The targets end inside twice the turning radius; before the commit on the shared deadline one
    UAV's late raise took the whole team round a loop (ratio 2.7) or one UAV round alone. How fast
    the loops tick is the host's (46-49 Hz of 50 on a quiet host, 18.6 Hz on one 2.5x slower,
    where the team arrived as well): not asserted here. That they never tick faster than
    configured is (after a stall a loop re-phases, it does not burst).
    """
    (s,) = replay_json(str(ROOT / "mission_configs" / "ring10.toml"), "--out", str(tmp_path), timeout_s=300)
    assert s["arrived"] == 10 and s["spread_s"] <= 0.10, s
    assert s["ratio"] <= 1.3, s  # a loop costs 2 pi rho / v, about +6 s: ratio above 2
    assert 0 < s["timing"]["rate_hz"] <= 50.5, s["timing"]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_stops_every_child_and_keeps_the_logs(tmp_path: Path, sig: signal.Signals) -> None:
    """Ctrl-C (SIGINT) or ``kill`` / a CI timeout (SIGTERM): no orphans, the evidence written."""
    cfg = tmp_path / "sigint.toml"
    cfg.write_text((ROOT / "mission_configs" / "sitl" / "table1_set1.toml").read_text())
    p = subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "replay", str(cfg), "--out", str(tmp_path)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    log = tmp_path / "sigint" / "uav1.csv"
    end = time.monotonic() + 60
    while time.monotonic() < end and not (log.exists() and "-> fly" in log.read_text()):
        time.sleep(0.3)
    assert log.exists() and "-> fly" in log.read_text(), "the flight never started"
    assert pgrep(str(cfg))  # children running
    p.send_signal(sig)  # what Ctrl-C sends to the foreground process; or kill's default
    _, err = p.communicate(timeout=30)
    assert p.returncode == 130 and "interrupted" in err
    time.sleep(0.5)
    assert not pgrep(str(cfg))  # no orphans
    assert "-> fly" in log.read_text()  # logs kept
    s = json.loads((tmp_path / "sigint" / "summary.json").read_text())
    assert s["ok"] is False and s["cause"].startswith("interrupted")
    assert "**Why:** interrupted" in (tmp_path / "sigint" / "report.md").read_text()


def _identified(log: Path) -> list[tuple[float, float]]:
    """(course lag, velocity-loop lag) as the companion logged them in flight, every 5 s."""
    out = []
    for line in log.read_text().splitlines():
        if "identified turn response: lag " in line:
            course = float(line.split("identified turn response: lag ")[1].split(" s")[0])
            velocity = float(line.split("velocity loop lag ")[1].split(" s")[0])
            out.append((course, velocity))
    return out


def test_sitl_fake_flies_a_plant_the_companion_was_not_told_and_it_identifies_it(tmp_path: Path) -> None:
    """The fake flies 0.35 s yaw-rate and 0.3 s velocity lags; the companions believe 0.2 s and 0.2 s.

    Table I set 2: both UAVs turn (set 1's UAV 1 flies a straight line, which teaches nothing).
    """
    cfg = tmp_path / "ident.toml"
    cfg.write_text((ROOT / "mission_configs" / "sitl" / "table1_set2.toml").read_text())
    sets = ["--set", "plant.yaw_rate_lag_s=0.35", "--set", "plant.velocity_lag_s=0.3"]
    (s,) = replay_json(str(cfg), "--out", str(tmp_path), *sets, timeout_s=240)
    assert s["arrived"] == 2 and s["spread_s"] <= 0.10, s
    for uid in (1, 2):
        found = _identified(tmp_path / "ident" / f"uav{uid}.csv")
        assert found, f"UAV {uid} logged no identification"
        course, velocity = found[-1]
        assert 0.28 <= course <= 0.42, (uid, found)  # within 20 % of what the fake flies, not the belief
        assert 0.24 <= velocity <= 0.36, (uid, found)


def test_a_px4_vehicle_hovering_at_its_start_takes_a_flying_start_and_the_team_does_not_go_round(
    tmp_path: Path,
) -> None:
    """The paper's Sim-1 group 3 file, the fakes flying the px4 velocity PID (yaw lag 0.2 s), the
    companions told nothing. Started from the hover at the start poses the team went round
    (ratio 3.18: a UAV still gathering speed turned at full rate with its course far behind
    the nose, missed, looped and raised the deadline 4 s). Now each passes its start pose at
    speed on its heading at the epoch, and the team arrives at the first attempt."""
    cfg = tmp_path / "g3.toml"
    cfg.write_text((ROOT / "mission_configs" / "sim1_group3.toml").read_text())
    sets = ["--set", "plant.model=px4", "--set", "plant.yaw_rate_lag_s=0.2"]
    (s,) = replay_json(str(cfg), "--out", str(tmp_path), *sets, timeout_s=300)
    assert s["arrived"] == 5 and s["spread_s"] <= 0.10 and s["ratio"] <= 1.20, s
    pattern = re.compile(r"at the epoch ([-+.\d]+) m past the start pose, ([-+.\d]+) m to its left, ([.\d]+) m/s")
    for u in range(1, 6):
        text = (tmp_path / "g3" / f"uav{u}.csv").read_text()
        along, left, speed = (float(g) for g in pattern.search(text).groups())
        assert abs(along) <= 0.1 and abs(left) <= 0.05 and abs(speed - 1.0) <= 0.05, (u, along, left, speed)


def test_two_companions_head_on_pass_apart_on_each_others_said_positions(tmp_path: Path) -> None:
    """headon2: two UAVs on one line, nose to nose. Each companion hears the other's position and
    velocity in its signed peer messages and runs the barrier filter (core/cbf.py) on them: both
    turn right, pass at least 2 r_c apart and still arrive together. Without avoidance (the same
    mission in the simulator) they would fly through each other."""
    from companion.config import load
    from sitl.kinematic import run

    src = ROOT / "mission_configs" / "sitl" / "headon2.toml"
    blind = run(load(src, ["avoidance.enabled=false"]), record=False).summary
    assert blind["min_separation_m"] < 0.2  # the test would catch a filter that does nothing
    cfg = tmp_path / "headon2.toml"
    cfg.write_text(src.read_text())
    (s,) = replay_json(str(cfg), "--out", str(tmp_path), timeout_s=240)
    assert s["arrived"] == 2 and s["ok"], s
    assert s["min_separation_m"] >= s["safe_separation_m"] == 1.0, s
    assert s["pairs_closer_than_2rc"] == 0 and s["spread_s"] <= 0.05, s
    for uid in (1, 2):
        text = (tmp_path / "headon2" / f"uav{uid}.csv").read_text()
        assert "avoidance: steering clear" in text and "avoidance: clear after" in text
        assert "avoidance: the filter changed the law's rate on" in text
    assert "closest two UAVs" in (tmp_path / "headon2" / "report.md").read_text()


def test_crossing6_in_sitl_keeps_two_disks_apart_and_arrives_together(tmp_path: Path) -> None:
    """The 6-UAV crossing mission (starts round a circle, targets across it: every path crosses
    others near the middle) flown by six companions and six fakes: all arrive, nobody comes
    closer than 2 r_c, the team still together (issue 13's SITL figure)."""
    cfg = tmp_path / "crossing6.toml"
    cfg.write_text((ROOT / "mission_configs" / "crossing6.toml").read_text())
    (s,) = replay_json(str(cfg), "--out", str(tmp_path), timeout_s=400)
    assert s["arrived"] == 6 and s["ok"], s
    assert s["min_separation_m"] >= s["safe_separation_m"] == 1.0 and s["pairs_closer_than_2rc"] == 0, s
    assert s["spread_s"] <= 0.10 and s["ratio"] <= 1.5, s


def test_sim3_crossing_with_the_barrier_filter_in_sitl_keeps_two_disks_apart(tmp_path: Path) -> None:
    """Four companions whose straight paths meet near the origin at 10 s (two of them 0.5 m off
    it), the barrier filter on, the fakes' default px4 plant unknown to them. Squeezed between
    perpendicular neighbours they turn right together (a roundabout): the pair that came to
    0.435 m when each turned the way that violated its constraints least now keeps 2 r_c."""
    cfg = tmp_path / "sim3_crossing.toml"
    cfg.write_text((ROOT / "mission_configs" / "sim3_crossing.toml").read_text())
    (s,) = replay_json(str(cfg), "--set", "avoidance.method=cbf", "--out", str(tmp_path), timeout_s=300)
    assert s["arrived"] == 4 and s["ok"], s
    assert s["min_separation_m"] >= s["safe_separation_m"] == 1.0 and s["pairs_closer_than_2rc"] == 0, s
    assert s["spread_s"] <= 0.10 and s["ratio"] <= 1.5, s
