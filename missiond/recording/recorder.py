"""The recorder: a bounded queue in front of one thread that encodes messages and writes the sinks.

The mission's event loop only queues small jobs (a closure over the data it already has); the thread
runs them: predicting a posterior on the map grid, encoding every message, writing the file and the
live view. When the thread falls behind, the oldest job is dropped and counted: the mission never
waits for its recording. Counters are read by the loop for the status (`figures()`).
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import threading
from collections import Counter, deque
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

from missiond.errors import MissiondError
from missiond.recording.channels import TOPICS, Header
from missiond.recording.mcap_writer import McapFile
from missiond.recording.options import RecordingOptions, ViewerOptions
from missiond.recording.viewer import LiveView

logger = logging.getLogger(__name__)

Message = tuple[str, bytes, int]
"""(topic, encoded payload, log time in ns since the Unix epoch)."""
Job = Callable[[], list[Message]]
"""Work for the recorder thread: the messages of one piece of the mission's data."""

TICK_S = 0.05
"""How often the idle thread looks at its flush deadline and at newly subscribed viewers."""
CLOSE_TIMEOUT_S = 3.0
"""Wall seconds the queue may take to drain at the end of the mission (inside the daemon's 10 s stop
budget); what is left then is dropped and counted, and the file closed with its summary."""
THREAD_NICENESS = 10
"""The recorder's thread runs at a lower CPU priority (Linux: a thread has its own nice value), as the GP
worker does (docs/decisions/012): the event loop, the planner and the SITL come first on a busy core."""
LAST_JOB_S = 5.0
"""Wall seconds the job running when the drain gave up may take to finish (a map grid takes well under)."""


class JobAbandonedError(MissiondError):
    """Raised by a job that saw `Recorder.abandoned` between two of its chunks."""


