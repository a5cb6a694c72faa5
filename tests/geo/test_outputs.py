"""End-of-mission files read back with the libraries a GIS user has: rasterio, xarray, csv, shapely."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
import rasterio
import shapely.geometry
import xarray as xr

from missiond import __version__
from missiond.geo import (
    Frame,
    MapMetadata,
    PlannedPath,
    SampleLog,
    SurveyRecorder,
    Track,
    grid_from_local,
    map_grid,
    read_samples_csv,
    sample_log_path,
    write_map,
    write_outputs,
    write_track_geojson,
)

ORIGIN = (-32.0135, 115.7992)
EPOCH_S = 1_765_000_000.0
BOUNDS = (0.0, 0.0, 400.0, 300.0)
ISLAND = shapely.geometry.Point(200.0, 150.0).buffer(40.0)


def plane(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A known map: mean -8 + 0.01 x - 0.02 y, variance growing to the east."""
    return -8.0 + 0.01 * xy[:, 0] - 0.02 * xy[:, 1], 0.1 + xy[:, 0] / 1000.0


def water(xy: np.ndarray) -> np.ndarray:
    """Everything but a round island."""
    on_island = np.asarray(shapely.contains_xy(ISLAND, xy[:, 0], xy[:, 1]), dtype=bool)
    return ~on_island


def _mission(state_dir: Path, frame: Frame) -> None:
    track = Track.from_points([(EPOCH_S + t, 10.0 + t, 20.0 + 0.5 * t) for t in range(0, 200, 5)])
    with SampleLog(sample_log_path(state_dir), frame) as log:
        for t, x, y in zip(track.time_s, track.x_m, track.y_m, strict=True):
            log.append(float(t), float(x), float(y), float(plane(np.array([[x, y]]))[0][0]), 3)
        assert not log.append(EPOCH_S, float("nan"), 0.0, 1.0)
        # Written as it goes: the rows are on disk before the log is closed.
        assert len(sample_log_path(state_dir).read_text().splitlines()) == len(track) + 1
        samples = log.table()
    paths = [
        PlannedPath(
            EPOCH_S + 50.0, np.array([[60.0, 45.0], [120.0, 80.0]]), {"planner": "rrtstar", "length_m": 69.5}
        )
    ]
    grid = map_grid(frame, BOUNDS, plane, water, cell_m=5.0)
    metadata = MapMetadata(
        quantity="elevation",
        units="m",
        hyperparameters={"lengthscale_m": [30.0, 35.0], "outputscale": 2.0, "noise_sd": 0.1, "mean": -8.0},
        extra={"inducing_points": 51, "samples_used": len(samples)},
    )
    write_outputs(state_dir, grid, track, samples, paths, metadata)


@pytest.fixture(scope="module")
def outputs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Frame]:
    state_dir = tmp_path_factory.mktemp("state")
    frame = Frame(*ORIGIN, output_crs_name="EPSG:28350")
    _mission(state_dir, frame)
    return state_dir, frame


def test_outputs_state_dir_holds_the_four_files(outputs: tuple[Path, Frame]) -> None:
    """map.tif, map.nc, samples.csv and track.geojson are all there, and no temporary file is left."""
    state_dir, _ = outputs
    names = sorted(p.name for p in state_dir.iterdir())
    assert names == ["map.nc", "map.tif", "samples.csv", "track.geojson"]


def test_outputs_geotiff_known_point_crs_and_nodata(outputs: tuple[Path, Frame]) -> None:
    """rasterio reads mean and sd in EPSG:28350; a known local point has its mean; the island is nodata."""
    state_dir, frame = outputs
    with rasterio.open(state_dir / "map.tif") as dataset:
        assert dataset.crs.to_epsg() == 28350
        assert dataset.count == 2
        assert dataset.descriptions == ("mean", "sd")
        assert dataset.tags()["missiond_version"] == __version__
        east, north = frame.to_output([300.0, 200.0, 390.0], [100.0, 150.0, 290.0])
        mean, sd = zip(*dataset.sample(zip(east, north, strict=True), masked=True), strict=True)
        inside = np.array([300.0, 100.0])
        expected_mean, expected_var = plane(inside[None, :])
        # One 5 m cell: the mean changes by at most 0.02 * 5 m * sqrt(2) inside it.
        assert float(mean[0]) == pytest.approx(float(expected_mean[0]), abs=0.15)
        assert float(sd[0]) == pytest.approx(float(np.sqrt(expected_var[0])), abs=0.01)
        assert np.ma.is_masked(mean[1])  # the island's centre
        band = dataset.read(1, masked=True)
        assert 0.05 < band.mask.mean() < 0.6  # the island and the corners outside the rotated bounds


