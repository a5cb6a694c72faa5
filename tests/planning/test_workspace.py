"""Workspace geometry: free region, exact segment checks, clearance, raster land, sampling, errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from shapely import union_all
from shapely.geometry import LineString, Point

from missiond.field import RasterField
from missiond.planning import PlanningError, Workspace
from tests.planning.conftest import SWAN_NPZ, SYNTHETIC_OBSTACLES


def test_segment_free_exact_against_triangle() -> None:
    """A segment through the obstacle collides, one that passes it with margin is free."""
    ws = Workspace(bounds_m=(0, 0, 100, 100), obstacles=[[(20, 20), (40, 20), (40, 45)]], clearance_m=1.0)
    assert ws.segment_free((5, 5), (90, 10))
    assert not ws.segment_free((30, 10), (30, 40))
    assert ws.segment_free((41.5, 30), (41.5, 40))  # 1.5 m from the edge x = 40: free
    assert not ws.segment_free((40.5, 30), (40.5, 40))  # 0.5 m from the edge: inside the margin


def test_segment_free_catches_a_thin_crossing_between_free_ends() -> None:
    """A segment whose ends are free but which clips a corner is rejected (no sampling gaps)."""
    ws = Workspace(bounds_m=(0, 0, 100, 100), obstacles=[[(50, 50), (51, 50), (51, 51), (50, 51)]])
    assert not ws.segment_free((0, 1.0), (100, 100.9))
    assert ws.segment_free((0, 0), (100, 48))


def test_clearance_is_never_short_at_rounded_corners() -> None:
    """Every boundary point of the free region is at least clearance_m from the obstacle."""
    square = [(40, 40), (60, 40), (60, 60), (40, 60)]
    ws = Workspace(bounds_m=(0, 0, 100, 100), obstacles=[square], clearance_m=3.0)
    hole = ws.free_region.interiors[0]
    d = [ws.obstacles.distance(Point(c)) for c in hole.coords]
    assert min(d) >= 3.0 - 1e-9


def test_backends_agree_and_raster_is_conservative(synthetic_ws: Workspace) -> None:
    """The STRtree check equals the prepared one; the raster check never calls a colliding segment free."""
    rng = np.random.default_rng(0)
    a = synthetic_ws.sample_free(rng, 3000)
    angle = rng.uniform(0, 2 * np.pi, a.shape[0])
    b = a + rng.uniform(0.5, 15.0, size=(a.shape[0], 1)) * np.column_stack([np.cos(angle), np.sin(angle)])
    exact = synthetic_ws.segments_free(a, b)
    tree = Workspace((0, 0, 100, 100), SYNTHETIC_OBSTACLES, 1.0, collision="strtree").segments_free(a, b)
    raster = Workspace((0, 0, 100, 100), SYNTHETIC_OBSTACLES, 1.0, collision="raster").segments_free(a, b)
    assert np.array_equal(exact, tree)
    assert not np.any(raster & ~exact)
    assert raster.mean() > 0.8 * exact.mean()


def test_start_in_obstacle_raises_with_nearest_free_point(synthetic_ws: Workspace) -> None:
    """A start inside an obstacle raises PlanningError naming it and offering a free point."""
    with pytest.raises(PlanningError, match="inside an obstacle") as info:
        synthetic_ws.check_start((35.0, 25.0))
    assert info.value.nearest_free_m is not None
    assert synthetic_ws.is_free(info.value.nearest_free_m)


def test_start_in_margin_and_outside_fence_raise(synthetic_ws: Workspace) -> None:
    """A start within the clearance or outside the geofence is refused with the right words."""
    with pytest.raises(PlanningError, match="clearance"):
        synthetic_ws.check_start((40.5, 30.0))
    with pytest.raises(PlanningError, match="outside the geofence"):
        synthetic_ws.check_start((-5.0, 30.0))
    with pytest.raises(PlanningError, match="finite"):
        synthetic_ws.check_start((float("nan"), 30.0))


def test_empty_free_space_raises() -> None:
    """Obstacles plus clearance covering the whole fence give a clear PlanningError."""
    with pytest.raises(PlanningError, match="no free space"):
        Workspace(bounds_m=(0, 0, 10, 10), obstacles=[[(-1, -1), (11, -1), (11, 11), (-1, 11)]])
    with pytest.raises(PlanningError, match="no free space"):
        Workspace(bounds_m=(0, 0, 10, 10), clearance_m=6.0)


def test_polygon_geofence_and_geojson_obstacles(tmp_path: Path) -> None:
    """A polygon geofence and obstacles from a GeoJSON FeatureCollection are honoured."""
    doc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {},
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [[[40, 10], [60, 10], [60, 30], [40, 30], [40, 10]]],
                },
            },
        ],
    }
    path = tmp_path / "obstacles.geojson"
    path.write_text(json.dumps(doc))
    ws = Workspace(bounds_m=[(0, 0), (100, 0), (50, 80)], obstacles=path, clearance_m=0.5)
    assert not ws.is_free((50, 20))
    assert not ws.is_free((10, 60))  # outside the triangle fence
    assert ws.is_free((20, 10))
    assert not ws.segment_free((20, 20), (80, 20))


def test_bad_geojson_raises(tmp_path: Path) -> None:
    """An unreadable GeoJSON file raises PlanningError, not a JSON error."""
    path = tmp_path / "broken.geojson"
    path.write_text("{not json")
    with pytest.raises(PlanningError, match="GeoJSON"):
        Workspace(bounds_m=(0, 0, 10, 10), obstacles=path)


def test_sample_free_uniform_in_disc(synthetic_ws: Workspace) -> None:
    """Samples are free, inside the requested disc, and reproducible for a seed."""
    pts = synthetic_ws.sample_free(np.random.default_rng(3), 500, center=(50, 50), radius_m=20)
    again = synthetic_ws.sample_free(np.random.default_rng(3), 500, center=(50, 50), radius_m=20)
    assert pts.shape == (500, 2)
    assert np.array_equal(pts, again)
    assert synthetic_ws.points_free(pts).all()
    assert np.all(np.linalg.norm(pts - 50.0, axis=1) <= 20.0)


def test_nearest_free_point_is_free_and_close(synthetic_ws: Workspace) -> None:
    """The nearest free point to a point in an obstacle is free and about the clearance away from it."""
    q = synthetic_ws.nearest_free_point((39.0, 30.0))
    assert synthetic_ws.is_free(q)
    assert abs(float(np.linalg.norm(q - np.array([40.0 + 1.0, 30.0])))) < 0.2


def test_reachable_from_selects_the_connected_part() -> None:
    """A wall splitting the fence gives two parts; sampling stays in the start's part."""
    ws = Workspace(bounds_m=(0, 0, 100, 100), obstacles=[[(48, -1), (52, -1), (52, 101), (48, 101)]])
    left = ws.reachable_from((10.0, 50.0))
    pts = left.sample_free(np.random.default_rng(0), 200)
    assert np.all(pts[:, 0] < 48.0)
    assert left.free_area_m2 == pytest.approx(48 * 100)


