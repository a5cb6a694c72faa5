"""Two real `missiond run` daemons on one zenoh router, sharing routes: each plans around the other,
pausing one from its own ground station (MAVLink) leaves the other mapping, and one killed is dropped
from the other's plans.

The router runs in this process on a free loopback port; both daemons are its clients (no listening
socket of their own, multicast off), each with its own SITL, GP worker, planner process, ground-station
port and state directory. They have different `zenoh.key_prefix` values (`missiond`, `site2`) and one
`fleet.key_prefix` (`fleet`): `status --fleet` and `map --fleet` find both there. Every wait is for a
published status, bounded only to end a failing test.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
import time
from asyncio.subprocess import PIPE
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from missiond.bus import ZenohBus, ZenohOptions
from missiond.bus.client import client_options, fetch_map, write_map
from missiond.bus.router import Router
from missiond.ports import free_tcp_port, free_udp_port
from missiond.rover import RoverMode
from tests.daemon.support import REPO_ROOT, Daemon, daemon
from tests.daemon.test_operator import GroundStation

pytestmark = [pytest.mark.network, pytest.mark.slow]

SEPARATION_M = 10.0
WAIT_S = 120.0
"""Wall seconds only a failing test waits for a status."""
STARTUP_S = 400.0
"""...and for the first plans around each other: two daemons start torch three times each (daemon, GP
worker, planner) and a SITL on two shared cores; at load 22 a GP worker had not learned its first batch
120 s after its start."""


FLEET = "fleet"
"""The fleet's key prefix; each boat has its own `zenoh.key_prefix` (`PREFIXES`)."""
PREFIXES = {"usv1": "missiond", "usv2": "site2"}


def _boat(vehicle_id: str, router: str, start_x_m: float, **more: Any) -> dict[str, Any]:
    return {
        "mission__vehicle_id": vehicle_id,
        "mission__duration_s": 3000.0,
        "zenoh__mode": "client",
        "zenoh__listen": [],
        "zenoh__connect": [router],
        "zenoh__key_prefix": PREFIXES[vehicle_id],
        "sitl__start_x_m": start_x_m,
        "fleet__share": ["routes"],
        "fleet__key_prefix": FLEET,
        "fleet__separation_m": SEPARATION_M,
        **more,
    }


class _Statuses:
    """Every status published under `*/*/status` (each boat's own prefix), by vehicle."""

    def __init__(self) -> None:
        self.seen: defaultdict[str, list[dict[str, Any]]] = defaultdict(list)

    async def watch(self, bus: ZenohBus) -> None:
        async for message in bus.subscribe("*/*/status", 4096):
            status = json.loads(message.payload)
            self.seen[str(status["vehicle_id"])].append(status)

    async def wait(
        self,
        vehicle: str,
        what: str,
        predicate: Callable[[dict[str, Any]], bool],
        timeout_s: float = WAIT_S,
    ) -> dict[str, Any]:
        """The first status of `vehicle` from now on for which `predicate` holds."""
        start = len(self.seen[vehicle])
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for status in self.seen[vehicle][start:]:
                if predicate(status):
                    return status
            start = len(self.seen[vehicle])
            await asyncio.sleep(0.05)
        last = self.seen[vehicle][-1] if self.seen[vehicle] else {}
        raise AssertionError(f"{vehicle}: not within {timeout_s} s: {what}; last {last}")


async def _cli(*args: str) -> str:
    """`missiond ARGS` as an operator types it; its stdout (the test fails on a non-zero exit)."""
    process = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "missiond", *args, stdout=PIPE, stderr=PIPE, cwd=REPO_ROOT
    )
    out, err = await asyncio.wait_for(process.communicate(), WAIT_S)
    assert process.returncode == 0, err.decode(errors="replace")
    return out.decode()


def _fleet_map(router: str, out: Path) -> list[str]:
    """`missiond map --fleet --vehicle usv2` in this process: written to `out`; the other boats drawn."""
    options = client_options(ZenohOptions(listen=[], key_prefix=PREFIXES["usv2"]), router)
    grid, path = fetch_map(options, "usv2", 30, "all", fleet=True, fleet_prefix=FLEET)
    write_map(grid, path, out)
    return sorted(path["fleet"])


def _pause(gcs: GroundStation, timeout_s: float) -> int | None:
    """DO_PAUSE_CONTINUE 0 from the operator's GCS; the daemon's final COMMAND_ACK result (None: none)."""
    pause = mavutil.mavlink.MAV_CMD_DO_PAUSE_CONTINUE
    gcs.mav.mav.command_long_send(1, 0, pause, 0, 0, 0, 0, 0, 0, 0, 0)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ack = gcs.mav.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
        if ack is not None and ack.command == pause and ack.result != mavutil.mavlink.MAV_RESULT_IN_PROGRESS:
            return int(ack.result)
    return None


def _planned_around(other: str) -> Callable[[dict[str, Any]], bool]:
    def holds(status: dict[str, Any]) -> bool:
        row = (status.get("fleet_peers") or {}).get(other) or {}
        return bool(row.get("in_plan")) and status["fleet_plans_among_peers"] >= 1

    return holds


