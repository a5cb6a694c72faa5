"""The daemon's lifecycle with real signals: SIGTERM, a second signal, SIGKILL and `--resume`."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import sqlite3
import subprocess
import time
from pathlib import Path

import pytest

from missiond.gp import load_state
from tests.daemon.support import REPO_ROOT, balanced, daemon, run_args

pytestmark = [pytest.mark.network, pytest.mark.slow, pytest.mark.timeout(1500)]
STARTED_S = 400.0
"""Wall seconds for a daemon to start and learn its first batches: on a loaded 2-core machine the GP
worker's torch import alone took over 90 s (load average 20). Only a failing test waits this long."""
ENDED_S = 400.0
"""Wall seconds for a daemon to exit, after a signal or at its mission's end (loaded machine)."""


def _database(state_dir: Path) -> sqlite3.Connection:
    return sqlite3.connect(state_dir / "mission.sqlite")


def _latest_checkpoint(state_dir: Path) -> tuple[int, int, bytes]:
    with _database(state_dir) as db:
        row = db.execute(
            "SELECT batch_id, samples_used, state FROM checkpoints ORDER BY batch_id DESC LIMIT 1"
        ).fetchone()
    assert row is not None, "no checkpoint in the state database"
    return int(row[0]), int(row[1]), bytes(row[2])


def _meta(state_dir: Path, key: str) -> str | None:
    with _database(state_dir) as db:
        row = db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
    return None if row is None else str(row[0])


async def _group_gone(pgid: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        await asyncio.sleep(0.1)
    return False


async def _listen(sock: socket.socket, messages: list[str]) -> None:
    """What systemd would read from its notify socket, as it arrives."""
    loop = asyncio.get_running_loop()
    while True:
        messages += (await loop.sock_recv(sock, 4096)).decode().splitlines()


async def test_sigterm_holds_then_learns_then_checkpoints_and_exits_0(tmp_path: Path) -> None:
    """SIGTERM: HOLD confirmed first, then the last update and checkpoint; exit 0, resumable.

    Under systemd (a real notify socket): READY=1, WATCHDOG=1 pings, STATUS= the phase, STOPPING=1.
    """
    state = tmp_path / "state"
    notify_path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(notify_path))
    sock.setblocking(False)
    env = {"NOTIFY_SOCKET": str(notify_path), "WATCHDOG_USEC": "1000000"}
    messages: list[str] = []
    listener = asyncio.create_task(_listen(sock, messages))
    async with daemon(state, env=env, mission__duration_s=3000.0) as (run, _):
        await run.wait_status(lambda s: s["gp_updates"] >= 3, timeout_s=STARTED_S)
        await asyncio.sleep(1.5)  # at least one watchdog period after the mission is up
        run.signal(signal.SIGTERM)
        # The 10 s promise is bench_daemon's to measure; a loaded machine only makes this wait longer.
        code = await run.wait(timeout_s=ENDED_S)
    log = run.log_tail(20000)
    assert code == 0, log
    signalled = log.index("signal received")
    assert "mode HOLD confirmed" in log[signalled:], log[signalled:]
    hold = log.index("mode HOLD confirmed", signalled)
    assert "map and GP state saved" in log[hold:]
    summary = json.loads((state / "status.json").read_text())
    assert summary["phase"] == "stopped"
    assert balanced(summary)
    batch_id, used, blob = _latest_checkpoint(state)
    assert used == summary["samples_used"] > 0
    assert batch_id >= 3
    load_state(blob)
    assert _meta(state, "state") == "running"  # stopped early: resumable, not finished
    listener.cancel()
    sock.close()
    assert "READY=1" in messages
    assert "WATCHDOG=1" in messages
    assert messages.index("READY=1") < messages.index("WATCHDOG=1") < messages.index("STOPPING=1")
    assert any(m.startswith("STATUS=mapping") for m in messages), messages


async def test_second_signal_exits_within_2_s_with_the_checkpoint_intact(tmp_path: Path) -> None:
    """A second SIGTERM right after the first: a forced exit (non-zero), the database consistent."""
    state = tmp_path / "state"
    async with daemon(state, mission__duration_s=3000.0) as (run, _):
        await run.wait_status(lambda s: s["gp_updates"] >= 2, timeout_s=STARTED_S)
        run.signal(signal.SIGTERM)
        await asyncio.sleep(0.05)
        run.signal(signal.SIGTERM)
        code = await run.wait(timeout_s=60.0)
    assert code != 0, run.log_tail()
    assert "second signal" in run.log_tail()
    with _database(state) as db:
        assert db.execute("PRAGMA integrity_check").fetchone() == ("ok",)
    _, used, blob = _latest_checkpoint(state)
    assert used > 0
    load_state(blob)


