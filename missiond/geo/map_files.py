"""The map as files a GIS opens: a GeoTIFF (rasterio) and a CF-1.8 NetCDF (xarray, h5netcdf).

GeoTIFF: band 1 the posterior mean, band 2 its standard deviation, float32, in the output CRS, nodata
`NODATA` over land and outside the fence. NetCDF: mean, variance and entropy on projected x/y with 2D
lat/lon auxiliary coordinates and a CF grid mapping, plus the driven track and the samples, with
attributes naming the method, its hyperparameters and the missiond version.
"""

from __future__ import annotations

import importlib
import logging
import math
import os
import tempfile
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from missiond import __version__
from missiond.geo.frame import Frame
from missiond.geo.grid import MapGrid
from missiond.geo.samples_log import SampleTable
from missiond.geo.track import Track

logger = logging.getLogger(__name__)

NODATA = -9999.0
"""The GeoTIFF's nodata: a number (not NaN) so that every GIS reads the mask the same way."""

EPOCH_UNITS = "seconds since 1970-01-01T00:00:00Z"


@dataclass(frozen=True)
class MapMetadata:
    """What produced the map, written as file attributes.

    `hyperparameters` holds plain numbers or lists of numbers (`lengthscale_m`, `outputscale`,
    `noise_sd`, `mean`, ...); `extra` any further plain attributes (inducing points, samples used).
    """

    method: str = "streaming sparse Gaussian process (Bui, Nguyen and Turner 2017)"
    model: str = "streaming"
    quantity: str = "value"
    units: str = ""
    hyperparameters: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    title: str = "missiond survey map"


def preload_writers(frame: Frame | None = None) -> None:
    """Import the writers' libraries now (GDAL, HDF5: about 80 MB resident) rather than at the end.

    The daemon calls it at start-up: a mission's memory is then what it will need at its final save,
    and a boat short of memory finds out before the survey, not while writing its last map. With the
    mission's `frame`, a 2 x 2 map is also written once to a temporary directory: the first write
    itself cost another 60 MB (GDAL's drivers, HDF5's and xarray's first file, measured in one
    process), which the soak saw as a jump at the final save, after the mark; a full-size write after
    it adds 6 MB.
    """
    for name in ("rasterio", "rasterio.crs", "xarray", "h5netcdf"):
        importlib.import_module(name)
    if frame is None:
        return
    grid = MapGrid(frame, np.array([0.5, 1.5]), np.array([1.5, 0.5]), np.zeros((2, 2)), np.ones((2, 2)), 1.0)
    track = Track(np.zeros(2), np.zeros(2), np.ones(2))
    samples = SampleTable(np.zeros(2), np.zeros(2), np.ones(2), np.zeros(2), np.zeros(2, dtype=np.int64))
    try:
        with tempfile.TemporaryDirectory(prefix="missiond-writers-") as directory:
            write_geotiff(Path(directory) / "warm-up.tif", grid)
            write_netcdf(Path(directory) / "warm-up.nc", grid, track, samples)
    except (OSError, RuntimeError, ValueError) as exc:  # a full /tmp: the final save then pays for it
        logger.warning("map writers not warmed up: %s", exc)


def write_geotiff(path: str | Path, grid: MapGrid, metadata: MapMetadata | None = None) -> Path:
    """Two float32 bands (mean, sd) in the output CRS; nodata where the map does not reach."""
    import rasterio
    import rasterio.crs

    meta = metadata or MapMetadata()
    valid = grid.valid
    bands = np.stack([np.where(valid, grid.mean, NODATA), np.where(valid, grid.sd, NODATA)]).astype(
        np.float32
    )
    target = Path(path)
    temporary = target.with_name(target.name + ".tmp")
    profile = {
        "driver": "GTiff",
        "width": bands.shape[2],
        "height": bands.shape[1],
        "count": 2,
        "dtype": "float32",
        "crs": rasterio.crs.CRS.from_wkt(grid.frame.output_crs.to_wkt()),
        "transform": grid.transform,
        "nodata": NODATA,
        "compress": "deflate",
    }
    with rasterio.open(temporary, "w", **profile) as dataset:
        dataset.write(bands)
        dataset.set_band_description(1, "mean")
        dataset.set_band_description(2, "sd")
        if meta.units:
            dataset.units = (meta.units, meta.units)
        dataset.update_tags(**_plain_attributes(meta))
    os.replace(temporary, target)
    return target


