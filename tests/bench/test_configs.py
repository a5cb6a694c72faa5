"""The bench configs as the bench builds them: the raster placed by its CRS in the mission frame, the
link's origin the SITL's, the start on free water, and on the shoreline variant the land cells the
obstacle."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from missiond.bench.runner import BenchJob, world_of
from missiond.field.types import grid_points

REPO = Path(__file__).resolve().parents[2]
CONFIGS = sorted((REPO / "configs").glob("bench-*.toml"))


def job(path: Path) -> BenchJob:
    return BenchJob(str(path), (), str(REPO / "runs" / "unused"))


def test_every_bench_config_is_found() -> None:
    """The three configs the README names are there."""
    assert [p.name for p in CONFIGS] == ["bench-swan-shore.toml", "bench-swan.toml", "bench-synthetic.toml"]


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.stem)
def test_start_is_on_free_water_with_one_origin(path: Path) -> None:
    """The SITL starts on free water of the field, and the link converts fixes with the SITL's origin."""
    config = job(path).config()
    world = world_of(job(path))
    start = (config.sitl.start_x_m, config.sitl.start_y_m)
    assert world.workspace.is_free(start)
    assert np.isfinite(world.field.sample(np.array([start]))).all()
    assert (config.link.origin_lat_deg, config.link.origin_lon_deg) == (
        config.sitl.origin_lat_deg,
        config.sitl.origin_lon_deg,
    )
    assert len(world.evaluator.points) > 0.5 * 100 * 100 * world.workspace.free_area_m2 / (
        world.field.bounds_m[2] * world.field.bounds_m[3]
    )


def test_shore_variant_has_land_as_its_obstacle() -> None:
    """On bench-swan-shore a fifth or more of the window is land, and no land cell is free."""
    world = world_of(job(REPO / "configs" / "bench-swan-shore.toml"))
    _, _, points = grid_points(world.field.bounds_m, 120, 120)
    land = ~np.isfinite(np.asarray(world.field.sample(points), dtype=np.float64))
    assert 0.2 < land.mean() < 0.5
    assert not world.workspace.points_free(points[land]).any()
    assert world.workspace.points_free(points[~land]).mean() > 0.8
