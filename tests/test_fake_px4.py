"""The fake PX4 driven by the real MAVSDK v4 (and a raw pymavlink client), over UDP on loopback."""

from __future__ import annotations

import asyncio
import contextlib
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fake_thread import FakeInThread
from mavlink_client import RawClient
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityBodyYawspeed
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync
from pymavlink.dialects.v20 import common as M

from sitl import px4
from sitl.fake_px4 import FakeConfig, FakePX4, Faults

pytestmark = pytest.mark.sitl  # fake PX4s flown by real MAVSDK and Zenoh: minutes

ROOT = Path(__file__).resolve().parents[1]


async def connect(instance: int):
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    await m.add_any_connection(f"udpin://0.0.0.0:{14540 + instance}")
    system = await m.first_autopilot(5.0)
    assert system is not None
    return m, system


@contextlib.asynccontextmanager
async def fake_and_mavsdk(instance: int):
    """A fake PX4 on ``instance`` and a MAVSDK system connected to it; both stopped after."""
    fake = FakePX4(FakeConfig(instance=instance, gcs=False))
    await fake.start()
    m, system = await connect(instance)
    try:
        yield fake, system
    finally:
        m.destroy()
        await fake.stop()


async def until(pred, timeout_s: float, step_s: float = 0.05) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if await pred():
            return True
        await asyncio.sleep(step_s)
    return False


async def airborne(fake: FakePX4, system) -> None:
    tel, act = TelemetryAsync(system), ActionAsync(system)

    async def healthy():
        h = await tel.health()
        return h.is_armable and h.is_local_position_ok and h.is_home_position_ok

    assert await until(healthy, 6.0)
    await act.set_takeoff_altitude(1.0)
    await act.arm()
    await act.takeoff()

    async def up():
        return fake.mode == px4.HOLD and abs(fake.enu_pose()[2] - 1.0) < 0.05

    assert await until(up, 8.0)


async def stream(off: OffboardAsync, sp: VelocityBodyYawspeed, seconds: float, hz: float = 50.0) -> None:
    for _ in range(int(seconds * hz)):
        await off.set_velocity_body(sp)
        await asyncio.sleep(1.0 / hz)


def test_mavsdk_flies_the_fake_like_px4() -> None:
    async def main():
        fake = FakePX4(FakeConfig(instance=20, gcs=False, start_enu=(2.0, -1.0, 0.0)))
        await fake.start()
        m, system = await connect(20)
        try:
            tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
            await airborne(fake, system)
            assert await until(lambda: _eq(tel.flight_mode(), FlightMode.HOLD), 2.0)  # 1 Hz heartbeat
            sp = VelocityBodyYawspeed(1.0, 0.0, 0.0, 30.0)  # +30 deg/s: clockwise seen from above
            await stream(off, sp, 1.2)
            await off.start()
            x0, y0, _, th0 = fake.enu_pose()
            t0 = time.monotonic()
            await stream(off, sp, 2.0)
            x1, y1, z1, th1 = fake.enu_pose()
            dt = time.monotonic() - t0
            assert await until(lambda: _eq(tel.flight_mode(), FlightMode.OFFBOARD), 1.5)
            assert 0.75 <= math.hypot(x1 - x0, y1 - y0) / dt <= 1.05  # ~1 m/s after the lag
            turned = math.atan2(math.sin(th1 - th0), math.cos(th1 - th0))
            assert -math.radians(30) * dt * 1.05 <= turned <= -math.radians(30) * dt * 0.7  # clockwise: ENU < 0
            assert abs(z1 - 1.0) < 0.05
            await act.hold()
            assert await until(lambda: _eq(tel.flight_mode(), FlightMode.HOLD), 2.0)
            await act.land()

            async def down():
                return not await tel.armed()

            assert await until(down, 10.0)  # landed and auto-disarmed
            assert fake.enu_pose()[2] == pytest.approx(0.0, abs=1e-6)
        finally:
            m.destroy()
            await fake.stop()

    asyncio.run(main())


