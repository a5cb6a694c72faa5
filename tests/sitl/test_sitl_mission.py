"""The mission protocol over UDP: upload, download, clear, and AUTO following the uploaded waypoints."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from missiond.clock import LockstepClock
from missiond.field import SyntheticField
from missiond.sitl import RoverMode, SitlOptions, SitlServer, SitlSimulator, VesselOptions
from tests.sitl.conftest import GroundStation, ServeSitl, SitlRun

pytestmark = pytest.mark.network


def waypoint(run: SitlRun, seq: int, x_m: float, y_m: float, hold_s: float = 0.0) -> Any:
    lat, lon, _ = run.sim.frame.to_geodetic(x_m, y_m)
    return mav.MAVLink_mission_item_int_message(
        1, 1, seq, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_WAYPOINT, 0, 1,
        hold_s, 0.0, 0.0, float("nan"), round(lat * 1e7), round(lon * 1e7), 0.0, 0,
    )  # fmt: skip


async def upload(gcs: GroundStation, items: list[Any]) -> int:
    """Run the upload handshake as a GCS does; the final MISSION_ACK type."""
    gcs.mav.mission_count_send(1, 1, len(items), mav.MAV_MISSION_TYPE_MISSION)
    while True:
        msg = await gcs.wait_for(("MISSION_REQUEST_INT", "MISSION_ACK"))
        if msg.get_type() == "MISSION_ACK":
            return int(msg.type)
        gcs.mav.send(items[msg.seq])


def seq_is(seq: int) -> Callable[[Any], bool]:
    return lambda m: bool(m.seq == seq)


async def download(gcs: GroundStation) -> list[Any]:
    gcs.mav.mission_request_list_send(1, 1, mav.MAV_MISSION_TYPE_MISSION)
    count = (await gcs.wait_for("MISSION_COUNT")).count
    items = []
    for seq in range(count):
        gcs.mav.mission_request_int_send(1, 1, seq, mav.MAV_MISSION_TYPE_MISSION)
        items.append(await gcs.wait_for("MISSION_ITEM_INT", seq_is(seq)))
    gcs.mav.mission_ack_send(1, 1, mav.MAV_MISSION_ACCEPTED, mav.MAV_MISSION_TYPE_MISSION)
    return items


def square(run: SitlRun) -> list[Any]:
    corners = [(0.0, 0.0), (12.0, 0.0), (12.0, 12.0), (0.0, 12.0)]
    return [waypoint(run, seq, x, y) for seq, (x, y) in enumerate(corners)]


async def test_mission_upload_then_download_round_trips(serve_sitl: ServeSitl) -> None:
    """Items 1..n come back as uploaded; item 0 comes back as the home position, as on ArduPilot."""
    async with serve_sitl() as run:
        items = square(run)
        assert await upload(run.gcs, items) == mav.MAV_MISSION_ACCEPTED
        back = await download(run.gcs)
        assert len(back) == len(items)
        fields = ("frame", "command", "x", "y", "z", "param1", "param2", "param3", "autocontinue")
        for sent, got in zip(items[1:], back[1:], strict=True):
            assert {f: getattr(got, f) for f in fields} == {f: getattr(sent, f) for f in fields}
        home = back[0]
        assert (home.x, home.y) == (round(-32.02 * 1e7), round(115.83 * 1e7))


async def test_mission_clear_all_leaves_only_home(serve_sitl: ServeSitl) -> None:
    """MISSION_CLEAR_ALL is acknowledged and a download then holds only home."""
    async with serve_sitl() as run:
        assert await upload(run.gcs, square(run)) == mav.MAV_MISSION_ACCEPTED
        run.gcs.mav.mission_clear_all_send(1, 1, mav.MAV_MISSION_TYPE_MISSION)
        ack = await run.gcs.wait_for("MISSION_ACK")
        assert ack.type == mav.MAV_MISSION_ACCEPTED
        assert len(await download(run.gcs)) == 1


async def test_mission_upload_refuses_unsupported_items(serve_sitl: ServeSitl) -> None:
    """An item with a local frame is refused with MAV_MISSION_UNSUPPORTED_FRAME; the old mission stays."""
    async with serve_sitl() as run:
        items = square(run)
        bad = mav.MAVLink_mission_item_int_message(
            1, 1, 1, mav.MAV_FRAME_LOCAL_NED, mav.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, 10, 10, 0.0, 0
        )
        assert await upload(run.gcs, [items[0], bad]) == mav.MAV_MISSION_UNSUPPORTED_FRAME
        assert run.sim.mission.items == []
        assert run.server.stats.mission_rejected == 1


async def test_auto_follows_uploaded_waypoints_and_reports_them(serve_sitl: ServeSitl) -> None:
    """Armed, MISSION_START runs AUTO round the square: MISSION_ITEM_REACHED 1, 2, 3 then Mission Complete."""
    async with serve_sitl(clock_mode="scaled:50") as run:
        assert await upload(run.gcs, square(run)) == mav.MAV_MISSION_ACCEPTED
        assert await run.gcs.arm() == mav.MAV_RESULT_ACCEPTED
        assert await run.gcs.command(mav.MAV_CMD_MISSION_START, 0, 0) == mav.MAV_RESULT_ACCEPTED
        await run.gcs.wait_for("HEARTBEAT", lambda m: m.custom_mode == RoverMode.AUTO)
        reached = []
        for _ in range(3):
            reached.append((await run.gcs.wait_for("MISSION_ITEM_REACHED", timeout_s=30.0)).seq)
        assert reached == [1, 2, 3]
        await run.gcs.wait_for("STATUSTEXT", lambda m: m.text == "Mission Complete")
        current = await run.gcs.wait_for("MISSION_CURRENT")
        assert current.total == 3
        assert run.sim.model.distance_to_m(0.0, 12.0) < run.sim.sitl.wp_radius_m + 1.0


async def test_auto_mode_by_set_mode_runs_the_mission(serve_sitl: ServeSitl) -> None:
    """Switching to AUTO by DO_SET_MODE starts the mission at item 1."""
    async with serve_sitl(clock_mode="scaled:50") as run:
        assert await upload(run.gcs, square(run)) == mav.MAV_MISSION_ACCEPTED
        assert await run.gcs.arm() == mav.MAV_RESULT_ACCEPTED
        assert await run.gcs.set_mode(RoverMode.AUTO) == mav.MAV_RESULT_ACCEPTED
        await run.gcs.wait_for("MISSION_ITEM_REACHED", timeout_s=30.0)
        # every report received, wherever it fell (waiting for an ACK consumes the messages before it)
        reached = [m.seq for m in run.gcs.history if m.get_type() == "MISSION_ITEM_REACHED"]
        assert reached[0] == 1, reached


async def test_mission_upload_request_is_repeated_when_unanswered(ground_station: GroundStation) -> None:
    """A GCS that misses the first MISSION_REQUEST_INT gets it again one (sim) second later (lockstep)."""
    sim = SitlSimulator(SitlOptions(start_x_m=0.0, start_y_m=0.0), VesselOptions(), SyntheticField())
    async with SitlServer(sim, f"udpout:127.0.0.1:{ground_station.port}") as server:
        server.advance(0.0)  # the first telemetry tells the ground station where the SITL is
        ground_station.drain()
        items = square(SitlRun(sim, server, ground_station, LockstepClock()))
        ground_station.mav.mission_count_send(1, 1, len(items), mav.MAV_MISSION_TYPE_MISSION)
        server.advance(0.0)
        first = ground_station.take("MISSION_REQUEST_INT")
        assert first is not None
        assert first.seq == 0
        server.advance(0.9)
        assert ground_station.take("MISSION_REQUEST_INT") is None  # not yet: the retry is due after 1 s
        server.advance(0.2)
        reply = ground_station.take("MISSION_REQUEST_INT")
        assert reply is not None
        assert reply.seq == 0
        while reply is not None and reply.get_type() == "MISSION_REQUEST_INT":
            ground_station.mav.send(items[reply.seq])
            server.advance(0.0)
            reply = ground_station.take(("MISSION_REQUEST_INT", "MISSION_ACK"))
        assert reply is not None
        assert reply.type == mav.MAV_MISSION_ACCEPTED
        assert len(sim.mission.items) == 4


async def test_mission_download_with_legacy_float_items(serve_sitl: ServeSitl) -> None:
    """A GCS asking with the legacy MISSION_REQUEST gets float MISSION_ITEMs in degrees."""
    async with serve_sitl() as run:
        items = square(run)
        assert await upload(run.gcs, items) == mav.MAV_MISSION_ACCEPTED
        run.gcs.mav.mission_request_send(1, 1, 2, mav.MAV_MISSION_TYPE_MISSION)
        item = await run.gcs.wait_for("MISSION_ITEM")
        assert item.frame == mav.MAV_FRAME_GLOBAL_RELATIVE_ALT
        assert item.x == pytest.approx(items[2].x * 1e-7, abs=5e-6)  # float32 degrees: ~0.5 m
        assert item.y == pytest.approx(items[2].y * 1e-7, abs=1e-5)
