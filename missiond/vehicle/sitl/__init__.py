"""A simulated uncrewed surface vessel that speaks MAVLink 2 as an ArduPilot Rover boat does.

`run_sitl` is the entry point (`missiond sitl` calls it). In-process and lockstep use: build a
`SitlSimulator`, wrap it in a `SitlServer` and drive it with `server.advance(dt)`; or step the
`SitlSimulator` alone and read `sim.samples`.
"""

from __future__ import annotations

import asyncio
import logging

from missiond.clock import Clock
from missiond.field.types import ScalarField
from missiond.vehicle.sitl.autopilot import Autopilot, RoverMode
from missiond.vehicle.sitl.model import VesselModel, VesselState
from missiond.vehicle.sitl.options import SitlOptions, VesselOptions
from missiond.vehicle.sitl.sensor import FieldSample
from missiond.vehicle.sitl.server import SitlServer, SitlStats
from missiond.vehicle.sitl.simulator import SitlSimulator

logger = logging.getLogger(__name__)

__all__ = [
    "Autopilot",
    "FieldSample",
    "RoverMode",
    "SitlOptions",
    "SitlServer",
    "SitlSimulator",
    "SitlStats",
    "VesselModel",
    "VesselOptions",
    "VesselState",
    "run_sitl",
]


async def run_sitl(
    sitl: SitlOptions,
    vessel: VesselOptions,
    field: ScalarField,
    clock: Clock,
    mavlink_url: str,
    stop: asyncio.Event,
) -> None:
    """Run the SITL on `mavlink_url` (`udpout:127.0.0.1:PORT` or `udpin:...`) in `clock`'s time until `stop`.

    With a `LockstepClock`, sim time follows the clock: each `clock.advance(dt)` lets the SITL step to
    the new time (`SitlServer.advance` is the synchronous, fully deterministic alternative).
    """
    sim = SitlSimulator(sitl, vessel, field)
    async with SitlServer(sim, mavlink_url) as server:
        await server.serve(clock, stop)
    logger.info("SITL stopped at sim time %.1f s", sim.time_s)
