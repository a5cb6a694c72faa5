"""A real mission (SITL process, MAVLink, GP worker, zenoh) leaves survey files a GIS reads back.

The fence and an obstacle come from a WGS84 GeoJSON file; at the end the state directory holds
`map.tif`, `map.nc`, `samples.csv` and `track.geojson`, read here with rasterio, xarray, csv and shapely.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rasterio
import shapely.geometry
import xarray as xr

from missiond.config import load_config
from missiond.geo import Frame
from missiond.mission.world import build_frame
from missiond.ports import free_tcp_port

pytestmark = [pytest.mark.network, pytest.mark.slow]

REPO_ROOT = Path(__file__).resolve().parents[2]


def _lon_lat_ring(frame: Frame, x0: float, y0: float, x1: float, y1: float) -> list[list[float]]:
    xs, ys = np.array([x0, x1, x1, x0, x0]), np.array([y0, y0, y1, y1, y0])
    lat, lon = frame.to_geodetic(xs, ys)
    return [[float(a), float(b)] for a, b in zip(lon, lat, strict=True)]


@pytest.fixture(scope="module")
def mission(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Frame]:
    tmp = tmp_path_factory.mktemp("mission")
    frame = build_frame(load_config(REPO_ROOT / "configs" / "default.toml", environ={}))
    zones = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"role": "inclusion", "name": "survey area"},
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [_lon_lat_ring(frame, 0.0, 0.0, 100.0, 100.0)],
                },
            },
            {
                "type": "Feature",
                "properties": {"name": "barge"},
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [_lon_lat_ring(frame, 60.0, 55.0, 80.0, 75.0)],
                },
            },
        ],
    }
    fence = tmp / "zones.geojson"
    fence.write_text(json.dumps(zones))
    state = tmp / "state"
    overrides = [
        "mission.duration_s=120.0",
        f'mission.state_dir="{state}"',
        f'workspace.obstacles_geojson="{fence}"',
        f'zenoh.listen=["tcp/127.0.0.1:{free_tcp_port()}"]',
    ]
    args = [sys.executable, "-m", "missiond", "run", "configs/default.toml"]
    for item in overrides:
        args += ["--set", item]
    (tmp / "started").write_text(repr(time.time()))
    done = subprocess.run(args, cwd=REPO_ROOT, capture_output=True, text=True, timeout=240)
    (tmp / "finished").write_text(repr(time.time()))
    assert done.returncode == 0, done.stderr[-3000:]
    return state, frame


def test_mission_outputs_are_in_the_state_dir(mission: tuple[Path, Frame]) -> None:
    """The four survey files sit beside the model state and the status."""
    state, _ = mission
    names = {path.name for path in state.iterdir()}
    assert {"map.tif", "map.nc", "samples.csv", "track.geojson", "gp-state.bin", "status.json"} <= names


def test_mission_samples_csv_places_each_sample(mission: tuple[Path, Frame]) -> None:
    """Every row's lat/lon is its local x/y in the mission frame; the values are the field's (about -8)."""
    state, frame = mission
    with (state / "samples.csv").open(newline="") as stream:
        rows = list(csv.DictReader(stream))
    status = json.loads((state / "status.json").read_text())
    assert len(rows) == status["samples_accepted"] > 50
    x = np.array([float(r["x_m"]) for r in rows])
    y = np.array([float(r["y_m"]) for r in rows])
    lat, lon = frame.to_geodetic(x, y)
    np.testing.assert_allclose([float(r["lat_deg"]) for r in rows], lat, atol=1e-7)
    np.testing.assert_allclose([float(r["lon_deg"]) for r in rows], lon, atol=1e-7)
    assert np.all((x >= 0.0) & (x <= 100.0) & (y >= 0.0) & (y <= 100.0))
    # UTC on the mission clock, which runs 20x the wall clock from the daemon's start: every time lies
    # between the start and the start plus 20 times the wall seconds the daemon ran.
    started = float((state.parent / "started").read_text())
    finished = float((state.parent / "finished").read_text())
    times = np.array([float(r["time_s"]) for r in rows])
    assert started <= times.min()
    assert times.max() <= started + 20.0 * (finished - started)
    assert np.all(np.diff(times) >= 0.0)


def test_mission_geotiff_mean_at_the_samples_and_nodata_on_the_barge(mission: tuple[Path, Frame]) -> None:
    """Where the boat measured, the GeoTIFF's mean is close to the measurement; the barge is nodata."""
    state, frame = mission
    table = np.loadtxt(state / "samples.csv", delimiter=",", skiprows=1, usecols=(4, 5, 8))
    with rasterio.open(state / "map.tif") as dataset:
        assert dataset.crs.to_epsg() == 32750  # the UTM zone of the default origin
        east, north = frame.to_output(table[:, 0], table[:, 1])
        sampled = dataset.sample(zip(east, north, strict=True), indexes=1, masked=True)
        mean = np.array([float(np.ma.filled(v, np.nan)[0]) for v in sampled])
        near = np.isfinite(mean)
        assert near.mean() > 0.9  # the samples lie in mapped water
        assert float(np.median(np.abs(mean[near] - table[near, 2]))) < 0.5
        barge_e, barge_n = frame.to_output(70.0, 65.0)
        (barge,) = next(dataset.sample([(float(barge_e), float(barge_n))], indexes=1, masked=True))
        assert np.ma.is_masked(barge)


def test_mission_netcdf_and_track(mission: tuple[Path, Frame]) -> None:
    """The NetCDF names the method and carries the samples; the track stays in the WGS84 fence."""
    state, frame = mission
    with xr.open_dataset(state / "map.nc", engine="h5netcdf") as ds:
        assert ds.attrs["Conventions"] == "CF-1.8"
        assert ds.attrs["gp_model"] == "streaming"
        assert "gp_noise_sd" in ds.attrs
        assert ds.attrs["gp_micro_scale_sd"] >= 0.0  # the simulated sounder's noise is known
        assert ds.sizes["sample"] > 50
    document = json.loads((state / "track.geojson").read_text())
    kinds = [feature["properties"]["kind"] for feature in document["features"]]
    assert kinds[0] == "track"
    assert "planned" in kinds
    track = shapely.geometry.shape(document["features"][0]["geometry"])
    fence = shapely.geometry.Polygon(_lon_lat_ring(frame, 0.0, 0.0, 100.0, 100.0))
    assert fence.buffer(1e-6).contains(track)
