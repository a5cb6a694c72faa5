"""The replanner: progress -> plan (off the loop, from the newest belief) -> route splice.

The planner runs in a thread on the newest posterior only (`Mapper.belief`), from the end of the route,
so the boat never stops to wait for it. When the boat has driven `replan_at_fraction` of the newest plan,
the next one is asked for; it is spliced onto the route from the segment the boat is on. A plan that is
not ready when the boat reaches the end of its route is a *missed deadline*: counted, never hidden (the
follower holds the boat at the end of its route until the plan comes). Those rules are the
`ReplanPolicy`'s (`missiond.mission.replan_policy`), which the benchmark's lockstep episode asks too.

In a fleet (`fleet`, a `FleetPeers`: `missiond.mission.fleet_routes.FleetListener`) each plan is made
around the other boats heard at that moment: asked on the loop, passed to the planner's `plan_among`.
The first plan first awaits `fleet.settled()` (bounded): the boats already there are heard by then.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Protocol, cast, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from missiond.clock import Clock
from missiond.mission.replan_policy import ReplanPolicy, splice_into
from missiond.mission.status import MissionStatus
from missiond.planning import PlanningError, Route
from missiond.planning.fleet import PeerRoute
from missiond.planning.protocol import Belief, Planner, PointLike
from missiond.vehicle.adapter import FollowerProgress, PathFollower

logger = logging.getLogger(__name__)

POLL_S = 0.5
"""Mission seconds between two looks at the boat's progress."""
DEADLINE_POLL_S = 0.2
LEAD_FACTOR = 3.0
"""Replan while the route left lasts this many times the slowest recent plan: at 50x a 60 m route is
1.2 wall seconds and one plan in a few takes twice the usual 0.4 s (a new posterior to restore, a core
shared with the worker); with a factor of two, one such plan in 200 still let the boat reach the end."""
MIN_LEAD_WALL_S = 1.0
"""...and never with less than this many wall seconds of route left: a GP worker restarting (a process
importing torch) starves the planner for most of a second on two shared cores, however fast the
recent plans were. At 20x that is 20 m of route, on a real boat 1 m."""


@runtime_checkable
class PeerPlanner(Protocol):
    """A planner that plans around other boats (`FleetPlanner`, `ProcessPlanner`)."""

    def plan_among(
        self, peers: Sequence[PeerRoute], start: PointLike, belief: Belief, budget_m: float
    ) -> Route:
        """A route from `start`, at most `budget_m` long, around `peers`."""
        ...


class FleetPeers(Protocol):
    """The other boats for each plan, and where a plan's figures among them go."""

    def peers(self) -> tuple[PeerRoute, ...]:
        """The boats to plan around now (called on the loop)."""
        ...

    async def settled(self) -> bool:
        """Wait (bounded) until the boats there now are heard; the first plan awaits it."""
        ...

    def planned(self, route: Route, start: NDArray[np.float64], peers: Sequence[PeerRoute]) -> None:
        """A plan made from `start` around `peers`."""
        ...


def lead_m(plan_wall_s: Sequence[float], clock_scale: float, speed_mps: float) -> float:
    """Metres the boat drives while the next plan may still be coming, plus one poll period."""
    wall_s = max(LEAD_FACTOR * max(plan_wall_s, default=0.0), MIN_LEAD_WALL_S)
    return (wall_s * clock_scale + POLL_S) * speed_mps


