"""The `[recording]` and `[viewer]` tables: the mission's MCAP file and its opt-in live Foxglove view."""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass

from missiond.options import InvalidOptionError, Options, option


@dataclass(frozen=True)
class RecordingOptions(Options):
    """`mission.mcap` in the state dir: samples, pose, route, track, every posterior's map, status, events.

    Written as the mission goes, in zstd chunks of at most `chunk_bytes` (uncompressed), each chunk closed
    at least every `flush_period_s` wall seconds: a crash leaves a file readable up to its last chunk.
    Past `max_bytes` the file is closed (a complete file with its summary) and later messages are only
    counted (`status.recording.skipped`); the live view goes on. `--resume` writes a new segment beside
    it (`mission-1.mcap`, `mission-2.mcap`, ...). Every posterior is put on a `map_cells` x `map_cells`
    grid over the workspace. The recorder works in a thread of its own behind a queue of `queue_size`
    messages; when it falls behind the oldest is dropped and counted (`status.recording.dropped`).
    """

    enabled: bool = option(True, doc="write mission.mcap (and a new segment on --resume)")
    max_bytes: int = option(
        512 * 1024 * 1024, 1024 * 1024, 1 << 40, doc="largest file; past it the file is closed"
    )
    chunk_bytes: int = option(256 * 1024, 4096, 64 * 1024 * 1024, doc="uncompressed size of a chunk")
    flush_period_s: float = option(
        2.0, 0.05, 600.0, doc="wall seconds between chunk flushes (what a crash can lose)"
    )
    map_cells: int = option(64, 2, 1024, doc="cells a side of each posterior's map grid")
    pose_period_s: float = option(0.2, 0.01, 60.0, doc="wall seconds between recorded poses")
    track_period_s: float = option(5.0, 0.1, 600.0, doc="wall seconds between recorded driven tracks")
    status_period_s: float = option(1.0, 0.1, 600.0, doc="wall seconds between recorded statuses")
    queue_size: int = option(4096, 16, 1_000_000, doc="messages waiting for the recorder thread at most")


@dataclass(frozen=True)
class ViewerOptions(Options):
    """An opt-in Foxglove WebSocket server publishing the recording's channels live (off by default).

    Bound to loopback unless `host` names another address (a boat's viewer is reached through an SSH
    tunnel, never exposed). `port = 0` picks a free port (`status.recording.viewer` says which). Open
    `docs/foxglove-layout.json` in Foxglove and connect to `ws://HOST:PORT`. A slow client loses its
    oldest messages (`backlog_messages` per client); the mission never waits for it.
    """

    enabled: bool = option(False, doc="serve the live view")
    host: str = option("127.0.0.1", doc="address to bind (an IP address; loopback by default)")
    port: int = option(8765, 0, 65535, doc="TCP port; 0 picks a free one")
    backlog_messages: int = option(1024, 16, 1_000_000, doc="messages buffered per client at most")

    def __post_init__(self) -> None:
        super().__post_init__()
        try:
            ipaddress.ip_address(self.host)
        except ValueError:
            raise InvalidOptionError("host", f"{self.host!r} is not an IP address (e.g. 127.0.0.1)") from None
