"""The child-process launcher alone: spawned children die with their parent, and stopping escalates."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import time
from multiprocessing.connection import Connection
from pathlib import Path

import pytest

from missiond.launcher import setup_for, spawn_process, stop_process, wait_exit

pytestmark = [pytest.mark.network]  # real processes

# A parent that launches a child, prints the child's pid once it is up, then waits to be killed.
PARENT = """
import multiprocessing, time
from missiond.launcher import setup_for, spawn_process
from tests.daemon.test_launcher import say_ready_then_sleep
ready, child_end = multiprocessing.get_context("spawn").Pipe(duplex=False)
child = spawn_process(say_ready_then_sleep, (child_end,), setup_for("missiond-test"))
child.start()
ready.recv()
print(child.pid, flush=True)
time.sleep(600)
"""


def sleep_forever() -> None:
    """A child that does nothing until it is stopped."""
    time.sleep(600)


def say_ready_then_sleep(ready: Connection) -> None:
    """A child that says it is up, then sleeps."""
    ready.send("up")
    time.sleep(600)


def ignore_sigterm(ready: Connection) -> None:
    """A child that ignores SIGTERM, says so, then sleeps."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    ready.send("ignoring")
    time.sleep(600)


def exit_with(code: int) -> None:
    """A child that exits at once with `code`."""
    sys.exit(code)


def _gone(pid: int) -> bool:
    """Exited: no such process, or a zombie waiting for init to reap it."""
    stat = Path(f"/proc/{pid}/stat")
    try:
        return stat.read_text().split(") ")[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


def _wait_gone(pid: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if _gone(pid):
            return True
        time.sleep(0.05)
    return False


def test_a_child_dies_when_its_parent_is_killed() -> None:
    """SIGKILL the parent: the launched child gets SIGTERM from the kernel and exits."""
    root = Path(__file__).resolve().parents[2]
    parent = subprocess.Popen([sys.executable, "-c", PARENT], stdout=subprocess.PIPE, text=True, cwd=root)
    try:
        assert parent.stdout is not None
        child_pid = int(parent.stdout.readline())
        assert not _gone(child_pid)
        assert Path(f"/proc/{child_pid}/comm").read_text().strip() == "missiond-test"
        parent.kill()
        parent.wait(30.0)
        assert _wait_gone(child_pid, 30.0), f"child {child_pid} outlived its parent"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait(30.0)


def test_stop_escalates_to_kill_for_a_child_that_ignores_sigterm() -> None:
    """A child ignoring SIGTERM is killed after the bound: its exit code says SIGKILL."""
    import multiprocessing

    ready, child_end = multiprocessing.get_context("spawn").Pipe(duplex=False)
    process = spawn_process(ignore_sigterm, (child_end,), setup_for("missiond-test"))
    process.start()
    try:
        assert ready.poll(60.0), "the child never said it was ready"
        assert ready.recv() == "ignoring"
        assert stop_process(process, timeout_s=0.5) == -signal.SIGKILL
    finally:
        if process.is_alive():
            process.kill()
            process.join(10.0)


def test_stop_of_a_child_that_obeys_sigterm_terminates_it() -> None:
    """A plain child ends on SIGTERM, before any kill."""
    process = spawn_process(sleep_forever, (), setup_for("missiond-test"))
    process.start()
    assert stop_process(process, timeout_s=60.0) == -signal.SIGTERM


def test_stop_of_a_child_never_started_is_a_no_op() -> None:
    """Stopping what never ran says so (None) and raises nothing."""
    assert stop_process(spawn_process(sleep_forever, (), setup_for("missiond-test"))) is None


async def test_wait_exit_returns_the_exit_code_without_polling() -> None:
    """`wait_exit` wakes on the process's sentinel and returns its code."""
    process = spawn_process(exit_with, (7,), setup_for("missiond-test"))
    process.start()
    assert await asyncio.wait_for(wait_exit(process), 60.0) == 7


def test_setup_names_this_process_as_the_parent() -> None:
    """A setup made here names this process, so the child checks it is still ours."""
    setup = setup_for("missiond-x", "DEBUG", "json")
    assert (setup.parent_pid, setup.log_level, setup.log_format) == (os.getpid(), "DEBUG", "json")