class Replanner:
    """Watches the follower and keeps its route extended; `route` is the route being driven.

    The decisions (when a plan is due, the splice, which route ends are missed deadlines) are the
    `ReplanPolicy`'s, the same the benchmark's lockstep episode asks; this adds the clock (polling in
    mission time), the planner in a thread, the lead its measured wall time asks for, and the operator
    (a boat paused or taken over while a plan was made is left alone).
    """

    def __init__(
        self,
        planner: Planner,
        follower: PathFollower,
        clock: Clock,
        status: MissionStatus,
        *,
        belief: Callable[[], Belief | None],
        replan_at_fraction: float,
        budget_m: float,
        on_route: Callable[[Route, NDArray[np.float64]], None],
        speed_mps: float = 1.0,
        clock_scale: float = 1.0,
        horizon_m: float = math.inf,
        margin_m: float = 0.0,
        fleet: FleetPeers | None = None,
    ) -> None:
        if fleet is not None and not isinstance(planner, PeerPlanner):
            raise TypeError(f"{type(planner).__name__} cannot plan around other boats (no plan_among)")
        self.planner = planner
        self.fleet = fleet
        self.follower = follower
        self.clock = clock
        self.status = status
        self.belief = belief
        self.budget_m = budget_m
        self.on_route = on_route
        self.policy = ReplanPolicy(
            replan_at_fraction, status, horizon_m=horizon_m, margin_m=margin_m, speed_mps=speed_mps
        )
        self.speed_mps = speed_mps
        self.clock_scale = clock_scale
        self._plan_wall_s: deque[float] = deque(maxlen=5)
        self._fleet_settled = False
        self._plan_began: float | None = None
        self._asked_with_m = math.nan
        self._last_outcome = "none asked yet"

    @property
    def route(self) -> NDArray[np.float64]:
        """The route being driven."""
        return self.policy.route

    def set_initial(self, route: Route) -> None:
        """The first route (the initial survey)."""
        self.on_route(route, self.policy.start(route))

    async def run(self) -> None:
        """Until cancelled: replan when due, and watch for the boat reaching the end of its route."""
        async with asyncio.TaskGroup() as group:
            group.create_task(self._deadlines(), name="replan deadlines")
            while True:
                await self.clock.sleep(POLL_S)
                if self._due(self.follower.progress):
                    await self.replan_once()

    async def _deadlines(self) -> None:
        while True:  # apart from the planning loop: a deadline passes while a plan is being made
            if self.policy.watch(self.follower.progress, self._budget_left_m()):
                logger.warning(
                    "replan deadline missed: the boat reached the end of its route and holds (%s)",
                    self._doing(),
                )
            await self.clock.sleep(DEADLINE_POLL_S)

    def _doing(self) -> str:
        """What the replanner is doing, for a missed deadline's warning: why the route ran out."""
        slowest = max(self._plan_wall_s, default=math.nan)
        recent = f"lead {self._lead_m():.1f} m, slowest of the recent plans {slowest:.2f} wall s"
        if self._plan_began is not None:
            flight = time.monotonic() - self._plan_began
            asked = f"asked with {self._asked_with_m:.1f} m of route left"
            return f"a plan in flight for {flight:.2f} wall s, {asked}; {recent}"
        if self.belief() is None:
            return "no plan asked: no posterior yet"
        return f"no plan in flight, the last: {self._last_outcome}; {recent}"

    def _budget_left_m(self) -> float:
        return self.budget_m - self.status.planned_m

    def _due(self, progress: FollowerProgress) -> bool:
        if self.belief() is None:
            return False  # the first plan waits for the first posterior
        return self.policy.due(progress, self._budget_left_m(), self._lead_m())

    def _lead_m(self) -> float:
        return lead_m(self._plan_wall_s, self.clock_scale, self.speed_mps)

    def _still_ours(self) -> bool:
        """The mission still has the boat: following, or done and held by our own HOLD.

        After the route ended, an operator's switch to another mode (or a disarm) means the boat is theirs.
        """
        state = self.follower.state
        if state == "following":
            return True
        status = self.follower.link.status
        return state == "done" and status is not None and status.mode in ("GUIDED", "HOLD") and status.armed

    async def replan_once(self) -> Route | None:
        """Plan from the route's end on the newest belief and splice it in; None when no plan came."""
        belief = self.belief()
        if belief is None or len(self.route) == 0:
            return None
        start = self.route[-1]
        budget_m = self._budget_left_m()
        if self.fleet is not None and not self._fleet_settled:
            self._fleet_settled = True  # only the first plan waits: later ones hear the boats live
            await self.fleet.settled()
        began = self._plan_began = time.monotonic()
        self._asked_with_m = self.follower.progress.remaining_m
        peers = self.fleet.peers() if self.fleet is not None else ()
        try:
            if self.fleet is None:
                route = await asyncio.to_thread(self.planner.plan, start, belief, budget_m)
            else:  # every plan among the boats heard now, none among them too (a boat dropped is gone)
                among = cast(PeerPlanner, self.planner).plan_among
                route = await asyncio.to_thread(among, peers, start, belief, budget_m)
        except PlanningError as exc:
            self.policy.failed()
            self._last_outcome = f"failed: {exc}"
            logger.warning("replan from %s failed: %s", start.tolist(), exc)
            return None
        finally:
            self._plan_began = None
        self._plan_wall_s.append(time.monotonic() - began)  # with the wait for the thread: what it costs
        self.status.last_replan_seconds = route.info.seconds
        if route.is_empty:
            self.policy.failed()
            self._last_outcome = f"no path: {route.info.reason}"
            logger.info("planner returned no path: %s", route.info.reason)
            return None
        if self.fleet is not None:
            self.fleet.planned(route, start, peers)
        if not self._still_ours():
            self._last_outcome = "made while the boat was not ours (paused or overridden)"
            return None  # paused or overridden while planning: never take control back with a plan
        self._last_outcome = f"{route.length_m:.0f} m in {self._plan_wall_s[-1]:.2f} wall s, spliced"
        whole = splice_into(self.policy, self.follower, route)
        self.on_route(route, whole)
        return route
