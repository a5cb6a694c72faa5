"""The replan policy alone (the rules the daemon's replanner and the bench's lockstep episode share):
when a plan is due, the splice and its counts, and which route ends or slow plans are missed deadlines."""

from __future__ import annotations

import numpy as np
import pytest

from missiond.mission.replan_policy import ReplanCounts, ReplanPolicy
from missiond.planning import PlanInfo, Route
from missiond.vehicle.adapter import FollowerProgress, FollowerState

MARGIN_M = 3.5


def _progress(
    remaining_m: float, state: FollowerState = "following", waypoint_index: int = 1
) -> FollowerProgress:
    return FollowerProgress(state, True, 1, waypoint_index, 4, 0.0, remaining_m, 0.0, 0.0, 0.0, 0.0)


def _route(*points: tuple[float, float]) -> Route:
    return Route(np.array(points, dtype=np.float64), PlanInfo("test"))


def _policy(horizon_m: float = 30.0) -> tuple[ReplanPolicy, ReplanCounts]:
    counts = ReplanCounts()
    policy = ReplanPolicy(0.7, counts, horizon_m=horizon_m, margin_m=MARGIN_M, speed_mps=1.0)
    policy.start(_route((0.0, 0.0), (10.0, 0.0), (20.0, 0.0)))
    return policy, counts


def test_plan_is_due_at_the_fraction_of_the_newest_plan() -> None:
    """A 20 m plan at replan_at_fraction 0.7 asks for the next one with 6 m left, not before."""
    policy, counts = _policy()
    assert counts.planned_m == pytest.approx(20.0)
    assert not policy.due(_progress(6.01), budget_left_m=100.0)
    assert policy.due(_progress(6.0), budget_left_m=100.0)


def test_long_plans_are_replanned_as_early_as_one_of_the_horizon() -> None:
    """With a 10 m horizon, the 20 m plan is due at 0.3 x 10 m, but never with less than the margin."""
    policy, _ = _policy(horizon_m=10.0)
    assert not policy.due(_progress(5.0), budget_left_m=100.0)
    assert policy.due(_progress(MARGIN_M), budget_left_m=100.0)
    short, _ = _policy(horizon_m=1.0)
    assert short.due(_progress(MARGIN_M), budget_left_m=100.0)
    assert not short.due(_progress(MARGIN_M + 0.01), budget_left_m=100.0)


def test_a_measured_lead_asks_earlier() -> None:
    """The daemon's lead (metres driven while a plan is made) moves the trigger up."""
    policy, _ = _policy()
    assert not policy.due(_progress(15.0), budget_left_m=100.0)
    assert policy.due(_progress(15.0), budget_left_m=100.0, lead_m=15.0)


@pytest.mark.parametrize("state", ["idle", "paused", "overridden", "aborted"])
def test_no_plan_for_a_boat_that_is_not_ours_or_without_budget(state: FollowerState) -> None:
    """Paused, overridden or idle: never due; following with a metre of budget or less: not due."""
    policy, _ = _policy()
    assert not policy.due(_progress(0.0, state), budget_left_m=100.0)
    assert not policy.due(_progress(0.0), budget_left_m=1.0)
    assert policy.due(_progress(0.0, "done"), budget_left_m=1.01)


def test_splice_counts_the_plan_and_keeps_the_boats_segment() -> None:
    """The plan joins at the route's end; the route keeps the waypoint before the active one."""
    policy, counts = _policy()
    route = policy.splice(_route((20.0, 0.0), (20.0, 15.0)), waypoint_index=2)
    np.testing.assert_array_equal(route, [[10, 0], [20, 0], [20, 15]])
    np.testing.assert_array_equal(policy.route, route)
    assert (counts.replans, policy.newest_plan_m) == (1, 15.0)
    assert counts.planned_m == pytest.approx(35.0)
    restarted = policy.restart(_route((5.0, 5.0), (5.0, 9.0)))
    np.testing.assert_array_equal(restarted, [[5, 5], [5, 9]])
    assert (counts.replans, policy.newest_plan_m) == (2, 4.0)
    policy.failed()
    assert counts.replans_failed == 1


def test_route_end_is_missed_once_per_route_and_only_with_budget_past_it() -> None:
    """Reaching the end with more than the margin left counts once; a splice re-arms it."""
    policy, counts = _policy()
    assert not policy.watch(_progress(0.0, "done"), budget_after_route_m=MARGIN_M)
    assert not policy.watch(_progress(5.0), budget_after_route_m=100.0)
    assert policy.watch(_progress(0.0, "done"), budget_after_route_m=100.0)
    assert not policy.watch(_progress(0.0, "done"), budget_after_route_m=100.0)
    assert counts.missed_replan_deadlines == 1
    policy.splice(_route((20.0, 0.0), (30.0, 0.0)), waypoint_index=2)
    assert policy.watch(_progress(0.0, "done"), budget_after_route_m=100.0)
    assert counts.missed_replan_deadlines == 2


def test_lockstep_plan_slower_than_the_boat_is_late() -> None:
    """With the clock stopped while planning, a plan longer than the route left lasts is counted."""
    policy, counts = _policy()
    assert not policy.late(plan_s=4.0, remaining_m=5.0, budget_m=100.0)
    assert not policy.late(plan_s=6.0, remaining_m=5.0, budget_m=MARGIN_M)  # nothing could be driven
    assert policy.late(plan_s=6.0, remaining_m=5.0, budget_m=100.0)
    assert counts.missed_replan_deadlines == 1
