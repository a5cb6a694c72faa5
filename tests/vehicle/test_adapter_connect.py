"""Connecting: a silent port times out with a helpful error, and using a link before `async with` fails."""

from __future__ import annotations

import pytest

from missiond.clock import ScaledClock
from missiond.ports import free_udp_port
from missiond.vehicle.errors import ConnectTimeoutError, NotConnectedError
from missiond.vehicle.link import MavlinkLink
from missiond.vehicle.options import LinkOptions

pytestmark = pytest.mark.network


async def test_no_heartbeat_times_out_naming_the_url() -> None:
    """Nobody sending to the port: ConnectTimeoutError names the URL and the system waited for."""
    url = f"udpin:127.0.0.1:{free_udp_port()}"
    link = MavlinkLink(LinkOptions(url=url, connect_timeout_s=2.0), ScaledClock(10.0))
    with pytest.raises(ConnectTimeoutError, match="no heartbeat from system 1") as error:
        async with link:
            pass
    assert error.value.url == url
    assert link.state == "closed"
    assert not link.transport.is_open


async def test_using_a_link_before_connecting_says_how() -> None:
    """Telemetry and commands before `async with` raise NotConnectedError with the fix in the message."""
    link = MavlinkLink(LinkOptions(url=f"udpin:127.0.0.1:{free_udp_port()}"))
    with pytest.raises(NotConnectedError, match="async with MavlinkLink"):
        link.positions()
    with pytest.raises(NotConnectedError):
        await link.command_long(400, 1.0)
    assert not link.send_position_target(1.0, 2.0)
