"""The per-UAV program (``companion fly``): one asyncio program per UAV, no global state.

Lifecycle, every transition logged with its reason:

    CONNECT -> PREFLIGHT -> ARM -> TAKEOFF -> READY -> FLY -> ARRIVED -> DONE
                                         any step -> ABORT (Hold, or Land) -> DONE

- Before CONNECT: the team's keys (``--keys`` / ``comms.keys_dir``, see :mod:`companion.io.keys`);
  without this UAV's key it refuses to start unless ``comms.auth = "none"``.
- READY: announce readiness over Zenoh, wait until every UAV of the mission is ready, start at
  the agreed epoch (last ready stamp + ``flight.start_delay_s`` + the flying start's time) and
  name the run (every member's boot id and that epoch,
  :meth:`companion.io.peers.PeerLink.agree_run`); stream hover setpoints and switch to offboard
  before it (bounded retries). Two live companions for one UAV stop the start. The flying start
  (:mod:`companion.core.runup`): in offboard, move to a point behind the start pose, hold it on
  the start heading, and ``flight.runup_s`` before the epoch fly straight ahead at speed, so
  that the law begins at speed where the mission puts the UAV.
- FLY: at ``control.rate_hz``: newest pose carried to now by its age, the heading taken as the
  measured course (a multicopter moves along its velocity, which lags its nose), the law (the
  same core function as the simulator),
  setpoint forward = v, right = 0, down = altitude hold, yaw rate from omega (converted in
  ``companion.core.frames``); this UAV's value to its peers.
- Failsafes: stale pose -> hover in place while the team waits (its deadline rises), resume when
  it is back, Hold after ``flight.pose_lost_s``; autopilot telemetry silent -> abort, withdraw; a
  watchdog *thread* commands Hold when no setpoint was produced for ``flight.watchdog_s`` (MAVSDK
  would re-send the last one forever); a mode change away from offboard (pilot) -> stop
  commanding at once, never re-enter offboard, tell the peers; leaving the arena -> Hold; lost
  peers leave the consensus (timeout or liveliness), a cut of the graph is logged; a vehicle
  already armed at start is never taken over; a peer clock too far off stops the start; SIGINT /
  SIGTERM -> Hold, withdraw.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import threading
import time
from dataclasses import dataclass, replace
from enum import StrEnum

import numpy as np
from mavsdk.asyncio.plugins.telemetry import FlightMode

from companion import clock
from companion.auth import uav_principal
from companion.config import ConfigError, MissionConfig, cbf_config, ident_config, law_config, velocity_ident_config
from companion.core import cbf, ident, runup, velocity_ident
from companion.core.law import LawState, Obs, hold_value, receding_cause, step
from companion.core.metrics import pass_distance_m
from companion.core.setpoint import body_to_world, shape
from companion.io.autopilot import Autopilot, Pose
from companion.io.flightlog import REJECTED_EVENT, WARNING_CODES, FlightLog, event_code
from companion.io.keys import credentials
from companion.io.peers import PeerLink
from companion.io.zenoh_link import ZenohSettings

log = logging.getLogger("companion.node")

TRAFFIC_FORGET_S = 3.0  # a member's position this old is no prediction to fly by: forgotten


class State(StrEnum):
    CONNECT = "connect"
    PREFLIGHT = "preflight"
    ARM = "arm"
    TAKEOFF = "takeoff"
    READY = "ready"
    FLY = "fly"
    ARRIVED = "arrived"
    ABORT = "abort"
    DONE = "done"


class Abort(Exception):
    """Leave the mission; ``hold`` says whether we may still command the vehicle."""

    def __init__(self, why: str, hold: bool = True) -> None:
        super().__init__(why)
        self.why = why
        self.hold = hold


@dataclass
class NodeOptions:
    cfg: MissionConfig
    uav_id: int
    connect_url: str
    zenoh: ZenohSettings
    log_path: str | None = None
    pose_source: str = "autopilot"  # or "mocap" (Zenoh)
    forward_mocap: bool = False  # forward the mocap pose to PX4 (VISION_POSITION_ESTIMATE)
    stall_at_s: float | None = None  # fault injection: block the event loop once, this long into FLY
    stall_for_s: float = 2.0
    keys_dir: str | None = None  # the team's key directory (companion keys); else comms.keys_dir


def hold_outcome(refused: str) -> str:
    """The log line for a Hold request: ``refused`` is "" when PX4 took it, else its error."""
    if not refused:
        return "setpoints stopped, Hold commanded"
    return (
        f"setpoints stopped, Hold refused ({refused}): the autopilot's own failsafe has the UAV"
        " (COM_OBL_RC_ACT, then its fallbacks)"
    )


async def _next_tick(next_tick_mono_s: float, period_s: float) -> float:
    """Sleep until the next tick; after a stall, re-phase rather than burst.

    Catching up on missed ticks sent setpoints 1 ms apart (nothing flies them) and fed the
    identifiers periods of a twentieth of the one they model. The next tick is never less than
    half a period away.
    """
    now_mono_s = time.monotonic()
    next_tick_mono_s = max(next_tick_mono_s + period_s, now_mono_s + 0.5 * period_s)
    await asyncio.sleep(next_tick_mono_s - now_mono_s)
    return next_tick_mono_s


class Watchdog(threading.Thread):
    """Independent of the event loop: Hold if the loop stops producing setpoints."""

    def __init__(self, node: Node, timeout_s: float) -> None:
        super().__init__(daemon=True, name="watchdog")
        self.node, self.timeout_s = node, timeout_s
        self.armed = False
        self.fired = False
        self.stop_event = threading.Event()

    def run(self) -> None:
        while not self.stop_event.wait(0.02):
            last = self.node.last_setpoint_mono_s
            if self.armed and not self.fired and time.monotonic() - last > self.timeout_s:
                self.fired = True
                refused = self.node.ap.hold_now()
                gap = time.monotonic() - last
                self.node.event(f"watchdog: no setpoint for {gap:.2f} s, {hold_outcome(refused)}")


class Node:
    def __init__(self, opts: NodeOptions) -> None:
        self.o = opts
        cfg = opts.cfg
        if cfg.avoidance.enabled and cfg.avoidance.method != "cbf":
            raise ConfigError(
                f'avoidance.method = "{cfg.avoidance.method}" is the paper\'s rule, for `companion sim`;'
                ' in flight set avoidance.method = "cbf" (or avoidance.enabled = false)'
            )
        self.idx = cfg.index_of(opts.uav_id)
        self.uav = cfg.uavs[self.idx]
        self.ap = Autopilot()
        team = [u.id for u in cfg.uavs]
        neighbours = [cfg.uavs[j].id for j in cfg.neighbours(self.idx)]
        edges = [(u.id, cfg.uavs[j].id) for i, u in enumerate(cfg.uavs) for j in cfg.neighbours(i)]
        k = cfg.comms
        # Refuses here (ConfigError, before any link opens) when the team signs and our key is missing.
        self.creds = credentials(cfg, uav_principal(opts.uav_id), opts.keys_dir)
        self.peers = PeerLink(
            cfg.mission.name,
            opts.uav_id,
            team,
            neighbours,
            opts.zenoh,
            k.peer_timeout_s,
            k.max_plausible_s,
            edges,
            (k.shim_delay_s, k.shim_jitter_s, k.shim_loss),
            creds=self.creds,
            hear_traffic=cfg.avoidance.enabled,
        )
        self.ccfg = cbf_config(cfg) if cfg.avoidance.enabled else None
        self.avoiding_since: float | None = None  # epoch the filter took over the yaw rate (None: not now)
        self.avoid_ticks = 0  # ticks on which the filter changed the law's rate
        self.drop_back = cbf.DropBack.none(1)  # the filter's drop-back state (cbf.drop_back)
        self.avoid_infeasible = 0  # ... and on which no rate met every constraint
        self.steered_s = 0.0  # how long it overrode the law's rate in the convergence monitor's window
        self.velocity_gains: tuple[float, float, float] | None = None  # the autopilot's MPC_XY_VEL_*_ACC (preflight)
        self.roll_p_1_s: float | None = None  # ... and its MC_ROLL_P: the attitude's lag the setpoint leads
        self.state = State.CONNECT
        target = (self.uav.target_x_m, self.uav.target_y_m, self.uav.speed_m_s, self.uav.max_yaw_rate_rad_s)
        self.flog = (
            FlightLog(opts.log_path, neighbours, target, opts.uav_id, cfg.control.law) if opts.log_path else None
        )
        self.last_setpoint_mono_s = time.monotonic()
        self.watchdog = Watchdog(self, cfg.flight.watchdog_s)
        self.events: list[str] = []
        self.result = "aborted"
        self.offboard_ack_mono_s: float | None = None  # when the autopilot accepted offboard
        self.offboard_seen = False  # telemetry (1 Hz heartbeat) has shown OFFBOARD since
        self.mocap = None
        self.stop_signal: str | None = None
        self.box = cfg.arena_box()  # leaving it is a failure: Hold
        self.walls = None if self.box is None else self.box.walls_m  # the filter keeps clear of them

    # ---- bookkeeping ----------------------------------------------------------------------

    def event(self, text: str) -> None:
        self.events.append(text)
        level = logging.WARNING if event_code(text) in WARNING_CODES or "abort" in text else logging.INFO
        log.log(level, "uav %s: %s", self.o.uav_id, text)
        if self.flog:
            self.flog.event(clock.now_s(), self.state.value, text, self._mode_name())

    def _mode_name(self) -> str:
        """PX4's flight mode as MAVSDK last reported it ('' before the link is up)."""
        try:
            m = self.ap.mode()
        except AttributeError:  # telemetry not subscribed yet
            return ""
        return getattr(m, "name", "") if m is not None else ""

    def goto(self, state: State, why: str) -> None:
        old, self.state = self.state, state
        self.event(f"state {old.value} -> {state.value}: {why}")

    # ---- lifecycle ------------------------------------------------------------------------

    async def run(self) -> int:
        import signal

        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):  # systemctl stop, Ctrl-C: Hold, withdraw, log
            try:
                loop.add_signal_handler(sig, self._on_signal, sig.name)
            except (RuntimeError, ValueError):  # not the main thread (tests run nodes in-process)
                pass
        if self.creds.signs:
            self.event(f"messages signed as {self.creds.principal}, team keys {self.creds.team_id}")
        else:
            self.event('warning: comms.auth = "none": messages unsigned, anyone on the network can speak for us')
        crowded = self.o.cfg.room_to_hold()  # what the simulators' cause line would say after a stall
        if crowded:
            self.event(f"warning: {crowded}: with time to lose, early UAVs may wait in each other's way")
        try:
            await self.peers.open()
            self.event(
                f"waiting for an autopilot heartbeat on {self.o.connect_url} (PX4 SITL instance N sends to"
                " udp port 14540+N; a real PX4's companion link: --connect, e.g. serial:///dev/ttyAMA0:921600)"
            )
            await self.ap.connect(self.o.connect_url, self.o.cfg.flight.connect_timeout_s)
            if self.o.pose_source == "mocap":
                from companion.io.mocap_source import MocapSource

                fwd = self.ap if self.o.forward_mocap else None
                self.mocap = MocapSource(
                    self.peers.session, self.o.cfg.mission.name, self.o.uav_id, fwd, creds=self.creds
                )
            self.goto(State.PREFLIGHT, "autopilot connected")
            await self._preflight()
            self.goto(State.ARM, "preflight done")
            await self._arm_and_takeoff()
            self.goto(State.READY, f"at {self.o.cfg.mission.altitude_m} m")
            start_epoch = await self._ready()
            if self.flog:
                self.flog.start_epoch_s = start_epoch
            self.goto(State.FLY, f"start epoch {start_epoch:.3f}")
            await self._fly(start_epoch)
            await self._finish_arrived()
            self.result = "arrived"
            return 0
        except Abort as exc:
            await self._abort(exc)
            return 1
        except (ConnectionError, OSError) as exc:
            await self._abort(Abort(f"link: {exc}"))
            return 1
        finally:
            self.watchdog.stop_event.set()
            self.event(f"{REJECTED_EVENT}{json.dumps(self.rejected_counts())}")
            if self.ccfg is not None:
                self.event(
                    f"avoidance: the filter changed the law's rate on {self.avoid_ticks} ticks"
                    f" ({self.avoid_infeasible} with no rate meeting every constraint)"
                )
            if self.mocap is not None and self.mocap.forward_failed:
                self.event(f"warning: {self.mocap.forward_failed} mocap poses could not be forwarded to the autopilot")
            self.goto(State.DONE, self.result)
            if self.flog:
                self.flog.close()
            if self.mocap is not None:
                self.mocap.close()
            self.peers.close()
            self.ap.close()

    def _on_signal(self, name: str) -> None:
        self.stop_signal = name
        if self.state not in (State.READY, State.FLY):  # no tick to notice it: stop now
            raise KeyboardInterrupt

    def rejected_counts(self) -> dict[str, int]:
        """Every message this node refused, by source and reason (the fault summary reads it)."""
        out = {f"peer.{k}": v for k, v in self.peers.rejected.items()}
        if self.mocap is not None:
            out.update({f"mocap.{k}": v for k, v in self.mocap.rejected.items()})
        out.update({f"shim.{k}": v for k, v in self.peers.shimmed.items()})
        return dict(sorted(out.items()))

    def _check_clocks(self) -> None:
        """Refuse to start when this clock disagrees with most peers; name a lone peer that is off.

        An offset is symmetric: both ends see it. The one that disagrees with half or more of the
        peers it heard (a team of two: both) aborts; the others log it and fly on, and the odd
        one's withdrawal takes it out of their consensus.
        """
        tol = self.o.cfg.flight.max_clock_offset_s
        off = self.peers.clock_offsets(tol)
        if not off:
            return
        worst = ", ".join(f"UAV {u}: {a:+.3f} s" for u, a in sorted(off.items()))
        heard = len(self.peers.clock_age_min)
        if 2 * len(off) >= max(1, heard):
            raise Abort(
                f"clock offset beyond flight.max_clock_offset_s = {tol} s ({worst}, ours minus theirs,"
                f" {len(off)} of {heard} peers): synchronise the clocks (chrony)"
            )
        self.event(f"clock of {worst} off beyond {tol} s (the other {heard - len(off)} peers agree with us)")

    def _check_link(self) -> None:
        """Every tick of READY and FLY: a stop was asked for (signal), or the autopilot went quiet."""
        if self.stop_signal:
            raise Abort(f"stopped by {self.stop_signal}")
        age = self.ap.link_age_s()
        if age > self.o.cfg.flight.link_timeout_s:
            raise Abort(f"autopilot link lost (no telemetry for {age:.2f} s): withdrawing")

    async def _preflight(self) -> None:
        await asyncio.sleep(0.5)  # a first round of telemetry
        if self.ap.is_armed():
            # A companion restarted (crash, service restart) while its UAV flies must never take
            # it over again: the pilot or PX4's own failsafe has it.
            raise Abort("the vehicle is already armed: a (re)started companion never takes over", hold=False)
        end_mono_s = time.monotonic() + 20.0
        while time.monotonic() < end_mono_s:
            h = await self.ap.telemetry.health()
            if h.is_armable and h.is_local_position_ok:
                break
            await asyncio.sleep(0.2)
        else:
            raise Abort("preflight: not armable / no local position after 20 s", hold=False)
        # A fresh position at every tick, not every other. The attitude is polled at the tick
        # (companion.io.autopilot): PX4's own rates for it (ATTITUDE, ATTITUDE_QUATERNION) do.
        rate_hz = 2.0 * self.o.cfg.control.rate_hz
        try:
            await self.ap.telemetry.set_rate_position_velocity_ned(rate_hz)
        except Exception as exc:  # noqa: BLE001 - the default rates still fly, with older poses
            self.event(f"warning: cannot raise the telemetry rate to {rate_hz:.0f} Hz ({exc})")
        try:
            loss = await self.ap.param.get_param_float("COM_OF_LOSS_T")
            if loss > 1.0:
                self.event(f"warning: COM_OF_LOSS_T = {loss:.1f} s (PX4 waits that long before its own failsafe)")
        except Exception as exc:  # noqa: BLE001 - a missing param is a warning, not a stop
            self.event(f"warning: cannot read COM_OF_LOSS_T ({exc})")
        self.velocity_gains = await self._velocity_gains()
        self.roll_p_1_s = await self._roll_p()

    async def _velocity_gains(self) -> tuple[float, float, float] | None:
        """The autopilot's horizontal velocity PID (``MPC_XY_VEL_P_ACC``, ``_I_ACC``, ``_D_ACC``):
        the prior of the velocity loop's identification (core/velocity_ident.prior_from_gains).
        None, with an event, when it does not report them or they make no loop (the default prior
        then, identified in flight)."""
        try:
            gains = tuple([await self.ap.param.get_param_float(f"MPC_XY_VEL_{k}_ACC") for k in ("P", "I", "D")])
            lag, rate = velocity_ident.prior_from_gains(*gains)
        except Exception as exc:  # noqa: BLE001 - not a PX4, or an older one: identify from the default
            self.event(f"velocity loop: no gains from the autopilot ({exc}); identified from the default prior")
            return None
        self.event(
            f"velocity loop: the autopilot's gains P {gains[0]:g}, I {gains[1]:g}, D {gains[2]:g}:"
            f" prior lag {lag:.3f} s, integral time {1.0 / rate if rate > 0 else float('inf'):.2f} s"
        )
        told = self.o.cfg.vehicle.velocity_lag_s
        if told is not None:  # a belief about the loop; the gains are the loop (config.velocity_ident_config)
            self.event(f"velocity loop: [vehicle] velocity_lag_s = {told:g} s set aside for the autopilot's own gains")
        return gains

    async def _roll_p(self) -> float | None:
        """The autopilot's attitude gain ``MC_ROLL_P`` [1/s]: its tilt follows a demand through
        about 1 / ``MC_ROLL_P``, which the setpoint leads (core/setpoint.py, the attitude's lag).
        None, with an event, when it does not report it (no attitude lag led)."""
        try:
            roll_p = float(await self.ap.param.get_param_float("MC_ROLL_P"))
        except Exception as exc:  # noqa: BLE001 - not a PX4, or an older one: no attitude lead
            self.event(f"attitude loop: no MC_ROLL_P from the autopilot ({exc}); no attitude lag led")
            return None
        d = self.velocity_gains[2] if self.velocity_gains is not None else 0.0
        lag = velocity_ident.attitude_lag_from_gains(roll_p, d)
        self.event(f"attitude loop: the autopilot's MC_ROLL_P {roll_p:g}: the setpoint leads a {lag:.3f} s lag")
        return roll_p if roll_p > 0.0 else None

    async def _arm_and_takeoff(self) -> None:
        alt = self.o.cfg.mission.altitude_m
        await self.ap.action.set_takeoff_altitude(alt)
        await self.ap.action.arm()
        self.goto(State.TAKEOFF, "armed")
        await self.ap.action.takeoff()
        end_mono_s = time.monotonic() + self.o.cfg.flight.takeoff_timeout_s
        while time.monotonic() < end_mono_s:
            p = self.ap.pose()
            if p is not None and self.flog:
                self.flog.pose_row(clock.now_s(), self.state.value, self._mode_name(), p)
            if p is not None and abs(p.z_m - alt) < 0.1 and self.ap.mode() == FlightMode.HOLD:
                return
            await asyncio.sleep(0.1)
        raise Abort("takeoff did not reach the mission altitude in time")

    async def _ready(self) -> float:
        """Announce, wait for all, agree on a start epoch, be in offboard by then."""
        cfg = self.o.cfg
        my_ready = clock.now_s()
        self.peers.ready[self.o.uav_id] = my_ready
        team = {u.id for u in cfg.uavs}
        period = 1.0 / cfg.control.rate_hz
        end_mono_s = time.monotonic() + cfg.flight.ready_timeout_s
        start_epoch = None
        start: tuple[float, float, float, float] | None = None  # the flying start (_flying_start)
        streamed_since = None
        tries = 0
        next_try_mono_s = 0.0
        ready_seen_mono_s = 0.0
        clock_checked = False
        while True:
            self.peers.publish(my_ready, cfg.control.law, "ready")
            self._check_link()
            if self.peers.conflicts:
                u, boots = next(iter(self.peers.conflicts.items()))
                raise Abort(f"two companions speak for UAV {u} (boots {', '.join(sorted(boots))}): stop the stale one")
            if start_epoch is None and team <= set(self.peers.ready):
                start_epoch = max(self.peers.ready[i] for i in team) + cfg.start_lead_s()
                run = self.peers.agree_run(start_epoch)
                self.event(f"team ready: start at epoch {start_epoch:.3f}, run {run}")
                start = self._flying_start()
                ready_seen_mono_s = time.monotonic()
            if start_epoch is not None and not clock_checked and time.monotonic() - ready_seen_mono_s > 0.5:
                clock_checked = True  # half a second of two-way ready traffic, before offboard
                self._check_clocks()
            if start_epoch is not None:
                await self._start_setpoint(start, start_epoch)
                streamed_since = streamed_since or time.monotonic()
                in_offboard = self.offboard_ack_mono_s is not None
                if not in_offboard and time.monotonic() - streamed_since > 1.2 and time.monotonic() >= next_try_mono_s:
                    tries += 1
                    try:
                        await self.ap.start_offboard()
                        self.offboard_ack_mono_s = time.monotonic()
                        self.watchdog.armed = True
                        if not self.watchdog.is_alive():
                            self.watchdog.start()
                    except Exception as exc:  # noqa: BLE001 - OffboardError: retry, bounded
                        self.event(f"offboard start refused ({exc}), try {tries}/{cfg.flight.offboard_retries}")
                        if tries >= cfg.flight.offboard_retries:
                            raise Abort("offboard refused by the autopilot") from None
                        next_try_mono_s = time.monotonic() + 0.5
                if clock.now_s() >= start_epoch:
                    if self.offboard_ack_mono_s is None:
                        raise Abort("not in offboard at the start epoch")
                    self._log_start(start)
                    return start_epoch
            if time.monotonic() > end_mono_s:
                raise Abort("team not ready in time")
            await asyncio.sleep(period)

    def _flying_start(self) -> tuple[float, float, float, float] | None:
        """Where this UAV's run-up begins and the believed velocity loop it leads through (lag,
        1 / tau_i); None: ``flight.runup_s`` = 0, start from the hover. The point is the
        config's (``MissionConfig.runup_bounds``, checked against the arena at load)."""
        u, t = self.uav, self.o.cfg.flight.runup_s
        if t <= 0.0:
            return None
        x0, y0 = self.o.cfg.runup_bounds()[self.idx]
        vcfg = velocity_ident_config(self.o.cfg, self.velocity_gains)  # the believed loop, as the lead has it
        self.event(
            f"flying start: hover {math.hypot(x0 - u.x_m, y0 - u.y_m):.2f} m behind the start pose,"
            f" then {t:.1f} s straight at {u.speed_m_s} m/s"
        )
        return x0, y0, vcfg.prior_lag_s, vcfg.prior_integral_1_s

    async def _start_setpoint(self, start: tuple[float, float, float, float] | None, start_epoch: float) -> None:
        """Before the start epoch: the hover (until offboard is granted), then the move to the
        run-up point, then the run-up along the start heading (:mod:`companion.core.runup`)."""
        p = self.ap.pose()
        if start is None or p is None or self.offboard_ack_mono_s is None:
            await self._hover_setpoint()
            return
        u, t_r = self.uav, self.o.cfg.flight.runup_s
        to_epoch_s = start_epoch - clock.now_s()
        if to_epoch_s > t_r:
            fwd, left, rate = runup.hold_command(
                p.x_m, p.y_m, p.theta_rad, start[0], start[1], u.theta_rad, u.max_yaw_rate_rad_s
            )
        else:
            fwd, left, rate = runup.runup_command(
                p.x_m,
                p.y_m,
                p.theta_rad,
                p.vx_m_s,
                p.vy_m_s,
                u.x_m,
                u.y_m,
                u.theta_rad,
                u.speed_m_s,
                u.max_yaw_rate_rad_s,
                start[2],
                start[3],
                t_r,
                to_epoch_s,
            )
        await self.ap.send_setpoint(fwd, self._down(p), rate, left)
        self.last_setpoint_mono_s = time.monotonic()

    def _log_start(self, start: tuple[float, float, float, float] | None) -> None:
        p = self.ap.pose()
        if start is None or p is None:
            return
        u = self.uav
        dx, dy = p.x_m - u.x_m, p.y_m - u.y_m
        c, s = math.cos(u.theta_rad), math.sin(u.theta_rad)
        self.event(
            f"flying start: at the epoch {dx * c + dy * s:+.2f} m past the start pose, {dy * c - dx * s:+.2f} m to"
            " its left,"
            f" {math.hypot(p.vx_m_s, p.vy_m_s):.2f} m/s on course {math.degrees(p.course_rad(0.1)):.0f} deg"
            f" (start heading {math.degrees(u.theta_rad):.0f} deg)"
        )

    async def _hover_setpoint(self) -> None:
        p = self.ap.pose()
        down = self._down(p) if p else 0.0
        await self.ap.send_setpoint(0.0, down, 0.0)
        self.last_setpoint_mono_s = time.monotonic()

    def _down(self, p: Pose) -> float:
        f = self.o.cfg.flight
        return max(-f.max_climb_m_s, min(f.max_climb_m_s, f.altitude_gain * (p.z_m - self.o.cfg.mission.altitude_m)))

    async def _fly(self, start_epoch: float) -> None:
        cfg, u = self.o.cfg, self.uav
        lcfg = law_config(cfg)  # steers the measured course; its lag is believed, then identified
        lstate = LawState()
        icfg = ident_config(cfg)
        istate = ident.IdentState.initial(1, icfg)
        omega_prev = 0.0  # the command held over the period that ends at this tick
        vcfg = velocity_ident_config(cfg, self.velocity_gains, self.roll_p_1_s)  # the loop, led away in the setpoint
        vstate = velocity_ident.VelocityIdentState.initial(1, vcfg)
        next_ident_log = 5.0
        trim = 0.0  # the forward-speed trim (core/setpoint.speed_trim)
        slow = (0.0, 0.0)  # the turn's acceleration the velocity loop's integral supplies (core/setpoint.py)
        w_nose_prev: float | None = None  # the nose's rate a tick ago (its change: the attitude's lead)
        period = 1.0 / cfg.control.rate_hz
        radius = cfg.mission.arrival_radius_m
        next_tick_mono_s = time.monotonic()
        limit_mono_s = time.monotonic() + cfg.flight.max_flight_s
        last_tick_mono_s = None
        held_since: float | None = None  # hovering in place while the pose is stale
        inside = False  # within the arrival radius at the last tick
        prev_xy: tuple[float, float] | None = None  # where the last tick's arrival test stood
        last_pose_mono_s = float("nan")  # receive time of the pose the last tick used
        while True:
            tick_mono_s = time.monotonic()
            now_epoch_s = clock.now_s()
            if self.watchdog.fired:
                raise Abort("watchdog fired: the control loop stalled, Hold was commanded")
            self._check_link()
            mode = self._check_mode(tick_mono_s)
            pose = self.pose()
            if pose is None:
                raise Abort("pose lost (no pose at all)")
            age = tick_mono_s - pose.received_mono_s
            if age > cfg.flight.pose_timeout_s:
                held_since = held_since or tick_mono_s
                if tick_mono_s - held_since > cfg.flight.pose_lost_s:
                    raise Abort(f"pose lost (age {age:.2f} s)")
                if held_since == tick_mono_s:
                    self.event(f"pose stale (age {age:.2f} s): hovering in place, the team waits")
                obs = self._obs(pose.x_m, pose.y_m, pose.theta_rad, now_epoch_s)
                value, lstate = hold_value(obs, lstate, lcfg, float(istate.lag_s[0]) + period)
                istate, omega_prev = ident.restart(istate), 0.0
                vstate, slow, w_nose_prev = velocity_ident.restart(vstate), (0.0, 0.0), None
                await self.ap.send_setpoint(0.0, 0.0, 0.0)
                self.last_setpoint_mono_s = time.monotonic()
                self.peers.publish(float(value), cfg.control.law, "fly")
                next_tick_mono_s = await _next_tick(next_tick_mono_s, period)
                continue
            if held_since is not None:
                self.event(f"pose back after {tick_mono_s - held_since:.2f} s: resuming")
                held_since = None
            if self.box is not None and not self.box.contains(pose.x_m, pose.y_m, pose.z_m):
                raise Abort(f"left the arena at ({pose.x_m:.2f}, {pose.y_m:.2f}, {pose.z_m:.2f})")
            if tick_mono_s > limit_mono_s:
                raise Abort("no arrival within flight.max_flight_s")
            # carry the pose to now along the measured velocity (age from above)
            x_now, y_now = pose.x_m + pose.vx_m_s * age, pose.y_m + pose.vy_m_s * age
            course = pose.course_rad(0.5 * u.speed_m_s)
            fresh = pose.received_mono_s != last_pose_mono_s  # a new sample, not the one an earlier tick had
            last_pose_mono_s = pose.received_mono_s
            # The loop as it really ticks (an overloaded computer ticks late): the law, the
            # identifiers and the trim all take the time since the last tick.
            elapsed_s = None if last_tick_mono_s is None else tick_mono_s - last_tick_mono_s
            if cfg.control.identify:
                # The course model holds at speed only: accelerating from hover, the course is the
                # yaw, then the velocity's direction (one early fit read 0.83 s for a 0.2 s loop).
                at_speed = math.hypot(pose.vx_m_s, pose.vy_m_s) >= 0.8 * u.speed_m_s
                istate = ident.update(istate, [course], [omega_prev], icfg, fresh and at_speed, elapsed_s)
            obs = self._obs(x_now, y_now, course, now_epoch_s, float(istate.lag_s[0]), float(istate.dead_s[0]))
            if cfg.control.identify:  # the deadline is priced on what was measured (the law's stage 1b)
                obs.deadline_coast_s = float(ident.deadline_coast_s(istate, icfg)[0])
            obs.fresh = fresh
            obs.period_s = elapsed_s  # the loop as it runs (an overloaded computer ticks late)
            held_s = period if elapsed_s is None else elapsed_s  # the last command was held this long
            while self.peers.events:  # peer joins, leaves, withdrawals: into the log
                self.event(self.peers.events.pop(0)[1])
            nmax = self.peers.neighbour_max(now_epoch_s)
            window_before = lstate.watch_s
            omega, value, lstate, counts = step(obs, nmax, lstate, lcfg)
            if self.ccfg is not None:
                omega = self._avoid(
                    float(omega),
                    x_now,
                    y_now,
                    course,
                    now_epoch_s,
                    float(lstate.deadline_s) - now_epoch_s,
                    held_s,
                    bool(lstate.absorbing),
                )
                lstate = replace(lstate, omega_cmd=omega)  # the law's model follows what was sent
            omega_prev = float(omega)
            if now_epoch_s - start_epoch >= next_ident_log:
                next_ident_log += 5.0
                self.event(self._ident_text(istate, vstate))
            if lstate.receding_s > 0:
                raise Abort(
                    receding_cause(
                        float(lstate.receding_s), float(lstate.receding_own_s), lcfg.converge_window_s, self.steered_s
                    )
                )
            if lstate.watch_s != window_before:  # the monitor's window restarted
                self.steered_s = 0.0
            down = self._down(pose)
            gyro = self.ap.yaw_rate_enu_rad_s()  # the nose's measured rate; else the law's model of it
            w_nose = float(lstate.omega_act) if gyro is None else gyro
            w_dot = 0.0 if w_nose_prev is None or held_s <= 0.0 else (w_nose - w_nose_prev) / held_s
            w_nose_prev = w_nose
            speed_now = math.hypot(pose.vx_m_s, pose.vy_m_s)  # the speed it flies, held at the one it plans on
            c = cfg.control
            forward, left, trim, slow = shape(
                trim,
                slow,
                u.speed_m_s,
                speed_now,
                w_nose,
                pose.theta_rad,
                held_s,
                float(vstate.lag_s[0]),
                float(vstate.integral_1_s[0]),
                c.speed_hold_s,
                c.speed_trim_max,
                fresh and speed_now >= 0.8 * u.speed_m_s,
                vcfg.attitude_lag_s,
                w_dot,
            )
            if cfg.control.identify:
                sp = body_to_world(forward, left, pose.theta_rad + 0.5 * period * w_nose)  # turned with the nose
                vstate = velocity_ident.update(vstate, [[pose.vx_m_s, pose.vy_m_s]], [sp], vcfg, fresh, elapsed_s)
            await self.ap.send_setpoint(forward, down, float(omega), left)
            sent_mono_s = time.monotonic()
            self.last_setpoint_mono_s = sent_mono_s
            self.peers.publish(
                float(value),
                cfg.control.law,
                "fly",
                (x_now, y_now, pose.vx_m_s, pose.vy_m_s, w_nose),
                bool(lstate.absorbing),  # time to lose: it gives way (companion.core.cbf, "Right of way")
            )
            r = math.hypot(u.target_x_m - pose.x_m, u.target_y_m - pose.y_m)  # logged with the pose's age
            # The arrival test: the move since the last tick (carried to now) against the disc.
            x0, y0 = prev_xy if prev_xy is not None else (x_now, y_now)
            r_now = pass_distance_m(x0, y0, x_now, y_now, u.target_x_m, u.target_y_m)
            prev_xy = (x_now, y_now)
            if self.flog:
                self.flog.row(
                    now_epoch_s,
                    pose,
                    r,
                    value,
                    nmax,
                    float(omega),
                    forward,  # the setpoint sent (trimmed and led), not the speed planned on
                    down,
                    getattr(mode, "name", str(mode)),
                    self.state.value,
                    self.peers.table.ages(now_epoch_s),
                    tick_mono_s - last_tick_mono_s if last_tick_mono_s else 0.0,
                    age,
                    sent_mono_s - pose.received_mono_s,
                    left,
                    float(istate.lag_s[0]),
                    float(vstate.lag_s[0]),
                    float(istate.dead_s[0]),
                    float(vstate.integral_1_s[0]),
                )
            last_tick_mono_s = tick_mono_s
            if self.o.stall_at_s is not None and now_epoch_s - start_epoch > self.o.stall_at_s:
                self.o.stall_at_s = None
                self.event(f"fault injection: event loop stalls for {self.o.stall_for_s} s")
                time.sleep(self.o.stall_for_s)  # deliberately blocking: the watchdog must act
            if r_now <= radius and counts:
                self.goto(State.ARRIVED, f"within {r_now:.3f} m of the target at epoch {now_epoch_s:.3f}")
                return
            if r_now <= radius and not inside:  # early: the law flies through and comes back
                self.event(f"fly-through: within {r_now:.3f} m but not due yet")
            inside = r_now <= radius
            next_tick_mono_s = await _next_tick(next_tick_mono_s, period)

    def _avoid(
        self,
        omega: float,
        x_m: float,
        y_m: float,
        course_rad: float,
        now_s: float,
        to_deadline_s: float,
        period_s: float = 0.02,
        yielding: bool = False,
    ) -> float:
        """The law's rate through the barrier filter (companion.core.cbf, the simulator's function),
        against every member's said position carried to now along its said velocity, and its
        said turn rate (a flying one's; the filter counts it in dh/dt).

        A member that flies is predicted along its velocity, with its age (older than the
        filter's ``stale_after_s`` it is an obstacle and the margin widens); one that arrived
        holds its position (age 0, an obstacle that does not move); one that withdrew (pilot,
        abort) is an obstacle of growing margin until its position is ``TRAFFIC_FORGET_S`` old. An
        arrived member is never forgotten: it holds or has landed there, whether its companion
        still speaks or has ended (a late UAV's second lap flew over a landed one 3 s after its
        companion went quiet). The look-ahead ends at the team's deadline (``cbf.horizon``).
        ``period_s``: the time since the last tick (the drop-back waits out a persistent block);
        ``yielding``: the law has this UAV losing time; each member says its own (the right of way
        goes to the one with none to lose).
        """
        u = self.uav
        rows = []
        for uid, t in self.peers.traffic.items():
            age = max(0.0, now_s - t.stamp_s)
            if uid == self.o.uav_id or (age > TRAFFIC_FORGET_S and t.state != "arrived"):
                continue
            flying = t.state == "fly"
            k = age if flying else 0.0
            vx, vy = (t.vx_m_s, t.vy_m_s) if flying else (0.0, 0.0)
            rows.append(
                (
                    uid,
                    t.x_m + vx * k,
                    t.y_m + vy * k,
                    vx,
                    vy,
                    flying,
                    0.0 if t.state == "arrived" else age,
                    t.w_rad_s,
                    t.yielding,  # the filter reads it of the cooperative (flying, fresh) ones only
                )
            )
        if not rows and self.walls is None:
            self.drop_back = cbf.DropBack.none(1)
            return omega
        cols = list(zip(*rows, strict=True)) if rows else [()] * 9  # one (1, K) row per neighbour quantity
        ox, oy, ovx, ovy, ages, turn = (np.asarray(c, float).reshape(1, -1) for c in (*cols[1:5], cols[6], cols[7]))
        coop, yielding_j = (np.asarray(c, bool).reshape(1, -1) for c in (cols[5], cols[8]))
        w, active, infeasible, drop = cbf.filter_rate(
            np.array([omega]),
            np.array([x_m]),
            np.array([y_m]),
            np.array([course_rad]),
            np.array([u.speed_m_s]),
            np.array([u.max_yaw_rate_rad_s]),
            ox,
            oy,
            ovx,
            ovy,
            np.ones(ox.shape, bool),
            coop,
            ages,
            self.o.cfg.avoidance.disk_radius_m,
            self.ccfg,
            cbf.horizon(np.array([to_deadline_s]), self.ccfg),
            self.drop_back,
            np.asarray(cols[0], int).reshape(1, -1),
            period_s,
            np.array([yielding]),
            turn,  # the filter counts a cooperative one's only
            self.walls,
            yielding_j,
        )
        d = np.hypot(ox - x_m, oy - y_m)[0]
        nearest_text = f"nearest UAV {rows[int(np.argmin(d))][0]} at {d.min():.2f} m" if rows else "the arena's wall"
        if drop.sign[0] != 0.0 and drop.partner[0] != self.drop_back.partner[0]:
            self.event(
                f"avoidance: dropping back behind UAV {int(drop.partner[0])},"
                f" turning {'left' if drop.sign[0] > 0 else 'right'} at full rate (abreast, held off its turn)"
            )
        self.drop_back = drop
        if bool(active[0]):
            self.avoid_ticks += 1
            self.steered_s += period_s  # (the convergence monitor's line says how long, in its window)
            self.avoid_infeasible += int(bool(infeasible[0]))
            if self.avoiding_since is None:
                self.avoiding_since = now_s
                self.event(
                    f"avoidance: steering clear ({nearest_text})"
                    + (", no rate meets every constraint" if bool(infeasible[0]) else "")
                )
        elif self.avoiding_since is not None:
            self.event(f"avoidance: clear after {now_s - self.avoiding_since:.2f} s ({nearest_text})")
            self.avoiding_since = None
        return float(w[0])

    def _obs(
        self, x_m: float, y_m: float, theta_rad: float, now_s: float, lag_s: float | None = None, dead_s: float = 0.0
    ) -> Obs:
        u = self.uav
        return Obs(
            x_m, y_m, theta_rad, u.target_x_m, u.target_y_m, u.speed_m_s, u.max_yaw_rate_rad_s, now_s, lag_s, dead_s
        )

    @staticmethod
    def _ident_text(istate: ident.IdentState, vstate: velocity_ident.VelocityIdentState) -> str:
        return (
            f"identified turn response: lag {float(istate.lag_s[0]):.3f} s, dead time {float(istate.dead_s[0]):.3f} s"
            f" ({int(istate.evidence[0])} excited periods); velocity loop lag {float(vstate.lag_s[0]):.3f} s,"
            f" integral {_integral_text(float(vstate.integral_1_s[0]))}"
        )

    def _check_mode(self, tick_mono_s: float) -> FlightMode | None:
        """Offboard as expected, or a pilot took over: then stop commanding at once, never fight."""
        mode = self.ap.mode()
        if mode == FlightMode.OFFBOARD:
            self.offboard_seen = True
        elif not self.offboard_seen and tick_mono_s - self.offboard_ack_mono_s > 3.0:
            raise Abort("offboard accepted but never reported by the autopilot")
        elif self.offboard_seen:
            self.watchdog.armed = False
            self.peers.publish(0.0, self.o.cfg.control.law, "withdrawn")
            raise Abort(
                f"mode changed to {getattr(mode, 'name', mode)} (pilot takeover, or PX4's own failsafe):"
                " stop commanding",
                hold=False,
            )
        return mode

    def pose(self) -> Pose | None:
        """Newest pose from the configured source (never a queued one)."""
        return self.mocap.pose() if self.mocap is not None else self.ap.pose()

    async def _finish_arrived(self) -> None:
        self.watchdog.armed = False
        p = self.pose()
        # where it now holds: an obstacle for whoever is still flying (companion.core.cbf)
        self.peers.publish(0.0, self.o.cfg.control.law, "arrived", (p.x_m, p.y_m, 0.0, 0.0, 0.0) if p else None)
        await self.ap.action.hold()
        self.event("after the arrival: Hold commanded")
        if self.o.cfg.flight.land_on_arrival:
            await self.ap.action.land()
            self.event("after the arrival: Land commanded")
            end_mono_s = time.monotonic() + 30
            shown = self._mode_name()
            while self.ap.is_armed() and time.monotonic() < end_mono_s:
                await asyncio.sleep(0.2)
                if (p := self.ap.pose()) is not None and self.flog:
                    self.flog.pose_row(clock.now_s(), self.state.value, self._mode_name(), p)
                if (now := self._mode_name()) != shown:  # PX4's own report (1 Hz heartbeat): Hold, Land
                    self.event(f"flight mode {now}")
                    shown = now
            self.event("landed and disarmed" if not self.ap.is_armed() else "still armed 30 s after Land")

    async def _abort(self, exc: Abort) -> None:
        self.watchdog.armed = False
        self.result = f"aborted: {exc.why}"
        self.goto(State.ABORT, exc.why)
        try:
            self.peers.publish(0.0, self.o.cfg.control.law, "withdrawn")
        except Exception:  # noqa: BLE001 - the peers may be the thing that failed
            pass
        if exc.hold and self.ap.system is not None:
            refused = await asyncio.get_running_loop().run_in_executor(None, self.ap.hold_now)
            self.event(hold_outcome(refused))


def _integral_text(rate_1_s: float) -> str:
    """The velocity loop's identified integral time, in words (1 / rate; none for a first-order loop)."""
    return f"{1.0 / rate_1_s:.1f} s" if rate_1_s > 0 else "none"
