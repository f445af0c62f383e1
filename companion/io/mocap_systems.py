"""The motion-capture systems the bridge (:mod:`companion.io.mocap_bridge`) speaks to.

A table of its own so that every command's parser can list them (``companion mocap --system``)
without importing the bridge and what it needs (numpy, the signatures, Zenoh's protocol).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class System:
    """A mocap system libmotioncapture speaks to, and what the bridge must know of it."""

    name: str  # libmotioncapture's type name
    note: str  # shown by --help: its usual axes and what to give
    needs_host: bool = True  # connects to a server: --host
    static: bool = False  # bodies never move by design (no frozen test)


SYSTEMS: dict[str, System] = {
    s.name: s
    for s in (
        System("vicon", "Vicon DataStream (Tracker, Nexus): Z-up"),
        System("optitrack", "OptiTrack Motive over NatNet: Y-up unless Motive streams Z-up ([mocap] axes)"),
        System("qualisys", "Qualisys Track Manager (RT protocol): Z-up"),
        System("vrpn", "any VRPN server: axes as the server streams them"),
        System("nokov", "NOKOV XINGYING: Z-up"),
        System("motionanalysis", "Motion Analysis Cortex: axes as Cortex streams them"),
        System("mock", "fixed bodies from --mock-body (dry runs, tests)", needs_host=False, static=True),
    )
}
