"""The fake PX4's commander rules, each one PX4's, each driven by the real MAVSDK v4 over UDP.

The rule and its PX4 source are in ``sitl/fake_px4/commander.py`` and ``params.py``; the exact
ACK code (MAVSDK folds DENIED and TEMPORARILY_REJECTED into one COMMAND_DENIED) is read from
the fake's counters, ``cmd:<command>:<result>``.
"""

from __future__ import annotations

import asyncio
import time

import pytest
from mavlink_client import RawClient
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityBodyYawspeed
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync
from pymavlink.dialects.v20 import common as M
from test_fake_px4 import airborne, connect, until

from sitl import px4
from sitl.fake_px4 import FakeConfig, FakePX4

pytestmark = pytest.mark.sitl  # fake PX4s flown by real MAVSDK: seconds each

ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
TEMP = M.MAV_RESULT_TEMPORARILY_REJECTED


def run(instance: int, body) -> None:
    """A fake on ``instance`` and MAVSDK connected to it; ``body(fake, system)``; both stopped."""

    async def main():
        fake = FakePX4(FakeConfig(instance=instance, gcs=False))
        await fake.start()
        m, system = await connect(instance)
        try:
            await body(fake, system)
        finally:
            m.destroy()
            await fake.stop()

    asyncio.run(main())


async def ready(system) -> None:
    tel = TelemetryAsync(system)

    async def armable():
        h = await tel.health()
        return h.is_armable and h.is_local_position_ok

    assert await until(armable, 6.0)


def test_takeoff_asked_while_disarmed_is_taken_and_flies_on_arming() -> None:
    """Commander.cpp: NAV_TAKEOFF is a mode change, always allowed while disarmed
    (UserModeIntention.cpp); the climb starts when the vehicle arms."""

    async def body(fake: FakePX4, system) -> None:
        act = ActionAsync(system)
        await ready(system)
        await act.set_takeoff_altitude(1.0)
        await act.takeoff()  # disarmed: accepted (the old fake refused it)
        assert fake.mode == px4.TAKEOFF and not fake.armed
        await asyncio.sleep(0.5)
        assert fake.enu_pose()[2] == pytest.approx(0.0, abs=1e-6)  # nothing moves disarmed
        await act.arm()

        async def up():
            return fake.mode == px4.HOLD and abs(fake.enu_pose()[2] - 1.0) < 0.05

        assert await until(up, 8.0)

    run(40, body)


def test_land_mode_prevents_arming_and_a_refusal_is_temporarily_rejected() -> None:
    """mode_requirements.cpp: Land sets mode_req_prevent_arming; Commander::arm refuses, and
    handle_command answers a refused arm TEMPORARILY_REJECTED (not DENIED). Hold allows it."""

    async def body(fake: FakePX4, system) -> None:
        act = ActionAsync(system)
        await ready(system)
        await act.land()  # disarmed: any mode change is taken
        assert fake.mode == px4.LAND
        with pytest.raises(ActionError):
            await act.arm()
        assert fake.counters[f"cmd:{ARM}:{TEMP}"] >= 1 and not fake.armed
        await act.hold()
        await act.arm()
        await act.arm()  # arming an armed vehicle: ACCEPTED (TRANSITION_NOT_CHANGED)
        assert fake.armed and fake.counters[f"cmd:{ARM}:{M.MAV_RESULT_ACCEPTED}"] >= 2

    run(41, body)


def test_disarm_in_the_air_is_refused_unless_forced() -> None:
    """Commander::disarm: not landed and not forced -> TEMPORARILY_REJECTED; MAVSDK's kill()
    sends the force code 21196 and disarms in the air."""

    async def body(fake: FakePX4, system) -> None:
        act = ActionAsync(system)
        await airborne(fake, system)
        with pytest.raises(ActionError):
            await act.disarm()
        assert fake.armed and fake.counters[f"cmd:{ARM}:{TEMP}"] >= 1
        await act.kill()
        assert not fake.armed

    run(42, body)


def test_auto_disarm_without_a_takeoff_after_com_disarm_prflt() -> None:
    """Commander::handleAutoDisarm: armed and never taken off, disarmed after COM_DISARM_PRFLT."""

    async def body(fake: FakePX4, system) -> None:
        act, prm = ActionAsync(system), ParamAsync(system)
        await ready(system)
        await prm.set_param_float("COM_DISARM_PRFLT", 1.0)
        await act.arm()
        t0 = time.monotonic()
        assert await until(lambda: _not(fake.armed), 3.0, 0.02)
        assert 0.9 <= time.monotonic() - t0 <= 1.6
        assert fake.disarms == ["auto disarm: no takeoff since arming"]

    run(43, body)