async def _eq(coro, want) -> bool:
    return (await coro) == want


def test_offboard_as_px4_grants_it_and_pilot_takeover_is_reported() -> None:
    """MAVSDK's own example: one setpoint, then start() at once. PX4 asks for a setpoint within
    COM_OF_LOSS_T and a valid estimate, not for a second of streaming (commander offboardCheck.cpp)."""

    async def main():
        fake = FakePX4(FakeConfig(instance=21, gcs=False))
        await fake.start()
        m, system = await connect(21)
        try:
            tel, off = TelemetryAsync(system), OffboardAsync(system)
            await airborne(fake, system)
            await off.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
            await off.start()
            assert fake.mode == px4.OFFBOARD
            fake.pilot_takeover()
            assert await until(lambda: _eq(tel.flight_mode(), FlightMode.POSCTL), 3.0)
            assert fake.mode_log[-1][2] == "pilot takeover"
        finally:
            m.destroy()
            await fake.stop()

    asyncio.run(main())


@pytest.mark.parametrize("model", ["px4", "first_order"])
def test_the_velocity_pid_gains_are_reported_only_by_a_fake_that_flies_that_pid(model: str) -> None:
    """The companion's velocity-loop prior comes from MPC_XY_VEL_*_ACC (PX4's names). A fake flying
    PX4's PID reports the gains it flies; one flying a first-order loop has none and says so
    (PARAM_ERROR, which MAVSDK reports as DOES_NOT_EXIST rather than waiting out a time-out)."""
    from sitl.plant import PlantParams
    from sitl.vehicle import VehicleParams

    plant = PlantParams(model=model, vel_p_1_s=1.5, vel_i_1_s2=0.3, vel_d=0.1)

    async def main():
        fake = FakePX4(FakeConfig(instance=27, gcs=False, vehicle=VehicleParams(plant=plant)))
        await fake.start()
        m, system = await connect(27)
        try:
            par = ParamAsync(system)
            if model == "px4":
                got = [await par.get_param_float(f"MPC_XY_VEL_{k}_ACC") for k in "PID"]
                assert got == [pytest.approx(1.5), pytest.approx(0.3), pytest.approx(0.1)]
            else:
                with pytest.raises(Exception, match="DOES_NOT_EXIST"):  # PARAM_ERROR, not a time-out
                    await par.get_param_float("MPC_XY_VEL_P_ACC")
        finally:
            m.destroy()
            await fake.stop()

    asyncio.run(main())


def test_params_over_mavsdk() -> None:
    async def main():
        async with fake_and_mavsdk(22) as (fake, system):
            par = ParamAsync(system)
            assert await par.get_param_float("COM_OF_LOSS_T") == pytest.approx(1.0)
            assert await par.get_param_int("COM_OBL_RC_ACT") == 0
            await par.set_param_int("COM_OBL_RC_ACT", 4)
            await par.set_param_float("MIS_TAKEOFF_ALT", 1.5)
            assert fake.params["COM_OBL_RC_ACT"].value == 4
            assert fake.params["MIS_TAKEOFF_ALT"].value == pytest.approx(1.5)
            names = {p.name for p in (await par.get_all_params()).int_params}
            assert {"COM_OBL_RC_ACT", "EKF2_EV_CTRL"} <= names

    asyncio.run(main())


