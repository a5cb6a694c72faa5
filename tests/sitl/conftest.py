"""Shared fixtures for the vehicle tests: a pymavlink ground station and a SITL running on loopback UDP.

The ground station is a real `mavutil` udpin connection; waiting for a message watches its socket with
`loop.add_reader`, so tests wait for conditions (with a timeout), never for a fixed time.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import math
import os
import socket
import time
from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

import pytest

os.environ["MAVLINK20"] = "1"  # ground stations speak MAVLink 2 from the first packet, as the SITL does
from pymavlink import mavutil

from missiond.clock import ClockSpec, LockstepClock, ScaledClock, make_clock
from missiond.field import SyntheticField
from missiond.field.types import ScalarField
from missiond.sitl import SitlOptions, SitlServer, SitlSimulator, VesselOptions

GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190
RECEIVE_BUFFER_BYTES = 4 << 20


class GroundStation:
    """A pymavlink ground station listening on 127.0.0.1 (an ephemeral port), used from asyncio."""

    def __init__(self, source_system: int = GCS_SYSTEM_ID) -> None:
        self.conn: Any = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0",
            source_system=source_system,
            source_component=GCS_COMPONENT_ID,
            dialect="ardupilotmega",
        )
        # A SITL at 50x sends hundreds of datagrams a wall second. A gate run on a loaded machine missed a
        # MISSION_ITEM_REACHED (the SITL acknowledges a command before it steps, so not an ordering): the
        # likeliest cause is a starved test process overflowing the default 208 KiB buffer. 4 MiB holds
        # many seconds of telemetry; the kernel caps it at net.core.rmem_max.
        self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        self.history: list[Any] = []
        self._pending: collections.deque[Any] = collections.deque()

    @property
    def port(self) -> int:
        return int(self.conn.port.getsockname()[1])

    @property
    def mav(self) -> Any:
        """The pymavlink encoder: `gcs.mav.command_long_send(...)` and the like."""
        return self.conn.mav

    def close(self) -> None:
        self.conn.close()

    def drain(self) -> list[Any]:
        """Every message already delivered, without blocking; also kept in `history`."""
        new = []
        while (msg := self.conn.recv_match(blocking=False)) is not None:
            if msg.get_type() != "BAD_DATA":
                new.append(msg)
        self.history.extend(new)
        self._pending.extend(new)
        return new

    def forget(self) -> None:
        """Drop everything received so far, from `history` too.

        Called right after sending a request, this leaves only messages the SITL sent after reading it:
        loopback delivery is immediate, and the SITL reads its socket before each step it takes.
        """
        self.drain()
        self.history.clear()
        self._pending.clear()

    def take(self, kind: str | tuple[str, ...], predicate: Callable[[Any], bool] | None = None) -> Any | None:
        """The first pending message of `kind` satisfying `predicate`, consuming those before it."""
        kinds = (kind,) if isinstance(kind, str) else kind
        self.drain()
        while self._pending:
            msg = self._pending.popleft()
            if msg.get_type() in kinds and (predicate is None or predicate(msg)):
                return msg
        return None

    async def wait_for(
        self,
        kind: str | tuple[str, ...],
        predicate: Callable[[Any], bool] | None = None,
        timeout_s: float = 30.0,
    ) -> Any:
        """Wait (in wall time) for a message of `kind` satisfying `predicate`; TimeoutError names it.

        The bound only ends a failing test: on a loaded machine a message that comes in 50 ms when quiet
        can take seconds.
        """
        deadline = time.monotonic() + timeout_s
        while (msg := self.take(kind, predicate)) is None:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"no {kind} matching the condition within {timeout_s} s")
            await self._readable(remaining)
        return msg

    async def _readable(self, timeout_s: float) -> None:
        loop = asyncio.get_running_loop()
        ready: asyncio.Future[None] = loop.create_future()
        fd = self.conn.port.fileno()

        def wake() -> None:
            if not ready.done():
                ready.set_result(None)

        loop.add_reader(fd, wake)
        try:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(ready, timeout_s)
        finally:
            loop.remove_reader(fd)

    def send_command(self, command: int, *params: float, target: tuple[int, int] = (1, 1)) -> None:
        padded = [*params, *([0.0] * (7 - len(params)))]
        self.mav.command_long_send(target[0], target[1], command, 0, *padded)

    async def command(self, command: int, *params: float, timeout_s: float = 30.0) -> int:
        """Send COMMAND_LONG and return the result of its COMMAND_ACK."""
        self.send_command(command, *params)
        ack = await self.wait_for("COMMAND_ACK", lambda m: m.command == command, timeout_s)
        return int(ack.result)

    async def set_mode(self, mode: int) -> int:
        return await self.command(
            mavutil.mavlink.MAV_CMD_DO_SET_MODE, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode
        )

    async def arm(self) -> int:
        return await self.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)


@dataclass
class SitlRun:
    """A SITL serving in the background and the ground station it talks to."""

    sim: SitlSimulator
    server: SitlServer
    gcs: GroundStation
    clock: ScaledClock | LockstepClock

    def position_target(self, x_m: float, y_m: float, type_mask: int = 0x0DFC, **velocity: float) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT at the local point (x_m, y_m)."""
        lat, lon, _ = self.sim.frame.to_geodetic(x_m, y_m)
        self.gcs.mav.set_position_target_global_int_send(
            0, 1, 1, mavutil.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, type_mask,
            round(lat * 1e7), round(lon * 1e7), 0.0,
            velocity.get("vx", 0.0), velocity.get("vy", 0.0), 0.0, 0.0, 0.0, 0.0,
            velocity.get("yaw", 0.0), 0.0,
        )  # fmt: skip

    async def keep_sending(
        self,
        send: Callable[[], None],
        until: Callable[[Any], bool],
        kind: str = "VFR_HUD",
        limit_s: float = 30.0,
    ) -> Any:
        """Call `send` every sim second (as a guided client must) until a `kind` message meets `until`."""
        deadline_s = self.sim.time_s + limit_s
        while True:
            send()
            msg = await self.gcs.wait_for(kind, self._until_or_later(until, self.sim.time_s + 1.0))
            if until(msg):
                return msg
            if self.sim.time_s > deadline_s:
                raise TimeoutError(f"no {kind} met the condition within {limit_s} s of sim time")

    def _until_or_later(self, until: Callable[[Any], bool], time_s: float) -> Callable[[Any], bool]:
        return lambda m: until(m) or self.sim.time_s > time_s


