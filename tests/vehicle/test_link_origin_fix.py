"""The autopilot's origin and fix quality over a real link to the SITL process."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from missiond.clock import ScaledClock
from missiond.config import MissionConfig
from missiond.config.mission_options import MissionOptions
from missiond.geo import FrameOptions, origin_from_mavlink
from missiond.mission.world import with_autopilot_origin
from missiond.ports import free_udp_port
from missiond.vehicle.link import MavlinkLink
from missiond.vehicle.options import LinkOptions
from tests.vehicle.link_support import SCALE, SitlProcess, eventually, start_sitl

__all__ = ["start_sitl"]

pytestmark = [pytest.mark.network]

SITL_HOME = {"origin_lat_deg": -32.0135, "origin_lon_deg": 115.7992, "origin_alt_m": 4.0}


async def test_link_reports_the_autopilots_origin_and_each_fixs_quality(
    start_sitl: Callable[..., SitlProcess],
) -> None:
    """GPS_GLOBAL_ORIGIN (then HOME_POSITION) come on request; every fix carries fix type and satellites."""
    port = free_udp_port()
    start_sitl(port, sitl={**SITL_HOME, "gps_satellites": 9})
    options = LinkOptions(url=f"udpin:127.0.0.1:{port}", connect_timeout_s=100.0)  # origin: -32.02, 115.83
    async with MavlinkLink(options, ScaledClock(SCALE)) as link:
        messages = await link.origin_messages(5.0)
        positions = link.positions()
        fixes = [await anext(positions) for _ in range(20)]
    assert [m.get_type() for m in messages] == ["GPS_GLOBAL_ORIGIN", "HOME_POSITION"]
    origin = origin_from_mavlink(messages[0])
    assert origin == pytest.approx((-32.0135, 115.7992, 4.0), abs=1e-6)
    # The first fixes may come before the first GPS_RAW_INT (unknown, -1); then 3D fixes with 9 satellites.
    assert {(f.fix_type, f.satellites) for f in fixes[-10:]} == {(3, 9)}
    assert all((f.fix_type, f.satellites) in ((-1, -1), (3, 9)) for f in fixes)


async def test_fixes_below_the_minimum_fix_type_are_dropped_and_counted(
    start_sitl: Callable[..., SitlProcess],
) -> None:
    """A 2D GPS fix under `min_fix_type = 3`: no fix reaches a consumer, none places a reading."""
    port = free_udp_port()
    start_sitl(port, sitl={"gps_fix_type": 2})
    options = LinkOptions(url=f"udpin:127.0.0.1:{port}", connect_timeout_s=100.0)
    async with MavlinkLink(options, ScaledClock(SCALE)) as link:
        await eventually(lambda: link.stats.low_quality_fixes >= 5, 20.0, "low-quality fixes")
        before = link.stats
        await eventually(lambda: link.stats.low_quality_fixes >= before.low_quality_fixes + 10, 20.0, "more")
        after = link.stats
    # Only fixes heard before the first GPS_RAW_INT (quality unknown) were taken.
    assert after.fixes == before.fixes
    assert link.last_fix is None or link.last_fix.fix_type == -1
    # The SITL's sensor keeps sending: with no usable fix, no reading is placed (ignored, counted).
    assert after.sensor_readings == before.sensor_readings
    assert after.sensor_ignored > before.sensor_ignored or after.fixes == 0


async def test_an_unset_frame_takes_the_autopilots_origin_and_a_set_one_is_kept(
    start_sitl: Callable[..., SitlProcess],
) -> None:
    """`[frame]` without an origin gets GPS_GLOBAL_ORIGIN's; one that names an origin is left alone."""
    port = free_udp_port()
    start_sitl(port, sitl=SITL_HOME)
    link = LinkOptions(url=f"udpin:127.0.0.1:{port}", connect_timeout_s=100.0)
    config = MissionConfig(mission=MissionOptions(vehicle="mavlink"), link=link)
    resolved = await with_autopilot_origin(config)
    frame = resolved.frame
    assert (frame.origin_lat_deg, frame.origin_lon_deg, frame.origin_alt_m) == pytest.approx(
        (-32.0135, 115.7992, 4.0), abs=1e-6
    )
    pinned = MissionConfig(
        mission=MissionOptions(vehicle="mavlink"),
        link=link,
        frame=FrameOptions(origin_lat_deg=-31.95, origin_lon_deg=115.86),
    )
    assert await with_autopilot_origin(pinned) is pinned


async def test_no_autopilot_answering_leaves_the_configured_origin(caplog: pytest.LogCaptureFixture) -> None:
    """Nobody on the link: the frame keeps `[link]`'s origin, and a warning says so."""
    link = LinkOptions(url=f"udpin:127.0.0.1:{free_udp_port()}", connect_timeout_s=0.5)
    config = MissionConfig(mission=MissionOptions(vehicle="mavlink"), link=link)
    assert await with_autopilot_origin(config) is config
    assert "no origin from the autopilot" in caplog.text
    assert "link.origin_lat_deg/lon_deg" in caplog.text