def test_parameter_protocol_as_px4_answers_it() -> None:
    """PX4 ``mavlink_parameters.cpp``: unknown -> PARAM_ERROR, wrong type -> silence, other component
    -> ignored, a match -> stored (even NaN) and echoed."""
    with FakeInThread(FakeConfig(instance=37, gcs=False)) as fake:
        c = RawClient(37)
        REAL, INT = M.MAV_PARAM_TYPE_REAL32, M.MAV_PARAM_TYPE_INT32
        try:
            c.drain()
            c.send(c.mav.param_set_encode(c.target, 1, b"NO_SUCH_PARAM", 1.0, REAL))
            err = c.recv(1.0, "PARAM_ERROR")
            assert err is not None and err.error == M.MAV_PARAM_ERROR_DOES_NOT_EXIST
            assert err.param_id.rstrip("\x00") == "NO_SUCH_PARAM" and err.target_system == 245
            c.send(c.mav.param_request_read_encode(c.target, 1, b"", 9999))
            err = c.recv(1.0, "PARAM_ERROR")
            assert err is not None and err.param_index == 9999
            before = fake.params["MIS_TAKEOFF_ALT"].value
            c.send(c.mav.param_set_encode(c.target, 1, b"MIS_TAKEOFF_ALT", 3.0, INT))  # a float param sent as int
            assert c.recv(0.6, "PARAM_VALUE") is None and fake.params["MIS_TAKEOFF_ALT"].value == before
            c.send(c.mav.param_set_encode(c.target, 42, b"MIS_TAKEOFF_ALT", 3.0, REAL))  # another component
            assert c.recv(0.6, "PARAM_VALUE") is None and fake.counters["rejected:param_component"] == 1
            c.send(c.mav.param_set_encode(c.target, 1, b"MIS_TAKEOFF_ALT", 3.0, REAL))
            echo = c.recv(1.0, "PARAM_VALUE", lambda m: m.param_id.rstrip("\x00") == "MIS_TAKEOFF_ALT")
            assert echo is not None and echo.param_value == pytest.approx(3.0)
            c.send(c.mav.param_set_encode(c.target, 0, b"MPC_LAND_SPEED", math.nan, REAL))  # 0: all components
            echo = c.recv(1.0, "PARAM_VALUE", lambda m: m.param_id.rstrip("\x00") == "MPC_LAND_SPEED")
            assert echo is not None and math.isnan(echo.param_value)  # PX4 stores it: no NaN test there
        finally:
            c.close()


def test_mavsdk_hears_an_unknown_parameter_as_px4_reports_it() -> None:
    async def main():
        async with fake_and_mavsdk(39) as (fake, system):
            with pytest.raises(Exception) as exc:
                await ParamAsync(system).get_param_float("NO_SUCH_PARAM")
            assert fake.counters[f"param_error:{M.MAV_PARAM_ERROR_DOES_NOT_EXIST}"] >= 1
            return str(exc.value)

    assert "DOES_NOT_EXIST" in asyncio.run(main())  # at once, not after MAVSDK's retries time out


