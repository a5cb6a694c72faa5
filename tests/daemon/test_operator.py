"""The operator always wins: a ground station switching the boat to MANUAL pauses the whole mission.

A real `missiond run` (SITL child, MAVLink, zenoh) with a pymavlink ground station on its GCS port: the
operator's MANUAL goes through the daemon's router to the autopilot, the mission's phase becomes
`overridden`, the daemon never takes GUIDED back by itself (the boat stays in MANUAL), mapping goes on, and
an explicit resume (DO_PAUSE_CONTINUE 1) hands the boat back to the mission.
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from missiond.ports import free_udp_port
from missiond.rover import RoverMode
from tests.daemon.support import balanced, daemon

pytestmark = [pytest.mark.network, pytest.mark.slow]

OPERATOR = 255
"""The GCS system id the daemon takes commands from (gcs.operator_system_id)."""


class GroundStation:
    """A pymavlink GCS listening where the daemon's GCS link sends (udpin on 127.0.0.1)."""

    def __init__(self, port: int) -> None:
        self.mav: Any = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=OPERATOR)

    def _next_autopilot_mode(self) -> int | None:
        """The custom mode of the next autopilot heartbeat within half a second (None: another or none)."""
        message = self.mav.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if message is None or message.get_srcSystem() != 1 or message.get_srcComponent() != 1:
            return None
        return int(message.custom_mode)

    def autopilot_modes(self, seconds: float) -> list[int]:
        """The custom modes the autopilot (system 1, component 1) reports over `seconds`."""
        modes: list[int] = []
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            if (mode := self._next_autopilot_mode()) is not None:
                modes.append(mode)
        return modes

    def wait_mode(self, mode: int, timeout_s: float) -> bool:
        """True once the autopilot reports `mode` (a heartbeat), False after `timeout_s` without it."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._next_autopilot_mode() == mode:
                return True
        return False

    def set_mode(self, mode: int) -> None:
        """The operator's own mode change, addressed to the autopilot."""
        self.mav.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 1, mode, 0, 0, 0, 0, 0)

    def resume(self) -> None:
        """DO_PAUSE_CONTINUE 1: give the boat back to the mission."""
        self.mav.mav.command_long_send(
            1, 0, mavutil.mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 0, 1, 0, 0, 0, 0, 0, 0
        )

    def close(self) -> None:
        """Close the socket."""
        self.mav.close()


async def test_operator_manual_overrides_until_an_explicit_resume(tmp_path: Path) -> None:
    """MANUAL from the GCS: phase overridden, no GUIDED taken back, mapping goes on; resume restores it."""
    port = free_udp_port()
    gcs = GroundStation(port)
    try:
        async with daemon(
            tmp_path / "state",
            # Ended by the test, never by the clock: the mission's own end (HOLD) would race the checks.
            mission__duration_s=3000.0,
            gcs__url=f"udpout:127.0.0.1:{port}",
        ) as (run, _bus):
            # Following: GUIDED was confirmed (the phase alone is reported while the worker starts).
            await run.wait_status(lambda s: s["follower"] == "following", timeout_s=90)
            # The phase is published as GUIDED is asked for: on a loaded machine the ACK comes seconds later.
            assert await asyncio.to_thread(gcs.wait_mode, RoverMode.GUIDED, 30.0)

            gcs.set_mode(RoverMode.MANUAL)
            overridden = await run.wait_status(lambda s: s["phase"] == "overridden", timeout_s=20)
            modes = await asyncio.to_thread(gcs.autopilot_modes, 4.0)
            assert RoverMode.MANUAL in modes, modes
            since_manual = modes[modes.index(RoverMode.MANUAL) :]  # heartbeats queued before it are older
            assert all(mode == RoverMode.MANUAL for mode in since_manual), modes  # GUIDED never taken back
            later = await run.wait_status(
                lambda s: s["samples_received"] > overridden["samples_received"], timeout_s=20
            )
            assert later["phase"] == "overridden"  # still the operator's boat, still mapping

            gcs.resume()
            await run.wait_status(lambda s: s["phase"] in ("surveying", "mapping"), timeout_s=20)
            assert await asyncio.to_thread(gcs.wait_mode, RoverMode.GUIDED, 30.0)
            assert all(balanced(s) for s in run.statuses)
    finally:
        gcs.close()
