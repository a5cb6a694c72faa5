"""The SITL as a supervised child: it says when it is ready, and it dies with its parent (no orphans)."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from missiond.ports import free_udp_port
from missiond.sitl.command import READY_LINE

pytestmark = [pytest.mark.network]

# A parent that starts the SITL child (with --parent-pid) and prints the child's pid, then waits forever.
PARENT = """
import os, subprocess, sys, time
child = subprocess.Popen([sys.executable, "-m", "missiond.sitl", "--mavlink", sys.argv[1],
                          "--clock", "scaled:10", "--parent-pid", str(os.getpid())])
print(child.pid, flush=True)
time.sleep(600)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _wait_gone(pid: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not _alive(pid):
            return True
        with_zombie = Path(f"/proc/{pid}/stat")
        if with_zombie.exists() and with_zombie.read_text().split()[2] == "Z":
            return True  # exited, waiting to be reaped by init
        time.sleep(0.05)
    return False


def test_sitl_child_dies_when_its_parent_is_killed() -> None:
    """SIGKILL the parent: the SITL child exits too (PR_SET_PDEATHSIG, and its parent poll)."""
    url = f"udpout:127.0.0.1:{free_udp_port()}"
    parent = subprocess.Popen([sys.executable, "-c", PARENT, url], stdout=subprocess.PIPE, text=True)
    try:
        assert parent.stdout is not None
        child_pid = int(parent.stdout.readline())
        assert _alive(child_pid)
        parent.kill()
        parent.wait(10.0)
        assert _wait_gone(child_pid, 10.0), f"SITL {child_pid} outlived its parent"
    finally:
        parent.kill()
        parent.wait(10.0)


def test_sitl_child_started_for_a_dead_parent_exits_at_once() -> None:
    """A child told its parent is a pid that is not its parent exits with code 1 before serving."""
    url = f"udpout:127.0.0.1:{free_udp_port()}"
    result = subprocess.run(
        [sys.executable, "-m", "missiond.sitl", "--mavlink", url, "--parent-pid", "1"],
        capture_output=True,
        timeout=60.0,
    )
    assert result.returncode == 1
    assert b"gone before the SITL started" in result.stderr


async def test_sitl_child_writes_its_readiness_line_once_its_socket_is_open() -> None:
    """`--ready-fd` receives the readiness line, and the SITL is then sending MAVLink to its peer."""
    port = free_udp_port()
    listener = await asyncio.get_running_loop().create_datagram_endpoint(
        asyncio.DatagramProtocol, local_addr=("127.0.0.1", port)
    )
    ready_read, ready_write = os.pipe()
    process = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "missiond.sitl", "--mavlink", f"udpout:127.0.0.1:{port}",
        "--clock", "scaled:10", "--ready-fd", str(ready_write), pass_fds=(ready_write,),
    )  # fmt: skip
    os.close(ready_write)
    try:
        line = await asyncio.wait_for(asyncio.to_thread(os.read, ready_read, 100), 60.0)
        assert line == READY_LINE
        assert process.returncode is None
        process.send_signal(signal.SIGTERM)
        assert await asyncio.wait_for(process.wait(), 10.0) == 0
    finally:
        os.close(ready_read)
        listener[0].close()
        if process.returncode is None:
            process.kill()
            await process.wait()


@pytest.mark.slow  # the child loads the whole mission stack (torch) to build its field
async def test_mission_sitl_process_keeps_the_signing_key_out_of_its_files(tmp_path: Path) -> None:
    """The mission's SITL child gets a 0600 config without `gcs.signing_key_hex`, and is ready on entry."""
    import dataclasses

    from missiond.config import MissionConfig
    from missiond.mission.sitl_process import SitlProcess
    from missiond.vehicle.options import GcsOptions

    key = "ab" * 32
    base = MissionConfig()
    config = dataclasses.replace(
        base,
        mission=dataclasses.replace(base.mission, state_dir=str(tmp_path / "state")),
        gcs=GcsOptions(signing_key_hex=key),
        clock=dataclasses.replace(base.clock, mode="scaled:10"),
    )
    async with SitlProcess(config, free_udp_port(), (0.0, 0.0)) as sitl:
        assert sitl.process is not None
        assert sitl.process.exitcode is None
        written = tmp_path / "state" / "sitl-config.json"
        assert written.stat().st_mode & 0o777 == 0o600
        assert key not in written.read_text()
        for path in (tmp_path / "state").rglob("*"):
            assert key not in path.read_text(errors="replace"), path
