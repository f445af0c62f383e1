"""Reading a mission: TOML into the schema's dataclasses, every value checked, every problem one
:class:`ConfigError` line naming the field (``uav[2].speed_m_s: must be > 0, got -1``). Unknown
keys are errors too: a typo must not silently fall back to a default.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

from companion.config.generate import generate_uavs
from companion.config.schema import (
    AUTH_MODES,
    AVOIDANCE_METHODS,
    GRAPHS,
    LAW_NAMES,
    MOCAP_AXES,
    PLANT_MODELS,
    SECTIONS,
    ConfigError,
    Generator,
    MissionConfig,
    Uav,
    require_positive,
)

# ---- parsing -------------------------------------------------------------------------------


def _check_number(where: str, value: Any, kind: type) -> Any:
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: must be true or false, got {value!r}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: must be an integer, got {value!r}")
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{where}: must be finite, got {value!r}")
        return float(value)
    if kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: must be a string, got {value!r}")
        return value
    raise AssertionError(kind)


_TYPES = {"float": float, "int": int, "bool": bool, "str": str, "float | None": float}


def _build(cls: type, table: Any, where: str) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: must be a table, got {table!r}")
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise ConfigError(f"{where}.{unknown[0]}: unknown key (known: {', '.join(sorted(known))})")
    kwargs = {}
    for name, f in known.items():
        if name not in table:
            continue
        ftype = f.type if isinstance(f.type, str) else f.type.__name__
        value = table[name]
        if name == "edges":
            kwargs[name] = _edges(value, f"{where}.edges")
            continue
        kwargs[name] = _check_number(f"{where}.{name}", value, _TYPES[ftype])
    try:
        return cls(**kwargs)
    except TypeError as exc:  # a required field is missing
        missing = [n for n, f in known.items() if n not in kwargs and _required(f)]
        raise ConfigError(f"{where}.{missing[0] if missing else '?'}: missing required field") from exc


def _required(f: Any) -> bool:
    from dataclasses import MISSING

    return f.default is MISSING and f.default_factory is MISSING


def _edges(value: Any, where: str) -> tuple[tuple[int, int], ...]:
    if not isinstance(value, list):
        raise ConfigError(f"{where}: must be a list of [id, id] pairs")
    out = []
    for k, e in enumerate(value):
        if not (isinstance(e, list) and len(e) == 2 and all(isinstance(x, int) and not isinstance(x, bool) for x in e)):
            raise ConfigError(f"{where}[{k}]: must be a pair of UAV ids, got {e!r}")
        out.append((e[0], e[1]))
    return tuple(out)


def _bounds(cfg: MissionConfig) -> None:
    """Every key's lower bound, from its definition (``doc``/``knob`` metadata), in every section."""
    for section, cls in SECTIONS:
        values = getattr(cfg, section)
        for f in fields(cls):
            low, value = f.metadata.get("low"), getattr(values, f.name)
            if low is None or value is None:
                continue
            strict = f.metadata.get("strict", False)
            if (value <= low) if strict else (value < low):
                raise ConfigError(f"{section}.{f.name}: must be {'>' if strict else '>='} {low:g}, got {value!r}")


