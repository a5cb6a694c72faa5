"""The daemon's lifecycle alone, with a stand-in wiring: signals, the save under a signal, exit codes."""

from __future__ import annotations

import asyncio
import os
import signal
from contextlib import AsyncExitStack
from pathlib import Path
from types import FrameType, SimpleNamespace
from typing import Any, cast

import pytest

from missiond.clock import LockstepClock
from missiond.config import MissionConfig
from missiond.mission.daemon import BACKLOG_EXIT_CODE, Daemon, SignalCatcher
from missiond.mission.status import MissionStatus
from missiond.mission.status_aggregator import MissionTime
from missiond.mission.store import MissionStore


class _Outputs:
    """Saves nothing; while saving, a SIGTERM arrives (issue 21: it must not kill the save)."""

    def __init__(self, daemon: list[Daemon]) -> None:
        self.daemon = daemon
        self.saved: list[str] = []

    async def save(self, belief: Any, status: MissionStatus, **bounds: Any) -> None:
        os.kill(os.getpid(), signal.SIGTERM)
        await asyncio.wait_for(self.daemon[0].should_exit.wait(), 30.0)  # the handler ran: still ours
        self.saved.append(status.phase)

    def write_status(self, status: MissionStatus) -> None:
        self.saved.append(f"status {status.phase}")

    async def phase(self, name: str) -> None:
        """Nothing to log."""


class _Aggregator:
    def __init__(self, backlog: int = 0) -> None:
        self.left = backlog

    def refresh(self) -> None:
        """Nothing to gather."""

    def travelled_m(self) -> float:
        return 0.0

    def backlog(self) -> int:
        return self.left


def _daemon(tmp_path: Path, *, backlog: int = 0, startup: Any = None) -> tuple[Daemon, _Outputs]:
    holder: list[Daemon] = []
    clock = LockstepClock()
    outputs = _Outputs(holder)

    async def fail_at_startup(stack: AsyncExitStack) -> Any:
        raise RuntimeError("no vehicle")

    wiring = SimpleNamespace(
        config=MissionConfig(),
        status=MissionStatus("usv1"),
        clock=clock,
        time=MissionTime(clock),
        aggregator=_Aggregator(backlog),
        outputs=outputs,
        store=MissionStore.open(tmp_path, resume=False),
        state_dir=tmp_path,
        startup=startup or fail_at_startup,
    )
    daemon = Daemon(cast(Any, wiring))
    holder.append(daemon)
    return daemon, outputs


async def test_signal_handlers_call_back_in_the_loop_and_are_restored_on_exit() -> None:
    """SIGTERM inside the block calls back; afterwards the handler found before is back."""
    seen: list[int] = []

    def previous(signum: int, frame: FrameType | None) -> None:
        seen.append(signum)

    before = signal.signal(signal.SIGTERM, previous)
    interrupt = signal.getsignal(signal.SIGINT)  # asyncio.run's own, here
    try:
        called = asyncio.Event()
        with SignalCatcher(called.set):
            os.kill(os.getpid(), signal.SIGTERM)
            await asyncio.wait_for(called.wait(), 30.0)
        assert signal.getsignal(signal.SIGTERM) is previous
        assert signal.getsignal(signal.SIGINT) is interrupt
        assert seen == []
    finally:
        signal.signal(signal.SIGTERM, before)


async def test_a_handler_that_would_kill_the_process_is_not_restored_on_exit() -> None:
    """Where SIGTERM's action was the default (death), a signal after the block is said and ignored: the
    process that saved its mission exits with its own code."""
    before = signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        with SignalCatcher(lambda: None):
            pass
        assert signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL
        os.kill(os.getpid(), signal.SIGTERM)  # would end the test run if it were the default action
        await asyncio.sleep(0.01)
    finally:
        signal.signal(signal.SIGTERM, before)


async def test_signals_during_the_final_save_never_force_the_exit(tmp_path: Path) -> None:
    """Once the save has begun, a first or a second signal starts no forced exit."""
    daemon, _ = _daemon(tmp_path)
    started: list[bool] = []

    async def forced_exit() -> None:
        started.append(True)

    daemon.forced_exit = forced_exit  # type: ignore[method-assign]
    daemon.saving = True
    for _ in range(3):
        daemon.handle_signal()
    await asyncio.sleep(0)
    assert not daemon.force_exit
    assert started == []


async def test_the_first_signal_asks_to_finish_and_the_second_forces_the_exit(tmp_path: Path) -> None:
    """One signal sets `should_exit`; a second sets `force_exit` and starts the forced exit once."""
    daemon, _ = _daemon(tmp_path)
    forced: list[bool] = []

    async def forced_exit() -> None:
        forced.append(True)

    daemon.forced_exit = forced_exit  # type: ignore[method-assign]
    daemon.handle_signal()
    assert daemon.should_exit.is_set()
    assert not daemon.force_exit
    daemon.handle_signal()
    daemon.handle_signal()
    await asyncio.sleep(0)
    assert daemon.force_exit
    assert forced == [True]


async def test_a_failed_startup_is_saved_under_a_signal_and_exits_1(tmp_path: Path, capsys: Any) -> None:
    """The fault is the reason; the save runs with the handlers still installed; the summary is printed."""
    daemon, outputs = _daemon(tmp_path)
    assert await daemon.run() == 1
    assert daemon.status.phase == "failed"
    assert daemon.status.reason == "no vehicle"
    assert outputs.saved == ["failed"]
    assert "failed (no vehicle)" in capsys.readouterr().out
    reopened = MissionStore.open(tmp_path, resume=True)
    assert reopened.get_meta("outcome") == "failed"
    reopened.close()


@pytest.mark.parametrize(
    ("signalled", "backlog", "code", "phase"),
    [
        (False, 0, 0, "done"),
        (True, 0, 0, "stopped"),
        (True, 5, 0, "stopped"),
        (False, 5, BACKLOG_EXIT_CODE, "stopped"),
    ],
)
def test_the_exit_code_says_done_stopped_or_a_backlog_left(
    tmp_path: Path, signalled: bool, backlog: int, code: int, phase: str
) -> None:
    """A backlog after the drain makes a finished mission `stopped`, exit 3; a signal is a clean stop."""
    daemon, _ = _daemon(tmp_path, backlog=backlog)
    if signalled:
        daemon.should_exit.set()
    assert daemon._outcome_code() == code
    assert daemon.status.phase == phase
    assert ("--resume learns them" in daemon.status.reason) == (code == BACKLOG_EXIT_CODE)