@pytest.mark.timeout(900)  # the suite's 300 s is for one daemon; two at load 20 take longer
async def test_two_daemons_plan_around_each_other_and_a_paused_boat_leaves_the_other_mapping(
    tmp_path: Path,
) -> None:
    """usv1 and usv2 hear each other's routes and plan around them; usv1 paused from its ground station,
    usv2 drives and learns on, then usv1 resumed; usv1 killed, usv2 drops it after `fleet.peer_timeout_s`
    and maps on alone."""
    router = f"tcp/127.0.0.1:{free_tcp_port()}"
    statuses = _Statuses()
    gcs_port = free_udp_port()
    gcs = GroundStation(gcs_port)  # usv1's operator: its GCS link sends here
    usv1 = _boat("usv1", router, 5.0, gcs__url=f"udpout:127.0.0.1:{gcs_port}")
    try:
        with Router([router]):
            async with (
                daemon(tmp_path / "usv1", endpoint=router, **usv1) as (one, _),
                daemon(tmp_path / "usv2", endpoint=router, **_boat("usv2", router, 95.0)),
                ZenohBus(ZenohOptions(mode="client", listen=[], connect=[router])) as bus,
            ):
                watcher = asyncio.create_task(statuses.watch(bus))
                try:
                    await _fly(router, statuses, one, gcs, tmp_path)
                finally:
                    watcher.cancel()
    finally:
        gcs.close()


async def _fly(router: str, statuses: _Statuses, one: Daemon, gcs: GroundStation, tmp_path: Path) -> None:
    """The test's steps, with both daemons up."""
    await statuses.wait("usv1", "plans around usv2", _planned_around("usv2"), STARTUP_S)
    await statuses.wait("usv2", "plans around usv1", _planned_around("usv1"), STARTUP_S)

    # The operator pauses usv1 from its own ground station, as QGroundControl does (MAVLink).
    assert await asyncio.to_thread(gcs.wait_mode, RoverMode.GUIDED, WAIT_S)  # its link is there
    result = await asyncio.to_thread(_pause, gcs, WAIT_S)
    assert result == mavutil.mavlink.MAV_RESULT_ACCEPTED, result
    held = await statuses.wait("usv1", "paused", lambda s: s["phase"] == "paused")
    other = statuses.seen["usv2"][-1]

    def driving_and_learning_on(status: dict[str, Any]) -> bool:
        return bool(
            status["travelled_m"] > other["travelled_m"] + 30.0
            and status["replans"] > other["replans"]
            and status["samples_used"] > other["samples_used"]  # new samples learned meanwhile
            and status["gp_updates"] > other["gp_updates"]
        )

    out = tmp_path / "fleet.png"
    on, table, drawn = await asyncio.gather(  # the operator's tools while usv2 drives on
        statuses.wait("usv2", "driving, replanning and learning on", driving_and_learning_on),
        _cli("status", "--fleet", "--connect", router, "--set", f'fleet.key_prefix="{FLEET}"'),
        asyncio.to_thread(_fleet_map, router, out),
    )
    assert on["phase"] == "mapping"
    still = statuses.seen["usv1"][-1]
    assert still["phase"] == "paused"
    assert still["travelled_m"] < held["travelled_m"] + 5.0  # held where the pause found it
    rows = {line.split()[0]: line.split() for line in table.splitlines()[1:] if line.strip()}
    assert set(rows) == {"usv1", "usv2"}, table  # under two zenoh prefixes, one fleet prefix
    assert rows["usv1"][1] == "paused", table
    assert drawn == ["usv1"]  # usv2's map, with usv1's track and route on it
    assert out.stat().st_size > 0

    gcs.resume()  # DO_PAUSE_CONTINUE 1: usv1 goes back to its mission
    await statuses.wait("usv1", "mapping again", lambda s: s["phase"] == "mapping")
    moved = await statuses.wait(
        "usv1", "driving again", lambda s: s["travelled_m"] > still["travelled_m"] + 5.0
    )
    assert moved["phase"] == "mapping"
    for vehicle in ("usv1", "usv2"):
        least = statuses.seen[vehicle][-1]["fleet_min_route_separation_m"]
        assert least is None or least >= SEPARATION_M - 0.5, (vehicle, least)
        assert statuses.seen[vehicle][-1]["fleet_rejected"] == {}
    assert one.process.returncode is None, one.log_tail()

    # usv1 killed outright: its token goes with its session; usv2 drops it from its plans
    # after fleet.peer_timeout_s (10 mission s, half a wall second at scaled:20) and maps on.
    os.killpg(one.process.pid, signal.SIGKILL)
    dropped = await statuses.wait(
        "usv2",
        "usv1 dropped",
        lambda s: s["fleet_peers_dropped"] == 1 and "usv1" not in s["fleet_peers"],
    )
    replans = dropped["replans"]
    after = await statuses.wait("usv2", "replanning alone", lambda s: s["replans"] > replans)
    assert after["phase"] == "mapping"
