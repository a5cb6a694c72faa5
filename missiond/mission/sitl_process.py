"""The simulated boat as a child process (`missiond sitl`), started and stopped with the mission.

`serve_config` is the `missiond sitl` glue: the mission config turned into the SITL's own options.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import multiprocessing
import os
import sys
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from pathlib import Path
from types import TracebackType
from typing import Self

from missiond.config import ConfigError, MissionConfig
from missiond.config.loader import write_resolved
from missiond.errors import MissiondError
from missiond.field import build_field
from missiond.launcher import setup_for, spawn_process, stop_process, wait_exit
from missiond.mission.world import build_frame
from missiond.sitl.command import READY_LINE, SitlClockError, serve
from missiond.vehicle.options import LinkOptions

logger = logging.getLogger(__name__)

STOP_TIMEOUT_S = 5.0
"""Wall seconds the SITL may take to exit after SIGTERM before it is killed."""
READY_TIMEOUT_S = 300.0
"""Wall seconds a SITL may take to open its socket: generous, since a loaded machine is slow, and never
waited in full when the child fails (its exit ends the wait)."""


class SitlStartError(MissiondError, RuntimeError):
    """The SITL child exited, or never said it was ready."""


async def serve_config(
    config: MissionConfig, mavlink_url: str, *, parent_pid: int | None = None, ready_fd: int | None = None
) -> int:
    """`missiond sitl`: run the SITL of `config` ([sitl], [vessel], [field], [clock]) on `mavlink_url`."""
    try:
        return await serve(
            config.sitl,
            config.vessel,
            build_field(config.field, build_frame(config)),  # the same frame as the mission's
            config.clock.spec,
            mavlink_url,
            parent_pid=parent_pid,
            ready_fd=ready_fd,
        )
    except SitlClockError as error:
        raise ConfigError("clock.mode", str(error)) from None


TELEMETRY_WALL_HZ = 250.0
"""The most a telemetry stream of the simulated boat sends per wall second. On a fast clock each stream
multiplies by the scale (10 Hz at 50x is 500 a wall second), and the daemon's loop parses every frame in
Python: at 50x the streams are thinned to 5 Hz of mission time. The sensor's readings are never thinned."""
GUIDED_TIMEOUT_WALL_S = 0.5
"""The least wall time the simulated boat waits for a guided target before it stops. Rover's 3 s is
mission time, 60 ms of wall time at 50x: a scheduling hiccup of the daemon (on a boat, nothing) would
stop the boat (70 times in a 2000 s Swan mission at 50x). A daemon that dies still stops it."""


def sitl_at_clock(config: MissionConfig) -> MissionConfig:
    """The config a simulated boat on a fast clock runs with.

    Its streams, and the link's requests for them, at most `TELEMETRY_WALL_HZ`; its guided timeout at
    least `GUIDED_TIMEOUT_WALL_S` of wall time (at most 60 s, the option's range).
    """
    scale = config.clock.spec.scale
    cap_hz = TELEMETRY_WALL_HZ / scale
    sitl, link = config.sitl, config.link
    sitl = dataclasses.replace(
        sitl,
        position_rate_hz=min(sitl.position_rate_hz, cap_hz),
        attitude_rate_hz=min(sitl.attitude_rate_hz, cap_hz),
        gps_rate_hz=min(sitl.gps_rate_hz, cap_hz),
        hud_rate_hz=min(sitl.hud_rate_hz, cap_hz),
        guided_timeout_s=min(60.0, max(sitl.guided_timeout_s, GUIDED_TIMEOUT_WALL_S * scale)),
    )
    link = dataclasses.replace(link, position_rate_hz=min(link.position_rate_hz, cap_hz))
    return dataclasses.replace(config, sitl=sitl, link=link)


