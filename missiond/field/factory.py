"""The field a `[field]` config table names."""

from __future__ import annotations

from typing import TYPE_CHECKING

from missiond.field.raster import load_raster
from missiond.field.synthetic import SyntheticField, SyntheticFieldOptions
from missiond.field.types import ScalarField

if TYPE_CHECKING:
    from missiond.config import FieldSection


def field_from_config(section: FieldSection) -> ScalarField:
    """A seeded synthetic field, or a raster (`.npz` / GeoTIFF) cropped to `window_m`."""
    if section.kind == "raster":
        if section.window_m:
            x0, y0, width, height = section.window_m
            return load_raster(section.path, (x0, y0, width, height))
        return load_raster(section.path)
    width, height = section.size_m
    return SyntheticField(SyntheticFieldOptions(bounds_m=(0.0, 0.0, width, height), seed=section.seed))
