"""The first route alone: a seeded random survey long enough for the first replan, or a resumed plan."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from missiond.mission.initial_survey import SurveyPlan, initial_route
from missiond.planning import PlanInfo, PlanningError, Route, Workspace
from missiond.planning.flat_belief import FlatBelief

WORKSPACE = Workspace(bounds_m=(0.0, 0.0, 200.0, 200.0), obstacles=[], clearance_m=1.0)
START = np.array([100.0, 100.0])
PLAN = SurveyPlan(initial_survey_s=20.0, update_period_s=30.0, cruise_speed_mps=1.5, seed=7)


class _Planner:
    def __init__(self, waypoints: NDArray[np.float64]) -> None:
        self.waypoints = waypoints
        self.calls: list[float] = []

    def plan(self, start: Any, belief: Any, budget_m: float) -> Route:
        self.calls.append(budget_m)
        return Route(self.waypoints, PlanInfo(planner="stub"))

    def reset(self) -> None:
        """Nothing to forget."""


def test_the_survey_lasts_two_update_periods_when_its_own_time_is_shorter() -> None:
    """20 s asked, 2 x 30 s needed, at 1.5 m/s: 90 m."""
    assert PLAN.length_m == pytest.approx(90.0)


def test_without_a_belief_the_route_is_a_seeded_random_survey_from_the_start() -> None:
    """The same seed gives the same survey; it starts at the start and is about the survey's length."""
    planner = _Planner(START.reshape(1, 2))
    first = initial_route(PLAN, WORKSPACE, planner, START, None, 500.0)
    again = initial_route(PLAN, WORKSPACE, planner, START, None, 500.0)
    np.testing.assert_array_equal(first.waypoints, again.waypoints)
    np.testing.assert_allclose(first.waypoints[0], START)
    assert first.length_m <= PLAN.length_m + 1e-6
    assert first.length_m > 0.5 * PLAN.length_m
    assert planner.calls == []


def test_a_resumed_belief_is_planned_on_with_the_budget_left() -> None:
    """The planner's route is taken as it is; an empty one falls back to the survey."""
    route = np.array([[100.0, 100.0], [120.0, 100.0]])
    planner = _Planner(route)
    chosen = initial_route(PLAN, WORKSPACE, planner, START, FlatBelief(), 321.0)
    np.testing.assert_array_equal(chosen.waypoints, route)
    assert planner.calls == [321.0]
    fallback = initial_route(PLAN, WORKSPACE, _Planner(START.reshape(1, 2)), START, FlatBelief(), 321.0)
    assert fallback.length_m > 0.0


def test_no_survey_from_a_start_inside_an_obstacle_is_a_planning_error() -> None:
    """A start the boat cannot leave is a `PlanningError` (the daemon fails the mission with it)."""
    island = [[(50.0, 50.0), (150.0, 50.0), (150.0, 150.0), (50.0, 150.0)]]
    walled = Workspace(bounds_m=(0.0, 0.0, 200.0, 200.0), obstacles=island, clearance_m=1.0)
    with pytest.raises(PlanningError, match=r"\(100.00, 100.00\)"):
        initial_route(PLAN, walled, _Planner(START.reshape(1, 2)), START, None, 100.0)


def test_the_flat_belief_is_equal_everywhere() -> None:
    """Zero mean and unit variance at every point asked."""
    mean, var = FlatBelief().predict(np.zeros((3, 2)))
    assert mean.tolist() == [0.0] * 3
    assert var.tolist() == [1.0] * 3
