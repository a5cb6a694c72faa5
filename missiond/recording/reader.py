"""Reading a recording back: every message in file order, from a finished file or one cut mid-write.

A file closed normally has a summary, and any MCAP reader opens it. A file of a run that crashed (or a
copy taken while it was written) ends in the middle of a record: it is read from the start, record by
record, up to its last complete chunk (`iter_recorded`), with nothing of the partial one.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zstandard
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader

from missiond.recording.mcap_writer import segment_paths

_CUT = (McapError, ValueError, EOFError, struct.error, zstandard.ZstdError)
"""What reading a record cut short raises: a short length, a short body, a chunk that fails its CRC."""


@dataclass(frozen=True)
class Recorded:
    """One recorded message: its topic, log time (ns since the Unix epoch) and encoded payload."""

    topic: str
    log_time_ns: int
    data: bytes

    def json(self) -> Any:
        """The payload of a JSON channel (`/samples`, `/posterior`, `/plan`, `/status`)."""
        return json.loads(self.data)


def iter_recorded(path: Path, topics: set[str] | None = None) -> Iterator[Recorded]:
    """The messages of one segment in file order; a file cut mid-write ends at its last complete chunk."""
    with path.open("rb") as stream:
        reader = NonSeekingReader(stream, validate_crcs=True)
        messages = reader.iter_messages(topics=topics, log_time_order=False)
        while True:
            try:
                _, channel, message = next(messages)
            except StopIteration:
                return
            except _CUT:  # the record being written when the file was cut
                return
            yield Recorded(channel.topic, message.log_time, message.data)


def iter_mission(state_dir: Path, topics: set[str] | None = None) -> Iterator[Recorded]:
    """Every segment of a mission's recording, in order (`mission.mcap`, `mission-1.mcap`, ...)."""
    for path in segment_paths(state_dir):
        yield from iter_recorded(path, topics)
