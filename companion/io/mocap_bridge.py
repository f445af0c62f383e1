"""The motion-capture bridge: a lab's mocap rigid bodies onto the team's mocap keys.

One frame goes through named stages, each written once:

1. **read**: the ``motioncapture`` library (libmotioncapture's Python binding: one API over Vicon,
   OptiTrack, Qualisys, VRPN, NOKOV, Motion Analysis, and a ``mock`` system with fixed bodies)
   gives ``{name: rigid body}`` per frame (:func:`connect`, :func:`read_frame`);
2. **map**: each UAV's body (``[[uav]] mocap_body``, default ``uav<id>``) from the system's
   frame to the mission's ENU frame (``[mocap]``, :mod:`companion.core.mocap_frame`);
3. **screen**: missing, occluded (NaN), frozen and jumping bodies are not published and are
   counted (:mod:`companion.core.pose_screen`); the companion hovers through its pose timeout;
4. **stamp**: the synchronised wall clock at the frame's arrival minus the system's latency;
5. **sign and put** (:class:`PosePublisher`): ``companion/v1/<mission>/mocap/<id>``, signed with
   the team's ``mocap`` key, one sequence per UAV, one random ``boot`` per process.

SITL's simulated mocap (``sitl.mocap``) hands the fake autopilots' true poses, expressed in the
configured mocap frame, to the same :class:`MocapBridge`: what the replays test is what flies.
"""

from __future__ import annotations

import math
import secrets
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from companion import auth, clock, protocol
from companion.config import MissionConfig, frame_map, screen_config
from companion.core.mocap_frame import FrameMap, to_system, to_world
from companion.core.pose_screen import REASONS, PoseScreen, ScreenConfig
from companion.io.mocap_systems import SYSTEMS, System

#: one body of a frame: position (3,) in the system's frame [m], orientation (w, x, y, z).
RawBody = tuple[Sequence[float], Sequence[float]]


class PosePublisher:
    """Signs and puts stamped ENU poses on the UAVs' mocap keys: the one publisher of mocap poses."""

    def __init__(self, session, mission: str, uav_ids: Sequence[int], creds: auth.Credentials = auth.NONE) -> None:
        self.mission = mission
        self.creds = creds
        self.boot = secrets.token_hex(8)
        self._pubs = {i: session.declare_publisher(protocol.key(mission, "mocap", i)) for i in uav_ids}
        self._seq = dict.fromkeys(uav_ids, 0)
        self.sent: Counter = Counter()
        self.closed = False

    def publish(self, uav_id: int, stamp_epoch_s: float, x_m: float, y_m: float, z_m: float, yaw_rad: float) -> None:
        if self.closed:  # a delayed frame after close()
            return
        pose = protocol.MocapPose(uav_id, self._seq[uav_id], stamp_epoch_s, x_m, y_m, z_m, yaw_rad, self.boot)
        self._seq[uav_id] += 1
        self._pubs[uav_id].put(protocol.encode_mocap(pose, self.mission, self.creds.sign, self.creds.team_id))
        self.sent[uav_id] += 1

    def close(self) -> None:
        self.closed = True
        for p in self._pubs.values():
            p.undeclare()


