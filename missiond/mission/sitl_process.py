"""The simulated boat as a child process (`missiond sitl`), started and stopped with the mission."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Self

from missiond.config import MissionConfig
from missiond.config.loader import write_resolved

logger = logging.getLogger(__name__)

STOP_TIMEOUT_S = 5.0


class SitlProcess:
    """`async with SitlProcess(config, port)`: a `missiond sitl` child sending MAVLink to `port`.

    The child gets the fully resolved config as JSON, so it simulates exactly the field and boat of this
    mission. On exit: SIGINT, then SIGTERM, then SIGKILL, each after `STOP_TIMEOUT_S`.
    """

    def __init__(self, config: MissionConfig, port: int, start_xy_m: tuple[float, float]) -> None:
        sitl = dataclasses.replace(config.sitl, start_x_m=start_xy_m[0], start_y_m=start_xy_m[1])
        self.config = dataclasses.replace(config, sitl=sitl)
        self.port = port
        self.process: asyncio.subprocess.Process | None = None

    async def __aenter__(self) -> Self:
        state_dir = Path(self.config.mission.state_dir)
        resolved = write_resolved(self.config, state_dir / "sitl-config.json")
        url = f"udpout:127.0.0.1:{self.port}"
        self.process = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "missiond",
            "sitl",
            str(resolved),
            "--mavlink",
            url,
            stdin=asyncio.subprocess.DEVNULL,
        )
        logger.info("SITL process %d sending MAVLink to %s", self.process.pid, url)
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        process, self.process = self.process, None
        if process is None or process.returncode is not None:
            return
        steps: list[tuple[str, Callable[[], None]]] = [
            ("SIGINT", lambda: process.send_signal(signal.SIGINT)),
            ("SIGTERM", process.terminate),
            ("SIGKILL", process.kill),
        ]
        for name, send in steps:
            with contextlib.suppress(ProcessLookupError):
                send()
            try:
                await asyncio.wait_for(process.wait(), STOP_TIMEOUT_S)
                return
            except TimeoutError:
                logger.warning("SITL process %d ignored %s for %.0f s", process.pid, name, STOP_TIMEOUT_S)
