"""The SITL over loopback UDP with a pymavlink ground station: heartbeat, modes, arming, guided targets."""

from __future__ import annotations

import math
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from missiond.field import SyntheticField
from missiond.sitl import RoverMode, SitlOptions, SitlServer, SitlSimulator, VesselOptions
from missiond.sitl.protocol import Codec
from tests.sitl.conftest import GroundStation, ServeSitl, SitlRun, distance, local_of

pytestmark = pytest.mark.network
ACCEPTED, DENIED, UNSUPPORTED, FAILED = (
    mav.MAV_RESULT_ACCEPTED,
    mav.MAV_RESULT_DENIED,
    mav.MAV_RESULT_UNSUPPORTED,
    mav.MAV_RESULT_FAILED,
)


async def armed_in_guided(run: SitlRun) -> None:
    assert await run.gcs.set_mode(RoverMode.GUIDED) == ACCEPTED
    assert await run.gcs.arm() == ACCEPTED
    await run.gcs.wait_for("HEARTBEAT", lambda m: m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)


async def test_heartbeat_says_ardupilot_boat_in_hold(serve_sitl: ServeSitl) -> None:
    """The heartbeat is an ArduPilot surface boat in HOLD, disarmed, and pymavlink names the Rover mode."""
    async with serve_sitl() as run:
        hb = await run.gcs.wait_for("HEARTBEAT")
        assert hb.type == mav.MAV_TYPE_SURFACE_BOAT
        assert hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.custom_mode == RoverMode.HOLD
        assert run.gcs.conn.flightmode == "HOLD"
        assert hb.get_srcSystem() == 1
        assert hb.get_srcComponent() == 1
        assert hb.get_header().mlen > 0
        assert hb.get_msgbuf()[0] == 0xFD


async def test_telemetry_streams_position_attitude_and_status(serve_sitl: ServeSitl) -> None:
    """GLOBAL_POSITION_INT, GPS_RAW_INT, ATTITUDE, SYS_STATUS and VFR_HUD all arrive at the origin."""
    async with serve_sitl() as run:
        for kind in ("GPS_RAW_INT", "ATTITUDE", "SYS_STATUS", "VFR_HUD", "LOCAL_POSITION_NED"):
            await run.gcs.wait_for(kind)
        pos = await run.gcs.wait_for("GLOBAL_POSITION_INT")
        assert pos.lat == round(-32.02 * 1e7)
        assert pos.lon == round(115.83 * 1e7)
        assert 0 <= pos.hdg < 36000
        gps = await run.gcs.wait_for("GPS_RAW_INT")
        assert gps.fix_type == mav.GPS_FIX_TYPE_3D_FIX


async def test_time_boot_follows_sim_time(serve_sitl: ServeSitl) -> None:
    """On a 20x clock, time_boot_ms advances about 20 times faster than the wall clock."""
    async with serve_sitl(clock_mode="scaled:20") as run:
        first = await run.gcs.wait_for("GLOBAL_POSITION_INT")
        later = await run.gcs.wait_for(
            "GLOBAL_POSITION_INT", lambda m: m.time_boot_ms >= first.time_boot_ms + 10_000
        )
        assert later.time_boot_ms - first.time_boot_ms < 12_000
        assert run.sim.time_s == pytest.approx(run.clock.now_s(), abs=1.0)


async def test_guided_position_target_moves_the_boat_there(serve_sitl: ServeSitl) -> None:
    """Armed in GUIDED, a position target (type mask 0x0DFC) 15 m away is reached within the WP radius."""
    async with serve_sitl() as run:
        await armed_in_guided(run)
        target = (10.0, 11.0)
        run.position_target(*target, type_mask=0x0DFC)
        pos = await run.gcs.wait_for(
            "GLOBAL_POSITION_INT", lambda m: distance(local_of(run.sim, m), target) < 2.5, timeout_s=30.0
        )
        assert pos.time_boot_ms > 0
        assert run.server.stats.targets_ignored == 0


async def test_velocity_target_drives_then_times_out(serve_sitl: ServeSitl) -> None:
    """A velocity target (0x0DE7) eastwards drives east; not refreshed for 3 s, the boat stops."""
    async with serve_sitl() as run:
        await armed_in_guided(run)
        await run.keep_sending(
            lambda: run.position_target(0.0, 0.0, type_mask=0x0DE7, vx=0.0, vy=1.0),
            until=lambda m: m.groundspeed > 0.9 and 85 <= m.heading <= 95,
        )
        last_target_s = run.sim.time_s
        await run.gcs.wait_for("VFR_HUD", lambda m: m.groundspeed < 0.05, timeout_s=30.0)
        assert run.sim.time_s - last_target_s > run.sim.sitl.guided_timeout_s
        assert run.sim.state.x_m > 2.0