class MocapBridge:
    """Frames of named rigid bodies in, screened and signed ENU poses out (stages 2-5)."""

    def __init__(
        self,
        publisher: PosePublisher,
        bodies: Mapping[str, int],
        frame: FrameMap | None = None,
        screen: ScreenConfig | None = None,
        rate_hz: float = 0.0,
        latency_s: float = 0.0,
    ) -> None:
        self.publisher = publisher
        self.names = list(bodies)
        self.ids = [bodies[n] for n in self.names]
        self.frame_map = frame or FrameMap()
        self.screen = PoseScreen(len(self.names), screen or ScreenConfig())
        self.period_s = 1.0 / rate_hz if rate_hz > 0 else 0.0
        self.latency_s = latency_s
        n = len(self.names)
        self.rejected: dict[str, Counter] = {name: Counter() for name in self.names}
        self.published: Counter = Counter()
        self.last_world = np.full((n, 4), np.nan)  # x, y, z [m], yaw [rad] of the last good pose
        self.last_good_epoch_s = np.full(n, -math.inf)
        self._due_epoch_s = np.full(n, -math.inf)  # the rate cap: a body's next publish is due then
        self.frames = 0
        self.others: set[str] = set()  # bodies the system tracks that no UAV claims

    @classmethod
    def for_mission(
        cls, cfg: MissionConfig, publisher: PosePublisher, static: bool = False, rate_hz: float | None = None
    ) -> MocapBridge:
        """The bridge ``[mocap]`` and ``[[uav]] mocap_body`` describe."""
        m = cfg.mocap
        return cls(
            publisher,
            {u.body_name: u.id for u in cfg.uavs},
            frame_map(cfg),
            screen_config(cfg, static),
            m.rate_hz if rate_hz is None else rate_hz,
            m.latency_s,
        )

    def frame(
        self, bodies: Mapping[str, RawBody], arrival_epoch_s: float, latency_s: float | None = None
    ) -> np.ndarray:
        """One frame: screen, map, stamp and publish every UAV's body; returns the reasons (``""``: sent)."""
        self.frames += 1
        n = len(self.names)
        pos = np.full((n, 3), np.nan)
        quat = np.full((n, 4), np.nan)
        present = np.zeros(n, dtype=bool)
        for k, name in enumerate(self.names):
            body = bodies.get(name)
            if body is not None:
                pos[k], quat[k], present[k] = body[0], body[1], True
        if len(bodies) > int(present.sum()):
            self.others.update(set(bodies) - set(self.names))
        with np.errstate(invalid="ignore", divide="ignore"):  # a zero or NaN quaternion: screened as nan
            world, yaw = to_world(self.frame_map, pos, quat)
        stamp = arrival_epoch_s - (self.latency_s if latency_s is None else latency_s)
        quat[~np.isfinite(yaw)] = np.nan
        reasons = self.screen.check(stamp, world, quat, present)
        for k, why in enumerate(reasons):
            if why:
                self.rejected[self.names[k]][why] += 1
                continue
            self.last_world[k] = (*world[k], yaw[k])
            self.last_good_epoch_s[k] = stamp
            if stamp + 1e-3 * self.period_s < self._due_epoch_s[k]:  # (a frame on time, give or take rounding)
                continue
            # due times step by the period (the cap's rate on average, whatever the frame rate),
            # and at least half a period ahead (no burst after a gap)
            self._due_epoch_s[k] = max(self._due_epoch_s[k] + self.period_s, stamp + 0.5 * self.period_s)
            x, y, z = world[k]
            self.publisher.publish(self.ids[k], stamp, float(x), float(y), float(z), float(yaw[k]))
            self.published[self.names[k]] += 1
        return reasons

    def status_line(self, now_epoch_s: float, since: Counter, interval_s: float) -> str:
        """One line: per UAV its body, publish rate and age (or why not), then the rejections."""
        parts = []
        for k, name in enumerate(self.names):
            rate = (self.published[name] - since[name]) / interval_s if interval_s > 0 else 0.0
            age = now_epoch_s - self.last_good_epoch_s[k]
            if rate > 0:
                parts.append(f"uav{self.ids[k]} {name!r} {rate:.0f} Hz age {age * 1e3:.0f} ms")
            else:
                worst = self.rejected[name].most_common(1)
                why = worst[0][0].upper() if worst else "NO FRAME"
                seen = f"last {age:.1f} s ago" if math.isfinite(age) else "never seen"
                parts.append(f"uav{self.ids[k]} {name!r} {why} ({seen})")
        bad = {f"{n}:{r}": c for n, cnt in self.rejected.items() for r, c in cnt.items() if c}
        tail = "  rejected " + ", ".join(f"{k} {v}" for k, v in sorted(bad.items())) if bad else ""
        return "mocap: " + " | ".join(parts) + tail

    def check_lines(self, cfg: MissionConfig) -> list[str]:
        """The calibration check: where each UAV's body is in the mission frame, against its start."""
        lines = []
        for k, name in enumerate(self.names):
            u = cfg.uavs[cfg.index_of(self.ids[k])]
            if not math.isfinite(self.last_good_epoch_s[k]):
                worst = self.rejected[name].most_common(1)
                lines.append(f"uav{u.id} body {name!r}: no good pose ({worst[0][0] if worst else 'not in any frame'})")
                continue
            x, y, z, yaw = self.last_world[k]
            off = math.hypot(x - u.x_m, y - u.y_m)
            turn = math.degrees(math.remainder(yaw - u.theta_rad, math.tau))
            verdict = (
                "at its start" if off <= 0.5 and abs(turn) <= 30 else "NOT at its start: check [mocap] axes/origin"
            )
            lines.append(
                f"uav{u.id} body {name!r}: x {x:+.3f} y {y:+.3f} z {z:+.3f} m yaw {math.degrees(yaw):+.1f} deg"
                f" | start {off:.2f} m, {turn:+.0f} deg away: {verdict}"
            )
        if self.others:
            lines.append(f"also tracked, no UAV's body: {', '.join(sorted(self.others))}")
        return lines


