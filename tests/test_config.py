"""Mission config: every entry point's one format; bad input is one line naming the field."""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.cli import main
from companion.config import ConfigError, from_dict, load

CONFIGS = Path(__file__).resolve().parents[1] / "mission_configs"
BASE = tomllib.loads((CONFIGS / "table1_set1.toml").read_text())


@pytest.mark.parametrize("path", sorted(CONFIGS.rglob("*.toml")), ids=lambda p: str(p.relative_to(CONFIGS)))
def test_every_shipped_config_loads(path: Path) -> None:
    cfg = load(path)
    assert cfg.n >= 2 and cfg.mission.name == path.stem


def test_sitl_missions_are_the_papers_plus_the_quadrotor_response() -> None:
    from sitl.make_sitl_missions import SOURCES, ring5, ring10, sitl_text

    for name in SOURCES:
        assert (CONFIGS / "sitl" / f"{name}.toml").read_text() == sitl_text(name)  # regenerated, in sync
        paper, sitl = load(CONFIGS / f"{name}.toml"), load(CONFIGS / "sitl" / f"{name}.toml")
        assert paper.uavs == sitl.uavs and sitl.vehicle.yaw_rate_lag_s == 0.2
    assert (CONFIGS / "ring10.toml").read_text() == ring10()
    assert load(CONFIGS / "ring10.toml").n == 10
    assert (CONFIGS / "sitl" / "ring5.toml").read_text() == ring5()


def mutate(fn) -> dict:
    d = copy.deepcopy(BASE)
    fn(d)
    return d


BAD = [
    ("missing field", lambda d: d["uav"][1].pop("speed_m_s"), "uav[1].speed_m_s"),
    ("wrong type", lambda d: d["uav"][0].__setitem__("x_m", "twelve"), "uav[0].x_m"),
    ("nan", lambda d: d["uav"][0].__setitem__("theta_rad", math.nan), "uav[0].theta_rad"),
    ("inf", lambda d: d["comms"].__setitem__("delay_s", math.inf), "comms.delay_s"),
    ("speed <= 0", lambda d: d["uav"][1].__setitem__("speed_m_s", 0.0), "uav[1].speed_m_s"),
    ("negative yaw rate", lambda d: d["uav"][0].__setitem__("max_yaw_rate_rad_s", -1.0), "uav[0].max_yaw_rate_rad_s"),
    ("duplicate id", lambda d: d["uav"][1].__setitem__("id", 1), "uav[1].id"),
    ("unknown law", lambda d: d["control"].__setitem__("law", "magic"), "control.law"),
    ("unknown key", lambda d: d["control"].__setitem__("k_thetta", 3.0), "control.k_thetta"),
    ("unknown section", lambda d: d.__setitem__("radio", {}), "radio"),
    ("loss out of range", lambda d: d["comms"].__setitem__("loss", 1.5), "comms.loss"),
    ("bool for number", lambda d: d["sim"].__setitem__("dt_s", True), "sim.dt_s"),
    ("unknown graph", lambda d: d["comms"].__setitem__("graph", "star"), "comms.graph"),
    ("bad edge id", lambda d: d["comms"].update(graph="edges", edges=[[1, 7]]), "comms.edges[0]"),
    (
        "target at the start",
        lambda d: d["uav"][0].update(target_x_m=d["uav"][0]["x_m"], target_y_m=d["uav"][0]["y_m"]),
        "uav[0].target_x_m",
    ),  # fmt: skip
    ("unknown mocap axes", lambda d: d.__setitem__("mocap", {"axes": "x_up"}), "mocap.axes"),
    ("same mocap body", lambda d: [u.__setitem__("mocap_body", "cf1") for u in d["uav"]], "uav[1].mocap_body"),
    ("targets inside avoidance's berth", lambda d: _close_targets(d, True), "uav[1].target_x_m"),
]


