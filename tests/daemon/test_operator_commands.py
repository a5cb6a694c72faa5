"""The operator's commands alone: zenoh `cmd` and the GCS go through the follower's `obey`, in turn."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from typing import Any, cast

from missiond.bus.zenoh_bus import Request
from missiond.clock import LockstepClock
from missiond.mission.operator import command_desk, obey_gcs
from missiond.vehicle.gcs import CommandResult, GcsCommand


class _Follower:
    def __init__(self) -> None:
        self.obeyed: list[str] = []

    async def obey(self, command: GcsCommand) -> CommandResult:
        self.obeyed.append(command.kind)
        return CommandResult.ACCEPTED


class _Gcs:
    def __init__(self, kinds: list[str]) -> None:
        self.kinds = kinds

    async def commands(self) -> AsyncIterator[GcsCommand]:
        for kind in self.kinds:
            yield GcsCommand(cast(Any, kind), 0, 0, 0.0)


async def test_a_zenoh_command_is_obeyed_and_answered_with_its_result() -> None:
    """`pause` on `cmd`: the follower obeys a pause; the answer says accepted."""
    follower = _Follower()
    desk = command_desk(cast(Any, follower), LockstepClock())
    answer = await desk.answer(Request("cmd", "", b"pause"))
    assert b'"result": "accepted"' in answer
    assert follower.obeyed == ["pause"]


async def test_the_gcs_commands_are_obeyed_in_order_holding_the_desk() -> None:
    """Each GCS command takes the desk's lock, so zenoh's wait their turn."""
    follower = _Follower()
    desk = command_desk(cast(Any, follower), LockstepClock())
    async with desk.lock:  # a zenoh command is running: the GCS waits
        gcs = asyncio.ensure_future(obey_gcs(cast(Any, _Gcs(["pause", "resume"])), cast(Any, follower), desk))
        await asyncio.sleep(0)
        assert follower.obeyed == []
    await gcs
    assert follower.obeyed == ["pause", "resume"]
