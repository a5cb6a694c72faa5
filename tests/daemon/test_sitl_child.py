"""The mission's SITL child alone: the link pointed at it, its start by the launcher, its death seen."""

from __future__ import annotations

import asyncio
import dataclasses
import os
import signal
from pathlib import Path

import pytest

from missiond.config import MissionConfig
from missiond.mission.sitl_process import SitlProcess, sitl_at_clock, sitl_link
from missiond.ports import free_udp_port


def _name(pid: int) -> str:
    return Path(f"/proc/{pid}/comm").read_text().strip()


def _config(tmp_path: Path) -> MissionConfig:
    base = MissionConfig()
    return dataclasses.replace(
        base,
        mission=dataclasses.replace(base.mission, state_dir=str(tmp_path)),
        clock=dataclasses.replace(base.clock, mode="scaled:10"),
    )


def test_the_link_listens_on_the_sitl_port_as_the_sitl_system_at_its_origin(tmp_path: Path) -> None:
    """The rewritten link options: our port, the SITL's system id and origin, arming allowed."""
    base = _config(tmp_path)
    config = dataclasses.replace(base, sitl=dataclasses.replace(base.sitl, system_id=7, origin_alt_m=3.0))
    link = sitl_link(config, 14999)
    assert link.url == "udpin:127.0.0.1:14999"
    assert (link.target_system, link.origin_alt_m, link.allow_arm) == (7, 3.0, True)
    assert (link.origin_lat_deg, link.origin_lon_deg) == (
        config.sitl.origin_lat_deg,
        config.sitl.origin_lon_deg,
    )


def test_a_fast_clock_thins_the_streams_and_stretches_the_guided_timeout(tmp_path: Path) -> None:
    """At 100x the streams are at most 2.5 Hz of mission time; the guided timeout is 0.5 wall s at least."""
    base = _config(tmp_path)
    fast = sitl_at_clock(dataclasses.replace(base, clock=dataclasses.replace(base.clock, mode="scaled:100")))
    assert fast.sitl.position_rate_hz <= 2.5
    assert fast.link.position_rate_hz <= 2.5
    assert fast.sitl.guided_timeout_s >= 50.0


@pytest.mark.network
@pytest.mark.slow  # the child builds the mission's field
async def test_the_child_is_ready_named_and_its_death_is_seen(tmp_path: Path) -> None:
    """Entered once ready; named `missiond-sitl`; a SIGKILL ends `exited()` with -9; leaving is then quiet."""
    async with SitlProcess(_config(tmp_path), free_udp_port(), (0.0, 0.0)) as sitl:
        assert sitl.process is not None
        pid = sitl.process.pid
        assert pid is not None
        assert _name(pid) == "missiond-sitl"
        assert (tmp_path / "sitl-config.json").stat().st_mode & 0o777 == 0o600
        os.kill(pid, signal.SIGKILL)
        assert await asyncio.wait_for(sitl.exited(), 60.0) == -signal.SIGKILL
    assert sitl.process is None
