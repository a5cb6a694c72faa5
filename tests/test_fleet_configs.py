"""The fleet's example configs: two boats of one mission that can run side by side on one router."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from missiond.bus.router import check_endpoint
from missiond.config import MissionConfig, load_config

FLEET = ("fleet-usv1.toml", "fleet-usv2.toml")


@pytest.fixture
def boats(repo_root: Path) -> list[MissionConfig]:
    """Both fleet configs, loaded and validated without the environment."""
    return [load_config(repo_root / "configs" / name, environ={}) for name in FLEET]


def test_fleet_configs_are_clients_of_one_loopback_router(boats: list[MissionConfig]) -> None:
    """Each boat is a zenoh client of the same loopback router and listens on nothing itself."""
    for config in boats:
        assert config.zenoh.mode == "client"
        assert config.zenoh.listen == []
        assert all(check_endpoint(endpoint) for endpoint in config.zenoh.connect)
    assert boats[0].zenoh.connect == boats[1].zenoh.connect
    assert len({c.fleet.prefix(c.zenoh.key_prefix) for c in boats}) == 1


def test_fleet_configs_share_samples_and_routes(boats: list[MissionConfig]) -> None:
    """Both boats share their samples (one map) and their routes (plans that spread them)."""
    for config in boats:
        assert config.fleet.shares_samples
        assert config.fleet.shares_routes
    assert boats[0].fleet == boats[1].fleet


def test_fleet_configs_are_two_boats_of_one_mission(boats: list[MissionConfig]) -> None:
    """Vehicle ids, state dirs and ground-station ports differ; the field, area and clock are one."""
    first, second = boats
    assert first.mission.vehicle_id != second.mission.vehicle_id
    assert first.mission.state_dir != second.mission.state_dir
    assert first.gcs.url != second.gcs.url
    assert first.sitl.seed != second.sitl.seed
    assert (first.field, first.workspace, first.clock) == (second.field, second.workspace, second.clock)
    assert first.mission.duration_s == second.mission.duration_s


def test_fleet_configs_start_the_boats_apart(boats: list[MissionConfig]) -> None:
    """The boats start further apart than the separation they keep, inside the area."""
    first, second = boats
    apart_m = math.dist(
        (first.sitl.start_x_m, first.sitl.start_y_m), (second.sitl.start_x_m, second.sitl.start_y_m)
    )
    assert apart_m > first.fleet.separation_m
    width_m, height_m = first.field.size_m
    for config in boats:
        assert 0.0 <= config.sitl.start_x_m <= width_m
        assert 0.0 <= config.sitl.start_y_m <= height_m
