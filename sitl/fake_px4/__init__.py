"""A fake PX4 autopilot on the wire: pymavlink, MAVLink 2 over UDP, asyncio.

The real MAVSDK v4 drives it exactly as it drives PX4 SITL. Instance I uses system id I + 1 and
sends from 127.0.0.1:14580+I to 127.0.0.1:14540+I (``udpin://0.0.0.0:14540+I`` connects), plus
a ground-station link from 18570+I to 14550. What it reproduces:

- HEARTBEAT 1 Hz (MAV_AUTOPILOT_PX4, MAV_TYPE_QUADROTOR, PX4 custom_mode, armed flag);
  SYS_STATUS with sensor health and PREARM_CHECK; EXTENDED_SYS_STATE; LOCAL_POSITION_NED,
  ATTITUDE, ATTITUDE_QUATERNION (50 Hz default, SET_MESSAGE_INTERVAL honoured);
  AUTOPILOT_VERSION and HOME_POSITION on request; PING and TIMESYNC answered.
- Parameters (read, set, list) with PX4 types, ints byte-wise.
- COMMAND_LONG / COMMAND_INT, each acknowledged as PX4's commander answers it
  (``src/modules/commander/Commander.cpp``): arm/disarm (a refusal TEMPORARILY_REJECTED),
  NAV_TAKEOFF to MIS_TAKEOFF_ALT, NAV_LAND, DO_SET_MODE (mode changes as UserModeIntention.cpp
  allows them), REQUEST_MESSAGE, SET_MESSAGE_INTERVAL; anything else UNSUPPORTED. Auto-disarm
  after landing (COM_DISARM_LAND) and without a takeoff (COM_DISARM_PRFLT).
- OFFBOARD as PX4 grants it: a setpoint arrived within COM_OF_LOSS_T and the estimate it needs is
  valid (local position for a position setpoint, local velocity for a velocity one), else
  TEMPORARILY_REJECTED (PX4: ``src/modules/commander/HealthAndArmingChecks/checks/
  offboardCheck.cpp`` sets the mode requirement, ``src/modules/commander/Commander.cpp``
  DO_SET_MODE answers TEMPORARILY_REJECTED when the mode change is refused). No time of streaming
  is asked for: one setpoint and an immediate start (MAVSDK's own example) is accepted. Setpoint
  loss for COM_OF_LOSS_T triggers the COM_OBL_RC_ACT failsafe.
- SET_POSITION_TARGET_LOCAL_NED in the frames and masks MAVSDK uses; anything else rejected and
  counted. Messages for another system id are ignored and counted; so is garbage.
- VISION_POSITION_ESTIMATE / ODOMETRY accepted; with ``vision = True`` (no GPS) the local
  position is valid only while they arrive, as with EKF2 fed by mocap.

Fault knobs (:class:`Faults`) drop or delay traffic, refuse offboard, stop heartbeats, cut the
link, and inject a mode change as if a pilot took over. A fake running as a process takes them
at run time over ``--control-port`` (see :mod:`sitl.fake_control`).

    companion fake-px4 --instance 0 --config mission_configs/table1_set1.toml
    python -m sitl.fake_px4 --instance 0 --config mission_configs/table1_set1.toml   # the same

One module per concern: ``link`` (UDP, parsing, fault knobs), ``params`` (parameters and
commands), ``commander`` (modes, arming, landed state, offboard, physics), ``telemetry`` (what
it sends), ``fake`` (the assembled vehicle and its config), ``entry`` (the process).
"""

from .commander import LANDED_IN_AIR, LANDED_LANDING, LANDED_ON_GROUND, LANDED_TAKEOFF
from .fake import FakeConfig, FakePX4, config_for_instance
from .link import Faults

__all__ = [
    "LANDED_IN_AIR",
    "LANDED_LANDING",
    "LANDED_ON_GROUND",
    "LANDED_TAKEOFF",
    "FakeConfig",
    "FakePX4",
    "Faults",
    "config_for_instance",
]