class Recorder:
    """Queues jobs from the loop (`offer`), runs them in a thread into the MCAP file and the live view."""

    def __init__(
        self,
        recording: RecordingOptions,
        viewer: ViewerOptions,
        path: Path | None,
        header: Header,
    ) -> None:
        self.queue_size = recording.queue_size
        self.offered: Counter[str] = Counter(dict.fromkeys(TOPICS, 0))
        self.dropped = 0
        self.errors = 0
        self.queue_max = 0
        self.problems: list[str] = []
        """Why a sink could not start (the mission goes on without it)."""
        self._jobs: deque[tuple[str, Job]] = deque()
        self._wake = threading.Condition()
        self._stopping = False
        self.abandoned = threading.Event()
        """Set when the close gives up on the queue: a long job (a map grid) checks it between its chunks
        and returns, so the process never exits with this thread inside torch (at load 30 that ended a
        finished mission with `terminate called without an active exception`)."""
        self.file = self._open_file(recording, path, header)
        self.view = self._open_view(viewer, header.channel_metadata)
        self._thread = threading.Thread(target=self._run, name="missiond-recorder", daemon=True)
        self._thread.start()

    def _open_file(self, options: RecordingOptions, path: Path | None, header: Header) -> McapFile | None:
        if path is None:
            return None
        try:
            return McapFile(path, options, header)
        except (OSError, RuntimeError, ValueError) as exc:  # a full disk or a bad path: record nothing
            self.problems.append(f"recording: {path}: {exc}")
            logger.error("no recording: %s: %s", path, exc)
            return None

    def _open_view(
        self, options: ViewerOptions, channel_metadata: dict[str, dict[str, str]]
    ) -> LiveView | None:
        if not options.enabled:
            return None
        try:
            return LiveView(options, channel_metadata, self.wake)
        except (OSError, RuntimeError, ValueError) as exc:  # the port is taken: the mission goes on
            self.problems.append(f"viewer: {options.host}:{options.port}: {exc}")
            logger.error("no live view on %s:%d: %s", options.host, options.port, exc)
            return None

    # -- the loop's side ---------------------------------------------------------------------------

    def offer(self, topic: str, job: Job) -> None:
        """Queue a job (its main topic names it in the counters); the oldest is dropped when full."""
        with self._wake:
            if self._stopping:
                return
            if len(self._jobs) >= self.queue_size:
                self._jobs.popleft()
                self.dropped += 1
            self._jobs.append((topic, job))
            self.offered[topic] += 1
            self.queue_max = max(self.queue_max, len(self._jobs))
            self._wake.notify()

    def wake(self) -> None:
        """Let the thread look at its sinks now (a viewer has just subscribed)."""
        with self._wake:
            self._wake.notify()

    def figures(self) -> dict[str, Any]:
        """What the status says about the recording."""
        file, view = self.file, self.view
        return {
            "file": file.path.name if file is not None else "",
            "bytes": file.size_bytes if file is not None else 0,
            "closed": file.closed if file is not None else True,
            "messages": dict(file.written) if file is not None else {},
            "offered": dict(self.offered),
            "dropped": self.dropped,
            "skipped": file.skipped if file is not None else 0,
            "errors": self.errors,
            "queue_max": self.queue_max,
            "viewer": view.address if view is not None else "",
            "viewer_subscriptions": view.subscriptions() if view is not None else 0,
            "problems": list(self.problems),
        }

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> None:
        """Run what is queued (bounded), then close the file (its summary) and stop the server."""
        with self._wake:
            self._stopping = True
            self._wake.notify()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            with self._wake:  # give up on the rest: the thread closes the file after its current job
                self.dropped += len(self._jobs)
                self._jobs.clear()
            self.abandoned.set()
            logger.warning("recorder: the queue did not drain in %.0f s: the rest is dropped", timeout_s)
            self._thread.join(LAST_JOB_S)
        if self._thread.is_alive():
            logger.warning(
                "recorder: a job still runs after %.0f s; the file keeps its flushed chunks", LAST_JOB_S
            )

    # -- the thread --------------------------------------------------------------------------------

    def _run(self) -> None:
        if sys.platform == "linux":  # elsewhere the call would renice the whole process
            try:
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), THREAD_NICENESS)
            except OSError as exc:
                logger.debug("recorder thread not reniced: %s", exc)
        try:
            while (item := self._next()) is not None:
                topic, job = item
                if job is not None:
                    self._write(topic, job)
                self._tick()
        finally:
            if self.file is not None:
                self.file.close()
            if self.view is not None:
                self.view.close()

    def _next(self) -> tuple[str, Job | None] | None:
        """The oldest job; (topic, None) after an idle tick; None when stopped and drained."""
        with self._wake:
            if not self._jobs and not self._stopping:
                self._wake.wait(TICK_S)
            if self._jobs:
                return self._jobs.popleft()
            return None if self._stopping else ("", None)

    def _write(self, topic: str, job: Job) -> None:
        try:
            messages = job()
        except JobAbandonedError:
            self.dropped += 1
            return
        except Exception as exc:  # bad data is counted, never the recorder's end
            self.errors += 1
            if self.errors <= 3 or self.errors % 100 == 0:
                logger.warning("recorder: a %s message not recorded (%d so far): %s", topic, self.errors, exc)
            return
        for name, payload, t_ns in messages:
            if self.file is not None:
                self._guard("recording", partial(self.file.write, name, payload, t_ns))
            if self.view is not None:
                self._guard("viewer", partial(self.view.write, name, payload, t_ns))

    def _tick(self) -> None:
        if self.file is not None:
            self._guard("recording", self.file.tick)
        if self.view is not None:
            self._guard("viewer", self.view.tick)

    def _guard(self, sink: str, write: Callable[[], None]) -> None:
        """A sink that fails (a full disk, a server gone) is given up, with the reason; the other goes on."""
        try:
            write()
        except (OSError, RuntimeError, ValueError) as exc:
            self.problems.append(f"{sink}: {exc}")
            logger.error("%s stopped: %s", sink, exc)
            if sink == "recording" and self.file is not None:
                file, self.file = self.file, None
                with contextlib.suppress(OSError, RuntimeError, ValueError):
                    file.close()
            elif sink == "viewer" and self.view is not None:
                view, self.view = self.view, None
                with contextlib.suppress(OSError, RuntimeError, ValueError):
                    view.close()