def _validate(cfg: MissionConfig) -> None:
    c, k, s, a = cfg.control, cfg.comms, cfg.sim, cfg.avoidance
    _bounds(cfg)
    if c.law not in LAW_NAMES:
        raise ConfigError(f"control.law: unknown law {c.law!r} (choose from {', '.join(LAW_NAMES)})")
    if c.sync_leave_s < c.sync_enter_s:
        raise ConfigError("control.sync_leave_s: must be >= control.sync_enter_s")
    if k.graph not in GRAPHS:
        raise ConfigError(f"comms.graph: unknown graph {k.graph!r} (choose from {', '.join(GRAPHS)})")
    if k.graph == "edges" and not k.edges:
        raise ConfigError("comms.edges: graph = 'edges' needs a non-empty edge list")
    for name in ("loss", "shim_loss"):
        if not 0.0 <= getattr(k, name) < 1.0:
            raise ConfigError(f"comms.{name}: must be in [0, 1), got {getattr(k, name)!r}")
    if k.auth not in AUTH_MODES:
        raise ConfigError(f"comms.auth: unknown mode {k.auth!r} (choose from {', '.join(AUTH_MODES)})")
    pl = cfg.plant
    if pl.model not in PLANT_MODELS:
        raise ConfigError(f"plant.model: unknown model {pl.model!r} (choose from {', '.join(PLANT_MODELS)})")
    if c.rate_hz > 0 and 1.0 / c.rate_hz < s.dt_s * (1 - 1e-9):
        raise ConfigError(f"control.rate_hz: period {1.0 / c.rate_hz} s is shorter than sim.dt_s {s.dt_s}")
    f = cfg.flight
    if f.pose_lost_s < f.pose_timeout_s:
        raise ConfigError("flight.pose_lost_s: must be >= flight.pose_timeout_s")
    if not 1024 <= f.zenoh_port_base <= 65000:
        raise ConfigError(f"flight.zenoh_port_base: must be in 1024..65000, got {f.zenoh_port_base}")
    if a.method not in AVOIDANCE_METHODS:
        raise ConfigError(f"avoidance.method: unknown {a.method!r} (choose from {', '.join(AVOIDANCE_METHODS)})")
    mc = cfg.mocap
    if mc.axes not in MOCAP_AXES:
        raise ConfigError(f"mocap.axes: unknown convention {mc.axes!r} (choose from {', '.join(MOCAP_AXES)})")
    if not cfg.uavs:
        raise ConfigError("uav: at least one [[uav]] (or a [generator]) is required")
    seen: set[int] = set()
    for i, u in enumerate(cfg.uavs):
        if u.id in seen:
            raise ConfigError(f"uav[{i}].id: duplicate id {u.id}")
        seen.add(u.id)
        if u.id < 0:
            raise ConfigError(f"uav[{i}].id: must be >= 0, got {u.id}")
        require_positive(f"uav[{i}].speed_m_s", u.speed_m_s)
        require_positive(f"uav[{i}].max_yaw_rate_rad_s", u.max_yaw_rate_rad_s)
    _targets_apart(cfg)
    owner: dict[str, int] = {}
    for i, u in enumerate(cfg.uavs):
        first = owner.setdefault(u.body_name, u.id)
        if first != u.id:
            raise ConfigError(f"uav[{i}].mocap_body: {u.body_name!r} is also UAV {first}'s body")
    box = cfg.arena_box()
    if box is not None:
        if not (box.x_min_m < box.x_max_m and box.y_min_m < box.y_max_m and box.z_max_m > 0):
            raise ConfigError("arena: needs x_min_m < x_max_m, y_min_m < y_max_m and z_max_m > 0")
        for i, (x, y) in enumerate(cfg.runup_bounds()):
            if not box.contains(x, y):
                raise ConfigError(
                    f"uav[{i}]: its flying start hovers behind its start pose at ({x:.2f}, {y:.2f}), outside the"
                    " arena: widen the arena or shorten flight.runup_s"
                )
    if k.graph == "edges":
        for j, (a_id, b_id) in enumerate(k.edges):
            for x in (a_id, b_id):
                if x not in seen:
                    raise ConfigError(f"comms.edges[{j}]: unknown UAV id {x}")
            if a_id == b_id:
                raise ConfigError(f"comms.edges[{j}]: an edge joins two different UAVs")


