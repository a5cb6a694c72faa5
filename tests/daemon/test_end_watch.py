"""The mission's end alone, on the lockstep clock: each end arrives as an event, faults raise."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from typing import Any

import pytest

from missiond.clock import LockstepClock
from missiond.mission.end_watch import EndWatch, MissionFailedError
from missiond.mission.status_aggregator import MissionTime
from missiond.vehicle.adapter import FollowerProgress, FollowerState
from missiond.vehicle.fanout import Fanout
from missiond.vehicle.link import LinkEvent


class _Follower:
    def __init__(self) -> None:
        self.state: FollowerState = "following"
        self.travelled_m = 0.0
        self.reports: Fanout[FollowerProgress] = Fanout("progress", 16)
        self._changed = asyncio.Event()

    def progress_updates(self) -> AsyncIterator[FollowerProgress]:
        return self.reports.subscribe()

    def drive(self, travelled_m: float) -> None:
        self.travelled_m = travelled_m
        self.reports.publish(
            FollowerProgress(self.state, True, 1, 0, 2, travelled_m, 1.0, 0.0, 0.0, 0.0, 0.0)
        )

    def set_state(self, state: FollowerState) -> None:
        self.state = state
        self._changed.set()

    async def wait_state(self, state: FollowerState, timeout_s: float) -> bool:
        while self.state != state:
            self._changed.clear()
            await self._changed.wait()
        return True


class _Link:
    def __init__(self) -> None:
        self.failed = False
        self.changes: Fanout[LinkEvent] = Fanout("events", 16)

    def events(self) -> AsyncIterator[LinkEvent]:
        return self.changes.subscribe()

    def fail(self) -> None:
        self.failed = True
        self.changes.publish(LinkEvent("failed", 0.0, "no frame"))


def _watch(clock: LockstepClock, follower: _Follower, *, offset_m: float = 0.0) -> EndWatch:
    time = MissionTime(clock)
    time.begin()
    return EndWatch(
        clock,
        time,
        asyncio.Event(),
        duration_s=100.0,
        budget_m=50.0,
        travelled_m=lambda: offset_m + follower.travelled_m,
        lost_timeout_s=30.0,
    )


async def _settle() -> None:
    for _ in range(5):
        await asyncio.sleep(0)


async def _ended(watch: EndWatch, follower: _Follower, link: _Link, child: Any = None) -> asyncio.Task[Any]:
    task = asyncio.ensure_future(watch.wait(follower, link, child))
    await _settle()
    assert not task.done(), "ended before any end came"
    return task


async def test_time_ends_the_mission_once_the_clock_reaches_the_duration() -> None:
    """99 s is not the end; 100 s is."""
    clock, follower, link = LockstepClock(), _Follower(), _Link()
    task = await _ended(_watch(clock, follower), follower, link)
    clock.advance(99.0)
    await _settle()
    assert not task.done()
    clock.advance(1.0)
    assert await task == "time"


async def test_budget_ends_the_mission_at_the_report_that_crosses_it() -> None:
    """A resumed 30 m plus 20 m driven is the 50 m budget."""
    clock, follower, link = LockstepClock(), _Follower(), _Link()
    task = await _ended(_watch(clock, follower, offset_m=30.0), follower, link)
    follower.drive(19.0)
    await _settle()
    assert not task.done()
    follower.drive(20.0)
    assert await task == "budget"


async def test_an_abort_and_a_signal_end_the_mission() -> None:
    """The follower aborted: `aborted`; `should_exit` set: `signal`."""
    clock, follower, link = LockstepClock(), _Follower(), _Link()
    watch = _watch(clock, follower)
    task = await _ended(watch, follower, link)
    follower.set_state("aborted")
    assert await task == "aborted"
    follower.set_state("following")
    task = await _ended(watch, follower, link)
    watch.should_exit.set()
    assert await task == "signal"


async def test_a_signal_comes_first_when_every_end_arrives_at_once() -> None:
    """Ends seen together are taken in order: the signal before the time."""
    clock, follower, link = LockstepClock(), _Follower(), _Link()
    watch = _watch(clock, follower)
    task = await _ended(watch, follower, link)
    watch.should_exit.set()
    clock.advance(100.0)
    assert await task == "signal"


async def test_a_failed_link_and_an_exited_sitl_are_faults() -> None:
    """Both raise `MissionFailedError`, saying which."""
    clock, follower, link = LockstepClock(), _Follower(), _Link()
    watch = _watch(clock, follower)
    task = await _ended(watch, follower, link)
    link.fail()
    with pytest.raises(MissionFailedError, match="link lost for more than 30 s"):
        await task
    exited: asyncio.Future[int] = asyncio.get_running_loop().create_future()
    task = await _ended(watch, follower, _Link(), exited)
    exited.set_result(-9)
    with pytest.raises(MissionFailedError, match="SITL process exited with code -9"):
        await task


async def test_a_link_already_failed_ends_at_once() -> None:
    """The watch checks after subscribing: a failure before the watch began is not missed."""
    clock, follower, link = LockstepClock(), _Follower(), _Link()
    link.failed = True
    with pytest.raises(MissionFailedError):
        await _watch(clock, follower).wait(follower, link)


def test_work_is_left_until_the_time_or_the_budget_is_spent() -> None:
    """A resumed mission that has spent its budget has no work left."""
    clock, follower = LockstepClock(), _Follower()
    assert _watch(clock, follower).work_left()
    assert not _watch(clock, follower, offset_m=50.0).work_left()
