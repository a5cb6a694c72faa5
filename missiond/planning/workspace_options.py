"""The `[workspace]` table: where the boat may go (bounds, obstacle polygons or GeoJSON, clearance)."""

from __future__ import annotations

from dataclasses import dataclass

from missiond.options import InvalidOptionError, Options, option

MAX_EXTENT_M = 100_000.0
"""The largest workspace side: a USV survey spans kilometres, never a continent (catches unit mistakes)."""


@dataclass(frozen=True)
class WorkspaceOptions(Options):
    """Where the boat may go: bounds (default: the field's), obstacle polygons, and a clearance margin."""

    bounds_m: tuple[float, ...] = option(
        (), -1.0e7, 1.0e7, doc="[x0, y0, width, height] in local metres; empty: the field's extent"
    )
    obstacles: list[list[tuple[float, float]]] = option(
        [
            [(20.0, 20.0), (40.0, 20.0), (40.0, 45.0)],
            [(60.0, 55.0), (80.0, 55.0), (80.0, 75.0), (60.0, 75.0)],
        ],
        doc="polygons of [x, y] local metres the boat must not enter",
    )
    obstacles_geojson: str = option("", doc="a GeoJSON file of obstacle polygons (added to `obstacles`)")
    clearance_m: float = option(1.0, 0.0, 100.0, doc="keep this far from obstacles and land")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.bounds_m and len(self.bounds_m) != 4:
            raise InvalidOptionError("bounds_m", f"{list(self.bounds_m)} must be [x0, y0, width, height]")
        if self.bounds_m and not all(0.0 < size <= MAX_EXTENT_M for size in self.bounds_m[2:]):
            raise InvalidOptionError(
                "bounds_m", f"width and height {list(self.bounds_m[2:])} must be in (0, {MAX_EXTENT_M:g}] m"
            )
        for index, polygon in enumerate(self.obstacles):
            if len(polygon) < 3:
                raise InvalidOptionError(
                    f"obstacles[{index}]", f"has {len(polygon)} vertices, a polygon needs 3"
                )