def test_auto_disarm_after_landing_in_any_mode_and_mode_after_disarm() -> None:
    """Commander::handleAutoDisarm: after a takeoff, COM_DISARM_LAND s on the ground disarms in
    any mode (here OFFBOARD, descending); UserModeIntention::onDisarm then keeps the last mode
    asked for that allows arming (OFFBOARD). After Land it is the mode before Land (Hold)."""

    async def body(fake: FakePX4, system) -> None:
        act, off, tel = ActionAsync(system), OffboardAsync(system), TelemetryAsync(system)
        await airborne(fake, system)
        await off.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.7, 0.0))  # down 0.7 m/s
        await off.start()
        assert await until(lambda: _not(fake.armed), 8.0)
        assert fake.mode == px4.OFFBOARD and fake.disarms == ["auto disarm: landed"]
        await off.stop()  # MAVSDK: stops its setpoint stream and asks for Hold (disarmed: taken)
        await airborne(fake, system)
        await act.land()
        assert await until(lambda: _not(fake.armed), 10.0)
        assert await until(lambda: _is(tel.flight_mode(), FlightMode.HOLD), 2.5)

    run(44, body)


def test_do_set_mode_decoded_as_commander_does() -> None:
    """Commander.cpp DO_SET_MODE: an unknown main mode changes nothing and is ACCEPTED; an unknown
    AUTO sub mode (or AUTO.READY) is TEMPORARILY_REJECTED; armed, a mode whose requirement fails
    is TEMPORARILY_REJECTED (OFFBOARD with no setpoint). Raw MAVLink: MAVSDK sends only known modes."""
    from fake_thread import FakeInThread

    with FakeInThread(FakeConfig(instance=45, gcs=False)) as fake:
        c = RawClient(45)
        try:
            assert c.command(M.MAV_CMD_DO_SET_MODE, 1, 12).result == M.MAV_RESULT_ACCEPTED
            assert fake.mode == px4.HOLD
            assert c.command(M.MAV_CMD_DO_SET_MODE, 1, px4.MAIN_AUTO, 1).result == TEMP
            assert c.command(M.MAV_CMD_DO_SET_MODE, 1, px4.MAIN_AUTO, 42).result == TEMP
            assert c.command(M.MAV_CMD_DO_SET_MODE, 0).result == M.MAV_RESULT_ACCEPTED  # no flags: nothing
            # disarmed, OFFBOARD with no setpoint at all is taken (arming in it is then refused)
            assert c.command(M.MAV_CMD_DO_SET_MODE, 1, px4.MAIN_OFFBOARD).result == M.MAV_RESULT_ACCEPTED
            assert c.command(ARM, 1).result == TEMP
            assert c.command(M.MAV_CMD_DO_SET_MODE, 1, px4.MAIN_AUTO, px4.SUB_LOITER).result == M.MAV_RESULT_ACCEPTED
            assert c.command(ARM, 1).result == M.MAV_RESULT_ACCEPTED
            assert c.command(M.MAV_CMD_DO_SET_MODE, 1, px4.MAIN_OFFBOARD).result == TEMP  # armed: no signal
            assert c.command(ARM, 2).result == M.MAV_RESULT_UNSUPPORTED  # param1 neither 0 nor 1
        finally:
            c.close()


async def _not(value: bool) -> bool:
    return not value


async def _is(coro, want) -> bool:
    return (await coro) == want


@pytest.mark.parametrize("action,expect", [(0, (px4.MAIN_ALTCTL, 0)), (5, px4.LAND)])
def test_mocap_lost_under_offboard_falls_through_to_a_mode_that_can_run(action: int, expect) -> None:
    """offboardCheck.cpp: without a valid estimate the offboard signal counts as lost even while
    setpoints arrive; the COM_OBL_RC_ACT mode falls through (failsafe.cpp checkModeFallback,
    framework.cpp): Position -> Altitude; Hold -> Return -> Land -> Descend (reported AUTO.LAND).
    And Hold asked for then is refused (armed, it needs the position)."""
    from fake_thread import FakeInThread

    with FakeInThread(FakeConfig(instance=46, gcs=False, vision=True)) as fake:
        c = RawClient(46)
        fake.params["COM_OBL_RC_ACT"].value = action
        fake.params["EKF2_NOAID_TOUT"].value = 500_000  # 0.5 s of dead-reckoning (PX4: 5 s)

        def stream(seconds: float, vision: bool = True) -> None:
            for _ in range(int(seconds / 0.02)):
                if vision:
                    st = fake.vehicle.state
                    c.send(c.mav.vision_position_estimate_encode(0, st.n_m, st.e_m, st.d_m, 0.0, 0.0, 0.0))
                c.velocity_body(0.0)
                time.sleep(0.02)

        try:
            stream(0.3)
            assert c.command(ARM, 1).result == M.MAV_RESULT_ACCEPTED
            assert c.command(M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_ACCEPTED
            end = time.monotonic() + 8
            while fake.mode != px4.HOLD and time.monotonic() < end:
                stream(0.1)
            assert c.command(M.MAV_CMD_DO_SET_MODE, 1, px4.MAIN_OFFBOARD).result == M.MAV_RESULT_ACCEPTED
            stream(0.3)
            stream(0.8, vision=False)  # setpoints still arrive; the estimate lapses after 0.5 s
            assert not fake.local_position_valid
            assert fake.mode == expect and fake.mode_log[-1][2] == "offboard: no valid estimate for the setpoint"
            assert c.command(M.MAV_CMD_DO_SET_MODE, 1, px4.MAIN_AUTO, px4.SUB_LOITER).result == TEMP
        finally:
            c.close()
