"""Child processes: one way to start and stop them (the GP worker, the planner pool, the SITL).

Every child is started with the `spawn` context (never fork a process whose zenoh and MAVLink threads
hold locks), configures logging again (a spawned interpreter inherits no handlers), asks the kernel for
SIGTERM when its parent dies and checks that the parent is still the one that started it (it may have
died before the ask), and names itself (`ps -o comm`, `/proc/<pid>/comm`). Stopping is terminate ->
join -> kill -> join, each wait bounded.

The kernel's parent is the *thread* that started the child: start children from the event loop's thread
or a thread that lives as long as the daemon (asyncio's default executor does, until the loop closes).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import ctypes
import ctypes.util
import logging
import multiprocessing
import os
import signal
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.process import BaseProcess
from typing import Any

logger = logging.getLogger(__name__)

_PR_SET_PDEATHSIG = 1
_PR_SET_NAME = 15
STOP_TIMEOUT_S = 5.0
"""Wall seconds a child may take to exit after SIGTERM before it is killed."""


@dataclass(frozen=True)
class ChildSetup:
    """What a child does before its target: its name, the parent it dies with, its logging."""

    name: str
    parent_pid: int
    log_level: str = "INFO"
    log_format: str = "text"


def die_with_parent(parent_pid: int) -> bool:
    """Ask the kernel for SIGTERM when the parent dies (Linux); False where that is not available."""
    del parent_pid  # the kernel tracks the actual parent; the pid is checked by the caller and its poll
    libc = _libc()
    if libc is None:
        return False
    try:
        return int(libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)) == 0
    except AttributeError:  # not Linux: a parent poll alone does the job
        return False


def _libc() -> Any:
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        return ctypes.CDLL(name, use_errno=True)
    except OSError:
        return None


def _set_name(name: str) -> None:
    """The kernel's name of this process (15 bytes): what `ps -o comm` and `/proc/<pid>/comm` show."""
    libc = _libc()
    if libc is not None:
        try:
            libc.prctl(_PR_SET_NAME, ctypes.c_char_p(name.encode()[:15]), 0, 0, 0)
        except AttributeError:
            return


_M_MMAP_THRESHOLD = -3
_M_ARENA_MAX = -8
MMAP_THRESHOLD_BYTES = 256 * 1024
"""Blocks from this size are mapped on their own and unmapped when freed (glibc's mallopt)."""
ARENA_MAX = 4


def limit_heap_growth() -> bool:
    """Keep freed memory from staying resident (glibc); False where mallopt is not available.

    glibc raises its mmap threshold to the size of each large block freed (up to 32 MB), so torch's
    per-chunk temporaries of a prediction (a few MB each) then come from the heap, where the small
    arrays kept between them pin the freed space: resident memory grew with every map render and
    posterior. A fixed threshold maps each large block on its own and returns it when freed; fewer
    arenas keep the threads (zenoh's, the executors') from fragmenting one heap each.
    """
    libc = _libc()
    if libc is None:
        return False
    try:
        mapped = int(libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) == 1
        return int(libc.mallopt(_M_ARENA_MAX, ARENA_MAX)) == 1 and mapped
    except AttributeError:  # not glibc
        return False


def trim_heap() -> None:
    """Give the heap's free pages back to the system now (glibc's malloc_trim); nothing elsewhere."""
    libc = _libc()
    if libc is not None:
        try:
            libc.malloc_trim(0)
        except AttributeError:
            return


def enter_child(setup: ChildSetup) -> None:
    """The child's first steps: logging, its name, and death with its parent (exit now if it is gone)."""
    from missiond.logs import configure_logging

    limit_heap_growth()
    configure_logging(setup.log_level, "json" if setup.log_format == "json" else "text")
    _set_name(setup.name)
    die_with_parent(setup.parent_pid)
    if os.getppid() != setup.parent_pid:  # the parent died before we asked: nobody to serve
        logger.warning("%s: parent %d is gone before the start: exiting", setup.name, setup.parent_pid)
        os._exit(1)


def _child_main(setup: ChildSetup, target: Callable[..., object], args: tuple[Any, ...]) -> None:
    enter_child(setup)
    target(*args)


def setup_for(name: str, log_level: str = "INFO", log_format: str = "text") -> ChildSetup:
    """The setup of a child of this process."""
    return ChildSetup(name, os.getpid(), log_level, log_format)


def spawn_process(target: Callable[..., object], args: tuple[Any, ...], setup: ChildSetup) -> BaseProcess:
    """A daemonic child (not started: `start()` it from a thread that outlives it) running `target(*args)`."""
    context = multiprocessing.get_context("spawn")
    return context.Process(target=_child_main, args=(setup, target, args), name=setup.name, daemon=True)


def _pool_init(setup: ChildSetup, initializer: Callable[..., object], args: tuple[Any, ...]) -> None:
    enter_child(setup)
    initializer(*args)


def spawn_pool(
    initializer: Callable[..., object], args: tuple[Any, ...], setup: ChildSetup
) -> concurrent.futures.ProcessPoolExecutor:
    """A one-process pool whose process runs `initializer(*args)` after the child's first steps."""
    context = multiprocessing.get_context("spawn")
    return concurrent.futures.ProcessPoolExecutor(
        1, context, initializer=_pool_init, initargs=(setup, initializer, args)
    )


def stop_process(process: BaseProcess, timeout_s: float = STOP_TIMEOUT_S) -> int | None:
    """Terminate -> join -> kill -> join (blocking, each wait `timeout_s`); the exit code (None: unknown)."""
    if process.pid is None:  # never started
        return None
    if process.is_alive():
        process.terminate()
        process.join(timeout_s)
    if process.is_alive():
        logger.warning("%s %d ignored SIGTERM for %.0f s: killing it", process.name, process.pid, timeout_s)
        process.kill()
        process.join(timeout_s)
    return process.exitcode


async def wait_exit(process: BaseProcess) -> int | None:
    """Wait, without polling, until the started `process` exits; its exit code."""
    loop = asyncio.get_running_loop()
    exited = loop.create_future()
    sentinel = process.sentinel  # readable once the process has exited

    def on_exit() -> None:
        if not exited.done():
            exited.set_result(None)

    loop.add_reader(sentinel, on_exit)
    try:
        if process.is_alive():
            await exited
    finally:
        loop.remove_reader(sentinel)
    await asyncio.to_thread(process.join)  # the sentinel closes a moment before the pid can be reaped
    return process.exitcode