# ---- stage 1: the motioncapture library -----------------------------------------------------


def mock_spec(bodies: Mapping[str, RawBody]) -> str:
    """libmotioncapture's mock system takes its bodies as ``name(x,y,z,qw,qx,qy,qz);...``."""
    return ";".join(f"{n}({','.join(f'{v:.9g}' for v in (*p, *q))})" for n, (p, q) in bodies.items())


def mock_bodies_at_starts(cfg: MissionConfig) -> dict[str, RawBody]:
    """Every UAV's body at its start pose, in the configured mocap frame (a dry run's default)."""
    enu = np.array([[u.x_m, u.y_m, 0.0] for u in cfg.uavs])
    p, q = to_system(frame_map(cfg), enu, np.array([u.theta_rad for u in cfg.uavs]))
    return {u.body_name: (tuple(p[i]), tuple(q[i])) for i, u in enumerate(cfg.uavs)}


def connect(
    system: System, host: str | None, mock: Mapping[str, RawBody] | None = None, say: Callable[[str], None] = print
):
    """A connected ``motioncapture.MotionCapture``; says what it waits for while the SDK connects."""
    try:
        import motioncapture
    except ImportError as exc:  # pragma: no cover - a dependency of the package
        raise RuntimeError("the motioncapture package is not installed (pip install motioncapture)") from exc
    opts = {"rigid_bodies": mock_spec(mock or {})} if system.name == "mock" else {"hostname": host or ""}
    result: dict = {}

    def run() -> None:
        try:
            result["mc"] = motioncapture.connect(system.name, opts)
        except Exception as exc:  # the SDKs raise RuntimeError with their own text
            result["error"] = exc

    t = threading.Thread(target=run, name="mocap-connect", daemon=True)
    t.start()
    waited = 0.0
    while t.is_alive():
        t.join(1.0)
        waited += 1.0
        if t.is_alive() and (waited in (1.0, 5.0) or waited % 15 == 0):
            say(f"companion mocap: connecting to {system.name} at {host} ({waited:.0f} s; is the server up?)")
    if "error" in result:
        raise RuntimeError(f"{system.name} at {host}: {result['error']}")
    return result["mc"]


def read_frame(mc) -> dict[str, RawBody]:
    """Wait for the system's next frame; its rigid bodies by name."""
    mc.waitForNextFrame()
    out = {}
    for name, b in mc.rigidBodies.items():
        r = b.rotation
        out[name] = (tuple(float(v) for v in b.position), (float(r.w), float(r.x), float(r.y), float(r.z)))
    return out


def run(
    mc,
    bridge: MocapBridge,
    *,
    duration_s: float = math.inf,
    status_every_s: float = 1.0,
    say: Callable[[str], None] = print,
    stop: threading.Event | None = None,
) -> None:
    """Read, bridge and report until ``duration_s`` has passed or ``stop`` is set."""
    t0 = last = time.monotonic()
    since = Counter(bridge.published)
    while not (stop is not None and stop.is_set()) and time.monotonic() - t0 < duration_s:
        frame = read_frame(mc)
        bridge.frame(frame, clock.now_s())
        now = time.monotonic()
        if now - last >= status_every_s:
            say(bridge.status_line(clock.now_s(), since, now - last))
            since, last = Counter(bridge.published), now


__all__ = ["REASONS", "SYSTEMS", "MocapBridge", "PosePublisher", "System", "connect", "read_frame", "run"]
