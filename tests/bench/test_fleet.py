"""`missiond bench --fleet`: K boats in lockstep, one shared map, routes kept apart."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from missiond.bench.fleet import FleetJob, FleetSpec, fleet_grid, parse_sizes, run_one, summary
from missiond.cli import main

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "bench-synthetic.toml"
MISSION_S = 100.0


@pytest.fixture(scope="module")
def two_boats(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """Two coordinated boats with 100 s each on the synthetic field (written like a bench run)."""
    out = tmp_path_factory.mktemp("fleet")
    overrides = (f"mission.duration_s={MISSION_S}", f"mission.budget_m={MISSION_S}", "fleet.separation_m=8.0")
    job = FleetJob(str(CONFIG), overrides, str(out))
    return out, run_one(job, FleetSpec(2, "full", True, 0))


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_two_boats_finish_sample_and_share_one_map(two_boats: tuple[Path, dict[str, Any]]) -> None:
    """Both boats drive and sample for the whole mission; the map learned each boat's samples once."""
    out, record = two_boats
    assert record["boats"] == 2
    assert len(record["samples_each"]) == 2
    for samples, path_m in zip(record["samples_each"], record["path_length_m_each"], strict=True):
        assert samples > 0.8 * 5.0 * MISSION_S  # a 5 Hz sensor on each boat
        assert 0.5 * MISSION_S < path_m < 1.2 * MISSION_S  # 1 m/s
    assert record["samples_learned"] == sum(record["samples_each"])  # every sample, none twice
    assert record["replans"] >= 2
    assert math.isfinite(record["rmse"])  # the final map was scored
    assert json.loads((out / "runs" / f"{record['run_id']}.json").read_text())["rmse"] == record["rmse"]


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_planned_routes_keep_the_separation(two_boats: tuple[Path, dict[str, Any]]) -> None:
    """No planned route came within `fleet.separation_m` of the other boat's position or route."""
    _, record = two_boats
    assert record["separation_m"] == 8.0
    assert record["closest_route_m"] is not None
    if record["starts_in_zone"] == 0:  # a plan starting inside a zone may cross it to leave
        assert record["closest_route_m"] >= 8.0 - 1e-6
    assert record["closest_boats_m"] > 0.0
    assert sorted(record["regions_each"]) == [0, 1]  # each boat explores its own half first


def test_fleet_grid_rows_and_ids() -> None:
    """One boat first, then per fleet size the split, uncoordinated and full rows, with distinct ids."""
    specs = fleet_grid(2, (2, 3))
    assert len(specs) == 2 * 7
    assert specs[0] == FleetSpec(1, "alone", True, 0)
    assert len({s.run_id for s in specs}) == len(specs)
    assert parse_sizes("3,2,3") == (3, 2)
    with pytest.raises(ValueError, match="--fleet"):
        parse_sizes("1")


def test_fleet_bench_refuses_bad_sizes_before_any_run(tmp_path: Path) -> None:
    """`--fleet 1` is a usage error (exit 2), and nothing is run or written."""
    assert main(["bench", str(CONFIG), "--fleet", "1", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()


def test_summary_compares_each_row_with_one_boat() -> None:
    """The table gives each row's final RMSE and its ratio to the single boat of the same seed."""
    base = {"mission_s": 100.0, "path_length_m": 100.0, "closest_route_m": None, "closest_boats_m": None}
    alone = {**base, "boats": 1, "seed": 0, "method": "1 boat", "rmse": 2.0, "anytime_rmse": 4.0}
    pair = {
        **base, "boats": 2, "seed": 0, "method": "2 boats", "rmse": 1.0, "anytime_rmse": 3.0,
        "closest_route_m": 9.5, "closest_boats_m": 12.0,
    }  # fmt: skip
    table = summary([alone, pair], "t")
    assert "| 2 boats | 1 | 100 | 100 | 1.000 | 0.500 | 3.000 | 0.750 | 9.5 | 12.0 | 0 |" in table