async def test_velocity_and_yaw_target_holds_the_yaw(serve_sitl: ServeSitl) -> None:
    """Velocity + yaw (2535) steers to the given yaw at the velocity's speed."""
    async with serve_sitl() as run:
        await armed_in_guided(run)
        hud = await run.keep_sending(
            lambda: run.position_target(0.0, 0.0, type_mask=2535, vx=0.8, vy=0.0, yaw=math.radians(45.0)),
            until=lambda m: m.groundspeed > 0.75 and 43 <= m.heading <= 47,
        )
        assert hud.groundspeed < 0.85


async def test_target_ignored_outside_guided(serve_sitl: ServeSitl) -> None:
    """In HOLD, even armed, position targets are ignored (and counted), as ArduPilot does."""
    async with serve_sitl() as run:
        assert await run.gcs.arm() == ACCEPTED
        run.position_target(20.0, 0.0)
        await run.gcs.wait_for("GLOBAL_POSITION_INT", lambda m: run.server.stats.targets_ignored == 1)
        start = run.sim.time_s
        await run.gcs.wait_for("GLOBAL_POSITION_INT", lambda m: run.sim.time_s > start + 5.0)
        assert run.sim.model.distance_to_m(0.0, 0.0) < 0.01


async def test_mode_change_by_set_mode_and_do_set_mode_is_acked(serve_sitl: ServeSitl) -> None:
    """SET_MODE and MAV_CMD_DO_SET_MODE both change the mode, ACK with DO_SET_MODE, and show in heartbeats."""
    async with serve_sitl() as run:
        assert await run.gcs.set_mode(RoverMode.LOITER) == ACCEPTED
        await run.gcs.wait_for("HEARTBEAT", lambda m: m.custom_mode == RoverMode.LOITER)
        run.gcs.mav.set_mode_send(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, RoverMode.GUIDED)
        ack = await run.gcs.wait_for("COMMAND_ACK", lambda m: m.command == mav.MAV_CMD_DO_SET_MODE)
        assert ack.result == ACCEPTED
        await run.gcs.wait_for("HEARTBEAT", lambda m: m.custom_mode == RoverMode.GUIDED)
        assert run.gcs.conn.flightmode == "GUIDED"


async def test_pymavlink_set_mode_by_name(serve_sitl: ServeSitl) -> None:
    """pymavlink's `set_mode("MANUAL")` maps the name through the Rover table and the SITL obeys."""
    async with serve_sitl() as run:
        run.gcs.conn.set_mode("MANUAL")
        await run.gcs.wait_for("HEARTBEAT", lambda m: m.custom_mode == RoverMode.MANUAL)
        assert run.gcs.conn.flightmode == "MANUAL"


async def test_unknown_mode_and_bad_commands_are_refused(serve_sitl: ServeSitl) -> None:
    """An unknown mode FAILS, AUTO without a mission FAILS, NaN and odd arm values are DENIED, and an
    unknown command is UNSUPPORTED; all are counted and the mode stays HOLD."""
    async with serve_sitl() as run:
        gcs = run.gcs
        assert await gcs.set_mode(42) == FAILED
        assert await gcs.set_mode(RoverMode.AUTO) == FAILED
        assert await gcs.command(mav.MAV_CMD_DO_SET_MODE, 0.0, RoverMode.GUIDED) == DENIED  # no custom flag
        assert await gcs.command(mav.MAV_CMD_DO_SET_MODE, 1.0, math.nan) == DENIED
        assert await gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.5) == DENIED
        assert await gcs.command(mav.MAV_CMD_DO_CHANGE_SPEED, 1.0, math.nan) == DENIED
        assert await gcs.command(mav.MAV_CMD_DO_REPOSITION, -1.0, 1.0, 0.0, 0.0, math.nan, math.nan) == DENIED
        assert await gcs.command(mav.MAV_CMD_NAV_TAKEOFF) == UNSUPPORTED
        assert run.server.stats.commands_rejected == 8
        assert run.sim.autopilot.mode == RoverMode.HOLD


async def test_arming_refused_in_rtl(serve_sitl: ServeSitl) -> None:
    """RTL is not an armable mode: arming there FAILS; disarming is always accepted."""
    async with serve_sitl() as run:
        assert await run.gcs.set_mode(RoverMode.RTL) == ACCEPTED
        assert await run.gcs.arm() == FAILED
        assert await run.gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0) == ACCEPTED

        def armable(m: Any) -> bool:
            return bool(m.get_type() == "STATUSTEXT" and "armable" in m.text)

        # The warning may have come while the acks were awaited (which consumes what precedes them):
        # it is looked for in everything received, then waited for.
        text = next((m for m in run.gcs.history if armable(m)), None) or await run.gcs.wait_for(
            "STATUSTEXT", armable
        )
        assert text.severity == mav.MAV_SEVERITY_WARNING


