"""The `[field]` table made a field: a seeded synthetic field, or a raster placed in the mission frame.

Kept apart from the regressor and planner builders so that checking a config loads neither torch nor zenoh.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from missiond.field.options import FieldOptions
from missiond.field.raster import load_raster
from missiond.field.synthetic import SyntheticField, SyntheticFieldOptions
from missiond.field.types import Bounds, ScalarField
from missiond.geo.errors import as_config_error

if TYPE_CHECKING:
    from missiond.geo.frame import Frame


def build_field(options: FieldOptions, frame: Frame | None = None) -> ScalarField:
    """A seeded synthetic field, or a raster (`.npz` / GeoTIFF) cropped to `window_m`.

    With `frame`, a raster is placed by its CRS in the mission's local metres (`field.crs` names it when
    the file does not); without, it keeps the file's own x, y metres.
    """
    if options.kind == "raster":
        window = as_bounds(options.window_m) if options.window_m else None
        return as_config_error(
            lambda: load_raster(
                options.path,
                window,
                frame=frame,
                crs=options.crs,
                value_scale=options.value_scale,
                value_offset=options.value_offset,
            )
        )
    width, height = options.size_m
    return SyntheticField(SyntheticFieldOptions(bounds_m=(0.0, 0.0, width, height), seed=options.seed))


def as_bounds(values: tuple[float, ...]) -> Bounds:
    """A configured `[x0, y0, width, height]` (metres) as bounds."""
    x0, y0, width, height = values
    return (x0, y0, width, height)
