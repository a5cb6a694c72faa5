"""When the mission ends: the first of its time, its budget, an abort or a signal; or a fault.

Each end is awaited as an event, never polled: the mission clock's sleep until `duration_s`, the
follower's progress reports (the distance travelled) and its state changes, the link's events (lost
for longer than `link.lost_timeout_s` is fatal), the SITL child's exit, the daemon's `should_exit`.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import AsyncIterator, Awaitable, Callable, Coroutine
from typing import Any, Literal, Protocol

from missiond.clock import Clock
from missiond.errors import MissiondError
from missiond.mission.status_aggregator import MissionTime
from missiond.vehicle.adapter import FollowerProgress, FollowerState
from missiond.vehicle.link import LinkEvent

logger = logging.getLogger(__name__)

Outcome = Literal["time", "budget", "aborted", "signal"]


class MissionFailedError(MissiondError):
    """The mission cannot go on (link lost too long, the SITL exited, a component crashed)."""


class Follower(Protocol):
    """What the watch reads of the `PathFollower`."""

    @property
    def state(self) -> FollowerState:
        """The follower's state."""
        ...

    def progress_updates(self) -> AsyncIterator[FollowerProgress]:
        """A report after every guidance step."""
        ...

    def wait_state(self, state: FollowerState, timeout_s: float) -> Awaitable[bool]:
        """True once the follower is in `state`."""
        ...


class Link(Protocol):
    """What the watch reads of the `MavlinkLink`."""

    @property
    def failed(self) -> bool:
        """Lost for longer than `lost_timeout_s`."""
        ...

    def events(self) -> AsyncIterator[LinkEvent]:
        """Changes of the link's state."""
        ...


class EndWatch:
    """`await watch.wait(follower, link)`: the outcome that ended the mission (a fault raises)."""

    def __init__(
        self,
        clock: Clock,
        time: MissionTime,
        should_exit: asyncio.Event,
        *,
        duration_s: float,
        budget_m: float,
        travelled_m: Callable[[], float],
        lost_timeout_s: float,
    ) -> None:
        self.clock = clock
        self.time = time
        self.should_exit = should_exit
        self.duration_s = duration_s
        self.budget_m = budget_m
        self.travelled_m = travelled_m
        self.lost_timeout_s = lost_timeout_s

    def work_left(self) -> bool:
        """Neither the time nor the budget is spent (a resumed mission may have spent them)."""
        return self.time.now_s() < self.duration_s and self.travelled_m() < self.budget_m

    async def wait(
        self, follower: Follower, link: Link, child_exit: Awaitable[int | None] | None = None
    ) -> Outcome:
        """The first end to come; MissionFailedError on a fault."""
        ends: list[Coroutine[Any, Any, Outcome]] = [
            self._signal(),
            self._time(),
            self._budget(follower),
            self._aborted(follower),
            self._link_failed(link),
        ]
        if child_exit is not None:
            ends.append(self._child_exited(child_exit))
        tasks = [asyncio.ensure_future(end) for end in ends]
        try:
            done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
        return next(task for task in tasks if task in done).result()  # at once: in the order above

    async def _signal(self) -> Outcome:
        await self.should_exit.wait()
        return "signal"

    async def _time(self) -> Outcome:
        while (left_s := self.duration_s - self.time.now_s()) > 0.0:
            await self.clock.sleep(left_s)
        return "time"

    async def _budget(self, follower: Follower) -> Outcome:
        updates = follower.progress_updates()  # subscribed before the check: no report is missed
        if self.travelled_m() < self.budget_m:
            async for _ in updates:
                if self.travelled_m() >= self.budget_m:
                    break
            else:  # the follower closed: it has nothing more to report
                await asyncio.Future()
        return "budget"

    async def _aborted(self, follower: Follower) -> Outcome:
        while not await follower.wait_state("aborted", math.inf):
            pass
        return "aborted"

    async def _link_failed(self, link: Link) -> Outcome:
        events = link.events()  # subscribed before the check: no event is missed
        if not link.failed:
            async for event in events:
                if event.kind == "failed":
                    break
            else:  # the link closed: that is the daemon's own shutdown, not a loss
                await asyncio.Future()
        raise MissionFailedError(f"vehicle link lost for more than {self.lost_timeout_s:g} s")

    async def _child_exited(self, child_exit: Awaitable[int | None]) -> Outcome:
        code = await child_exit
        raise MissionFailedError(f"the SITL process exited with code {code}")
