"""Helpers for the adapter and GCS tests: free loopback ports, the SITL as a real process, waiting.

The SITL runs through its public entry point `run_sitl` in a child Python process, sending MAVLink 2 to
`udpout:127.0.0.1:PORT` on a scaled clock; the test's link uses a `ScaledClock` of the same factor, so
timeouts written in mission seconds mean the same on both sides.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

SCALE = 10.0
"""Sim seconds per wall second in these tests."""

_LAUNCH = """
import asyncio, json, logging, signal, sys
from missiond.clock import ScaledClock
from missiond.field import SyntheticField
from missiond.vehicle.sitl import SitlOptions, VesselOptions, run_sitl

url, scale = sys.argv[1], float(sys.argv[2])
sitl_kw, vessel_kw = json.loads(sys.argv[3]), json.loads(sys.argv[4])
vessel_kw = {k: tuple(v) if isinstance(v, list) else v for k, v in vessel_kw.items()}
logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")

async def main():
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        asyncio.get_running_loop().add_signal_handler(sig, stop.set)
    sitl, vessel = SitlOptions(**sitl_kw), VesselOptions(**vessel_kw)
    await run_sitl(sitl, vessel, SyntheticField(), ScaledClock(scale), url, stop)

asyncio.run(main())
"""


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


class SitlProcess:
    """`run_sitl` in a child process; `stop()` terminates it (then kills it if it lingers)."""

    def __init__(self, port: int, log_path: Path, scale: float = SCALE, **vessel: Any) -> None:
        self.port = port
        self.log_path = log_path
        self.scale = scale
        self.vessel = vessel
        self.process: subprocess.Popen[bytes] | None = None

    def start(self) -> SitlProcess:
        url = f"udpout:127.0.0.1:{self.port}"
        args = [sys.executable, "-c", _LAUNCH, url, str(self.scale), json.dumps({}), json.dumps(self.vessel)]
        with self.log_path.open("ab") as log:
            self.process = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT)
        return self

    def freeze(self) -> None:
        """SIGSTOP: the SITL goes silent as a cut radio link would make it."""
        assert self.process is not None
        os.kill(self.process.pid, signal.SIGSTOP)

    def thaw(self) -> None:
        assert self.process is not None
        os.kill(self.process.pid, signal.SIGCONT)

    def stop(self) -> None:
        process, self.process = self.process, None
        if process is None or process.poll() is not None:
            return
        os.kill(process.pid, signal.SIGCONT)  # a frozen process cannot handle SIGTERM
        process.terminate()
        try:
            process.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=5.0)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""


@pytest.fixture
def start_sitl(tmp_path: Path) -> Iterator[Callable[..., SitlProcess]]:
    """Start SITL processes (`start_sitl(port, current_mps=(0.2, 0.0))`); all are stopped afterwards."""
    started: list[SitlProcess] = []

    def start(port: int, **vessel: Any) -> SitlProcess:
        sitl = SitlProcess(port, tmp_path / f"sitl-{len(started)}.log", **vessel).start()
        started.append(sitl)
        return sitl

    yield start
    for sitl in started:
        sitl.stop()


async def eventually(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Wait (wall time) until `predicate()` holds; fail naming `what` otherwise."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        await asyncio.sleep(0.02)
