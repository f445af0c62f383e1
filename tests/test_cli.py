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
    "min_separation_m",
    "safe_separation_m",
    "pairs_closer_than_2rc",
    "close_pairs",
    "crowded_holds",
    "cause",
    "left_arena",
    "plant",
    "flags",
    "uavs",
}  # every key the README's `--json` paragraph names (and `avoidance` where it is on)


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
        "--set", "flight.connect_timeout_s=2",
    )  # fmt: skip
    assert p.returncode == 1, p.stderr
    waiting = p.stderr.index("waiting for an autopilot heartbeat on udpin://0.0.0.0:14598")
    assert p.stderr.index("no autopilot heartbeat on udpin://0.0.0.0:14598 within 2 s: is PX4") > waiting
    assert "\x1b[" not in p.stdout + p.stderr  # MAVSDK's console colours stay out of log files
    line = next(ln for ln in p.stderr.splitlines() if "waiting for an autopilot" in ln)
    assert " INFO " in line  # a normal step is INFO; the unsigned-messages warning before it is WARNING
    assert any(" WARNING " in ln and 'comms.auth = "none"' in ln for ln in p.stderr.splitlines())


def test_fly_warns_at_start_when_the_targets_leave_no_room_to_hold() -> None:
    """The simulators append this to a stalled team's cause; on the UAV it is said before the
    flight, where it can still be changed."""
    p = companion(
        "fly", "--config", str(CONFIGS / "sim1_group3.toml"), "--uav", "1", "--connect", "udpin://0.0.0.0:14597",
        "--no-multicast", "--zenoh-listen", "tcp/127.0.0.1:17697", "--set", 'comms.auth="none"',
        "--set", "flight.connect_timeout_s=1", "--set", "avoidance.enabled=true", "--set", 'avoidance.method="cbf"',
    )  # fmt: skip
    assert p.returncode == 1, p.stderr
    line = next(ln for ln in p.stderr.splitlines() if "too close for both holding circles" in ln)
    assert " WARNING " in line and "closest: UAVs 1 and 2, 3.00 m apart where 5.60 m keeps them clear" in line
    assert p.stderr.index("holding circles") < p.stderr.index("waiting for an autopilot heartbeat")


def test_a_failed_sim_still_writes_its_report_plots_and_json(tmp_path: Path) -> None:
    p = companion("sim", str(CONFIGS / "table1_set1.toml"), "--set", "sim.t_max_s=5", "--plots", str(tmp_path))
    assert p.returncode == 1
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["ok"] is False and s["cause"].startswith("UAV 1: no arrival by sim.t_max_s = 5 s")
    report = (tmp_path / "report.md").read_text()
    assert f"FAILED: {s['cause']}" in report and "no arrival by" in report
    assert (tmp_path / "trajectories.png").stat().st_size > 10_000


def test_sim_writes_each_uavs_flight_log_that_the_companions_readers_read(tmp_path: Path) -> None:
    """``--logs``: the kinematic run logged as the companion logs a flight (one schema): a row a
    control tick, the end as a state change; the readers and ``companion plot`` take them."""
    from companion.io.flightlog import header_problem, outcome, read_events, read_ticks

    p = companion("sim", str(CONFIGS / "table1_set2.toml"), "--json", "--logs", str(tmp_path / "ok"))
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert s["logs"] == [str(tmp_path / "ok" / f"uav{u['id']}.csv") for u in s["uavs"]]
    for u, log in zip(s["uavs"], s["logs"], strict=True):
        assert header_problem(log) is None
        ticks = read_ticks(log)
        assert len(ticks["t_flight_s"]) > 500 and (ticks["uav"] == u["id"]).all()
        assert abs(ticks["t_flight_s"][-1] - u["t_arrive_s"]) < 0.03  # ticks until it arrived (50 Hz)
        assert ticks["r_m"][-1] < 0.05 and ticks["r_m"][0] > 1.0
        end = outcome(log)
        assert end.arrived and end.state == "arrived"
        assert abs(read_events(log)[-1].t_epoch_s - u["t_arrive_s"]) < 1e-6
    p = companion("plot", *s["logs"], "--out", str(tmp_path / "plots"))
    assert p.returncode == 0 and (tmp_path / "plots" / "trajectories.png").exists(), p.stderr

    p = companion("sim", str(CONFIGS / "table1_set2.toml"), "--set", "sim.t_max_s=2", "--logs", str(tmp_path / "no"))
    assert p.returncode == 1
    assert "\n  why: UAV 1: no arrival by sim.t_max_s = 2 s" in p.stdout, p.stdout  # the one line, on screen
    assert "closest pair " in p.stdout and "(2 r_c = 1 m): 0 pairs closer" in p.stdout, p.stdout
    assert "avoidance" not in p.stdout  # off in table1_set2: nothing to say
    end = outcome(tmp_path / "no" / "uav1.csv")
    assert not end.arrived and end.state == "abort" and end.reason == "no arrival by sim.t_max_s = 2 s"

    big = ["--set", "generator.n=201", "--logs", str(tmp_path / "big")]
    p = companion("sim", str(CONFIGS / "sim2_random50.toml"), *big)
    assert p.returncode == 2 and "at most 200 UAVs" in p.stderr and "Traceback" not in p.stderr