def sitl_link(simulated: MissionConfig, port: int) -> LinkOptions:
    """The link options for our own SITL on `port`: its system id and origin; arming it is always safe."""
    sitl = simulated.sitl
    return dataclasses.replace(
        simulated.link,
        url=f"udpin:127.0.0.1:{port}",
        target_system=sitl.system_id,
        origin_lat_deg=sitl.origin_lat_deg,
        origin_lon_deg=sitl.origin_lon_deg,
        origin_alt_m=sitl.origin_alt_m,
        allow_arm=True,
    )


class SitlProcess:
    """`async with SitlProcess(config, port, start_xy_m)`: a SITL child sending MAVLink to `port`.

    Started by `missiond.launcher` (spawn, logging, death with this process, named `missiond-sitl`). The
    resolved config is written beside the state (0600, without the GCS signing key, which the SITL never
    needs): the child simulates exactly the field and boat of this mission. Entering waits for the
    child's readiness line, or its exit; leaving stops it (terminate -> join -> kill).
    """

    def __init__(self, config: MissionConfig, port: int, start_xy_m: tuple[float, float]) -> None:
        sitl = dataclasses.replace(config.sitl, start_x_m=start_xy_m[0], start_y_m=start_xy_m[1])
        gcs = dataclasses.replace(config.gcs, signing_key_hex="")
        self.config = dataclasses.replace(config, sitl=sitl, gcs=gcs)
        self.port = port
        self.process: BaseProcess | None = None

    async def __aenter__(self) -> Self:
        state_dir = Path(self.config.mission.state_dir)
        write_resolved(self.config, state_dir / "sitl-config.json").chmod(0o600)
        url = f"udpout:127.0.0.1:{self.port}"
        ready_read, ready_write = multiprocessing.get_context("spawn").Pipe(duplex=False)
        logs = self.config.logging
        process = spawn_process(
            _sitl_main, (self.config, url, ready_write), setup_for("missiond-sitl", logs.level, logs.format)
        )
        try:
            process.start()  # from the loop's thread: the child dies with the thread that started it
            self.process = process
        finally:
            ready_write.close()
        try:
            await self._wait_ready(ready_read)
        except BaseException:
            await self.__aexit__(None, None, None)
            raise
        finally:
            ready_read.close()
        logger.info("SITL process %d ready, sending MAVLink to %s", process.pid, url)
        return self

    async def _wait_ready(self, ready_read: Connection) -> None:
        process = self.process
        assert process is not None
        line = asyncio.ensure_future(asyncio.to_thread(os.read, ready_read.fileno(), len(READY_LINE)))
        exited = asyncio.ensure_future(wait_exit(process))
        done, _ = await asyncio.wait({line, exited}, timeout=READY_TIMEOUT_S, return_when="FIRST_COMPLETED")
        exited.cancel()
        if line in done and line.result() == READY_LINE:
            return
        line.cancel()  # the read thread ends when the child's end of the pipe closes
        with contextlib.suppress(TimeoutError):  # a child that closed the pipe is exiting: get its code
            await asyncio.wait_for(wait_exit(process), STOP_TIMEOUT_S if line in done else 0.0)
        code = process.exitcode
        why = f"exited with code {code}" if code is not None else f"not ready within {READY_TIMEOUT_S:g} s"
        raise SitlStartError(f"SITL process {process.pid} {why}")

    async def exited(self) -> int | None:
        """Wait until the child exits (without polling); its exit code."""
        assert self.process is not None, "the SITL is not started"
        return await wait_exit(self.process)

    def kill(self) -> None:
        """The forced exit: no waiting."""
        if self.process is not None and self.process.is_alive():
            self.process.kill()

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        process, self.process = self.process, None
        if process is not None:
            await asyncio.to_thread(stop_process, process, STOP_TIMEOUT_S)


def _sitl_main(config: MissionConfig, url: str, ready: Connection) -> None:
    """The child: serve until SIGTERM/SIGINT or the parent's death; the readiness line on `ready`."""
    ready_fd = os.dup(ready.fileno())  # `serve` writes and closes it; the connection closes its own
    ready.close()
    sys.exit(asyncio.run(serve_config(config, url, parent_pid=os.getppid(), ready_fd=ready_fd)))
