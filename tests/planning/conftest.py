"""Workspaces and paths to data shared by the planning tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from missiond.planning import Workspace

REPO_ROOT = Path(__file__).resolve().parents[2]
SWAN_NPZ = REPO_ROOT.parent / "shared" / "data" / "swan-sc2010" / "melville-2km-4m.npz"

SYNTHETIC_OBSTACLES = [
    [(20.0, 20.0), (40.0, 20.0), (40.0, 45.0)],
    [(60.0, 50.0), (80.0, 50.0), (80.0, 62.0), (60.0, 62.0)],
    [(15.0, 70.0), (30.0, 65.0), (35.0, 85.0), (20.0, 90.0)],
]


@pytest.fixture(scope="session")
def synthetic_ws() -> Workspace:
    """The paper-like 100 m x 100 m workspace with three obstacles and a 1 m clearance."""
    return Workspace(bounds_m=(0, 0, 100, 100), obstacles=SYNTHETIC_OBSTACLES, clearance_m=1.0)


@pytest.fixture(scope="session")
def swan_ws() -> Workspace:
    """The Swan River 2 km window with its shoreline as an obstacle and a 2 m clearance."""
    assert SWAN_NPZ.is_file(), f"{SWAN_NPZ} is missing: the Swan data must sit in ../shared/data"
    return Workspace.from_raster(SWAN_NPZ, clearance_m=2.0)