def test_an_avoidance_run_says_how_much_the_filter_flew() -> None:
    """crossing6 (avoidance on): the filter overrides the law for part of the flight, and says so,
    in the JSON and on screen; the figures are consistent (a share of the UAV-seconds flown)."""
    p = companion("sim", str(CONFIGS / "crossing6.toml"), "--json")
    s = json.loads(p.stdout)
    av = s["avoidance"]
    assert av["method"] == "cbf" and 0.0 < av["steered_s"] < av["flown_s"], av
    # each of the six flew until the team arrived (together: t* to the last arrival)
    assert 6 * s["t_first_s"] - 0.5 < av["flown_s"] < 6 * s["t_last_s"] + 0.5 and av["infeasible_ticks"] >= 0, av
    human = companion("sim", str(CONFIGS / "crossing6.toml")).stdout
    assert f"avoidance cbf: steered {av['steered_s']:.1f} of {av['flown_s']:.1f} UAV-seconds flown" in human, human


def test_bench_prints_figures() -> None:
    p = companion("bench", "--quick")
    assert p.returncode == 0, p.stderr
    assert "evals/s" in p.stdout and "robot-steps/s" in p.stdout and "us" in p.stdout
    assert "avoidance filter, one UAV's tick" in p.stdout and "crossing6  (avoidance on" in p.stdout


def test_every_command_explains_itself_with_examples_and_exit_status() -> None:
    from companion.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    names = [n for n in sub.choices if n != "fake-px4"]  # (its flags and help are the fake's own)
    for name in names:
        p = companion(name, "--help")
        assert p.returncode == 0, (name, p.stderr)
        assert "examples:" in p.stdout and "exit status:" in p.stdout, name
        if "--set" in p.stdout:
            assert "override one config value" in p.stdout, name
    fake = companion("fake-px4", "--help")
    assert fake.returncode == 0 and "--instance" in fake.stdout and "--vision" in fake.stdout
    replay = companion("replay", "--help").stdout
    assert "kill_one" in replay and "mocap_dropout" in replay  # the fault names


def test_a_mission_is_given_positionally_or_as_config_everywhere(tmp_path: Path) -> None:
    m = str(CONFIGS / "table1_set2.toml")
    short = ["--set", "sim.t_max_s=0.5", "--json"]  # (the same mission either way: no need to fly it through)
    a, b = companion("sim", m, *short), companion("sim", "--config", m, *short)
    assert a.returncode == b.returncode == 1, a.stderr + b.stderr  # not arrived by then: not ok
    assert json.loads(a.stdout)["mission"] == json.loads(b.stdout)["mission"] == "table1_set2"
    assert companion("keys", "--config", m, "--out", str(tmp_path / "k")).returncode == 0
    p = companion("fly", "--uav", "1")
    assert p.returncode == 2 and "which mission" in p.stderr
    p = companion("sim", m, "--config", str(CONFIGS / "table1_set1.toml"))
    assert p.returncode == 2 and "two missions" in p.stderr


def test_the_flight_program_never_imports_the_harness_and_the_core_no_adapter() -> None:
    """`companion fly` (and the mocap bridge) load no `sitl` module; `companion/core` imports no I/O."""
    code = (
        "import sys, companion.cli as c, companion.node, companion.io.mocap_bridge;"
        "c.build_parser().parse_args(['fly', 'm.toml', '--uav', '1']);"
        "print(sorted(m for m in sys.modules if m == 'sitl' or m.startswith('sitl.')))"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stdout.strip() == "[]", p.stdout + p.stderr
    import ast

    core = Path(__file__).resolve().parents[1] / "companion" / "core"
    banned = ("companion.io", "sitl", "mavsdk", "zenoh", "asyncio", "socket", "companion.node")
    for path in core.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            mods += [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            assert not any(m == b or m.startswith(b + ".") for m in mods for b in banned), (path.name, mods)


def test_shipped_missions_are_listed_and_found_by_name() -> None:
    listing = companion("sim", "--list")
    assert listing.returncode == 0 and "sim1_group2.toml" in listing.stdout and "sitl/ring5.toml" in listing.stdout
    by_name = companion("sim", "table1_set2", "--json")
    assert by_name.returncode == 0 and json.loads(by_name.stdout)["mission"] == "table1_set2"
    missing = companion("sim", "no_such_mission")
    assert missing.returncode == 2 and "companion sim --list" in missing.stderr


def test_replay_of_several_missions_flies_them_all_and_names_the_failed() -> None:
    """A failed mission does not stop the others; the last line names every one that failed."""
    one, two = str(CONFIGS / "table1_set1.toml"), str(CONFIGS / "sim1_group3.toml")
    p = companion("replay", one, two, "--engine", "kinematic", "--json", "--set", "sim.t_max_s=8")
    assert p.returncode == 1
    rows = [json.loads(line) for line in p.stdout.splitlines()]
    assert [r["mission"] for r in rows] == ["table1_set1", "sim1_group3"]
    assert not rows[0]["ok"] and rows[1]["ok"]  # set 1 needs 16 s; group 3 arrives in about 5 s
    assert p.stderr.strip().splitlines()[-1] == "companion replay: 1 of 2 missions failed: table1_set1"
