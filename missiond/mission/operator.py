"""The operator's commands: the GCS's and zenoh `cmd`, one at a time, through `PathFollower.obey`."""

from __future__ import annotations

from missiond.clock import Clock
from missiond.mission.commands import CommandDesk
from missiond.vehicle.adapter import PathFollower
from missiond.vehicle.gcs import GcsCommand, GcsCommandKind, GcsLink


def command_desk(follower: PathFollower, clock: Clock) -> CommandDesk:
    """Zenoh `cmd`: the same `PathFollower.obey` as the GCS's commands, answered with its result."""

    async def act(kind: GcsCommandKind) -> str:
        result = await follower.obey(GcsCommand(kind, 0, 0, clock.now_s()))
        return result.name.lower()

    return CommandDesk(
        {"pause": lambda: act("pause"), "resume": lambda: act("resume"), "abort": lambda: act("abort")}
    )


async def obey_gcs(gcs: GcsLink, follower: PathFollower, desk: CommandDesk) -> None:
    """The GCS's commands, one at a time, in turn with the zenoh ones."""
    async for command in gcs.commands():
        async with desk.lock:
            await follower.obey(command)