def _targets_apart(cfg: MissionConfig) -> None:
    """With avoidance on, no two targets closer than the filter keeps two UAVs apart.

    The team arrives together, so two such targets are occupied at the same instant: the filter
    (``2 r_c + margin_m``; the paper's rule, 2 r_c) holds each UAV off the other's, neither
    arrives, and the deadline recedes until the flight ends `not converging`. That is a mission
    that cannot be flown, and it is said before take-off. Starts are not checked: a team may
    take off closer and part (the separation figure says so)."""
    a = cfg.avoidance
    if not a.enabled or len(cfg.uavs) < 2:
        return
    import numpy as np

    from companion.core.metrics import close_pairs

    keep_m = a.keep_m()
    tx = np.array([u.target_x_m for u in cfg.uavs])
    ty = np.array([u.target_y_m for u in cfg.uavs])
    i, j, d = close_pairs(tx, ty, keep_m - 1e-6)  # (exactly that far: they only touch)
    if i.size:
        k = int(np.argmin(d))
        lo, hi = sorted((int(i[k]), int(j[k])))
        u, w = cfg.uavs[lo], cfg.uavs[hi]
        where = "generator" if cfg.generator is not None else f"uav[{hi}].target_x_m"
        raise ConfigError(
            f"{where}: UAV {u.id}'s and UAV {w.id}'s targets are {float(d[k]):.2f} m apart, closer"
            f" than the {keep_m:g} m avoidance keeps between two UAVs (2 r_c"
            + (" + margin_m" if a.method == "cbf" else "")
            + "): arriving together, neither could; move a target or set avoidance.enabled = false"
            + (f" ({i.size} such pairs)" if i.size > 1 else "")
        )


def from_dict(data: dict[str, Any], source: str = "<memory>") -> MissionConfig:
    """Build and validate a config from a parsed TOML document."""
    if not isinstance(data, dict):
        raise ConfigError("config: the document must be a TOML table")
    allowed = {name for name, _ in SECTIONS} | {"generator", "uav"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(f"{unknown[0]}: unknown section (known: {', '.join(sorted(allowed))})")
    parts: dict[str, Any] = {}
    for name, cls in SECTIONS:
        parts[name] = _build(cls, data.get(name, {}), name)
    uav_list = data.get("uav", [])
    if not isinstance(uav_list, list):
        raise ConfigError("uav: must be an array of tables ([[uav]])")
    uavs = tuple(_build(Uav, u, f"uav[{i}]") for i, u in enumerate(uav_list))
    gen = None
    if "generator" in data:
        gen = _build(Generator, data["generator"], "generator")
        if uavs:
            raise ConfigError("generator: give either [[uav]] tables or a [generator], not both")
        uavs = generate_uavs(gen, parts["sim"].seed)
    cfg = MissionConfig(**parts, generator=gen, uavs=uavs, source=source)
    _validate(cfg)
    if gen is None:  # a hand-written start inside its own arrival disc is a typo, not a mission
        for i, u in enumerate(cfg.uavs):
            d = math.hypot(u.target_x_m - u.x_m, u.target_y_m - u.y_m)
            if d <= cfg.mission.arrival_radius_m:
                raise ConfigError(
                    f"uav[{i}].target_x_m: UAV {u.id}'s target is its start ({d:.3f} m apart, inside the"
                    f" arrival radius {cfg.mission.arrival_radius_m:g} m): nothing to fly"
                )
    return cfg


def parse_override(text: str) -> tuple[str, str, Any]:
    """``section.key=value`` with a TOML value (bare words are taken as strings)."""
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise ConfigError(f"--set {text!r}: expected section.key=value")
    path, raw = text.split("=", 1)
    section, key = path.strip().split(".", 1)
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return section, key, value


def read_toml(p: Path, missing: str) -> dict[str, Any]:
    """A TOML file's table, or a :class:`ConfigError` naming the file (``missing``: what to say if absent)."""
    try:
        return tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{p}: {missing}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None


def load(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> MissionConfig:
    """Read, apply ``--set`` overrides, validate."""
    p = Path(path)
    data = read_toml(p, "no such config file (the shipped missions: `companion sim --list`)")
    for text in overrides:
        section, key, value = parse_override(text)
        if section == "uav":
            raise ConfigError(f"--set {text!r}: per-UAV fields cannot be overridden, edit the file")
        data.setdefault(section, {})
        if not isinstance(data[section], dict):
            raise ConfigError(f"--set {text!r}: {section} is not a table")
        data[section][key] = value
    return from_dict(data, source=str(p))


def with_overrides(cfg: MissionConfig, **sections: dict[str, Any]) -> MissionConfig:
    """A copy with some section fields replaced (validated again)."""
    parts = {name: replace(getattr(cfg, name), **vals) for name, vals in sections.items()}
    out = replace(cfg, **parts)
    _validate(out)
    return out
