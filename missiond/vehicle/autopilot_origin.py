"""The mission frame's origin as the autopilot reports it (a real vehicle whose `[frame]` names none).

ArduPilot reports its EKF origin as GPS_GLOBAL_ORIGIN and where it was armed as HOME_POSITION, each on
MAV_CMD_REQUEST_MESSAGE. The EKF origin is what its own local positions are measured from, so it is
preferred; HOME_POSITION moves with every arming, so it is only the fallback. With neither within
`link.origin_wait_s` (no GPS lock yet, an old firmware), there is none, with a warning: the configured
`[link]` origin then stands in (`missiond.mission.world.with_autopilot_origin` decides). Simulated
missions need none of this: our SITL is started around the frame's origin.
"""

from __future__ import annotations

import logging

from missiond.clock import Clock
from missiond.geo import origin_from_mavlink
from missiond.vehicle.errors import VehicleError
from missiond.vehicle.link import MavlinkLink
from missiond.vehicle.options import LinkOptions

logger = logging.getLogger(__name__)

_ALT_RANGE_M = (-1000.0, 10000.0)
"""`frame.origin_alt_m`'s range: a reported altitude outside it is a broken one, not the sea."""


async def autopilot_origin(options: LinkOptions, clock: Clock) -> tuple[float, float, float] | None:
    """(lat_deg, lon_deg, alt_m) of the autopilot's EKF origin or home; None when it reported neither.

    The link is opened once for this and closed again, before the world (fence, raster) is placed in
    the frame; a vehicle that does not answer is left to the mission's own connect to report.
    """
    try:
        async with MavlinkLink(options, clock) as link:
            messages = await link.origin_messages(options.origin_wait_s)
    except (VehicleError, OSError) as exc:
        logger.warning("no origin from the autopilot (%s): using link.origin_lat_deg/lon_deg", exc)
        return None
    for message in messages:
        origin = origin_from_mavlink(message)
        if origin is not None:
            lat, lon, alt = origin
            logger.info(
                "mission frame origin from the autopilot's %s: %.7f, %.7f", message.get_type(), lat, lon
            )
            return lat, lon, alt if _ALT_RANGE_M[0] <= alt <= _ALT_RANGE_M[1] else 0.0
    logger.warning(
        "the autopilot reported no GPS_GLOBAL_ORIGIN or HOME_POSITION within %g s: the frame's origin is "
        "link.origin_lat_deg/lon_deg (%.5f, %.5f); set [frame] origin_lat_deg/lon_deg to fix it",
        options.origin_wait_s, options.origin_lat_deg, options.origin_lon_deg,
    )  # fmt: skip
    return None
