"""The SITL as its own process: serve until SIGINT or SIGTERM, say when ready, die with the parent.

`serve()` takes the SITL's own options (no mission config: `missiond sitl` turns a config into these
above this package). Two things make a child process safe to supervise:

- readiness: once the MAVLink socket is open, `READY_LINE` is written to `ready_fd` (an inherited pipe),
  so a parent waits for exactly that instead of guessing a start-up time;
- no orphans: with `parent_pid`, the kernel sends SIGTERM when the parent dies (Linux
  `PR_SET_PDEATHSIG`), and a poll of the parent pid covers the platforms and races where that signal
  cannot be relied on (the parent dying before the call, a reparenting subreaper).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal

from missiond.clock import ClockSpec, make_clock
from missiond.errors import MissiondError
from missiond.field.types import ScalarField
from missiond.launcher import die_with_parent
from missiond.sitl.options import SitlOptions, VesselOptions
from missiond.sitl.server import SitlServer
from missiond.sitl.simulator import SitlSimulator

logger = logging.getLogger(__name__)

READY_LINE = b"missiond-sitl ready\n"
PARENT_POLL_S = 0.5


class SitlClockError(MissiondError, ValueError):
    """The clock cannot drive a SITL process (lockstep needs an in-process driver)."""


async def serve(
    sitl: SitlOptions,
    vessel: VesselOptions,
    field: ScalarField,
    clock: ClockSpec,
    mavlink_url: str,
    *,
    parent_pid: int | None = None,
    ready_fd: int | None = None,
) -> int:
    """Run the SITL on `mavlink_url` until SIGINT/SIGTERM (or the parent's death); the exit code."""
    if clock.kind == "lockstep":
        raise SitlClockError("lockstep needs an in-process driver; use realtime or scaled:N here")
    if not mavlink_url.startswith(("udpout:127.", "udpin:127.", "udpout:localhost", "udpin:localhost")):
        logger.warning("SITL MAVLink on %s: not loopback", mavlink_url)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for signum in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(signum, stop.set)
    if parent_pid is not None:
        die_with_parent(parent_pid)
        if os.getppid() != parent_pid:
            logger.warning("parent %d is gone before the SITL started: exiting", parent_pid)
            return 1
    sim = SitlSimulator(sitl, vessel, field)
    async with SitlServer(sim, mavlink_url) as server:
        logger.info("SITL on %s (local %s:%d), clock %s", mavlink_url, *server.local_address, clock)
        watch = None if parent_pid is None else loop.create_task(_watch_parent(parent_pid, stop))
        if ready_fd is not None:
            _say_ready(ready_fd)
        try:
            await server.serve(make_clock(clock), stop)
        finally:
            if watch is not None:
                watch.cancel()
    logger.info("SITL stopped at sim time %.1f s", sim.time_s)
    return 0


async def _watch_parent(parent_pid: int, stop: asyncio.Event) -> None:
    """Set `stop` once we have been reparented: the process that started us is gone."""
    while not stop.is_set():
        if os.getppid() != parent_pid:
            logger.warning("parent %d exited: stopping the SITL", parent_pid)
            stop.set()
            return
        await asyncio.sleep(PARENT_POLL_S)  # wall time on purpose: the parent's life is not sim time


def _say_ready(ready_fd: int) -> None:
    with contextlib.suppress(OSError):  # a parent that stopped listening is not our failure
        os.write(ready_fd, READY_LINE)
    with contextlib.suppress(OSError):
        os.close(ready_fd)
