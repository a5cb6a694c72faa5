"""A real `missiond run` process for the daemon tests, and a zenoh client to watch and query it."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from missiond.bus import VehicleKeys, ZenohBus, ZenohOptions
from missiond.ports import free_tcp_port, free_udp_port

REPO_ROOT = Path(__file__).resolve().parents[2]
KEYS = VehicleKeys("missiond", "usv1")


def children(pid: int) -> list[int]:
    """The direct children of a process (from /proc)."""
    found: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        found += [int(p) for p in text]
    return found


def command_line(pid: int) -> str:
    """A process's command line, spaces between the arguments."""
    return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")


def process_name(pid: int) -> str:
    """The kernel's name of a process (the launcher names its children: `missiond-sitl`, `missiond-gp`)."""
    return Path(f"/proc/{pid}/comm").read_text().strip()


def balanced(status: dict[str, Any]) -> bool:
    """The accounting identity the daemon promises at every moment."""
    rejected = sum((status.get("samples_rejected") or {}).values())
    return bool(status["samples_received"] == status["samples_used"] + rejected + status["samples_pending"])


@dataclass
class Daemon:
    """One `missiond run` child: its endpoint, state dir, the statuses seen and its output."""

    process: asyncio.subprocess.Process
    endpoint: str
    state_dir: Path
    statuses: list[dict[str, Any]] = field(default_factory=list)
    stderr: bytearray = field(default_factory=bytearray)
    stdout: bytearray = field(default_factory=bytearray)

    @property
    def last(self) -> dict[str, Any]:
        """The newest status published."""
        return self.statuses[-1] if self.statuses else {}

    async def wait_status(self, predicate: Any, timeout_s: float) -> dict[str, Any]:
        """The first published status (from now on) for which `predicate(status)` holds."""
        deadline = time.monotonic() + timeout_s
        seen = 0
        while time.monotonic() < deadline:
            for status in self.statuses[seen:]:
                if predicate(status):
                    return status
            seen = len(self.statuses)
            if self.process.returncode is not None:
                break
            await asyncio.sleep(0.05)
        raise AssertionError(f"no matching status in {timeout_s} s; last {self.last}\n{self.log_tail()}")

    def signal(self, signum: int) -> None:
        """Send a signal to the daemon."""
        self.process.send_signal(signum)

    async def wait(self, timeout_s: float) -> int:
        """The exit code (the test fails if the daemon is still running after `timeout_s`)."""
        return await asyncio.wait_for(self.process.wait(), timeout_s)

    def log_tail(self, chars: int = 3000) -> str:
        """The end of the daemon's stderr."""
        return self.stderr.decode(errors="replace")[-chars:]


def run_args(state_dir: Path, endpoint: str, *extra: str, **overrides: object) -> list[str]:
    """`missiond run configs/default.toml` with a private state dir, zenoh port and GCS port."""
    settings: dict[str, object] = {
        "mission.state_dir": str(state_dir),
        "zenoh.listen": [endpoint],
        "gcs.url": f"udpout:127.0.0.1:{free_udp_port()}",
        **{key.replace("__", "."): value for key, value in overrides.items()},
    }
    args = [sys.executable, "-m", "missiond", "run", "configs/default.toml", *extra]
    for key, value in settings.items():
        args += ["--set", f"{key}={json.dumps(value)}"]
    return args


@asynccontextmanager
async def daemon(
    state_dir: Path,
    *extra: str,
    endpoint: str | None = None,
    env: dict[str, str] | None = None,
    **overrides: object,
) -> AsyncIterator[tuple[Daemon, ZenohBus]]:
    """Start the daemon, subscribe to its status; on exit kill whatever still runs."""
    endpoint = endpoint or f"tcp/127.0.0.1:{free_tcp_port()}"
    process = await asyncio.create_subprocess_exec(
        *run_args(state_dir, endpoint, *extra, **overrides),
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
        cwd=REPO_ROOT,
        start_new_session=True,
        env={**os.environ, **(env or {})},
    )
    handle = Daemon(process, endpoint, state_dir)
    readers = [
        asyncio.create_task(_drain(process.stderr, handle.stderr)),
        asyncio.create_task(_drain(process.stdout, handle.stdout)),
    ]
    try:
        async with ZenohBus(ZenohOptions(listen=[], connect=[endpoint])) as bus:
            watcher = asyncio.create_task(_watch(bus, handle))
            try:
                yield handle, bus
            finally:
                watcher.cancel()
    finally:
        if process.returncode is None:
            os.killpg(process.pid, signal.SIGKILL)
            await process.wait()
        await asyncio.gather(*readers, return_exceptions=True)


async def _drain(stream: asyncio.StreamReader | None, into: bytearray) -> None:
    if stream is not None:
        while chunk := await stream.read(65536):
            into.extend(chunk)


async def _watch(bus: ZenohBus, handle: Daemon) -> None:
    async for message in bus.subscribe(KEYS.status, 1024):
        handle.statuses.append(json.loads(message.payload))


async def eventually(what: str, predicate: Callable[[], bool], timeout_s: float = 120.0) -> None:
    """Wait until `predicate()` holds (a component's state, checked as it changes); fail naming `what`."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout_s} s: {what}")
        await asyncio.sleep(0.01)
