"""`missiond map --out FILE.tif / FILE.nc`: the grid the daemon serves, written in real coordinates."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import rasterio
import xarray as xr

from missiond.bus.client import ClientError, write_map
from missiond.geo import Frame

FRAME = Frame(-32.02, 115.83)


def _served(layers: tuple[str, ...] = ("mean", "var")) -> bytes:
    """A map as the zenoh `map` key serves it: cell centres, layers and the free mask (a dry square)."""
    x_m = (np.arange(50) + 0.5) * 2.0
    y_m = (np.arange(40) + 0.5) * 2.0
    gx, gy = np.meshgrid(x_m, y_m)
    arrays = {"x_m": x_m, "y_m": y_m, "free": ~((abs(gx - 50.0) < 10.0) & (abs(gy - 40.0) < 10.0))}
    if "mean" in layers:
        arrays["mean"] = -8.0 + 0.02 * gx
    if "var" in layers:
        arrays["var"] = 0.1 + 0.001 * gy
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def test_map_client_geotiff_and_netcdf(tmp_path: Path) -> None:
    """A served grid becomes a GeoTIFF and a NetCDF whose known point holds the served value."""
    write_map(_served(), {}, tmp_path / "live.tif", frame=FRAME)
    east, north = FRAME.to_output([31.0, 50.0], [21.0, 40.0])
    with rasterio.open(tmp_path / "live.tif") as dataset:
        assert dataset.crs.to_epsg() == 32750
        water, dry = (v[0] for v in dataset.sample(zip(east, north, strict=True), indexes=1, masked=True))
    assert float(water) == pytest.approx(-8.0 + 0.02 * 31.0, abs=0.05)
    assert np.ma.is_masked(dry)  # not free water where the daemon said so
    write_map(_served(), {}, tmp_path / "live.nc", frame=FRAME)
    with xr.open_dataset(tmp_path / "live.nc", engine="h5netcdf") as ds:
        cell = ds.sel(x=float(east[0]), y=float(north[0]), method="nearest")
        assert float(cell["variance"]) == pytest.approx(0.1 + 0.001 * 21.0, abs=0.005)


def test_map_client_geo_formats_need_mean_and_var(tmp_path: Path) -> None:
    """A mean-only map cannot make a GeoTIFF (it has an sd band); without a frame neither is possible."""
    with pytest.raises(ClientError, match=r"needs the mean and var layers \(--layer all\)"):
        write_map(_served(("mean",)), {}, tmp_path / "mean.tif", frame=FRAME)
    with pytest.raises(ClientError, match=r"write \.npz, \.json, \.png, \.tif or \.nc"):
        write_map(_served(), {}, tmp_path / "live.tif")