def _close_targets(d: dict, avoid: bool) -> None:
    """UAV 2's target 0.6 m from UAV 1's: with avoidance on (1.1 m kept), neither could arrive."""
    d["uav"][1].update(target_x_m=d["uav"][0]["target_x_m"] + 0.6, target_y_m=d["uav"][0]["target_y_m"])
    d["avoidance"] = {"enabled": avoid, "method": "cbf"}


def test_close_targets_are_refused_only_with_avoidance_on() -> None:
    """The message names both UAVs, their distance and the berth; without avoidance they may share."""
    with pytest.raises(ConfigError) as exc:
        from_dict(mutate(lambda d: _close_targets(d, True)))
    assert "UAV 1's and UAV 2's targets are 0.60 m apart, closer than the 1.1 m" in str(exc.value)
    assert from_dict(mutate(lambda d: _close_targets(d, False))).n == 2


@pytest.mark.parametrize("label,fn,field", BAD, ids=[b[0] for b in BAD])
def test_bad_config_names_the_field(label: str, fn, field: str) -> None:
    with pytest.raises(ConfigError) as exc:
        from_dict(mutate(fn))
    msg = str(exc.value)
    assert msg.startswith(field) and "\n" not in msg


def test_cli_exit_2_with_one_line_on_stderr(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    bad = (CONFIGS / "table1_set1.toml").read_text().replace("speed_m_s = 0.8", "speed_m_s = -0.8")
    p = tmp_path / "bad.toml"
    p.write_text(bad)
    assert main(["sim", str(p), "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "uav[0].speed_m_s" in err[0]
    assert main(["sim", str(tmp_path / "missing.toml")]) == 2
    assert main(["sim", str(CONFIGS / "table1_set1.toml"), "--set", "control.law=fast"]) == 2
    assert main(["sim", str(CONFIGS / "table1_set1.toml"), "--set", "nodot"]) == 2


def test_overrides_and_generator() -> None:
    cfg = load(CONFIGS / "sim2_random50.toml", ["sim.seed=7", "generator.n=12", "comms.graph=complete"])
    assert cfg.n == 12 and len(cfg.edge_list()) == 12 * 11 // 2
    again = load(CONFIGS / "sim2_random50.toml", ["sim.seed=7", "generator.n=12"])
    assert [u.x_m for u in cfg.uavs] == [u.x_m for u in again.uavs]  # seeded
    assert load(CONFIGS / "sim1_group1.toml").neighbours(0) == [1, 4]  # ring


SECTIONS = {
    "mission": ["arrival_radius_m", "spread_tolerance_s", "altitude_m", "name"],
    "control": ["law", "k_theta", "rate_hz", "margin_s"],
    "comms": ["graph", "delay_s", "loss", "jitter_s"],
    "plant": ["yaw_rate_lag_s", "pose_noise_m", "model"],
    "vehicle": ["yaw_rate_lag_s", "dead_time_s"],
    "sim": ["dt_s", "t_max_s", "seed"],
}
VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-5, 5),
    st.booleans(),
    st.text(max_size=5),
    st.lists(st.integers(), max_size=2),
)


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.tuples(st.sampled_from(sorted(SECTIONS)), st.integers(0, 3), VALUES), min_size=1, max_size=4),
    st.lists(
        st.tuples(st.integers(0, 1), st.sampled_from(["x_m", "speed_m_s", "id", "max_yaw_rate_rad_s"]), VALUES),
        max_size=2,
    ),
)
def test_random_configs_load_or_fail_with_one_line(edits, uav_edits) -> None:
    d = copy.deepcopy(BASE)
    for section, k, value in edits:
        keys = SECTIONS[section]
        d.setdefault(section, {})[keys[k % len(keys)]] = value
    for i, key, value in uav_edits:
        d["uav"][i][key] = value
    try:
        cfg = from_dict(d)
    except ConfigError as exc:
        msg = str(exc)
        assert "\n" not in msg and ":" in msg
        head = msg.split(":", 1)[0]
        assert head.split(".")[0].split("[")[0] in {*SECTIONS, "uav", "config"}
    else:
        assert cfg.n == 2 and all(math.isfinite(u.speed_m_s) and u.speed_m_s > 0 for u in cfg.uavs)