def _raw_airborne(c: RawClient, fake: FakePX4) -> None:
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert c.command(M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_ACCEPTED
    end = time.monotonic() + 8
    while fake.mode != px4.HOLD and time.monotonic() < end:
        time.sleep(0.05)
    assert fake.mode == px4.HOLD


def _offboard_then_silence(c: RawClient, fake: FakePX4) -> float:
    for _ in range(60):  # 1.2 s at 50 Hz
        c.velocity_body(0.5)
        time.sleep(0.02)
    ack = c.command(M.MAV_CMD_DO_SET_MODE, 1, px4.MAIN_OFFBOARD, 0)
    assert ack.result == M.MAV_RESULT_ACCEPTED and fake.mode == px4.OFFBOARD
    return time.monotonic()


@pytest.mark.parametrize("action,expect", [(0, px4.POSCTL), (5, px4.HOLD), (4, px4.LAND)])
def test_setpoint_loss_triggers_the_failsafe(action: int, expect: tuple[int, int]) -> None:
    with FakeInThread(FakeConfig(instance=23, gcs=False)) as fake:
        c = RawClient(23)
        try:
            fake.params["COM_OBL_RC_ACT"].value = action
            _raw_airborne(c, fake)
            t_stop = _offboard_then_silence(c, fake)
            time.sleep(0.6)
            assert fake.mode == px4.OFFBOARD  # still inside COM_OF_LOSS_T = 1 s
            while fake.mode == px4.OFFBOARD and time.monotonic() - t_stop < 3:
                time.sleep(0.01)
            assert fake.mode == expect
            assert 0.9 <= time.monotonic() - t_stop <= 1.3
            assert fake.mode_log[-1][2] == "offboard setpoints lost"
            assert c.mode() == expect  # and the heartbeat says so
        finally:
            c.close()


def test_malformed_and_misaddressed_mavlink_is_counted_never_fatal() -> None:
    with FakeInThread(FakeConfig(instance=24, gcs=False)) as fake:
        c = RawClient(24)
        try:
            c.raw(b"\x00\xff garbage \xfd\x09\x00")
            c.raw(bytes(range(256)))
            good = c.mav.command_long_encode(25, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            c.raw(good.pack(c.mav)[:-3])  # truncated
            assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=99, timeout_s=0.5) is None  # not for us
            c.send(
                c.mav.set_position_target_local_ned_encode(
                    0, 25, 1, M.MAV_FRAME_GLOBAL, 1479, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0
                )
            )
            c.send(
                c.mav.set_position_target_local_ned_encode(
                    0, 25, 1, M.MAV_FRAME_BODY_NED, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0
                )
            )
            c.send(
                c.mav.set_position_target_local_ned_encode(
                    0, 25, 1, M.MAV_FRAME_BODY_NED, 1479, 0, 0, 0, math.nan, 0, 0, 0, 0, 0, 0, 0
                )
            )
            assert c.command(31337).result == M.MAV_RESULT_UNSUPPORTED
            time.sleep(0.2)
            k = fake.counters
            assert k["rejected:wrong_target"] >= 1
            assert k["rejected:setpoint_frame"] == 1 and k["rejected:setpoint_mask"] == 1
            assert k["rejected:setpoint_nan"] == 1
            assert k["rejected:bad_data"] + k["rejected:unparseable"] >= 1
            assert not fake.armed  # the misaddressed arm did nothing
            assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED  # still alive
            # PING, TIMESYNC and SET_MESSAGE_INTERVAL
            c.send(c.mav.timesync_encode(0, 123456))
            ts = c.recv(1.0, "TIMESYNC")
            assert ts is not None and ts.ts1 == 123456 and ts.tc1 > 0
            c.send(c.mav.ping_encode(42, 7, 0, 0))
            assert c.recv(1.0, "PING", lambda m: m.seq == 7 and m.target_system == 245) is not None
            assert c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000).result == 0
            n, end = 0, time.monotonic() + 1.0
            while time.monotonic() < end:
                n += c.recv(0.2, "LOCAL_POSITION_NED") is not None
            assert 7 <= n <= 13  # 10 Hz now, not 50
            assert c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == 0
            assert c.recv(1.0, "AUTOPILOT_VERSION") is not None
        finally:
            c.close()