async def test_do_reposition_by_command_int_enters_guided_and_goes(serve_sitl: ServeSitl) -> None:
    """DO_REPOSITION (COMMAND_INT, change-mode flag) switches to GUIDED and drives to the point."""
    async with serve_sitl() as run:
        assert await run.gcs.arm() == ACCEPTED
        lat, lon, _ = run.sim.frame.to_geodetic(-8.0, 6.0)
        run.gcs.mav.command_int_send(
            1, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_DO_REPOSITION, 0, 0,
            1.5, mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0.0, math.nan,
            round(lat * 1e7), round(lon * 1e7), 0.0,
        )  # fmt: skip
        ack = await run.gcs.wait_for("COMMAND_ACK", lambda m: m.command == mav.MAV_CMD_DO_REPOSITION)
        assert ack.result == ACCEPTED
        await run.gcs.wait_for("HEARTBEAT", lambda m: m.custom_mode == RoverMode.GUIDED)
        await run.gcs.wait_for(
            "GLOBAL_POSITION_INT", lambda m: distance(local_of(run.sim, m), (-8.0, 6.0)) < 2.5, timeout_s=30.0
        )
        assert run.sim.autopilot.speed_mps == pytest.approx(1.5)


async def test_do_change_speed_sets_the_guided_speed(serve_sitl: ServeSitl) -> None:
    """DO_CHANGE_SPEED 0.5 m/s makes the boat approach a far target at 0.5 m/s."""
    async with serve_sitl(vessel=VesselOptions(surge_time_constant_s=1.0)) as run:
        await armed_in_guided(run)
        assert await run.gcs.command(mav.MAV_CMD_DO_CHANGE_SPEED, 1.0, 0.5, -1.0) == ACCEPTED
        run.position_target(0.0, 50.0)
        hud = await run.gcs.wait_for("VFR_HUD", lambda m: run.sim.time_s > 10.0)
        assert hud.groundspeed == pytest.approx(0.5, abs=0.02)


async def test_request_message_and_message_interval(serve_sitl: ServeSitl) -> None:
    """REQUEST_MESSAGE answers HOME_POSITION and AUTOPILOT_VERSION; SET_MESSAGE_INTERVAL -1 stops ATTITUDE."""
    async with serve_sitl() as run:
        gcs = run.gcs
        assert await gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION) == ACCEPTED
        home = await gcs.wait_for("HOME_POSITION")
        assert home.latitude == round(-32.02 * 1e7)
        assert await gcs.command(mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == ACCEPTED
        version = await gcs.wait_for("AUTOPILOT_VERSION")
        assert version.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        assert (
            await gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, -1) == ACCEPTED
        )
        gcs.forget()  # all sent after the SITL acted on the command
        await gcs.wait_for("HEARTBEAT")
        await gcs.wait_for("HEARTBEAT")
        assert not any(m.get_type() == "ATTITUDE" for m in gcs.history)


async def test_request_data_stream_sets_and_stops_group_rates(serve_sitl: ServeSitl) -> None:
    """REQUEST_DATA_STREAM POSITION at 2 Hz spaces GLOBAL_POSITION_INT 500 ms apart; start_stop 0 stops it."""
    async with serve_sitl() as run:
        gcs = run.gcs
        gcs.mav.request_data_stream_send(1, 1, mav.MAV_DATA_STREAM_POSITION, 2, 1)
        gcs.forget()  # everything from now on was sent after the SITL read the request
        first = await gcs.wait_for("GLOBAL_POSITION_INT")
        second = await gcs.wait_for("GLOBAL_POSITION_INT")
        assert second.time_boot_ms - first.time_boot_ms == 500
        gcs.mav.request_data_stream_send(1, 1, mav.MAV_DATA_STREAM_POSITION, 2, 0)
        gcs.forget()
        await gcs.wait_for("HEARTBEAT")
        await gcs.wait_for("HEARTBEAT")
        assert not any(m.get_type() == "GLOBAL_POSITION_INT" for m in gcs.history)
        assert any(m.get_type() == "ATTITUDE" for m in gcs.history)  # other groups unchanged


async def test_local_ned_offset_target_moves_relative_to_the_boat(serve_sitl: ServeSitl) -> None:
    """SET_POSITION_TARGET_LOCAL_NED in LOCAL_OFFSET_NED, 10 m north and 5 m east, is reached."""
    async with serve_sitl() as run:
        await armed_in_guided(run)
        run.gcs.mav.set_position_target_local_ned_send(
            0, 1, 1, mav.MAV_FRAME_LOCAL_OFFSET_NED, 0x0DFC, 10.0, 5.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0
        )
        await run.gcs.wait_for(
            "LOCAL_POSITION_NED", lambda m: math.hypot(m.x - 10.0, m.y - 5.0) < 2.5, timeout_s=30.0
        )


async def test_udpin_endpoint_answers_whoever_sends_first(ground_station: GroundStation) -> None:
    """With `udpin:127.0.0.1:0` the SITL is silent until a ground station sends, then streams to it."""
    sim = SitlSimulator(SitlOptions(), VesselOptions(), SyntheticField())
    async with SitlServer(sim, "udpin:127.0.0.1:0") as server:
        server.advance(1.0)
        assert server.peer is None
        assert server.stats.tx_messages == 0
        hello = Codec(255, 190).encode(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        ground_station.conn.port.sendto(hello, server.local_address)
        server.advance(1.0)
        assert server.peer == ("127.0.0.1", ground_station.port)
        assert any(m.get_type() == "HEARTBEAT" for m in ground_station.drain())
