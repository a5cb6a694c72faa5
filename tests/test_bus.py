"""The zenoh bus over real loopback sessions: put/subscribe, queryables, and the safe config."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest

from missiond.bus import VehicleKeys, ZenohBus, ZenohOptions, zenoh_config
from missiond.ports import free_tcp_port

pytestmark = pytest.mark.network


def _pair() -> tuple[ZenohOptions, ZenohOptions]:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    return ZenohOptions(listen=[endpoint]), ZenohOptions(listen=[], connect=[endpoint])


def test_bus_config_never_scouts_by_multicast() -> None:
    """The built config keeps multicast scouting off and only the configured endpoints."""
    config = zenoh_config(ZenohOptions(listen=["tcp/127.0.0.1:7999"]))
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7999"]
    assert json.loads(config.get_json("mode")) == "peer"


async def test_bus_large_messages_map_no_shared_memory() -> None:
    """A 64 KB put between two sessions arrives without a zenoh pool in /dev/shm mapped by the process."""
    server, client = _pair()
    async with ZenohBus(server) as bus_a, ZenohBus(client) as bus_b:
        messages = bus_a.subscribe("missiond/test/large")
        first = asyncio.ensure_future(anext(messages))
        for _ in range(100):  # the peers connect asynchronously: publish until one arrives
            bus_b.put("missiond/test/large", bytes(65536))
            await asyncio.wait([first], timeout=0.1)
            if first.done():
                break
        assert len((await first).payload) == 65536
        maps = Path("/proc/self/maps").read_text().splitlines()  # noqa: ASYNC240  # a kernel file: instant
        assert {line.split()[-1] for line in maps if line.endswith(".zenoh")} == set()


async def test_bus_subscriber_receives_puts_from_another_session() -> None:
    """A put in one session reaches an async subscriber in another, in order."""
    server, client = _pair()
    keys = VehicleKeys("missiond", "usv1")
    async with ZenohBus(server) as bus_a, ZenohBus(client) as bus_b:
        messages = bus_a.subscribe(keys.all)
        first = asyncio.ensure_future(anext(messages))
        received = []
        for attempt in range(50):  # the peers connect asynchronously: publish until one arrives
            bus_b.put_json(keys.status, {"attempt": attempt})
            done, _ = await asyncio.wait([first], timeout=0.1)
            if done:
                received.append(first.result())
                break
        assert received, "no sample crossed the loopback link within 5 s"
        assert received[0].key == keys.status
        bus_b.put(keys.path, b"path-1")
        while (message := await asyncio.wait_for(anext(messages), 5.0)).key != keys.path:
            pass
        assert message.payload == b"path-1"
        await messages.aclose()


async def test_bus_queryable_answers_get() -> None:
    """`serve` answers `get` from another session with the current value."""
    server, client = _pair()
    keys = VehicleKeys("missiond", "usv1")
    state = {"phase": "mapping"}
    async with ZenohBus(server) as bus_a, ZenohBus(client) as bus_b:
        bus_a.serve(keys.status, lambda _: json.dumps(state).encode())
        replies = []
        for _ in range(50):
            replies = await bus_b.get(keys.status, timeout_s=0.5)
            if replies:
                break
        assert [json.loads(r.payload) for r in replies] == [{"phase": "mapping"}]


async def test_bus_query_errors_and_deferred_replies_reach_the_caller() -> None:
    """`QueryRejectedError` becomes `reply_err` with the reason; `serve_async` replies from the loop."""
    from missiond.bus.zenoh_bus import QueryRejectedError, Request

    server, client = _pair()
    keys = VehicleKeys("missiond", "usv1")

    def answer(request: Request) -> bytes:
        if request.parameters == "bad=1":
            raise QueryRejectedError("bad: not allowed")
        return request.parameters.encode()

    async def later(request: Request) -> bytes:
        await asyncio.sleep(0.05)
        return b"later:" + request.payload

    async with ZenohBus(server) as bus_a, ZenohBus(client) as bus_b:
        bus_a.serve(keys.map, answer)
        bus_a.serve_async(keys.cmd, later)
        replies = []
        for _ in range(50):
            replies = await bus_b.query(keys.map + "?res=5", timeout_s=0.5)
            if replies:
                break
        assert [(r.ok, r.payload) for r in replies] == [(True, b"res=5")]
        rejected = await bus_b.query(keys.map + "?bad=1", timeout_s=2.0)
        assert [(r.ok, r.payload) for r in rejected] == [(False, b"bad: not allowed")]
        deferred = await bus_b.query(keys.cmd, timeout_s=2.0, payload=b"pause")
        assert [(r.ok, r.payload) for r in deferred] == [(True, b"later:pause")]
        too_big = await bus_b.query(keys.cmd, timeout_s=2.0, payload=b"x" * 10_000)
        assert len(too_big) == 1
        assert not too_big[0].ok
        assert bus_a.queries_rejected == 2
