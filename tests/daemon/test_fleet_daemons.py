"""Two real `missiond run` daemons on one zenoh router, sharing routes: each plans around the other,
pausing one (its own `cmd` key) leaves the other mapping, and one killed is dropped from the other's plans.

The router runs in this process on a free loopback port; both daemons are its clients (no listening
socket of their own, multicast off), each with its own SITL, GP worker, planner process, ground-station
port and state directory. Every wait is for a published status, bounded only to end a failing test.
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

from missiond.bus import VehicleKeys, ZenohBus, ZenohOptions
from missiond.bus.client import client_options, fetch_map, write_map
from missiond.bus.router import Router
from missiond.ports import free_tcp_port
from tests.daemon.support import REPO_ROOT, daemon

pytestmark = [pytest.mark.network, pytest.mark.slow]

SEPARATION_M = 10.0
WAIT_S = 120.0
"""Wall seconds only a failing test waits for a status."""
STARTUP_S = 400.0
"""...and for the first plans around each other: two daemons start torch three times each (daemon, GP
worker, planner) and a SITL on two shared cores; at load 22 a GP worker had not learned its first batch
120 s after its start."""


def _boat(vehicle_id: str, router: str, start_x_m: float) -> dict[str, Any]:
    return {
        "mission__vehicle_id": vehicle_id,
        "mission__duration_s": 3000.0,
        "zenoh__mode": "client",
        "zenoh__listen": [],
        "zenoh__connect": [router],
        "zenoh__allow_commands": True,
        "sitl__start_x_m": start_x_m,
        "fleet__share": ["routes"],
        "fleet__separation_m": SEPARATION_M,
    }


class _Statuses:
    """Every status published under `missiond/*/status`, by vehicle."""

    def __init__(self) -> None:
        self.seen: defaultdict[str, list[dict[str, Any]]] = defaultdict(list)

    async def watch(self, bus: ZenohBus) -> None:
        async for message in bus.subscribe("missiond/*/status", 4096):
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
    options = client_options(ZenohOptions(listen=[]), router)
    grid, path = fetch_map(options, "usv2", 30, "all", fleet=True)
    write_map(grid, path, out)
    return sorted(path["fleet"])


def _planned_around(other: str) -> Callable[[dict[str, Any]], bool]:
    def holds(status: dict[str, Any]) -> bool:
        row = (status.get("fleet_peers") or {}).get(other) or {}
        return bool(row.get("in_plan")) and status["fleet_plans_among_peers"] >= 1

    return holds


@pytest.mark.timeout(900)  # the suite's 300 s is for one daemon; two at load 20 take longer
async def test_two_daemons_plan_around_each_other_and_a_paused_boat_leaves_the_other_mapping(
    tmp_path: Path,
) -> None:
    """usv1 and usv2 hear each other's routes and plan around them; usv1 paused, usv2 drives and learns on;
    usv1 killed, usv2 drops it after `fleet.peer_timeout_s` and maps on alone."""
    router = f"tcp/127.0.0.1:{free_tcp_port()}"
    statuses = _Statuses()
    with Router([router]):
        async with (
            daemon(tmp_path / "usv1", endpoint=router, **_boat("usv1", router, 5.0)) as (one, _),
            daemon(tmp_path / "usv2", endpoint=router, **_boat("usv2", router, 95.0)),
            ZenohBus(ZenohOptions(mode="client", listen=[], connect=[router])) as bus,
        ):
            watcher = asyncio.create_task(statuses.watch(bus))
            try:
                await statuses.wait("usv1", "plans around usv2", _planned_around("usv2"), STARTUP_S)
                await statuses.wait("usv2", "plans around usv1", _planned_around("usv1"), STARTUP_S)

                [answer] = await bus.query(VehicleKeys("missiond", "usv1").cmd, 10.0, b"pause")
                assert json.loads(answer.payload) == {"command": "pause", "result": "accepted"}
                held = await statuses.wait("usv1", "paused", lambda s: s["phase"] == "paused")
                other = statuses.seen["usv2"][-1]

                def driving_on(status: dict[str, Any]) -> bool:
                    return bool(
                        status["travelled_m"] > other["travelled_m"] + 30.0
                        and status["replans"] > other["replans"]
                    )

                out = tmp_path / "fleet.png"
                on, table, drawn = await asyncio.gather(  # the operator's tools while usv2 drives on
                    statuses.wait("usv2", "driving and replanning on", driving_on),
                    _cli("status", "--fleet", "--connect", router),
                    asyncio.to_thread(_fleet_map, router, out),
                )
                assert on["phase"] == "mapping"
                still = statuses.seen["usv1"][-1]
                assert still["phase"] == "paused"
                assert still["travelled_m"] < held["travelled_m"] + 5.0  # held where the pause found it
                rows = {line.split()[0]: line.split() for line in table.splitlines()[1:] if line.strip()}
                assert set(rows) == {"usv1", "usv2"}, table
                assert rows["usv1"][1] == "paused", table
                assert drawn == ["usv1"]  # usv2's map, with usv1's track and route on it
                assert out.stat().st_size > 0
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
            finally:
                watcher.cancel()