def test_outputs_netcdf_is_cf_with_coordinates_and_attributes(outputs: tuple[Path, Frame]) -> None:
    """xarray reads mean/variance/entropy on x/y with lat/lon, the track, the samples and the attributes."""
    state_dir, frame = outputs
    with xr.open_dataset(state_dir / "map.nc", engine="h5netcdf") as ds:
        assert ds.attrs["Conventions"] == "CF-1.8"
        assert ds.attrs["missiond_version"] == __version__
        assert "Bui" in ds.attrs["method"]
        np.testing.assert_allclose(ds.attrs["gp_lengthscale_m"], [30.0, 35.0])
        assert ds.attrs["gp_noise_sd"] == pytest.approx(0.1)
        assert ds["mean"].attrs["grid_mapping"] == "crs"
        assert "28350" in ds["crs"].attrs["crs_wkt"] or "MGA zone 50" in ds["crs"].attrs["crs_wkt"]
        assert ds["x"].attrs["standard_name"] == "projection_x_coordinate"
        east, north = frame.to_output(300.0, 100.0)
        cell = ds.sel(x=float(east), y=float(north), method="nearest")
        assert float(cell["mean"]) == pytest.approx(float(plane(np.array([[300.0, 100.0]]))[0][0]), abs=0.15)
        lat, lon = frame.to_geodetic(300.0, 100.0)
        assert float(cell["lat"]) == pytest.approx(float(lat), abs=5e-5)  # within half a 5 m cell
        assert float(cell["lon"]) == pytest.approx(float(lon), abs=5e-5)
        variance = float(cell["variance"])
        assert float(cell["entropy"]) == pytest.approx(0.5 * np.log(2 * np.pi * math.e * variance))
        assert ds.sizes["sample"] == 40
        assert ds.sizes["track"] == 40
        first_lat, _ = frame.to_geodetic(10.0, 20.0)
        assert float(ds["sample_lat"][0]) == pytest.approx(float(first_lat), abs=1e-9)
        assert int(ds["sample_fix_quality"][0]) == 3
        assert np.datetime64(ds["track_time"].values[0], "s") == np.datetime64(int(EPOCH_S), "s")


def test_outputs_samples_csv_columns_and_values(outputs: tuple[Path, Frame]) -> None:
    """The CSV has a header with lat_deg, lon_deg, value; rows give a sample's WGS84 and local position."""
    state_dir, frame = outputs
    with (state_dir / "samples.csv").open(newline="") as stream:
        rows = list(csv.DictReader(stream))
    assert len(rows) == 40
    assert {"time_utc", "lat_deg", "lon_deg", "x_m", "y_m", "value", "fix_quality"} <= set(rows[0])
    lat, lon = frame.to_geodetic(10.0, 20.0)
    assert float(rows[0]["lat_deg"]) == pytest.approx(float(lat), abs=1e-8)
    assert float(rows[0]["lon_deg"]) == pytest.approx(float(lon), abs=1e-8)
    assert rows[0]["time_utc"].endswith("Z")
    table = read_samples_csv(state_dir / "samples.csv")
    assert len(table) == 40
    assert table.value[0] == pytest.approx(float(plane(np.array([[10.0, 20.0]]))[0][0]))


def test_outputs_track_geojson_is_rfc7946_lon_lat(outputs: tuple[Path, Frame]) -> None:
    """shapely reads the track and the plan; coordinates are lon, lat of the driven points; no crs member."""
    state_dir, frame = outputs
    document = json.loads((state_dir / "track.geojson").read_text())
    assert document["type"] == "FeatureCollection"
    assert "crs" not in document
    track, plan = document["features"]
    assert track["properties"]["kind"] == "track"
    assert plan["properties"] == {
        "kind": "planned",
        "index": 0,
        "planned_at_s": EPOCH_S + 50.0,
        "planner": "rrtstar",
        "length_m": 69.5,
    }
    line = shapely.geometry.shape(track["geometry"])
    assert line.geom_type == "LineString"
    lat, lon = frame.to_geodetic(10.0, 20.0)
    assert line.coords[0] == pytest.approx((float(lon), float(lat)), abs=1e-8)
    x, y = frame.to_local(*reversed(shapely.geometry.shape(plan["geometry"]).coords[-1]))
    assert (float(x), float(y)) == pytest.approx((120.0, 80.0), abs=1e-3)


def test_outputs_track_geojson_without_nan(tmp_path: Path) -> None:
    """A planner figure that is NaN is written as null, so the file stays valid JSON; one fix is a Point."""
    frame = Frame(*ORIGIN)
    info = {"planner": "rrtstar", "expected_information": float("nan")}
    path = write_track_geojson(
        tmp_path / "t.geojson",
        frame,
        Track.from_points([(EPOCH_S, 1.0, 2.0)]),
        [PlannedPath(EPOCH_S, np.array([[0.0, 0.0], [5.0, 5.0]]), info)],
    )
    text = path.read_text()
    assert "NaN" not in text
    point, plan = json.loads(text)["features"]
    assert point["geometry"]["type"] == "Point"
    assert plan["properties"]["expected_information"] is None


