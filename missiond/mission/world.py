"""The mission's world from its config: the frame, one origin for every part, the workspace to drive in.

A real vehicle whose `[frame]` names no origin takes the autopilot's (`with_autopilot_origin`).

The field itself is built by `missiond.field.build_field`. Kept apart from the regressor and planner
builders so that checking a config loads neither torch nor zenoh.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from shapely.geometry import Polygon, box
from shapely.geometry.base import BaseGeometry

from missiond.clock import ScaledClock
from missiond.config import MissionConfig
from missiond.field import ScalarField, as_bounds
from missiond.field.raster import RasterField
from missiond.geo import Frame, frame_from_options, read_areas
from missiond.geo.errors import as_config_error
from missiond.planning import Workspace


def build_frame(config: MissionConfig, autopilot_origin: tuple[float, float, float] | None = None) -> Frame:
    """The mission's frame: `[frame]`'s origin, else the autopilot's reported one, else its configured home.

    Until the link reports GPS_GLOBAL_ORIGIN / HOME_POSITION, the vehicle's configured origin stands in
    for it (the SITL's home when simulated, `[link]`'s otherwise), as the link's own frame does today.
    """
    if autopilot_origin is None:
        vehicle = config.sitl if config.mission.vehicle == "sitl" else config.link
        autopilot_origin = (vehicle.origin_lat_deg, vehicle.origin_lon_deg, vehicle.origin_alt_m)
    return as_config_error(lambda: frame_from_options(config.frame, autopilot_origin))


def needs_autopilot_origin(config: MissionConfig) -> bool:
    """True for a real vehicle whose `[frame]` names no origin."""
    return config.mission.vehicle == "mavlink" and config.frame.origin_lat_deg is None


async def with_autopilot_origin(config: MissionConfig) -> MissionConfig:
    """`config` with `[frame]`'s origin from the autopilot if it has none; unchanged when none came."""
    if not needs_autopilot_origin(config):
        return config
    # Imported here: the MAVLink stack is loaded for a real vehicle only, never to check a config.
    from missiond.vehicle.autopilot_origin import autopilot_origin

    origin = await autopilot_origin(config.link, ScaledClock(config.clock.spec.scale))
    if origin is None:
        return config
    lat, lon, alt = origin
    frame = dataclasses.replace(config.frame, origin_lat_deg=lat, origin_lon_deg=lon, origin_alt_m=alt)
    return dataclasses.replace(config, frame=frame)


def align_origins(config: MissionConfig, frame: Frame) -> MissionConfig:
    """`config` with the link's and the SITL's origin set to the frame's: one origin for every part.

    The link converts fixes with its origin and the SITL simulates around its own; both must be the
    mission frame's, or the boat, the map and the fence would each sit somewhere else.
    """
    lat, lon, alt = frame.origin_lat_deg, frame.origin_lon_deg, frame.origin_alt_m
    link = dataclasses.replace(config.link, origin_lat_deg=lat, origin_lon_deg=lon, origin_alt_m=alt)
    sitl = dataclasses.replace(config.sitl, origin_lat_deg=lat, origin_lon_deg=lon, origin_alt_m=alt)
    return dataclasses.replace(config, link=link, sitl=sitl)


def build_workspace(config: MissionConfig, field: ScalarField, frame: Frame | None = None) -> Workspace:
    """Bounds (the field's unless set), obstacles from config or GeoJSON, land cells of a raster.

    With `frame`, `obstacles_geojson` is read as RFC 7946 says (WGS84 unless the file names a CRS) or as a
    QGC `.plan` geofence: its inclusion zones become the fence, its exclusion zones obstacles.
    """
    section = config.workspace
    obstacles: str | Sequence[BaseGeometry | list[tuple[float, float]]]
    obstacles = section.obstacles_geojson or [list(polygon) for polygon in section.obstacles]
    fence: list[tuple[float, float]] | None = None
    if section.obstacles_geojson and frame is not None:
        path = section.obstacles_geojson
        areas = as_config_error(lambda: read_areas(path, frame))
        obstacles, fence = list(areas.exclusions), areas.fence_vertices()
    if fence is not None and not isinstance(field, RasterField):
        return Workspace(fence, obstacles, section.clearance_m)
    if fence is not None and isinstance(field, RasterField):
        # Over a raster the fence cuts the raster's extent: what lies outside it is one more obstacle.
        x0, y0, width, height = field.bounds_m
        outside = box(x0 - 1.0, y0 - 1.0, x0 + width + 1.0, y0 + height + 1.0).difference(Polygon(fence))
        obstacles = [*obstacles, outside] if not outside.is_empty else list(obstacles)
    if isinstance(field, RasterField):
        window = as_bounds(section.bounds_m) if section.bounds_m else None
        return Workspace.from_raster(field, section.clearance_m, window_m=window, obstacles=obstacles)
    bounds = as_bounds(section.bounds_m) if section.bounds_m else field.bounds_m
    return Workspace(bounds, obstacles, section.clearance_m)
