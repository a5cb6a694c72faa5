"""The boat's pure parts alone: the mapped quantity's name and the geofence check of a real boat."""

from __future__ import annotations

import dataclasses
from typing import Literal

import pytest

from missiond.config import MissionConfig
from missiond.mission.boat import refuse_outside_fence, sensor_name
from missiond.mission.end_watch import MissionFailedError
from missiond.planning import Workspace

WORKSPACE = Workspace(bounds_m=(0.0, 0.0, 100.0, 100.0), obstacles=[], clearance_m=1.0)


def _config(vehicle: Literal["sitl", "mavlink"]) -> MissionConfig:
    base = MissionConfig()
    return dataclasses.replace(base, mission=dataclasses.replace(base.mission, vehicle=vehicle))


def test_the_simulated_sounder_maps_depth_and_a_real_boat_its_configured_sensor() -> None:
    """SITL with a depth sensor: `depth`; a MAVLink boat: `mission.sensor_name`."""
    sitl = _config("sitl")
    sounder = dataclasses.replace(sitl, sitl=dataclasses.replace(sitl.sitl, sensor_kind="depth"))
    assert sensor_name(sounder) == "depth"
    assert sensor_name(_config("mavlink")) == MissionConfig().mission.sensor_name


def test_a_real_boat_outside_its_fence_is_refused_and_our_sitl_never_is() -> None:
    """Outside the fence: `MissionFailedError` naming the position, for a MAVLink boat only."""
    with pytest.raises(MissionFailedError, match=r"\(500, 5\) m, outside the geofence"):
        refuse_outside_fence(_config("mavlink"), WORKSPACE, (500.0, 5.0))
    refuse_outside_fence(_config("mavlink"), WORKSPACE, (50.0, 50.0))
    refuse_outside_fence(_config("sitl"), WORKSPACE, (500.0, 5.0))
