"""The `[field]` table: the field the simulated sensor measures."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from missiond.options import InvalidOptionError, Options, option


@dataclass(frozen=True)
class FieldOptions(Options):
    """The field the simulated sensor measures: seeded synthetic, or a raster file (.npz or GeoTIFF).

    A raster is placed by its own CRS and reprojected into the mission's frame; `crs` names it for a file
    that names none (`"local"`: the file's x, y are already mission metres). Values are the file's after
    its own scale and offset, then `value_scale` and `value_offset` (e.g. 0.01 for centimetres stored
    without a scale tag, as the Swan GeoTIFF does).
    """

    kind: Literal["synthetic", "raster"] = option(
        "synthetic", doc="a seeded synthetic field or a raster file"
    )
    path: str = option("", doc="raster: the .npz or GeoTIFF file (relative: to the working directory)")
    window_m: tuple[float, ...] = option((), doc="[x0, y0, width, height] crop, metres from the SW cell")
    seed: int = option(0, doc="synthetic: seed of the field's bumps")
    size_m: tuple[float, float] = option((100.0, 100.0), 1.0, 1.0e5, doc="synthetic: width, height in metres")
    crs: str = option("", doc='CRS of a raster that names none, e.g. "EPSG:28350", or "local"')
    value_scale: float = option(1.0, doc="multiplies the raster's values (after the file's own scale)")
    value_offset: float = option(0.0, doc="added to the raster's values after value_scale")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.kind == "raster" and not self.path:
            raise InvalidOptionError("path", "kind 'raster' needs a path to an .npz or GeoTIFF")
        if self.window_m and (len(self.window_m) != 4 or self.window_m[2] <= 0 or self.window_m[3] <= 0):
            raise InvalidOptionError(
                "window_m", f"{list(self.window_m)} must be [x0, y0, width, height] with width, height > 0"
            )
        if self.value_scale == 0:
            raise InvalidOptionError("value_scale", "0 would erase the field")
        if self.crs and self.crs.strip().lower() != "local":
            from missiond.geo.crs import parse_crs
            from missiond.geo.errors import GeoDataError

            try:
                parse_crs(self.crs, "crs")
            except GeoDataError as exc:
                raise InvalidOptionError("crs", exc.problem) from exc