@settings(max_examples=100, deadline=None)
@given(st.text(max_size=200), st.integers(0, 400))
def test_fuzzed_toml_files_exit_2_with_one_line(tmp_path_factory, junk: str, cut: int) -> None:
    """Garbage or truncated mission files through the real CLI: exit 2, one line naming the field."""
    import contextlib
    import io

    from companion.cli import main

    text = (CONFIGS / "table1_set1.toml").read_text()
    p = tmp_path_factory.mktemp("fuzz") / "m.toml"
    p.write_text(text[: cut * 4] + junk)
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main(["sim", str(p), "--set", "sim.t_max_s=1"])
    assert rc in (0, 1, 2)
    if rc == 2:
        lines = err.getvalue().strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("companion: config error: "), lines


def test_each_control_knob_is_defined_once_and_its_readme_row_is_made_from_it() -> None:
    """[control] is the law's own knobs (LawTuning) plus three; law_config copies them all."""
    from dataclasses import fields

    from companion.config import Control, knob_table, law_config
    from companion.core.law import LawTuning

    cfg = from_dict(mutate(lambda d: d["control"].update(unlock_s=2.5, k_theta=40.0)))
    lc = law_config(cfg)
    assert all(getattr(lc, f.name) == getattr(cfg.control, f.name) for f in fields(LawTuning))
    assert lc.unlock_s == 2.5 and lc.k_theta == 40.0  # a knob reaches the law without a copy by hand
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    missing = [row for row in knob_table(Control, "control") if row not in readme]
    assert not missing, f"README's [control] rows are stale; regenerate with companion.config.knob_table: {missing}"


def test_the_readme_config_table_is_made_from_every_sections_definitions() -> None:
    """Every key of every section, its default and its line, as the code defines them: README's
    table is ``companion.config.config_table()`` (a key added, renamed or re-defaulted fails here)."""
    from dataclasses import fields

    from companion.config import SECTIONS, Generator, config_table

    table = "\n".join(config_table())
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert table in readme, "README's config table is stale; regenerate it with companion.config.config_table()"
    undocumented = [
        f"{name}.{f.name}"
        for name, cls in (*SECTIONS, ("generator", Generator))
        for f in fields(cls)
        if not f.metadata.get("doc")
    ]
    assert not undocumented, undocumented
    with pytest.raises(ConfigError, match="unknown section"):
        from_dict(mutate(lambda d: d.update(nonsense={})))
    with pytest.raises(ConfigError, match="control.loiter_radius_rho: must be >= 2.2"):
        from_dict(mutate(lambda d: d["control"].update(loiter_radius_rho=2.0)))
    with pytest.raises(ConfigError, match="control.k_theta: must be > 0"):
        from_dict(mutate(lambda d: d["control"].update(k_theta=0.0)))


def _bounded_keys() -> list[tuple[str, str, float, bool]]:
    from dataclasses import fields

    from companion.config import SECTIONS

    out = []
    for section, cls in SECTIONS:
        for f in fields(cls):
            low = f.metadata.get("low")
            if low is not None and f.type in ("float", "int", "float | None", float, int):
                out.append((section, f.name, low, bool(f.metadata.get("strict"))))
    return out


@pytest.mark.parametrize("section,key,low,strict", _bounded_keys())
def test_every_bounded_key_refuses_a_value_past_its_bound(section: str, key: str, low: float, strict: bool) -> None:
    """One bound per key, defined with the key (``doc``/``knob``), checked for every section: the
    value just past it is refused with the key's name; the bound itself only when strict."""
    path = Path(__file__).resolve().parents[1] / "mission_configs" / "table1_set1.toml"
    bad = low if strict else low - 1
    with pytest.raises(ConfigError, match=rf"{section}\.{key}: must be"):
        load(path, [f"{section}.{key}={bad}"])