def test_from_raster_land_is_an_obstacle(swan_ws: Workspace) -> None:
    """NaN cells of the Swan raster are not free; water far from land is."""
    field = RasterField.from_npz(SWAN_NPZ)
    gx, gy = np.meshgrid(field.x_m, field.y_m)
    land = field.land_mask
    rng = np.random.default_rng(0)
    land_idx = rng.choice(np.flatnonzero(land), 300, replace=False)
    land_pts = np.column_stack([gx.ravel()[land_idx], gy.ravel()[land_idx]])
    assert not swan_ws.points_free(land_pts).any()
    water = swan_ws.sample_free(rng, 300)
    assert not np.isnan(field.sample(water)).any()


def test_from_raster_clearance_holds_against_land_cells(swan_ws: Workspace) -> None:
    """Free segments on the Swan workspace keep the 2 m clearance from every land cell."""
    field = RasterField.from_npz(SWAN_NPZ)
    rng = np.random.default_rng(1)
    a = swan_ws.sample_free(rng, 400)
    b = a + rng.normal(0.0, 30.0, a.shape)
    ok = swan_ws.segments_free(a, b)
    half = 0.5 * field.cell_m[0]
    land = field.land_mask
    gx, gy = np.meshgrid(field.x_m, field.y_m)
    cells = [
        Point(x, y).buffer(half, cap_style="square")
        for x, y in zip(gx[land][::7], gy[land][::7], strict=True)
    ]
    land_geom = union_all(cells)
    for k in np.flatnonzero(ok)[:100]:
        assert LineString([a[k], b[k]]).distance(land_geom) >= 2.0 - 1e-6