class ServeSitl(Protocol):
    def __call__(
        self,
        sitl: SitlOptions | None = None,
        vessel: VesselOptions | None = None,
        field: ScalarField | None = None,
        clock_mode: str = "scaled:20",
    ) -> contextlib.AbstractAsyncContextManager[SitlRun]: ...


@pytest.fixture
def serve_sitl() -> ServeSitl:
    """`async with serve_sitl(...) as run:` a SITL serving on a scaled clock, its first heartbeat seen."""

    @contextlib.asynccontextmanager
    async def start(
        sitl: SitlOptions | None = None,
        vessel: VesselOptions | None = None,
        field: ScalarField | None = None,
        clock_mode: str = "scaled:20",
    ) -> AsyncIterator[SitlRun]:
        gcs = GroundStation()
        # The tests' boat starts at the origin (0, 0) unless they say otherwise.
        sitl = sitl or SitlOptions(start_x_m=0.0, start_y_m=0.0)
        sim = SitlSimulator(sitl, vessel or VesselOptions(), field or SyntheticField())
        clock = make_clock(ClockSpec.parse(clock_mode))
        stop = asyncio.Event()
        try:
            async with SitlServer(sim, f"udpout:127.0.0.1:{gcs.port}") as server:
                task = asyncio.create_task(server.serve(clock, stop), name="sitl")
                try:
                    await gcs.wait_for("HEARTBEAT")
                    yield SitlRun(sim, server, gcs, clock)
                finally:
                    stop.set()
                    await task
        finally:
            gcs.close()

    return start


@pytest.fixture
def ground_station() -> Iterator[GroundStation]:
    gcs = GroundStation()
    yield gcs
    gcs.close()


def local_of(sim: SitlSimulator, msg: Any) -> tuple[float, float]:
    """The local (x_m, y_m) of a GLOBAL_POSITION_INT or GPS_RAW_INT."""
    x_m, y_m, _ = sim.frame.to_local(msg.lat * 1e-7, msg.lon * 1e-7)
    return x_m, y_m


def distance(a: tuple[float, float], b: tuple[float, float]) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])
