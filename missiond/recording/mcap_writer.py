"""`mission.mcap`: the recording's file sink, chunked so a crash loses at most the chunk being written.

One `foxglove.Context` of its own holds the file's channels (the live view has another: a file closed
at `max_bytes` or a late viewer's repeats never touch the other). Each chunk is zstd-compressed and
closed when it reaches `chunk_bytes` or `flush_period_s` after the last flush, whichever comes first;
the file's summary (channel counts, chunk index) is written when it is closed. Not thread-safe: the
recorder's own thread is its only caller.
"""

from __future__ import annotations

import logging
import re
import time
from collections import Counter
from pathlib import Path

import foxglove
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from missiond.recording.channels import TOPICS, Header, open_channels
from missiond.recording.options import RecordingOptions

logger = logging.getLogger(__name__)

FILE_NAME = "mission.mcap"
PROFILE = "missiond"
_SEGMENT = re.compile(r"^mission(?:-(\d+))?\.mcap$")


def segment_paths(state_dir: Path) -> list[Path]:
    """A mission's recording in order: `mission.mcap`, then one `mission-N.mcap` per `--resume`."""
    found = [
        (int(m[1] or 0), path) for path in state_dir.glob("mission*.mcap") if (m := _SEGMENT.match(path.name))
    ]
    return [path for _, path in sorted(found)]


def next_segment(state_dir: Path, *, resume: bool) -> Path:
    """The file this run writes: `mission.mcap` for a new mission, the next free `mission-N.mcap` on resume.

    A resumed run writes a new segment rather than reopening the old file: an MCAP ends with a summary
    written at close, and a crashed run's file has none, so appending would mean rewriting a file that
    is the only record of the earlier run. A new mission removes the old mission's segments.
    """
    if not resume:
        for old in segment_paths(state_dir):
            old.unlink()
        return state_dir / FILE_NAME
    taken = [int(m[1] or 0) for path in segment_paths(state_dir) if (m := _SEGMENT.match(path.name))]
    return state_dir / f"mission-{max(taken, default=0) + 1}.mcap"


class McapFile:
    """Writes encoded messages to one MCAP file until it is closed or reaches `max_bytes`."""

    def __init__(self, path: Path, options: RecordingOptions, header: Header) -> None:
        self.path = path
        self.options = options
        self.written: Counter[str] = Counter(dict.fromkeys(TOPICS, 0))
        """Messages written, by topic."""
        self.skipped = 0
        """Messages not written because the file had reached `max_bytes`."""
        self.closed = False
        self._context = foxglove.Context()
        writer_options = MCAPWriteOptions(
            compression=MCAPCompression.Zstd,
            profile=PROFILE,
            chunk_size=options.chunk_bytes,
            compression_threads=0,  # the mission's cores are the GP's and the planner's
        )
        self._writer = foxglove.open_mcap(
            path, allow_overwrite=True, context=self._context, writer_options=writer_options
        )
        self._channels = open_channels(self._context, header.channel_metadata)
        for name, values in header.records.items():
            self._writer.write_metadata(name, values)
        created_ns = header.created_ns
        for name, (media_type, data) in header.attachments.items():
            self._writer.attach(
                log_time=created_ns, create_time=created_ns, name=name, media_type=media_type, data=data
            )
        self._flushed_wall = time.monotonic()
        self.flush()

    @property
    def size_bytes(self) -> int:
        """The file's size on disk now (what the chunks written so far take)."""
        try:
            return self.path.stat().st_size
        except OSError:
            return 0

    def write(self, topic: str, payload: bytes, t_ns: int) -> None:
        """One message; skipped (and counted) once the file is closed."""
        if self.closed:
            self.skipped += 1
            return
        self._channels[topic].log(payload, log_time=t_ns)
        self.written[topic] += 1

    def tick(self) -> None:
        """Flush the chunk when its period is over; close the file once it has reached `max_bytes`."""
        if self.closed or time.monotonic() - self._flushed_wall < self.options.flush_period_s:
            return
        self.flush()
        if self.size_bytes >= self.options.max_bytes:
            logger.warning(
                "%s reached recording.max_bytes = %d: closed, later messages are not recorded",
                self.path,
                self.options.max_bytes,
            )
            self.close()

    def flush(self) -> None:
        """Close the current chunk and write it out: a crash from now on still leaves it readable."""
        if not self.closed:
            self._writer.flush()
            self._flushed_wall = time.monotonic()

    def close(self) -> None:
        """Write the summary and close the file."""
        if not self.closed:
            self.closed = True
            self._writer.close()
