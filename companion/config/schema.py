"""The mission config's schema: one frozen dataclass per TOML section, each key's default, bound
and documentation in its field (``doc``/``knob`` metadata: the validation and README's table are
made from it). World frame ENU (x east, y north), theta counter-clockwise from east, radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from companion.core import graph, runup
from companion.core.law import LawTuning, knob

GRAPHS = ("ring", "chain", "complete", "edges")
PLANT_MODELS = ("first_order", "px4")
LAW_NAMES = ("paper", "robust")


class ConfigError(ValueError):
    """A mission config problem, one line, naming the field."""


def require_positive(where: str, value: float, strict: bool = True) -> None:
    """``value`` > 0 (``strict``) or >= 0, else a :class:`ConfigError` naming ``where``."""
    if (value <= 0) if strict else (value < 0):
        raise ConfigError(f"{where}: must be {'> 0' if strict else '>= 0'}, got {value!r}")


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
        None,
        "belief: the velocity loop's lag (the setpoint's lead starts from it), where the autopilot reports"
        " no velocity gains (MPC_XY_VEL_*_ACC)",
        low=0.0,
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
    tilt_lag_s: float = doc(
        0.1, "`px4`: the attitude's response (the fake reports MC_ROLL_P = 1 / tilt_lag_s)", low=0.0
    )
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
        0.5,
        "`cbf`: the time a turn needs to act: its effect on the miss distance is weighed at least this far"
        " ahead, and where the constraints conflict one due sooner is met first",
        low=0.0,
    )
    drop_back_m: float = doc(
        1.6,
        "`cbf`: a give-way UAV going the same way as another (abreast with it on its right, or"
        " overtaking it) closer than this, held off its turn towards it, turns away until it is"
        " behind the other, then crosses its wake (0: never)",
        low=0.0,
    )
    drop_back_after_s: float = doc(0.2, "`cbf`: ... once held off its turn this long without a break", low=0.0)
    yield_margin_m: float = doc(
        0.2,
        "`cbf`: added to the margin of a UAV with time to lose (in its holding pattern): its swerve costs"
        " the team nothing, the one on the team's critical path flies on",
        low=0.0,
    )

    def keep_m(self) -> float:
        """How far apart it keeps two UAVs: 2 r_c, and the barrier filter's ``margin_m`` on top."""
        return 2.0 * self.disk_radius_m + (self.margin_m if self.method == "cbf" else 0.0)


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
    runup_s: float = doc(
        2.5,
        "the flying start: accelerate straight for this long before the start epoch, from a hover"
        " behind the start pose, so the law begins at speed (0: start from the hover at the start pose)",
        low=0.0,
    )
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

    @property
    def walls_m(self) -> tuple[float, float, float, float]:
        """The horizontal bounds (x min, x max, y min, y max), as the barrier filter takes its walls."""
        return (self.x_min_m, self.x_max_m, self.y_min_m, self.y_max_m)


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
        for x, y in self.runup_bounds():
            xs.append(x)
            ys.append(y)
        margin = a.margin_m if a.margin_m is not None else 3.0 * max(u.rho_m for u in self.uavs) + 1.0
        pick = lambda given, derived: derived if given is None else given  # noqa: E731
        return Box(
            pick(a.x_min_m, min(xs) - margin),
            pick(a.x_max_m, max(xs) + margin),
            pick(a.y_min_m, min(ys) - margin),
            pick(a.y_max_m, max(ys) + margin),
            pick(a.z_max_m, self.mission.altitude_m + 2.0),
        )

    def crowded_holds(self) -> list[tuple[int, int, float, float]]:
        """With avoidance on, the target pairs without room for both holding patterns, as (UAV id,
        UAV id, distance, the distance that clears them), the most crowded first
        (:func:`companion.core.metrics.holding_overlaps`). Such a mission can be flown (crossing6
        with targets 3 m apart and circles of up to 2.5 m mostly is), but where the team has time
        to lose its early UAVs wait in each other's way and the deadline may recede for good."""
        if not self.avoidance.enabled or self.n < 2:
            return []
        import numpy as np

        from companion.core.metrics import holding_overlaps

        hold = np.array([self.control.loiter_radius_rho * u.rho_m for u in self.uavs])
        tx = np.array([u.target_x_m for u in self.uavs])
        ty = np.array([u.target_y_m for u in self.uavs])
        i, j, d, need = holding_overlaps(tx, ty, hold, self.avoidance.keep_m())
        order = np.argsort(d - need)
        ids = [u.id for u in self.uavs]
        return [(ids[i[k]], ids[j[k]], float(d[k]), float(need[k])) for k in order]

    def room_to_hold(self, pairs: list[tuple[int, int, float, float]] | None = None) -> str:
        """One line on :meth:`crowded_holds` ('' when every target has room); ``pairs``: its
        result, if the caller has it already."""
        pairs = self.crowded_holds() if pairs is None else pairs
        if not pairs:
            return ""
        a, b, d, need = pairs[0]
        return (
            f"{len(pairs)} target pairs too close for both holding circles (closest: UAVs {a} and {b},"
            f" {d:.2f} m apart where {need:.2f} m keeps them clear)"
        )

    def runup_bounds(self) -> list[tuple[float, float]]:
        """Where each UAV's flying start hovers (:mod:`companion.core.runup`), inside the arena."""
        t = self.flight.runup_s
        return [runup.runup_point(u.x_m, u.y_m, u.theta_rad, runup.runup_length_m(u.speed_m_s, t)) for u in self.uavs]

    def start_lead_s(self) -> float:
        """From the last UAV ready to the start epoch: ``start_delay_s`` and the flying start's
        move and run-up (the same for every UAV, so that all agree on the epoch)."""
        return self.flight.start_delay_s + runup.lead_time_s(max(u.speed_m_s for u in self.uavs), self.flight.runup_s)

    def index_of(self, uav_id: int) -> int:
        for i, u in enumerate(self.uavs):
            if u.id == uav_id:
                return i
        raise ConfigError(f"uav: no UAV with id {uav_id} (ids: {[u.id for u in self.uavs]})")

    def edge_list(self) -> list[tuple[int, int]]:
        """Undirected edges as index pairs (i, j), i < j (:mod:`companion.core.graph`)."""
        if self.comms.graph in graph.NAMED:
            return graph.named_edges(self.comms.graph, self.n)
        return graph.normalised((self.index_of(a), self.index_of(b)) for a, b in self.comms.edges)

    def neighbours(self, index: int) -> list[int]:
        return graph.neighbours(index, self.edge_list())

    def diameter(self) -> int:
        """Hops a value needs to reach every UAV of its part of the graph (the longest shortest path;
        closed form for the named graphs: a 10,000-UAV ring costs nothing)."""
        named = self.comms.graph in graph.NAMED
        return graph.diameter(self.comms.graph, self.n, () if named else self.edge_list())

    @property
    def control_period_s(self) -> float:
        """The period the law and both identifiers run at: 1 / ``control.rate_hz``, or the
        simulator's step when the law runs every step (``rate_hz = 0``)."""
        return 1.0 / self.control.rate_hz if self.control.rate_hz > 0 else self.sim.dt_s

    def consensus_time_s(self) -> float:
        """A bound on how long the max-consensus takes to reach everyone: diameter x hop time,
        a hop being the link delay and jitter plus two control periods, stretched by the loss."""
        k = self.comms
        hop = (k.delay_s + k.jitter_s + 2.0 * self.control_period_s) / max(1.0 - k.loss, 0.1)
        return self.diameter() * hop
