"""`missiond router`: two client sessions talk through it, and it listens on loopback only."""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from missiond.bus import VehicleKeys, ZenohBus, ZenohOptions
from missiond.bus.router import check_endpoint, router_config
from missiond.errors import ConfigError
from missiond.ports import free_tcp_port

pytestmark = pytest.mark.network


@pytest.fixture
def router() -> Iterator[tuple[subprocess.Popen[str], str]]:
    """`missiond router` on a free loopback port, as a child process, once it says it listens."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    process = subprocess.Popen(
        [sys.executable, "-m", "missiond", "router", "--listen", endpoint],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert process.stdout is not None
        line = process.stdout.readline()  # blocks until the router listens (or the process dies)
        assert "listening on" in line, f"the router did not start: {line!r}"
        yield process, endpoint
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            process.wait(timeout=60)


def test_router_config_is_a_router_without_scouting() -> None:
    """The router's config: router mode, the endpoints given, no multicast or gossip scouting."""
    config = router_config(["tcp/127.0.0.1:7999"])
    assert json.loads(config.get_json("mode")) == "router"
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7999"]
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("scouting/gossip/enabled")) is False


def test_router_endpoints_are_checked() -> None:
    """Loopback is told apart from other hosts; a malformed endpoint is a config error naming --listen."""
    assert check_endpoint("tcp/127.0.0.1:7447")
    assert check_endpoint("tcp/[::1]:7447")
    assert not check_endpoint("tcp/0.0.0.0:7447")
    with pytest.raises(ConfigError, match="--listen"):
        check_endpoint("tcp/127.0.0.1")


async def test_two_clients_exchange_a_message_through_the_router(
    router: tuple[subprocess.Popen[str], str],
) -> None:
    """Two client sessions (no listening sockets of their own) reach each other only via the router."""
    _, endpoint = router
    client = ZenohOptions(mode="client", listen=[], connect=[endpoint])
    keys = VehicleKeys("missiond", "usv1")
    async with ZenohBus(client) as boat, ZenohBus(client) as ground:
        messages = ground.subscribe(keys.all)
        first = asyncio.ensure_future(anext(messages))
        for attempt in range(300):  # the subscription reaches the router asynchronously
            boat.put_json(keys.status, {"attempt": attempt})
            done, _ = await asyncio.wait([first], timeout=0.1)
            if done:
                break
        assert first.done(), "no sample crossed the router"
        assert first.result().key == keys.status
        await messages.aclose()
    port = int(endpoint.rsplit(":", 1)[1])
    listening = _listening_addresses(port)
    assert listening, "nothing listens on the router's port"
    assert listening == {"0100007F"}, f"the router listens beyond 127.0.0.1: {listening}"


def _listening_addresses(port: int) -> set[str]:
    """The local addresses (kernel hex) of every TCP socket listening on `port` (Linux /proc/net)."""
    found = set()
    for table in (Path("/proc/net/tcp"), Path("/proc/net/tcp6")):
        for line in table.read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            address, hex_port = local.split(":")
            if state == "0A" and int(hex_port, 16) == port:  # 0A: LISTEN
                found.add(address)
    return found


def test_router_stops_on_sigterm(router: tuple[subprocess.Popen[str], str]) -> None:
    """SIGTERM closes the router's session and it exits 0."""
    process, _ = router
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=60) == 0


def test_the_zenohd_config_file_has_the_routers_settings() -> None:
    """`configs/zenoh-router.json5` (for the stock zenohd) says what `missiond router` does."""
    import zenoh

    from missiond.bus.router import DEFAULT_LISTEN

    stock = zenoh.Config.from_file(str(Path(__file__).parents[1] / "configs" / "zenoh-router.json5"))
    ours = router_config([DEFAULT_LISTEN])
    for key in ("mode", "listen/endpoints", "connect/endpoints", "scouting/multicast/enabled"):
        assert json.loads(stock.get_json(key)) == json.loads(ours.get_json(key)), key
    assert json.loads(stock.get_json("scouting/gossip/enabled")) is False
