"""Mission config: one TOML format for every entry point (sim, fly, replay).

Parsed with stdlib ``tomllib`` into frozen dataclasses. Every problem is a :class:`ConfigError`
whose one-line message names the field (``uav[2].speed_m_s: must be > 0, got -1``). Unknown keys
are errors too: a typo must not silently fall back to a default.

World frame is ENU (x east, y north), theta counter-clockwise from east, in radians.
UAVs come from an explicit ``[[uav]]`` list, or from a seeded ``[generator]`` (random disc).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import MISSING, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from companion.core.cbf import CbfConfig
from companion.core.ident import IdentConfig
from companion.core.law import LawConfig, LawTuning, knob
from companion.core.mocap_frame import FrameMap
from companion.core.pose_screen import ScreenConfig
from companion.core.velocity_ident import VelocityIdentConfig

GRAPHS = ("ring", "chain", "complete", "edges")
PLANT_MODELS = ("first_order", "px4")
LAW_NAMES = ("paper", "robust")


class ConfigError(ValueError):
    """A mission config problem, one line, naming the field."""


def doc(default: Any, text: str, low: float | None = None, strict: bool = False) -> Any:
    """A config key's default, the line that documents it (README's table is made from it) and its
    lower bound (``strict``: the bound itself refused; None: no bound, or a None value unchecked)."""
    return knob(default, text, low=low, strict=strict)


@dataclass(frozen=True)
class Mission:
    name: str = doc("mission", "label in reports and the Zenoh keys")
    altitude_m: float = doc(1.0, "flight altitude (SITL and flight)", low=0.0, strict=True)
    arrival_radius_m: float = doc(0.05, "R: a UAV within R of its target has arrived", low=0.0, strict=True)
    spread_tolerance_s: float = doc(0.1, "`ok` needs `spread_s` at most this", low=0.0, strict=True)


@dataclass(frozen=True)
class Control(LawTuning):
    """``[control]``: the laws' knobs (:class:`companion.core.law.LawTuning`, each defined there
    once) and how the law is run."""

    law: str = knob("robust", '`"robust"` or `"paper"`', low=None)
    rate_hz: float = knob(50.0, "control rate; 0: the law runs every simulator step")
    identify: bool = knob(
        True, "identify the turn response in flight (false: fly on the `[vehicle]` belief alone)", low=None
    )
    speed_hold_s: float = knob(
        1.0, "hold the measured ground speed at the UAV's speed: integral time of the forward-speed trim (0: off)"
    )
    speed_trim_max: float = knob(0.3, "the speed trim's limit, a fraction of the speed")


@dataclass(frozen=True)
class Comms:
    """Who talks to whom, how the messages are authenticated (companion.auth), and the
    simulated links (the simulator) or the fault shim (``companion fly``'s peer adapter)."""

    graph: str = doc("ring", "`ring`, `chain`, `complete` or `edges`")
    edges: tuple[tuple[int, int], ...] = doc((), 'with `graph = "edges"`: `[[id, id], ...]` (undirected)')
    delay_s: float = doc(0.0, "simulator: per-link delay", low=0.0)
    jitter_s: float = doc(0.0, "simulator: extra uniform delay", low=0.0)
    loss: float = doc(0.0, "simulator: drop probability")
    peer_timeout_s: float = doc(1.0, "a neighbour silent this long leaves the max", low=0.0, strict=True)
    max_plausible_s: float = doc(600.0, "no peer can make the team wait longer", low=0.0, strict=True)
    auth: str = doc("ed25519", 'sign and verify every peer and mocap message; `"none"`: unsigned (says so in the log)')
    keys_dir: str = doc(
        "", "the team's key directory (`companion keys`), relative to the mission file; `fly --keys` wins"
    )
    shim_delay_s: float = doc(0.0, "fault injection in `fly`'s peer adapter (SITL, tests): inbound delay", low=0.0)
    shim_jitter_s: float = doc(0.0, "... uniform jitter on top", low=0.0)
    shim_loss: float = doc(0.0, "... loss probability")


@dataclass(frozen=True)
class Vehicle:
    """What the team *believes* about its vehicles' turn response: the prior of the identification.

    Optional. Absent (or a key unset) the companion starts from ``DEFAULT_BELIEF_LAG_S`` and
    identifies the response in flight (:mod:`companion.core.ident`); it never assumes an ideal
    vehicle. The velocity loop's lag is identified too (:mod:`companion.core.velocity_ident`,
    seeded by ``velocity_lag_s``) and led away in the setpoint (:mod:`companion.core.setpoint`),
    so the course lag the prior stands for is the yaw loop's.
    """

    yaw_rate_lag_s: float | None = doc(
        None, "the team's *belief* (optional): the prior of the course identification; unset: 0.3 s", low=0.0
    )
    velocity_lag_s: float | None = doc(
        None, "belief: the velocity loop's lag (the setpoint's lead starts from it)", low=0.0
    )
    dead_time_s: float | None = doc(None, "belief: the course response's dead time", low=0.0)

    def velocity_prior_s(self) -> float:
        """The velocity-loop lag the identification (and the setpoint's lead) starts from."""
        return DEFAULT_VELOCITY_LAG_S if self.velocity_lag_s is None else self.velocity_lag_s

    def prior_lag_s(self) -> float:
        """The course lag the identification starts from: the lead takes the velocity loop away,
        so what is left is the yaw loop's."""
        if self.yaw_rate_lag_s is None:
            return DEFAULT_BELIEF_LAG_S if self.velocity_lag_s is None else 0.0
        return self.yaw_rate_lag_s


DEFAULT_BELIEF_LAG_S = 0.3  # a multicopter's course lag when nobody says otherwise
DEFAULT_VELOCITY_LAG_S = 0.0  # ... and no lead until the velocity loop is measured (then the lead is what it found)


@dataclass(frozen=True)
class Plant:
    """What the simulators fly (the kinematic simulator and the fake PX4); never read by the companion.

    ``model = "first_order"`` (default): first-order velocity and yaw-rate lags, 0.2 s each, a
    quadrotor's order of magnitude (both 0: the paper's unicycle). ``"px4"``: PX4's velocity PID
    with its default gains, the tilt limit on its acceleration, a tilt lag, a yaw-rate lag and
    MC_YAWRATE_MAX (see ``sitl/plant.py``, which cites the PX4 files). Wind and gusts act on
    both; noise is what the pose measurement adds.
    """

    model: str = doc("first_order", "what the simulators fly (never read by `fly`): `first_order` or `px4`")
    yaw_rate_lag_s: float = doc(0.2, "the yaw-rate loop's first-order lag (0 and 0: the paper's unicycle)", low=0.0)
    velocity_lag_s: float = doc(0.2, "`first_order`: the velocity vector's first-order lag", low=0.0)
    vel_p_1_s: float = doc(1.8, "`px4`: MPC_XY_VEL_P_ACC", low=0.0, strict=True)
    vel_i_1_s2: float = doc(0.4, "`px4`: MPC_XY_VEL_I_ACC", low=0.0)
    vel_d: float = doc(0.2, "`px4`: MPC_XY_VEL_D_ACC", low=0.0)
    acc_max_m_s2: float = doc(
        9.80665,
        "`px4`: the horizontal acceleration the tilt limit allows, g tan(MPC_TILTMAX_AIR = 45 deg)",
        low=0.0,
        strict=True,
    )
    jerk_max_m_s3: float = doc(
        0.0, "`px4`: a jerk limit on the acceleration demand (0: none, as PX4 on offboard setpoints)", low=0.0
    )
    tilt_lag_s: float = doc(0.1, "`px4`: the attitude's response", low=0.0)
    yaw_rate_max_rad_s: float = doc(3.490659, "MC_YAWRATE_MAX (200 deg/s)", low=0.0, strict=True)
    wind_east_m_s: float = doc(0.0, "steady wind, east")
    wind_north_m_s: float = doc(0.0, "steady wind, north")
    gust_m_s: float = doc(0.0, "Ornstein-Uhlenbeck gusts: standard deviation", low=0.0)
    gust_tau_s: float = doc(2.0, "... and correlation time", low=0.0, strict=True)
    pose_noise_m: float = doc(0.0, "Gaussian noise on the position the law sees", low=0.0)
    heading_noise_rad: float = doc(0.0, "... and on the course", low=0.0)
    loop_rate_hz: float = doc(
        0.0,
        "the rate the companion's loop really ticks at (0: `control.rate_hz`); an overloaded companion"
        " computer ticks slower than configured",
        low=0.0,
    )
    loop_jitter_s: float = doc(
        0.0, "... and each of its ticks a further 0 to this late (uniform): a loaded host's scheduler", low=0.0
    )
    loop_latency_s: float = doc(
        0.0,
        "... and each UAV's setpoint reaches its autopilot 0 to this long after the pose it was computed"
        " from (uniform, per UAV and tick; at most until the next tick): the companion's compute and"
        " its link under load",
        low=0.0,
    )


@dataclass(frozen=True)
class Sim:
    """The kinematic simulator (``companion sim``)."""

    dt_s: float = doc(0.001, "simulator step", low=0.0, strict=True)
    t_max_s: float = doc(60.0, "time limit", low=0.0, strict=True)
    seed: int = doc(0, "random seed (noise, losses, the generator)")


@dataclass(frozen=True)
class Avoidance:
    """Keeping the UAVs apart (companion.core.cbf; the paper's trigger rule for comparison)."""

    enabled: bool = doc(False, "collision avoidance")
    method: str = doc(
        "paper", '`"paper"`: both turn left at full rate (Sim 3, the simulator only); `"cbf"`: the barrier filter'
    )
    disk_radius_m: float = doc(0.5, "r_c; two UAVs are apart while more than 2 r_c apart", low=0.0, strict=True)
    trigger_distance_m: float = doc(0.0, "`paper`: d_s; 0: 1.1 x the paper's bound", low=0.0)
    gamma_per_s: float = doc(
        1.0, "`cbf`: how fast the barrier may fall (larger: later, harder swerves)", low=0.0, strict=True
    )
    margin_m: float = doc(0.1, "`cbf`: added to 2 r_c for the sampled loop and the response lag", low=0.0)
    range_s: float = doc(
        2.0, "`cbf`: the horizon: a pair that would come too close within it is steered apart", low=0.0, strict=True
    )
    min_lookahead_s: float = doc(
        0.5, "`cbf`: a turn's effect on the miss distance is weighed at least this far ahead", low=0.0
    )


@dataclass(frozen=True)
class Flight:
    """The per-UAV program (``companion fly``): lifecycle, failsafes, setpoint shaping."""

    connect_timeout_s: float = doc(10.0, "no autopilot heartbeat this long after start: exit 1", low=0.0, strict=True)
    pose_timeout_s: float = doc(0.3, "a pose older than this: hover in place, the team waits", low=0.0, strict=True)
    pose_lost_s: float = doc(1.5, "hovering without a pose this long: abort (Hold)", low=0.0, strict=True)
    link_timeout_s: float = doc(1.0, "no autopilot telemetry this long: abort, withdraw", low=0.0, strict=True)
    max_clock_offset_s: float = doc(0.05, "a peer clock this far off (chrony): refuse to start", low=0.0, strict=True)
    watchdog_s: float = doc(0.4, "no fresh setpoint this long: the watchdog commands Hold", low=0.0, strict=True)
    start_delay_s: float = doc(3.0, "the agreed start is this long after the last UAV was ready", low=0.0)
    ready_timeout_s: float = doc(120.0, "abort if the team is not ready by then", low=0.0, strict=True)
    offboard_retries: int = doc(5, "offboard start attempts before aborting", low=1)
    land_on_arrival: bool = doc(True, "after the arrival: Hold, then Land")
    altitude_gain: float = doc(1.0, "down velocity = gain x (z - altitude), clipped", low=0.0, strict=True)
    max_climb_m_s: float = doc(0.5, "... to this climb or sink rate", low=0.0, strict=True)
    takeoff_timeout_s: float = doc(30.0, "the takeoff must reach the altitude within this", low=0.0, strict=True)
    max_flight_s: float = doc(120.0, "abort (Hold) if no arrival by then", low=0.0, strict=True)
    zenoh_port_base: int = doc(7450, "`replay` wiring: UAV index i listens on tcp/127.0.0.1:base+i")


@dataclass(frozen=True)
class Arena:
    """The box the UAVs must stay in (ENU); leaving it is a failure (Hold). On by default.

    Unset bounds are derived from the mission: the box of every start and target, grown by
    ``margin_m`` (unset: 3 rho_max + 1 m, room for the turns at the start and the holding
    circles round the targets); ``z_max_m`` unset is the mission altitude + 2 m.
    """

    enabled: bool = doc(True, "leave this box (ENU) and the UAV holds (`fly`) or stops (`sim`)")
    x_min_m: float | None = doc(None, "unset: derived, every start and target grown by `margin_m`")
    x_max_m: float | None = doc(None, "... likewise")
    y_min_m: float | None = doc(None, "... likewise")
    y_max_m: float | None = doc(None, "... likewise")
    z_max_m: float | None = doc(None, "unset: the mission altitude + 2 m")
    margin_m: float | None = doc(None, "unset: 3 rho_max + 1 m (the turns at the start, the holding circles)", low=0.0)


@dataclass(frozen=True)
class Box:
    """A resolved arena (ENU, metres)."""

    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float
    z_max_m: float

    def contains(self, x_m: Any, y_m: Any, z_m: Any = None) -> Any:
        """Whether each point is inside (``z_m`` None: the horizontal box only)."""
        inside = (self.x_min_m <= x_m) & (x_m <= self.x_max_m) & (self.y_min_m <= y_m) & (y_m <= self.y_max_m)
        return inside if z_m is None else inside & (z_m <= self.z_max_m)


@dataclass(frozen=True)
class Mocap:
    """The motion-capture bridge (``companion mocap``): the system's frame in the mission's, and
    which frames are measurements (see ``companion.core.mocap_frame`` and ``pose_screen``)."""

    axes: str = doc(
        "z_up",
        'the system\'s axes: `"z_up"` (Vicon, Qualisys), `"y_up"` (OptiTrack Motive\'s default; or set'
        ' Motive\'s up axis to Z), `"ned"`',
    )
    origin_x_m: float = doc(0.0, "the mission's origin as the mocap measures it (after the axis change)")
    origin_y_m: float = doc(0.0, "... likewise")
    origin_z_m: float = doc(0.0, "... likewise")
    yaw_offset_rad: float = doc(0.0, "the mission's x axis is the mocap's turned by this, counter-clockwise")
    latency_s: float = doc(
        0.0,
        "the system's latency (its Python driver reports none): each pose is stamped at its arrival minus this",
        low=0.0,
    )
    max_speed_m_s: float = doc(
        5.0,
        "a body farther from its last good pose than this speed allows is a jump (a swap, a reflection)",
        low=0.0,
        strict=True,
    )
    jump_margin_m: float = doc(0.1, "... plus this noise allowance", low=0.0)
    frozen_s: float = doc(
        0.25,
        "a pose repeated bit for bit this long is a held value of an occluded body, not a measurement",
        low=0.0,
        strict=True,
    )
    rate_hz: float = doc(0.0, "publish each body at most this often (0: every frame)", low=0.0)


MOCAP_AXES = ("z_up", "y_up", "ned")


@dataclass(frozen=True)
class Generator:
    """Instead of ``[[uav]]``: a seeded team (``[sim] seed``)."""

    kind: str = doc(
        "random_disc",
        'seeded random starts and targets in a disc; `"crossing"`: starts round a circle, targets across it',
    )
    n: int = doc(50, "team size")
    radius_m: float = doc(10.0, "the disc (or circle)")
    speed_min_m_s: float = doc(1.0, "speeds drawn from this ...")
    speed_max_m_s: float = doc(5.0, "... to this")
    yaw_rate_min_rad_s: float = doc(1.0, "yaw-rate limits drawn from this ...")
    yaw_rate_max_rad_s: float = doc(2.0, "... to this")
    targets: str = doc("random", '`"random"` (in the disc) or `"common"` (all at the origin)')
    min_spacing_m: float = doc(3.0, "`crossing`: starts, and targets, at least this far apart")


GENERATORS = ("random_disc", "crossing")
AVOIDANCE_METHODS = ("cbf", "paper")
AUTH_MODES = ("ed25519", "none")  # comms.auth: see companion.auth
# The sections of a mission file, in the README's order ([generator] and [[uav]] are apart).
SECTIONS: tuple[tuple[str, type], ...] = (
    ("mission", Mission),
    ("control", Control),
    ("comms", Comms),
    ("vehicle", Vehicle),
    ("plant", Plant),
    ("sim", Sim),
    ("avoidance", Avoidance),
    ("flight", Flight),
    ("arena", Arena),
    ("mocap", Mocap),
)


@dataclass(frozen=True)
class Uav:
    id: int
    x_m: float
    y_m: float
    theta_rad: float
    speed_m_s: float
    max_yaw_rate_rad_s: float
    target_x_m: float
    target_y_m: float
    mocap_body: str = doc("", 'its rigid body\'s name in the mocap system (empty: `"uav<id>"`)')

    @property
    def body_name(self) -> str:
        return self.mocap_body or f"uav{self.id}"

    @property
    def rho_m(self) -> float:
        return self.speed_m_s / self.max_yaw_rate_rad_s


@dataclass(frozen=True)
class MissionConfig:
    mission: Mission = field(default_factory=Mission)
    control: Control = field(default_factory=Control)
    comms: Comms = field(default_factory=Comms)
    vehicle: Vehicle = field(default_factory=Vehicle)
    plant: Plant = field(default_factory=Plant)
    sim: Sim = field(default_factory=Sim)
    avoidance: Avoidance = field(default_factory=Avoidance)
    flight: Flight = field(default_factory=Flight)
    arena: Arena = field(default_factory=Arena)
    mocap: Mocap = field(default_factory=Mocap)
    generator: Generator | None = None
    uavs: tuple[Uav, ...] = ()
    source: str = "<memory>"

    @property
    def n(self) -> int:
        return len(self.uavs)

    def arena_box(self) -> Box | None:
        """The arena with every unset bound derived from the mission (None: disabled)."""
        a = self.arena
        if not a.enabled:
            return None
        xs = [c for u in self.uavs for c in (u.x_m, u.target_x_m)]
        ys = [c for u in self.uavs for c in (u.y_m, u.target_y_m)]
        margin = a.margin_m if a.margin_m is not None else 3.0 * max(u.rho_m for u in self.uavs) + 1.0
        pick = lambda given, derived: derived if given is None else given  # noqa: E731
        return Box(
            pick(a.x_min_m, min(xs) - margin),
            pick(a.x_max_m, max(xs) + margin),
            pick(a.y_min_m, min(ys) - margin),
            pick(a.y_max_m, max(ys) + margin),
            pick(a.z_max_m, self.mission.altitude_m + 2.0),
        )

    def index_of(self, uav_id: int) -> int:
        for i, u in enumerate(self.uavs):
            if u.id == uav_id:
                return i
        raise ConfigError(f"uav: no UAV with id {uav_id} (ids: {[u.id for u in self.uavs]})")

    def edge_list(self) -> list[tuple[int, int]]:
        """Undirected edges as index pairs (i, j), i != j."""
        n = self.n
        g = self.comms.graph
        if n < 2:
            return []
        if g == "ring":
            pairs = [(i, (i + 1) % n) for i in range(n)] if n > 2 else [(0, 1)]
        elif g == "chain":
            pairs = [(i, i + 1) for i in range(n - 1)]
        elif g == "complete":
            pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
        else:
            pairs = [(self.index_of(a), self.index_of(b)) for a, b in self.comms.edges]
        return sorted({(min(a, b), max(a, b)) for a, b in pairs})

    def neighbours(self, index: int) -> list[int]:
        return sorted({b if a == index else a for a, b in self.edge_list() if index in (a, b)})

    def diameter(self) -> int:
        """Hops a value needs to reach every UAV of its part of the graph (the longest shortest path).

        Closed form for the named graphs (a ring of n: n // 2, a chain: n - 1, complete: 1), so a
        10,000-UAV ring costs nothing; a breadth-first search from every UAV for ``edges``.
        """
        n, g = self.n, self.comms.graph
        if n < 2:
            return 0
        named = {"ring": n // 2, "chain": n - 1, "complete": 1}
        if g in named:
            return named[g]
        adj: dict[int, set[int]] = {i: set() for i in range(self.n)}
        for a, b in self.edge_list():
            adj[a].add(b)
            adj[b].add(a)
        longest = 0
        for start in range(self.n):
            hops, frontier, seen = 0, {start}, {start}
            while frontier:
                frontier = {j for i in frontier for j in adj[i]} - seen
                seen |= frontier
                hops += bool(frontier)
            longest = max(longest, hops)
        return longest

    def consensus_time_s(self) -> float:
        """A bound on how long the max-consensus takes to reach everyone: diameter x hop time,
        a hop being the link delay and jitter plus two control periods, stretched by the loss."""
        k = self.comms
        period = 1.0 / self.control.rate_hz if self.control.rate_hz > 0 else self.sim.dt_s
        hop = (k.delay_s + k.jitter_s + 2.0 * period) / max(1.0 - k.loss, 0.1)
        return self.diameter() * hop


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


def _positive(where: str, value: float, strict: bool = True) -> None:
    if (value <= 0) if strict else (value < 0):
        raise ConfigError(f"{where}: must be {'> 0' if strict else '>= 0'}, got {value!r}")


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
        _positive(f"uav[{i}].speed_m_s", u.speed_m_s)
        _positive(f"uav[{i}].max_yaw_rate_rad_s", u.max_yaw_rate_rad_s)
    owner: dict[str, int] = {}
    for i, u in enumerate(cfg.uavs):
        first = owner.setdefault(u.body_name, u.id)
        if first != u.id:
            raise ConfigError(f"uav[{i}].mocap_body: {u.body_name!r} is also UAV {first}'s body")
    box = cfg.arena_box()
    if box is not None:
        if not (box.x_min_m < box.x_max_m and box.y_min_m < box.y_max_m and box.z_max_m > 0):
            raise ConfigError("arena: needs x_min_m < x_max_m, y_min_m < y_max_m and z_max_m > 0")
    if k.graph == "edges":
        for j, (a_id, b_id) in enumerate(k.edges):
            for x in (a_id, b_id):
                if x not in seen:
                    raise ConfigError(f"comms.edges[{j}]: unknown UAV id {x}")
            if a_id == b_id:
                raise ConfigError(f"comms.edges[{j}]: an edge joins two different UAVs")


def generate_uavs(gen: Generator, seed: int) -> tuple[Uav, ...]:
    """Random starts (and targets), deterministic in ``seed``.

    ``random_disc``: in a disc, as the paper's Sim 2. ``crossing``: starts spread round a circle
    of ``radius_m`` (grown so that they are ``min_spacing_m`` apart), each target across the
    circle from its start (within +-45 deg of the antipode, 60-100 % of the radius), targets
    ``min_spacing_m`` apart and from every start, headings within +-30 deg of the target: every
    straight path crosses the middle, the traffic the avoidance must handle.
    """
    if gen.kind not in GENERATORS:
        raise ConfigError(f"generator.kind: unknown generator {gen.kind!r} (choose from {', '.join(GENERATORS)})")
    if gen.n < 1:
        raise ConfigError(f"generator.n: must be >= 1, got {gen.n}")
    if gen.targets not in ("random", "common"):
        raise ConfigError(f"generator.targets: must be 'random' or 'common', got {gen.targets!r}")
    for lo, hi, name in (
        (gen.speed_min_m_s, gen.speed_max_m_s, "speed"),
        (gen.yaw_rate_min_rad_s, gen.yaw_rate_max_rad_s, "yaw_rate"),
    ):
        if not 0 < lo <= hi:
            raise ConfigError(f"generator.{name}_min: must satisfy 0 < min <= max, got {lo}, {hi}")
    _positive("generator.radius_m", gen.radius_m)
    rng = np.random.default_rng(seed)
    if gen.kind == "crossing":
        return _crossing(gen, rng)

    def disc(k: int) -> np.ndarray:
        rad = gen.radius_m * np.sqrt(rng.uniform(0, 1, k))
        ang = rng.uniform(0, 2 * np.pi, k)
        return np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=1)

    start = disc(gen.n)
    target = disc(gen.n) if gen.targets == "random" else np.zeros((gen.n, 2))
    theta = rng.uniform(0, 2 * np.pi, gen.n)
    v = rng.uniform(gen.speed_min_m_s, gen.speed_max_m_s, gen.n)
    w = rng.uniform(gen.yaw_rate_min_rad_s, gen.yaw_rate_max_rad_s, gen.n)
    return tuple(
        Uav(i + 1, *map(float, (start[i, 0], start[i, 1], theta[i], v[i], w[i], target[i, 0], target[i, 1])))
        for i in range(gen.n)
    )


def _crossing(gen: Generator, rng: np.random.Generator) -> tuple[Uav, ...]:
    n, gap = gen.n, gen.min_spacing_m
    step = 2 * np.pi / n
    ring = gap / (2 * np.sin(0.4 * step) * 0.9) if n > 1 else 0.0  # n points gap apart, jittered
    r_target = max(0.5 * gen.radius_m, ring)
    radius = max(gen.radius_m, r_target + gap)
    ang = step * np.arange(n) + rng.uniform(-0.1, 0.1, n) * step
    start = radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    for _ in range(200):
        turn = rng.uniform(-np.pi / 4, np.pi / 4)  # the whole pattern rotated: paths cross off-centre
        a = ang + np.pi + turn + rng.uniform(-0.1, 0.1, n) * step
        target = r_target * rng.uniform(0.9, 1.0, n)[:, None] * np.stack([np.cos(a), np.sin(a)], axis=1)
        tt = np.hypot(target[:, None, 0] - target[None, :, 0], target[:, None, 1] - target[None, :, 1])
        ts = np.hypot(target[:, None, 0] - start[None, :, 0], target[:, None, 1] - start[None, :, 1])
        np.fill_diagonal(tt, np.inf)
        if tt.min() >= gap and ts.min() >= gap:
            break
    else:
        raise ConfigError(f"generator: no room for {n} targets {gap} m apart (radius {radius:.1f} m)")
    aim = np.arctan2(target[:, 1] - start[:, 1], target[:, 0] - start[:, 0])
    theta = aim + rng.uniform(-np.pi / 6, np.pi / 6, n)
    v = rng.uniform(gen.speed_min_m_s, gen.speed_max_m_s, n)
    w = rng.uniform(gen.yaw_rate_min_rad_s, gen.yaw_rate_max_rad_s, n)
    return tuple(
        Uav(i + 1, *map(float, (start[i, 0], start[i, 1], theta[i], v[i], w[i], target[i, 0], target[i, 1])))
        for i in range(n)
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


def law_config(cfg: MissionConfig) -> LawConfig:
    """The law's configuration from a mission: ``[control]``'s knobs as they are, plus what the
    mission and the belief fix. One place, used by sim and fly alike.

    The lag it carries is the *belief* (``[vehicle]``, else the default), the seed of the
    identification; the plant never enters here.
    """
    c = cfg.control
    dt = 1.0 / c.rate_hz if c.rate_hz > 0 else cfg.sim.dt_s
    return LawConfig(
        **{f.name: getattr(c, f.name) for f in fields(LawTuning)},
        law=c.law,
        expect_peers=cfg.n > 1,
        dt_s=dt,
        yaw_lag_s=cfg.vehicle.prior_lag_s(),
        settle_s=cfg.consensus_time_s(),
        arrival_radius_m=cfg.mission.arrival_radius_m,
    )


def _shown(d: Any) -> str:
    """A default as the README writes it (TOML spelling)."""
    if d is None:
        return "unset"
    if isinstance(d, bool):
        return "true" if d else "false"
    if isinstance(d, str):
        return f'`"{d}"`'
    if isinstance(d, tuple):
        return f"`{list(d)}`"
    return f"{d:g}"


def _bound(f: Any) -> str:
    """A key's lower bound as README shows it (``> 0``, ``>= 0``; blank: none)."""
    low = f.metadata.get("low")
    if low is None or f.type in ("bool", bool):
        return ""
    return f"{'>' if f.metadata.get('strict') else '>='} {low:g}"


def knob_table(cls: type, section: str) -> list[str]:
    """The README rows of a section's keys, from their definitions (``| key | default | bound | meaning |``)."""
    rows = []
    own = cls.__dict__.get("__annotations__", {})  # the section's own fields first, then inherited
    for i, f in enumerate(sorted(fields(cls), key=lambda f: f.name not in own)):
        key = f"`[{section}] {f.name}`" if i == 0 else f"`{f.name}`"
        rows.append(f"| {key} | {_shown(f.default)} | {_bound(f)} | {f.metadata.get('doc', '')} |")
    return rows


def config_table() -> list[str]:
    """README's whole mission-config table: every section's keys from their definitions, then
    the ``[[uav]]`` tables (required fields, no defaults)."""
    rows = ["| key | default | bound | meaning |", "|---|---|---|---|"]
    for name, cls in (*SECTIONS, ("generator", Generator)):
        rows += knob_table(cls, name)
    required = [f for f in fields(Uav) if f.default is MISSING]
    rows.append(f"| `[[uav]] {', '.join(f.name for f in required)}` | required | | one table per UAV |")
    optional = [f for f in fields(Uav) if f not in required]
    rows += [f"| `{f.name}` | {_shown(f.default)} | | {f.metadata.get('doc', '')} |" for f in optional]
    return rows


def cbf_config(cfg: MissionConfig) -> CbfConfig:
    """The avoidance filter's tuning from ``[avoidance]``: one place, sim and fly alike."""
    a = cfg.avoidance
    return CbfConfig(
        gamma_per_s=a.gamma_per_s, margin_m=a.margin_m, range_s=a.range_s, min_lookahead_s=a.min_lookahead_s
    )


def velocity_ident_config(cfg: MissionConfig) -> VelocityIdentConfig:
    """The velocity loop's identification: its period is the control period, its prior the belief."""
    c = cfg.control
    dt = 1.0 / c.rate_hz if c.rate_hz > 0 else cfg.sim.dt_s
    return VelocityIdentConfig(dt_s=dt, prior_lag_s=cfg.vehicle.velocity_prior_s())


def ident_config(cfg: MissionConfig) -> IdentConfig:
    """The identification's settings: its period is the control period, its prior the belief."""
    c = cfg.control
    dt = 1.0 / c.rate_hz if c.rate_hz > 0 else cfg.sim.dt_s
    return IdentConfig(dt_s=dt, prior_lag_s=cfg.vehicle.prior_lag_s(), prior_dead_s=cfg.vehicle.dead_time_s or 0.0)


def frame_map(cfg: MissionConfig) -> FrameMap:
    """Where the mocap's frame sits in the mission's, from ``[mocap]``: the bridge and SITL alike."""
    m = cfg.mocap
    return FrameMap(m.axes, (m.origin_x_m, m.origin_y_m, m.origin_z_m), m.yaw_offset_rad)


def screen_config(cfg: MissionConfig, static: bool = False) -> ScreenConfig:
    """Which mocap poses are measurements, from ``[mocap]`` (``static``: a mock's fixed bodies)."""
    m = cfg.mocap
    return ScreenConfig(m.max_speed_m_s, m.jump_margin_m, m.frozen_s, static)
