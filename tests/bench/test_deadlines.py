"""Missed replan deadlines: a route ending in the mission's last seconds, when no plan could be driven
any more, is not a miss; one ending with budget left is."""

from __future__ import annotations

import pytest

from missiond.config import load_config
from missiond.mission.replan_policy import deadline_counts, replan_margin_m
from missiond.vehicle.options import GuidanceOptions

from .test_bench_quick import CONFIG


def margin_m() -> float:
    """The episode's margin: the follower's switch radius and a second at cruise speed."""
    return replan_margin_m(load_config(CONFIG, []).guidance)


def test_route_end_in_the_last_seconds_is_not_a_miss() -> None:
    """With less budget past the route's end than the follower can drive, nothing was missed."""
    margin = margin_m()
    assert margin == pytest.approx(GuidanceOptions().switch_radius_m + 1.0)
    for left_m in (0.0, 1.0, 2.5, margin):
        assert not deadline_counts(left_m, margin), left_m


def test_route_end_with_budget_left_is_a_miss() -> None:
    """A route that ends while the boat could still drive a plan is a missed deadline."""
    margin = margin_m()
    for left_m in (margin + 0.01, 10.0, 500.0):
        assert deadline_counts(left_m, margin), left_m