def test_outputs_write_map_by_suffix(tmp_path: Path) -> None:
    """`write_map` picks GeoTIFF or NetCDF by the suffix and refuses others."""
    frame = Frame(*ORIGIN)
    grid = map_grid(frame, BOUNDS, plane, None, cell_m=20.0)
    with rasterio.open(write_map(tmp_path / "m.TIF", grid)) as dataset:
        assert dataset.count == 2
    with xr.open_dataset(write_map(tmp_path / "m.nc", grid), engine="h5netcdf") as ds:
        # No mask: the cells of the UTM-aligned grid whose centres lie in the (slightly rotated) local
        # rectangle hold values, so they cover its area to within half a cell along its perimeter.
        covered_m2 = float(np.isfinite(ds["mean"]).sum()) * 20.0**2
        assert abs(covered_m2 - 400.0 * 300.0) < 0.5 * 20.0 * 2 * (400.0 + 300.0)
        assert not bool(np.isfinite(ds["mean"]).all())
    with pytest.raises(ValueError, match=r"as \.tif or \.nc, not '\.png'"):
        write_map(tmp_path / "m.png", grid)


def test_outputs_local_grid_to_geotiff(tmp_path: Path) -> None:
    """A local map grid (as zenoh serves it) becomes a GeoTIFF whose known point holds the plane's value."""
    frame = Frame(*ORIGIN)
    x, y = np.linspace(0.0, 400.0, 81), np.linspace(0.0, 300.0, 61)
    gx, gy = np.meshgrid(x, y)
    mean, variance = plane(np.column_stack([gx.ravel(), gy.ravel()]))
    mean = mean.reshape(gx.shape)
    mean[30, 40] = np.nan  # one unknown cell at (200, 150)
    grid = grid_from_local(frame, x, y, mean, variance.reshape(gx.shape), cell_m=5.0)
    with rasterio.open(write_map(tmp_path / "local.tif", grid)) as dataset:
        assert dataset.crs.to_epsg() == 32750
        east, north = frame.to_output([123.0, 200.0], [77.0, 150.0])
        known, unknown = (
            value[0] for value in dataset.sample(zip(east, north, strict=True), indexes=1, masked=True)
        )
    expected = float(plane(np.array([[123.0, 77.0]]))[0][0])
    assert float(known) == pytest.approx(expected, abs=0.15)  # within one 5 m cell of the plane
    assert np.ma.is_masked(unknown)


def test_outputs_sample_log_resumes_after_a_torn_row(tmp_path: Path) -> None:
    """A resumed log appends after the rows already there; a row cut by a power loss is skipped, not fatal."""
    frame = Frame(*ORIGIN)
    path = tmp_path / "samples.csv"
    with SampleLog(path, frame) as log:
        for k in range(3):
            log.append(EPOCH_S + k, float(k), 2.0 * k, -5.0 - k, 3)
    whole = path.read_bytes()
    path.write_bytes(whole[: whole.rindex(b"\n", 0, len(whole) - 1) + 12])  # the third row cut short
    with SampleLog(path, frame) as log:
        log.append(EPOCH_S + 10, 10.0, 20.0, -9.0, 4)
        table = log.table()
    np.testing.assert_allclose(table.value, [-5.0, -6.0, -9.0])
    np.testing.assert_array_equal(table.fix_quality, [3, 3, 4])
    lines = path.read_text().splitlines()
    assert lines[0].startswith("time_utc,")
    assert len(lines) == 5  # header, two whole rows, the torn one, the new one
    np.testing.assert_allclose(read_samples_csv(path).value, [-5.0, -6.0, -9.0])


def test_outputs_recorder_new_mission_keeps_the_old_log_aside(tmp_path: Path) -> None:
    """A new mission in a used state dir starts a fresh samples.csv; a resumed one appends to it."""
    frame = Frame(*ORIGIN)
    first = SurveyRecorder(tmp_path, frame)
    first.sample(EPOCH_S, 1.0, 2.0, -4.0, 3)
    first.close()
    resumed = SurveyRecorder(tmp_path, frame, resume=True)
    resumed.sample(EPOCH_S + 1, 2.0, 3.0, -4.5, 3)
    assert len(resumed.log.table()) == 2
    resumed.close()
    fresh = SurveyRecorder(tmp_path, frame)
    assert len(fresh.log.table()) == 0
    fresh.close()
    (old,) = tmp_path.glob("samples-*.csv")
    assert len(read_samples_csv(old)) == 2


def test_outputs_recorder_survives_a_failing_log(tmp_path: Path) -> None:
    """A sample log that cannot be written (closed, as after a disk error) is counted, never raised."""
    recorder = SurveyRecorder(tmp_path, Frame(*ORIGIN))
    assert recorder.sample(EPOCH_S, 1.0, 1.0, -3.0)
    recorder.log.close()
    assert not recorder.sample(EPOCH_S + 1, 2.0, 2.0, -3.5)
    assert not recorder.sample(EPOCH_S + 2, 3.0, 3.0, -3.5)
    assert recorder.write_errors == 2
    assert not recorder.sample(EPOCH_S + 3, float("nan"), 3.0, -3.5)


def test_preload_writers_writes_once_and_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The start-up warm-up writes its 2 x 2 map in a temporary directory it removes."""
    from missiond.geo.map_files import preload_writers

    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr("tempfile.tempdir", None)  # read TMPDIR again
    preload_writers(Frame(*ORIGIN))
    assert list(tmp_path.iterdir()) == []