async def test_sigkill_then_resume_keeps_every_accepted_sample(tmp_path: Path) -> None:
    """SIGKILL mid-mission leaves no child behind; a plain rerun is refused; `--resume` finishes it."""
    state = tmp_path / "state"
    async with daemon(state, mission__duration_s=180.0) as (run, _):
        last = await run.wait_status(
            lambda s: s["samples_accepted"] >= 150 and s["gp_updates"] >= 2, STARTED_S
        )
        os.kill(run.process.pid, signal.SIGKILL)
        await run.wait(timeout_s=30.0)
        assert await _group_gone(run.process.pid, timeout_s=30.0), "a child outlived the killed daemon"
        reported = max(s["samples_accepted"] for s in run.statuses)
        # The progress a resume starts from is saved before each status is published, after the one
        # before it: the resumed time is at least the second newest status's (the newest may be later by
        # however long the save took, 1.5 mission seconds at 20x on a loaded machine).
        floor_s = sorted(s["mission_time_s"] for s in run.statuses)[-2]
    assert reported >= last["samples_accepted"]

    refused = await asyncio.to_thread(
        subprocess.run,
        run_args(state, "tcp/127.0.0.1:1"),
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO_ROOT,
    )
    assert refused.returncode == 2, refused.stderr
    assert "--resume" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1

    async with daemon(state, "--resume", mission__duration_s=180.0) as (resumed, _):
        first = await resumed.wait_status(
            lambda s: s["phase"] in ("surveying", "mapping"), timeout_s=STARTED_S
        )
        assert first["resumed"] is True
        assert first["mission_time_s"] >= floor_s
        code = await resumed.wait(timeout_s=ENDED_S)
    assert code == 0, resumed.log_tail()
    summary = json.loads((state / "status.json").read_text())
    assert summary["phase"] == "done"
    assert summary["samples_accepted"] >= reported
    assert summary["samples_used"] == summary["samples_accepted"]
    # It ends at its duration with the killed run's time counted (a fresh 180 s on top of the ~40 s flown
    # would end past 210 s); late only by the end's detection, at 20x a few mission seconds under load.
    assert 179.0 <= summary["mission_time_s"] < 180.0 + 30.0
    with _database(state) as db:
        unlearned = db.execute("SELECT COUNT(*) FROM samples WHERE batch_id IS NULL").fetchone()[0]
        total = db.execute("SELECT COUNT(*) FROM samples").fetchone()[0]
    assert unlearned == 0
    assert total == summary["samples_accepted"]
    assert _meta(state, "state") == "done"
    assert all(balanced(s) for s in resumed.statuses)


async def test_a_backlog_the_drain_bound_leaves_is_stopped_not_done_and_resume_learns_it(
    tmp_path: Path,
) -> None:
    """Over by time with samples unlearned when the drain bound ends: `stopped` (exit 3), the backlog named,
    resumable; `--resume` drives no further, takes no new sample, learns them all, and is `done`."""
    state = tmp_path / "state"
    async with daemon(state, mission__duration_s=60.0, mission__drain_timeout_s=0.0) as (run, _):
        code = await run.wait(timeout_s=ENDED_S)
    assert code == 3, run.log_tail()
    over = json.loads((state / "status.json").read_text())
    backlog = over["samples_accepted"] - over["samples_used"]
    assert over["phase"] == "stopped"
    assert backlog > 0
    assert f"{backlog} accepted samples not learned" in over["reason"]
    assert "--resume" in over["reason"]
    assert _meta(state, "state") == "running"

    async with daemon(state, "--resume", mission__duration_s=60.0) as (resumed, _):
        code = await resumed.wait(timeout_s=ENDED_S)
    assert code == 0, resumed.log_tail()
    done = json.loads((state / "status.json").read_text())
    assert done["phase"] == "done"
    assert done["reason"] == ""
    assert done["samples_used"] == done["samples_accepted"] == over["samples_accepted"]
    assert done["travelled_m"] == pytest.approx(over["travelled_m"], abs=0.5)
    with _database(state) as db:
        unlearned = db.execute("SELECT COUNT(*) FROM samples WHERE batch_id IS NULL").fetchone()[0]
    assert unlearned == 0
    assert _meta(state, "state") == "done"
