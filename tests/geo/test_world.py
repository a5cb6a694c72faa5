"""The mission's world in real coordinates: a Swan survey placed by its CRS, a WGS84 fence, a learned map."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import rasterio
import xarray as xr

from missiond.config import ConfigError, load_config
from missiond.field import build_field
from missiond.field.raster import RasterField
from missiond.geo import MapMetadata, SurveyRecorder, parse_crs
from missiond.mission.builders import build_regressor
from missiond.mission.world import align_origins, build_frame, build_workspace

SWAN = "swan-sc2010/melville-2km-4m.npz"
HOME = (-32.0162, 115.8002)  # the south-west corner of melville-2km-4m


def _fence(path: Path, corners_lon_lat: list[list[float]]) -> Path:
    feature = {
        "type": "Feature",
        "properties": {"role": "inclusion", "name": "survey"},
        "geometry": {"type": "Polygon", "coordinates": [[*corners_lon_lat, corners_lon_lat[0]]]},
    }
    path.write_text(json.dumps({"type": "FeatureCollection", "features": [feature]}))
    return path


def test_world_swan_fence_in_wgs84_and_a_learned_map_in_mga(shared_data: Path, tmp_path: Path) -> None:
    """Raster in MGA 50, fence in WGS84, map out in MGA 50: a known water point agrees across all three."""
    fence_lon_lat = [[115.8060, -32.0100], [115.8150, -32.0100], [115.8150, -32.0030], [115.8060, -32.0030]]
    fence = _fence(tmp_path / "fence.geojson", fence_lon_lat)
    config = load_config(
        overrides=[
            'field.kind="raster"',
            f'field.path="{shared_data / SWAN}"',
            f"sitl.origin_lat_deg={HOME[0]}",
            f"sitl.origin_lon_deg={HOME[1]}",
            'frame.output_crs="EPSG:28350"',
            f'workspace.obstacles_geojson="{fence}"',
            "workspace.clearance_m=2.0",
        ],
        environ={},
    )
    frame = build_frame(config)
    assert (frame.origin_lat_deg, frame.origin_lon_deg) == HOME  # unset [frame]: the vehicle's home
    field = build_field(config.field, frame)
    assert isinstance(field, RasterField)
    workspace = build_workspace(config, field, frame)
    # A point inside the WGS84 fence is free water; one outside the fence (but on the raster's water) is not.
    centre_x, centre_y = frame.to_local(-32.0065, 115.8105)
    assert workspace.is_free((float(centre_x[()]), float(centre_y[()])))
    out_x, out_y = frame.to_local(-32.0120, 115.8105)
    assert np.isfinite(field.sample(np.array([[float(out_x), float(out_y)]])))[0]
    assert not workspace.is_free((float(out_x), float(out_y)))
    # The raster's value at a known MGA easting/northing is found at that place in the local frame.
    with np.load(shared_data / SWAN) as data:
        row, col = 300, 350
        expected = float(data["z"][row, col])
        x, y = frame.to_local_from(
            parse_crs("EPSG:28350", "test"), data["easting"][col], data["northing"][row]
        )
    assert float(field.sample(np.array([[float(x), float(y)]]))[0]) == pytest.approx(expected, abs=0.15)

    # Learn a map from samples of the field inside the fence, then write the survey files.
    rng = np.random.default_rng(0)
    points = workspace.sample_free(rng, 400)
    values = field.sample(points)
    keep = np.isfinite(values)
    regressor = build_regressor(config.gp)
    regressor.update(points[keep], values[keep])
    recorder = SurveyRecorder(tmp_path / "state", frame)
    for k, ((px, py), value) in enumerate(zip(points[keep], values[keep], strict=True)):
        recorder.sample(1.7e9 + k, float(px), float(py), float(value), 3)
        recorder.position(1.7e9 + k, float(px), float(py))
    recorder.planned(1.7e9, points[:5], {"planner": "rrtstar"})
    x0, y0, x1, y1 = workspace.free_region.bounds
    metadata = MapMetadata(quantity="elevation", units="m")
    files = recorder.finish(
        regressor.predict, workspace.points_free, (x0, y0, x1 - x0, y1 - y0), metadata, 10.0
    )
    with rasterio.open(files.geotiff) as dataset:
        assert dataset.crs.to_epsg() == 28350
        east, north = frame.to_output(centre_x, centre_y)
        (mean,) = next(dataset.sample([(float(east), float(north))], indexes=1, masked=True))
        truth = float(field.sample(np.array([[float(centre_x), float(centre_y)]]))[0])
        assert float(mean) == pytest.approx(truth, abs=1.0)  # a 400-sample map of 2 m-deep relief
        band = dataset.read(1, masked=True)
        assert band.mask.any()  # outside the fence is nodata
        assert (~band.mask).sum() > 100
    with xr.open_dataset(files.netcdf, engine="h5netcdf") as ds:
        assert ds.sizes["sample"] == int(keep.sum())
        assert float(ds["lat"].min()) > -32.02
        assert float(ds["lon"].where(np.isfinite(ds["mean"])).max()) < 115.8151
        assert float(ds["lon"].where(np.isfinite(ds["mean"])).min()) > 115.8059


def test_world_bad_fence_is_a_config_error_naming_the_key(tmp_path: Path) -> None:
    """A self-intersecting WGS84 fence stops the mission build with one line naming the key and feature."""
    bowtie = [[115.80, -32.00], [115.81, -31.99], [115.81, -32.00], [115.80, -31.99]]
    path = _fence(tmp_path / "bowtie.geojson", bowtie)
    config = load_config(overrides=[f'workspace.obstacles_geojson="{path}"'], environ={})
    frame = build_frame(config)
    with pytest.raises(
        ConfigError,
        match=r"^workspace\.obstacles_geojson: bowtie\.geojson feature 0 \('survey'\): invalid geometry",
    ) as info:
        build_workspace(config, build_field(config.field, frame), frame)
    assert "\n" not in str(info.value)
    raster_without_crs = tmp_path / "plain.npz"
    np.savez(raster_without_crs, x=np.arange(4.0), y=np.arange(3.0), z=np.zeros((3, 4)))
    config = load_config(overrides=['field.kind="raster"', f'field.path="{raster_without_crs}"'], environ={})
    with pytest.raises(ConfigError, match=r"^field\.crs: .*names no CRS"):
        build_field(config.field, build_frame(config))


def test_world_one_origin_for_link_sitl_and_frame() -> None:
    """A configured [frame] origin becomes the link's and the SITL's; unset, the SITL's home is it."""
    config = load_config(overrides=["frame.origin_lat_deg=-31.95", "frame.origin_lon_deg=115.86"], environ={})
    frame = build_frame(config)
    aligned = align_origins(config, frame)
    assert (aligned.link.origin_lat_deg, aligned.link.origin_lon_deg) == (-31.95, 115.86)
    assert (aligned.sitl.origin_lat_deg, aligned.sitl.origin_lon_deg) == (-31.95, 115.86)
    assert build_frame(aligned) == frame
    default = load_config(environ={})
    home = build_frame(default)
    assert (home.origin_lat_deg, home.origin_lon_deg) == (
        default.sitl.origin_lat_deg,
        default.sitl.origin_lon_deg,
    )
    assert align_origins(default, home) == default
