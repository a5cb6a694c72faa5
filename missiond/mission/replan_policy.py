"""When to replan, how a plan joins the route, which route ends are missed deadlines: pure and synchronous.

The daemon's `Replanner` (asyncio, the planner in a thread, on a real or scaled clock) and the
benchmark's lockstep `Episode` (the planner inline, the clock standing still while it works) ask this
one policy, so the mission the benchmark measures is the mission the daemon flies. What differs between
them is only what the clock makes differ:

- the lead: on a running clock the boat drives on while the planner works, so the daemon asks earlier by
  what recent plans cost (`missiond.mission.replanner.lead_m`); in lockstep a plan takes no mission time
  (lead 0);
- lateness: on a running clock a slow plan shows as the boat reaching its route's end (`watch`); in
  lockstep the clock stands still while the planner works, so a plan slower than the boat's time to the
  route's end is counted by `late` instead.

Example::

    policy = ReplanPolicy(0.7, ReplanCounts(), horizon_m=30.0, margin_m=replan_margin_m(guidance))
    policy.start(survey)
    if policy.due(follower.progress, budget_left_m):
        route = planner.plan(policy.route[-1], belief, budget_left_m)
        splice_into(policy, follower, route)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from missiond.planning import Route
from missiond.planning.splice import splice
from missiond.vehicle.adapter import FollowerProgress, PathFollower
from missiond.vehicle.options import GuidanceOptions

FloatArray = NDArray[np.float64]

MIN_PLAN_M = 1.0
"""No plan is asked for with this much budget or less: nothing worth driving fits in it."""


def replan_margin_m(guidance: GuidanceOptions) -> float:
    """The follower's switch radius and a second at cruise speed: the shortest plan it can drive.

    A plan is asked for with at least this much route left (a shorter one would count as reached before
    it is driven), and a route's end is a deadline only with more budget than this past it.
    """
    return guidance.switch_radius_m + guidance.cruise_speed_mps


def replan_due(
    remaining_m: float, newest_plan_m: float, replan_at_fraction: float, lead_m: float = 0.0
) -> bool:
    """True once the boat has driven `replan_at_fraction` of the newest plan, or has only `lead_m` left.

    `lead_m` is how far the boat drives while a plan is made (measured): on a slow or loaded computer the
    next plan is asked for earlier, so it is ready before the route ends.
    """
    return remaining_m <= max((1.0 - replan_at_fraction) * newest_plan_m, lead_m)


def deadline_counts(budget_after_route_m: float, margin_m: float) -> bool:
    """Whether the end of the boat's route is a replan deadline that can be missed.

    It is one only while the boat could still drive on after it: more budget left past the route's end
    than `margin_m`, the shortest plan the follower can drive. In the last seconds of a mission no plan
    could be driven, so a route ending there, or a plan finishing after it, misses nothing.
    """
    return budget_after_route_m > margin_m


class ReplanTally(Protocol):
    """Where the policy counts (the daemon's `MissionStatus` is one)."""

    replans: int
    replans_failed: int
    missed_replan_deadlines: int
    planned_m: float


@dataclass
class ReplanCounts:
    """A `ReplanTally` of its own (the benchmark's)."""

    replans: int = 0
    replans_failed: int = 0
    missed_replan_deadlines: int = 0
    planned_m: float = 0.0


class ReplanPolicy:
    """The route being driven, the newest plan's length, and the rules that extend the route.

    `horizon_m` caps the plan length the replan fraction is taken of (a long plan is replanned as early
    as one of the decision radius), `margin_m` is the least route left when a plan is asked for and the
    least budget past a route's end that makes it a deadline (the follower's switch radius and a second
    at cruise speed: a shorter plan would count as reached before it is driven).
    """

    def __init__(
        self,
        replan_at_fraction: float,
        tally: ReplanTally,
        *,
        horizon_m: float = math.inf,
        margin_m: float = 0.0,
        speed_mps: float = 1.0,
    ) -> None:
        self.replan_at_fraction = replan_at_fraction
        self.tally = tally
        self.horizon_m = horizon_m
        self.margin_m = margin_m
        self.speed_mps = speed_mps
        self.route: FloatArray = np.empty((0, 2))
        self.newest_plan_m = 0.0
        self._missed_this_route = False

    def start(self, route: Route) -> FloatArray:
        """The first route (the initial survey); the route to drive."""
        self.tally.planned_m += route.length_m
        return self._drive(np.asarray(route.waypoints, dtype=np.float64), route.length_m)

    def due(self, progress: FollowerProgress, budget_left_m: float, lead_m: float = 0.0) -> bool:
        """Whether to plan now: the boat is ours, a plan fits the budget, and the route is running out."""
        if progress.state not in ("following", "done") or budget_left_m <= MIN_PLAN_M:
            return False
        plan_m = min(self.newest_plan_m, self.horizon_m)
        return replan_due(progress.remaining_m, plan_m, self.replan_at_fraction, max(lead_m, self.margin_m))

    def watch(self, progress: FollowerProgress, budget_after_route_m: float) -> bool:
        """Count the boat reaching its route's end while a plan could still be driven; True as it does.

        Counted once per route: the boat holds at the end until a plan comes, which resets it.
        """
        if progress.state != "done" or self._missed_this_route:
            return False
        if not deadline_counts(budget_after_route_m, self.margin_m):
            return False
        self._missed_this_route = True
        self.tally.missed_replan_deadlines += 1
        return True

    def late(self, plan_s: float, remaining_m: float, budget_m: float) -> bool:
        """Lockstep: count a plan that took longer than the boat needs for `remaining_m`; True if counted.

        On a running clock the boat would have reached its route's end meanwhile (what `watch` counts).
        """
        if plan_s <= remaining_m / self.speed_mps or not deadline_counts(budget_m, self.margin_m):
            return False
        self.tally.missed_replan_deadlines += 1
        return True

    def failed(self) -> None:
        """A plan that failed or came back empty."""
        self.tally.replans_failed += 1

    def splice(self, plan: Route, waypoint_index: int) -> FloatArray:
        """Join `plan` (made from the route's end) onto the route from the boat's segment; the new route."""
        self._take(plan)
        self._missed_this_route = False
        return self._drive(splice(self.route, waypoint_index, plan.waypoints), plan.length_m)

    def restart(self, plan: Route) -> FloatArray:
        """Take `plan` (made from where the boat stands, stopped) as the whole route; the new route."""
        self._take(plan)
        return self._drive(np.asarray(plan.waypoints, dtype=np.float64), plan.length_m)

    def _take(self, plan: Route) -> None:
        self.tally.replans += 1
        self.tally.planned_m += plan.length_m

    def _drive(self, route: FloatArray, plan_m: float) -> FloatArray:
        self.route = route
        self.newest_plan_m = plan_m
        return route


def splice_into(policy: ReplanPolicy, follower: PathFollower, plan: Route) -> FloatArray:
    """Splice `plan` onto the route from the boat's segment and give the follower the result.

    The follower goes on along the spliced route's first segment, the boat's own: never from the
    segment nearest to the boat, which on a plan that turns back lies further on (the route between
    would be skipped, unsampled, and the route's end reached early).
    """
    whole = policy.splice(plan, follower.progress.waypoint_index)
    follower.set_path(whole.tolist(), on_first_segment=True)
    return whole