def test_vision_mode_local_position_only_while_mocap_arrives() -> None:
    with FakeInThread(FakeConfig(instance=25, gcs=False, vision=True)) as fake:
        c = RawClient(25)
        fake.params["EKF2_NOAID_TOUT"].value = 500_000  # 0.5 s of dead-reckoning (PX4: 5 s)
        try:
            # Commander::arm refuses (pre-arm checks): TEMPORARILY_REJECTED, as handle_command answers
            assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_TEMPORARILY_REJECTED
            assert c.recv(0.5, "LOCAL_POSITION_NED") is None
            for _ in range(15):
                c.send(c.mav.vision_position_estimate_encode(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
                time.sleep(0.03)
            assert fake.local_position_valid
            assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
            time.sleep(0.7)
            assert not fake.local_position_valid  # mocap stopped
            c.velocity_body(0.0)  # a fresh setpoint, but the velocity estimate it needs is gone
            assert c.command(M.MAV_CMD_DO_SET_MODE, 1, px4.MAIN_OFFBOARD).result == M.MAV_RESULT_TEMPORARILY_REJECTED
        finally:
            c.close()


def test_offboard_needs_a_recent_setpoint_and_a_valid_estimate_not_a_stream() -> None:
    """PX4 (commander offboardCheck.cpp): armed, the last setpoint within COM_OF_LOSS_T (1 s) and
    the estimate it needs valid; else DO_SET_MODE is TEMPORARILY_REJECTED (Commander.cpp).
    (Disarmed any mode change is taken: tests/test_fake_px4_commander.py.)"""
    base, main = 1, px4.OFFBOARD[0]  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4's OFFBOARD main mode
    with FakeInThread(FakeConfig(instance=27, gcs=False)) as fake:
        c = RawClient(27)
        try:
            _raw_airborne(c, fake)
            assert c.command(M.MAV_CMD_DO_SET_MODE, base, main).result == M.MAV_RESULT_TEMPORARILY_REJECTED  # none yet
            c.velocity_body(0.0)
            time.sleep(1.2)  # the one setpoint is now older than COM_OF_LOSS_T
            assert c.command(M.MAV_CMD_DO_SET_MODE, base, main).result == M.MAV_RESULT_TEMPORARILY_REJECTED
            c.velocity_body(0.0)  # one fresh setpoint is enough: no stream asked for
            assert c.command(M.MAV_CMD_DO_SET_MODE, base, main).result == M.MAV_RESULT_ACCEPTED
            assert fake.mode == px4.OFFBOARD
        finally:
            c.close()


def test_fault_knobs_refuse_offboard_and_stop_heartbeats() -> None:
    faults = Faults(refuse_offboard=True)
    with FakeInThread(FakeConfig(instance=26, gcs=False), faults) as fake:
        c = RawClient(26)
        try:
            _raw_airborne(c, fake)
            for _ in range(60):
                c.velocity_body(0.5)
                time.sleep(0.02)
            assert c.command(M.MAV_CMD_DO_SET_MODE, 1, px4.MAIN_OFFBOARD, 0).result == M.MAV_RESULT_TEMPORARILY_REJECTED
            faults.heartbeats = False
            time.sleep(0.2)
            c.drain()
            assert c.recv(1.5, "HEARTBEAT") is None
            faults.heartbeats = True
            faults.link_cut = True
            time.sleep(0.1)
            c.drain()
            assert c.recv(0.5) is None
        finally:
            c.close()


def test_five_instances_distinct_ids_and_ports() -> None:
    async def main():
        fakes = [FakePX4(FakeConfig(instance=27 + k, gcs=False)) for k in range(5)]
        for f in fakes:
            await f.start()
        links = []
        try:
            for k in range(5):
                links.append(await connect(27 + k))
            ids = [await s.get_system_id() for _, s in links]
            assert ids == [28, 29, 30, 31, 32]
        finally:
            for m, _ in links:
                m.destroy()
            for f in fakes:
                await f.stop()

    asyncio.run(main())


@pytest.mark.parametrize("entry", [("-m", "sitl.fake_px4"), ("-m", "companion.cli", "fake-px4")])
def test_process_entry_point_uses_the_mission_start_pose(entry: tuple[str, ...]) -> None:
    p = subprocess.Popen(
        [
            sys.executable,
            *entry,
            "--instance",
            "1",
            "--port-base",
            "14552",
            "--config",
            str(ROOT / "mission_configs" / "table1_set1.toml"),
        ],
        cwd=ROOT,
    )
    c = RawClient(1 + 12)  # binds 14553 = port base 14552 + instance 1
    c.peer = ("127.0.0.1", 14581)
    try:
        hb = c.recv(5.0, "HEARTBEAT")
        assert hb is not None and hb.autopilot == M.MAV_AUTOPILOT_PX4 and hb.type == M.MAV_TYPE_QUADROTOR
        pos = c.recv(2.0, "LOCAL_POSITION_NED")
        assert pos.x == pytest.approx(1.95, abs=1e-3) and pos.y == pytest.approx(9.37, abs=1e-3)  # ENU (9.37, 1.95)
        att = c.recv(2.0, "ATTITUDE")
        assert att.yaw == pytest.approx(math.pi / 2 - 3.12, abs=1e-3)
    finally:
        c.close()
        p.terminate()
        assert p.wait(5) == 0
