"""Drive an in-process SITL and the code that talks to it over MAVLink from one loop, in lockstep.

Each `tick(dt)` moves the `LockstepClock` (the link's heartbeat and watchdog, the path follower's
setpoint loop wake and send over UDP), lets the event loop run until what they sent is delivered,
steps the SITL by `dt` (it reads the setpoints first, then sends the telemetry due), and lets the loop
run again so the link parses that telemetry. Loopback UDP is delivered at `sendto`, and nothing here
waits on wall time, so the same inputs give the same trajectory to the bit on any machine load.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable
from typing import TypeVar

from missiond.clock import LockstepClock
from missiond.errors import MissiondError
from missiond.sitl import SitlServer

T = TypeVar("T")

SETTLE_ITERATIONS = 6
"""Event-loop passes after each half-step: reader callbacks, fan-out queues and their consumers."""


class StuckError(MissiondError, RuntimeError):
    """An awaited operation did not finish within its mission-time limit."""


class Lockstep:
    """The clock and the SITL endpoint, advanced together in fixed steps of `tick_s`."""

    def __init__(self, clock: LockstepClock, server: SitlServer, tick_s: float) -> None:
        self.clock = clock
        self.server = server
        self.tick_s = tick_s

    async def settle(self) -> None:
        """Let every callback and task that is ready run (no wall-time wait)."""
        for _ in range(SETTLE_ITERATIONS):
            await asyncio.sleep(0)

    async def tick(self) -> None:
        """One step: the clock's sleepers act, then the SITL steps and reports."""
        self.clock.advance(self.tick_s)
        await self.settle()
        self.server.advance(self.tick_s)
        await self.settle()

    async def until(self, awaitable: Awaitable[T], limit_s: float = 60.0) -> T:
        """Tick until `awaitable` is done (commands waiting for their ACK, a mode change); its result."""
        task = asyncio.ensure_future(awaitable)
        await self.settle()
        deadline_s = self.clock.now_s() + limit_s
        while not task.done():
            if self.clock.now_s() > deadline_s:
                task.cancel()
                raise StuckError(f"not done after {limit_s:g} s of mission time")
            await self.tick()
        return task.result()
