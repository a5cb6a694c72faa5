"""Stop, then `--resume` at once, with a zenoh client connected: does every restart start?

Each round is a real `missiond run configs/default.toml` (loopback ports, a state dir in a temporary
directory, the same zenoh port every round). A zenoh client session (client mode, multicast scouting
off, `tcp/127.0.0.1:PORT`) stays connected to the daemon's port through every round, so the daemon's
side of each connection lingers in TIME_WAIT when it stops. A round: wait until the daemon publishes a
status with the survey under way, SIGTERM, wait for its exit (0 expected), then at once start
`missiond run --resume` on the same state dir and port. A round counts as started when its daemon
publishes a status in phase `surveying` or `mapping`; an exit 2 ("cannot listen on ...") is the failure
this benchmark exists to catch.

Goal: every round starts (20 of 20 by default). Exit 1 otherwise.

    .venv/bin/python benchmarks/bench_restart.py [--rounds 20]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from missiond.bus import VehicleKeys, ZenohBus, ZenohOptions
from missiond.ports import free_tcp_port, free_udp_port

ROOT = Path(__file__).resolve().parents[1]
KEYS = VehicleKeys("missiond", "usv1")
START_TIMEOUT_S = 300.0
"""Wall seconds a daemon may take to start the survey (the GP worker imports torch on a loaded machine)."""
STOP_TIMEOUT_S = 120.0


@dataclass
class Round:
    """One start: did it start, how it exited, how long it took."""

    index: int
    started: bool = False
    exit_code: int | None = None
    start_s: float = float("nan")
    stop_s: float = float("nan")
    shutdown_s: float = float("nan")
    """From "signal received" to the first phase of the final save (the daemon's own log)."""
    save_s: float = float("nan")
    """The final save, first phase to "map and GP state saved"."""
    error: str = ""


def _command(state_dir: Path, endpoint: str, gcs_port: int, resume: bool) -> list[str]:
    settings: dict[str, object] = {
        "mission.state_dir": str(state_dir),
        "mission.duration_s": 3000.0,  # never over by time: every round ends by our SIGTERM
        "zenoh.listen": [endpoint],
        "gcs.url": f"udpout:127.0.0.1:{gcs_port}",
    }
    args = [sys.executable, "-m", "missiond", "run", "configs/default.toml"]
    if resume:
        args.append("--resume")
    for key, value in settings.items():
        args += ["--set", f"{key}={json.dumps(value)}"]
    return args


class Client:
    """The zenoh client session: opened once the first daemon listens, then connected through every round.

    A client session only opens against a live endpoint; afterwards zenoh reconnects it by itself to
    each new daemon on the same port.
    """

    def __init__(self, endpoint: str) -> None:
        self.options = ZenohOptions(mode="client", listen=[], connect=[endpoint])
        self.statuses: list[dict[str, Any]] = []
        self.bus: ZenohBus | None = None
        self._watcher: asyncio.Task[None] | None = None

    async def ensure(self, process: asyncio.subprocess.Process) -> None:
        """Open the session if it is not open (retrying while the daemon starts up and lives)."""
        deadline = time.monotonic() + START_TIMEOUT_S
        while self.bus is None and process.returncode is None and time.monotonic() < deadline:
            bus = ZenohBus(self.options)
            try:
                await bus.__aenter__()
            except zenoh.ZError:
                await asyncio.sleep(0.2)
                continue
            self.bus = bus
            self._watcher = asyncio.create_task(self._watch(bus))

    async def _watch(self, bus: ZenohBus) -> None:
        async for message in bus.subscribe(KEYS.status, 1024):
            self.statuses.append(json.loads(message.payload))

    async def close(self) -> None:
        """Close the session."""
        if self._watcher is not None:
            self._watcher.cancel()
        if self.bus is not None:
            await self.bus.__aexit__(None, None, None)


async def _drain(stream: asyncio.StreamReader | None, into: bytearray) -> None:
    if stream is not None:
        while chunk := await stream.read(65536):
            into.extend(chunk)


async def _started(process: asyncio.subprocess.Process, statuses: list[dict[str, Any]], seen: int) -> bool:
    """A status in `surveying` or `mapping` published after index `seen`; False if the process exits."""
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if any(s.get("phase") in ("surveying", "mapping") for s in statuses[seen:]):
            return True
        if process.returncode is not None:
            return False
        await asyncio.sleep(0.05)
    return False


async def _one_round(index: int, state_dir: Path, endpoint: str, client: Client) -> Round:
    result = Round(index)
    began = time.monotonic()
    process = await asyncio.create_subprocess_exec(
        *_command(state_dir, endpoint, free_udp_port(), resume=index > 0),
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
        cwd=ROOT,
        start_new_session=True,
    )
    stderr, stdout = bytearray(), bytearray()
    readers = [
        asyncio.create_task(_drain(process.stderr, stderr)),
        asyncio.create_task(_drain(process.stdout, stdout)),
    ]
    try:
        seen = len(client.statuses)
        await client.ensure(process)
        result.started = await _started(process, client.statuses, seen)
        result.start_s = time.monotonic() - began
        if process.returncode is None:
            stopping = time.monotonic()
            process.send_signal(signal.SIGTERM)
            try:
                result.exit_code = await asyncio.wait_for(process.wait(), STOP_TIMEOUT_S)
            except TimeoutError:
                result.error = "did not exit after SIGTERM"
            result.stop_s = time.monotonic() - stopping
        else:
            result.exit_code = process.returncode
    finally:
        if process.returncode is None:
            os.killpg(process.pid, signal.SIGKILL)
            await process.wait()
        await asyncio.gather(*readers, return_exceptions=True)
    result.shutdown_s, result.save_s = _stop_phases(stderr.decode(errors="replace"))
    if not result.started or result.exit_code != 0:
        tail = stderr.decode(errors="replace").strip().splitlines()[-3:]
        result.error = result.error or " | ".join(tail)
        sys.stderr.write(stderr.decode(errors="replace")[-2000:])
    return result


def _stop_phases(log: str) -> tuple[float, float]:
    """(signal -> final save, final save) in seconds, from the log's HH:MM:SS.mmm stamps (UTC)."""
    stamps: dict[str, float] = {}
    for line in log.splitlines():
        for marker in ("signal received", "final save: ", "map and GP state saved"):
            if marker in line and marker not in stamps:
                clock, _, _ = line.partition(" ")
                try:
                    hours, minutes, seconds = clock.split(":")
                    stamps[marker] = int(hours) * 3600 + int(minutes) * 60 + float(seconds)
                except ValueError:
                    continue
    nan = float("nan")
    signal_s, save_s = stamps.get("signal received", nan), stamps.get("final save: ", nan)
    saved_s = stamps.get("map and GP state saved", nan)
    return (save_s - signal_s) % 86400.0, (saved_s - save_s) % 86400.0


async def bench(rounds: int) -> list[Round]:
    """`rounds` starts on one state dir and one zenoh port, a client connected throughout."""
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    results: list[Round] = []
    with tempfile.TemporaryDirectory(prefix="bench-restart-") as tmp:
        state_dir = Path(tmp) / "state"
        client = Client(endpoint)
        try:
            for index in range(rounds):
                result = await _one_round(index, state_dir, endpoint, client)
                results.append(result)
                print(
                    f"round {index + 1:2d}: {'started' if result.started else 'FAILED '}"
                    f"  start {result.start_s:6.1f} s  stop {result.stop_s:5.1f} s"
                    f" (shutdown {result.shutdown_s:4.1f} s, save {result.save_s:4.1f} s)"
                    f"  exit {result.exit_code}  {result.error}",
                    flush=True,
                )
        finally:
            await client.close()
    return results


def main(argv: Sequence[str] | None = None) -> int:
    """Run the rounds, print the count that started; exit 1 if any did not (or did not exit 0)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--rounds", type=int, default=20)
    args = parser.parse_args(argv)
    began = time.monotonic()
    results = asyncio.run(bench(args.rounds))
    started = sum(r.started for r in results)
    clean = sum(r.exit_code == 0 for r in results)
    starts = sorted(r.start_s for r in results if r.started)
    median = starts[len(starts) // 2] if starts else float("nan")
    stops = sorted(r.stop_s for r in results if r.exit_code == 0)
    median_stop = stops[len(stops) // 2] if stops else float("nan")
    print(
        f"started {started} of {args.rounds}; exit 0 after SIGTERM {clean} of {args.rounds}; "
        f"median start {median:.1f} s; median stop {median_stop:.1f} s; "
        f"wall {time.monotonic() - began:.0f} s; load average {os.getloadavg()[0]:.1f}"
    )
    return 0 if started == clean == args.rounds else 1


if __name__ == "__main__":
    sys.exit(main())
