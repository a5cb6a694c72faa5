"""The boat the mission drives: our SITL child when simulated, and the MAVLink link to the autopilot.

A simulated boat is started at the free point nearest its configured start, on a fast clock's thinned
streams (`sitl_at_clock`), and the link is pointed at it (`sitl_link`). A real boat is refused when
its first fix is outside the geofence: it would be driven across whatever lies between.
"""

from __future__ import annotations

import asyncio
from contextlib import AsyncExitStack

from shapely.geometry import Point

from missiond.clock import Clock
from missiond.config import MissionConfig
from missiond.field.types import ScalarField
from missiond.mission.end_watch import MissionFailedError
from missiond.mission.sitl_process import SitlProcess, sitl_at_clock, sitl_link
from missiond.planning import Workspace
from missiond.ports import free_udp_port
from missiond.vehicle.link import MavlinkLink, PositionFix
from missiond.vehicle.virtual_sensor import build_virtual_sensor

FIRST_FIX_WAIT_S = 5.0
"""Wall seconds a real boat's first fix is waited for at connect (to refuse one outside its fence early);
without one by then the check is made when the mission starts (no GPS lock must not hold up READY=1)."""


def sensor_name(config: MissionConfig) -> str:
    """The mapped quantity: the SITL's sensor when simulated (`depth` for its sounder), else the mission's."""
    if config.mission.vehicle == "sitl":
        sitl = config.sitl
        return "depth" if sitl.sensor_kind == "depth" else sitl.sensor_name
    return config.mission.sensor_name


def refuse_outside_fence(config: MissionConfig, workspace: Workspace, xy: tuple[float, float]) -> None:
    """Fail a real boat outside its fence, before GUIDED and arming (our SITL is inside by construction)."""
    if config.mission.vehicle == "mavlink" and not workspace.fence.covers(Point(xy)):
        raise MissionFailedError(f"the boat is at ({xy[0]:.0f}, {xy[1]:.0f}) m, outside the geofence")


async def connect_boat(
    stack: AsyncExitStack, config: MissionConfig, workspace: Workspace, field: ScalarField, clock: Clock
) -> tuple[SitlProcess | None, MavlinkLink]:
    """Start the SITL (when simulated) and connect the link, both entered into `stack`."""
    sitl, link_options = None, config.link
    if config.mission.vehicle == "sitl":
        simulated, port = sitl_at_clock(config), free_udp_port()
        start = workspace.nearest_free_point((config.sitl.start_x_m, config.sitl.start_y_m))
        child = SitlProcess(simulated, port, (float(start[0]), float(start[1])))
        sitl = await stack.enter_async_context(child)
        link_options = sitl_link(simulated, port)
    virtual = build_virtual_sensor(config.sensor, field, sensor_name(config))
    link = await stack.enter_async_context(MavlinkLink(link_options, clock, reading_source=virtual))
    if config.mission.vehicle == "mavlink":  # fail fast: before the worker starts
        fix = await first_fix(link, FIRST_FIX_WAIT_S)
        if fix is not None:
            refuse_outside_fence(config, workspace, fix.xy)
    return sitl, link


async def first_fix(link: MavlinkLink, timeout_s: float) -> PositionFix | None:
    """The link's newest fix, else the next within `timeout_s` wall seconds (None: no GPS fix yet)."""
    if link.last_fix is not None:
        return link.last_fix
    try:
        return await asyncio.wait_for(anext(aiter(link.positions())), timeout_s)
    except TimeoutError:
        return None