def write_netcdf(
    path: str | Path,
    grid: MapGrid,
    track: Track | None = None,
    samples: SampleTable | None = None,
    metadata: MapMetadata | None = None,
) -> Path:
    """A CF-1.8 NetCDF-4 file (h5netcdf) of the map, the track and the samples."""
    import xarray as xr

    meta = metadata or MapMetadata()
    lat, lon = grid.lat_lon()
    units = meta.units or "1"
    grid_vars = ("y", "x")
    cell = {"grid_mapping": "crs", "coordinates": "lat lon"}
    data: dict[str, Any] = {
        "mean": (
            grid_vars,
            grid.mean,
            {"long_name": f"posterior mean of {meta.quantity}", "units": units, **cell},
        ),
        "variance": (
            grid_vars,
            grid.variance,
            {
                "long_name": f"posterior variance of {meta.quantity}",
                "units": f"({units})2" if units != "1" else "1",
                **cell,
            },
        ),
        "entropy": (
            grid_vars,
            grid.entropy_nats,
            {"long_name": "differential entropy of the posterior", "units": "nats", **cell},
        ),
        "crs": ((), np.int32(0), grid.frame.output_crs.to_cf()),
    }
    coords: dict[str, Any] = {
        "x": ("x", grid.easting_m, {"standard_name": "projection_x_coordinate", "units": "m", "axis": "X"}),
        "y": ("y", grid.northing_m, {"standard_name": "projection_y_coordinate", "units": "m", "axis": "Y"}),
        "lat": (grid_vars, lat, {"standard_name": "latitude", "units": "degrees_north"}),
        "lon": (grid_vars, lon, {"standard_name": "longitude", "units": "degrees_east"}),
    }
    if track is not None:
        data.update(_points("track", grid, track.time_s, track.x_m, track.y_m, "driven track"))
    if samples is not None:
        data.update(_points("sample", grid, samples.time_s, samples.x_m, samples.y_m, "sample"))
        data["sample_value"] = (
            "sample",
            samples.value,
            {
                "long_name": f"measured {meta.quantity}",
                "units": units,
                "coordinates": "sample_time sample_lat sample_lon",
            },
        )
        data["sample_fix_quality"] = (
            "sample",
            samples.fix_quality.astype(np.int32),
            {"long_name": "GPS fix type (GPS_RAW_INT), -1 unknown"},
        )
    dataset = xr.Dataset(data, coords=coords, attrs=_global_attributes(grid, meta))
    encoding = {name: {"_FillValue": None} for name in ("x", "y", "lat", "lon")}
    target = Path(path)
    temporary = target.with_name(target.name + ".tmp")
    dataset.to_netcdf(temporary, engine="h5netcdf", encoding=encoding)
    os.replace(temporary, target)
    return target


def _points(dim: str, grid: MapGrid, time_s: Any, x_m: Any, y_m: Any, what: str) -> dict[str, Any]:
    lat, lon = grid.frame.to_geodetic(x_m, y_m)
    east, north = grid.frame.to_output(x_m, y_m)
    return {
        f"{dim}_time": (
            dim,
            np.asarray(time_s, np.float64),
            {
                "standard_name": "time",
                "long_name": f"{what} time",
                "units": EPOCH_UNITS,
                "calendar": "standard",
            },
        ),
        f"{dim}_lat": (dim, lat, {"standard_name": "latitude", "units": "degrees_north"}),
        f"{dim}_lon": (dim, lon, {"standard_name": "longitude", "units": "degrees_east"}),
        f"{dim}_x": (
            dim,
            east,
            {"standard_name": "projection_x_coordinate", "units": "m", "grid_mapping": "crs"},
        ),
        f"{dim}_y": (
            dim,
            north,
            {"standard_name": "projection_y_coordinate", "units": "m", "grid_mapping": "crs"},
        ),
        f"{dim}_x_local": (
            dim,
            np.asarray(x_m, np.float64),
            {"long_name": "metres east of the mission origin", "units": "m"},
        ),
        f"{dim}_y_local": (
            dim,
            np.asarray(y_m, np.float64),
            {"long_name": "metres north of the mission origin", "units": "m"},
        ),
    }


def _global_attributes(grid: MapGrid, meta: MapMetadata) -> dict[str, Any]:
    frame = grid.frame
    attributes = {
        "Conventions": "CF-1.8",
        "title": meta.title,
        "source": f"missiond {__version__}",
        "missiond_version": __version__,
        "history": f"{datetime.now(UTC).isoformat(timespec='seconds')} written by missiond {__version__}",
        "method": meta.method,
        "gp_model": meta.model,
        "frame_origin_lat_deg": frame.origin_lat_deg,
        "frame_origin_lon_deg": frame.origin_lon_deg,
        "frame_origin_alt_m": frame.origin_alt_m,
        "output_crs": frame.output_crs.to_string(),
        "cell_m": grid.cell_m,
    }
    attributes.update({f"gp_{key}": _attribute(value) for key, value in meta.hyperparameters.items()})
    attributes.update({key: _attribute(value) for key, value in meta.extra.items()})
    return attributes


def _attribute(value: Any) -> Any:
    """NetCDF attributes are numbers, strings or 1D numeric arrays; None becomes an empty string."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, list | tuple):
        return np.asarray(value, dtype=np.float64)
    return value


def _plain_attributes(meta: MapMetadata) -> dict[str, str]:
    """GeoTIFF tags are strings."""
    tags = {
        "missiond_version": __version__,
        "method": meta.method,
        "gp_model": meta.model,
        "quantity": meta.quantity,
    }
    for key, value in meta.hyperparameters.items():
        tags[f"gp_{key}"] = _text(value)
    for key, value in meta.extra.items():
        tags[key] = _text(value)
    return tags


def _text(value: Any) -> str:
    if isinstance(value, float) and not math.isfinite(value):
        return "nan"
    if isinstance(value, list | tuple):
        return ",".join(_text(item) for item in value)
    return str(value)
