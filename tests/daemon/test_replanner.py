"""The replanner alone: a real RRT* on a small workspace and a flat belief, on a lockstep clock.

The first tests use a stand-in for the follower (what the replanner reads of it: progress, state, the
link's mode; what it writes: the path), so the test says where the boat is along its route; the last
drives the real `PathFollower` over the in-process lockstep SITL (`missiond.bench.lockstep`).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
import threading
from collections.abc import AsyncIterator, Awaitable
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any, cast

import numpy as np
import pytest
from numpy.typing import NDArray

from missiond.bench.lockstep import Lockstep
from missiond.clock import LockstepClock
from missiond.config import MissionConfig, load_config
from missiond.field import SyntheticField
from missiond.mission.replanner import DEADLINE_POLL_S, POLL_S, Replanner
from missiond.mission.status import MissionStatus
from missiond.planning import Route, Workspace
from missiond.planning.flat_belief import FlatBelief
from missiond.planning.planner_options import PlannerOptions
from missiond.planning.protocol import Belief, Planner, PointLike
from missiond.planning.registry import build_planner
from missiond.ports import free_udp_port
from missiond.sitl import SitlServer, SitlSimulator
from missiond.vehicle.adapter import FollowerProgress, FollowerState, PathFollower
from missiond.vehicle.link import MavlinkLink
from missiond.vehicle.options import LinkOptions
from tests.daemon.support import eventually

WORKSPACE = Workspace(bounds_m=(0.0, 0.0, 100.0, 100.0), obstacles=[], clearance_m=1.0)
PLANNER = PlannerOptions(kind="rrtstar", n_max=80, decision_radius_m=20.0, seed=3)
"""A small RRT*: a plan takes milliseconds."""
FRACTION = 0.7
BUDGET_M = 500.0
WAIT_S = 60.0
"""Wall seconds only a bug would exceed (a small RRT* plans in well under one)."""


async def settle() -> None:
    """Let every task that is ready run (no wall-time wait)."""
    for _ in range(10):
        await asyncio.sleep(0)


class StandInFollower:
    """Where the boat is along the route it was given: the test moves it; `set_path` as the follower's."""

    def __init__(self, clock: LockstepClock) -> None:
        self.clock = clock
        self.state: FollowerState = "following"
        self.link = SimpleNamespace(status=SimpleNamespace(mode="GUIDED", armed=True))
        self.route: NDArray[np.float64] = np.empty((0, 2))
        self.along_m = 0.0
        self.paths: list[NDArray[np.float64]] = []
        self.on_first_segment: list[bool] = []

    def _cumulative_m(self) -> NDArray[np.float64]:
        steps = np.linalg.norm(np.diff(self.route, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(steps)])

    @property
    def waypoint_index(self) -> int:
        """The waypoint the boat heads for (the end of the segment it is on)."""
        index = int(np.searchsorted(self._cumulative_m(), self.along_m, side="right"))
        return min(max(index, 1), len(self.route) - 1)

    @property
    def remaining_m(self) -> float:
        return float(self._cumulative_m()[-1] - self.along_m)

    def position(self) -> NDArray[np.float64]:
        cumulative = self._cumulative_m()
        return np.array([np.interp(self.along_m, cumulative, self.route[:, k]) for k in (0, 1)])

    @property
    def progress(self) -> FollowerProgress:
        return FollowerProgress(
            self.state,
            True,
            len(self.paths),
            self.waypoint_index,
            len(self.route),
            self.along_m,
            self.remaining_m,
            0.0,
            0.0,
            0.0,
            self.clock.now_s(),
        )

    def set_path(self, waypoints: list[list[float]], *, on_first_segment: bool = False) -> None:
        """A spliced route starts with the segment the boat is on: the boat keeps its place on it."""
        self.on_first_segment.append(on_first_segment)
        route = np.asarray(waypoints, dtype=np.float64)
        self.along_m = float(np.linalg.norm(self.position() - route[0])) if len(self.route) else 0.0
        self.route = route
        self.paths.append(route)
        if self.state == "done" and self.remaining_m > 0.0:
            self.state = "following"

    def drive_to(self, remaining_m: float) -> None:
        """The boat moves on until `remaining_m` of its route is left."""
        self.along_m = float(self._cumulative_m()[-1] - remaining_m)

    def finish(self) -> None:
        """The boat reaches its route's end and holds there (GUIDED)."""
        self.drive_to(0.0)
        self.state = "done"


@dataclass
class Asked:
    """One call of the planner: the follower's state and route left then, and where it planned from."""

    state: FollowerState
    remaining_m: float
    start: NDArray[np.float64]


@dataclass
class GatedPlanner:
    """The real planner behind a gate the test may hold shut (a plan that takes its time)."""

    planner: Planner
    follower: StandInFollower
    gate: threading.Event = field(default_factory=threading.Event)
    asked: list[Asked] = field(default_factory=list)

    def plan(self, start: PointLike, belief: Belief, budget_m: float) -> Route:
        progress = self.follower.progress
        self.asked.append(Asked(progress.state, progress.remaining_m, np.array(start, dtype=np.float64)))
        assert self.gate.wait(WAIT_S), "the test never opened the gate"
        return self.planner.plan(start, belief, budget_m)

    def reset(self) -> None:
        self.planner.reset()


class WatchedClock:
    """The replanner's view of a lockstep clock: the same time, and each of its sleeps remembered."""

    def __init__(self, clock: LockstepClock) -> None:
        self.clock = clock
        self.sleeps: list[tuple[float, float]] = []
        """(the mission time it was asked at, its length)"""

    def now_s(self) -> float:
        return self.clock.now_s()

    def sleep(self, duration_s: float) -> Awaitable[None]:
        self.sleeps.append((self.now_s(), duration_s))
        return self.clock.sleep(duration_s)

    def asleep(self, every_s: float = POLL_S) -> bool:
        """The loop that sleeps `every_s` sleeps until later: its look (and any plan it asked for) is done."""
        t_s, slept_s = next((s for s in reversed(self.sleeps) if s[1] == every_s), (-math.inf, every_s))
        return t_s + slept_s > self.now_s()


@dataclass
class Rig:
    """A running replanner and its parts; `routes` are the (plan, whole route) pairs it reported."""

    replanner: Replanner
    planner: GatedPlanner
    follower: StandInFollower
    clock: LockstepClock
    watched: WatchedClock
    status: MissionStatus
    initial: Route
    routes: list[tuple[Route, NDArray[np.float64]]]

    async def advance(self, seconds: float) -> None:
        """Mission time moves on; what it wakes runs."""
        self.clock.advance(seconds)
        await settle()

    async def poll(self, every_s: float = POLL_S) -> None:
        """One look of the loop that looks every `every_s`, done: it is asleep again, from now.

        The planning loop sleeps again only once a plan it asked for is spliced or dropped, so a plan
        wrongly asked for here is in `planner.asked` by the time this returns.
        """
        await self.advance(every_s)
        await eventually(f"the {every_s} s loop asleep again", lambda: self.watched.asleep(every_s))


@contextlib.asynccontextmanager
async def replanning(*, gate_open: bool = True) -> AsyncIterator[Rig]:
    """A replanner running on the initial survey route (a real RRT* plan on the flat belief)."""
    clock = LockstepClock()
    watched = WatchedClock(clock)
    status = MissionStatus("usv1")
    rrt = build_planner(PLANNER, WORKSPACE)
    follower = StandInFollower(clock)
    planner = GatedPlanner(rrt, follower)
    if gate_open:
        planner.gate.set()
    routes: list[tuple[Route, NDArray[np.float64]]] = []
    replanner = Replanner(
        planner,
        cast(Any, follower),
        watched,
        status,
        belief=FlatBelief,
        replan_at_fraction=FRACTION,
        budget_m=BUDGET_M,
        on_route=lambda route, whole: routes.append((route, whole)),
    )
    initial = rrt.plan(np.array([30.0, 50.0]), FlatBelief(), 40.0)
    assert initial.length_m > 10.0
    replanner.set_initial(initial)
    follower.set_path(initial.waypoints.tolist())
    task = asyncio.create_task(replanner.run())
    await settle()
    try:
        yield Rig(replanner, planner, follower, clock, watched, status, initial, routes)
    finally:
        planner.gate.set()
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


def due_left_m(plan_m: float) -> float:
    """The route left at which the replan fraction of a `plan_m` plan is driven."""
    return (1.0 - FRACTION) * plan_m


async def test_a_plan_is_asked_at_the_due_fraction_and_spliced_onto_the_route() -> None:
    """Before the fraction no plan; at it, one plan from the route's end, spliced from the boat's segment."""
    async with replanning() as rig:
        first_m = rig.initial.length_m
        rig.follower.drive_to(due_left_m(first_m) + 2.0)
        await rig.poll()
        assert rig.planner.asked == []
        rig.follower.drive_to(due_left_m(first_m) - 0.5)
        await rig.poll()
        await eventually("the spliced route", lambda: len(rig.routes) == 2)
        [asked] = rig.planner.asked
        assert asked.remaining_m <= due_left_m(first_m)
        np.testing.assert_array_equal(asked.start, rig.initial.waypoints[-1])

        plan, whole = rig.routes[1]
        assert not plan.is_empty
        np.testing.assert_array_equal(rig.follower.paths[-1], whole)
        assert rig.follower.on_first_segment[-1], "followed on from the boat's segment, not the nearest"
        np.testing.assert_array_equal(whole[-len(plan.waypoints) :], plan.waypoints)
        segment = rig.initial.waypoints[asked_index(rig) - 1 :]
        np.testing.assert_array_equal(whole[: len(segment)], segment)
        np.testing.assert_array_equal(rig.replanner.route, whole)
        assert rig.status.replans == 1
        assert rig.status.missed_replan_deadlines == 0
        assert rig.status.planned_m == first_m + plan.length_m


def asked_index(rig: Rig) -> int:
    """The waypoint the boat headed for on the initial route when the plan was spliced."""
    along_m = rig.initial.length_m - rig.planner.asked[0].remaining_m
    steps = np.linalg.norm(np.diff(rig.initial.waypoints, axis=0), axis=1)
    cumulative = np.concatenate([[0.0], np.cumsum(steps)])
    return min(max(int(np.searchsorted(cumulative, along_m, side="right")), 1), len(cumulative) - 1)


async def test_a_plan_not_ready_when_the_route_ends_counts_one_missed_deadline() -> None:
    """The boat reaches its route's end while the planner works: one missed deadline, then the splice."""
    async with replanning(gate_open=False) as rig:
        rig.follower.drive_to(due_left_m(rig.initial.length_m) - 0.5)
        await rig.advance(POLL_S)  # the planning loop waits for the plan now: it will not sleep again yet
        await eventually("the plan asked for", lambda: len(rig.planner.asked) == 1)
        rig.follower.finish()
        await rig.poll(DEADLINE_POLL_S)
        assert rig.status.missed_replan_deadlines == 1
        await rig.poll(DEADLINE_POLL_S)
        assert rig.status.missed_replan_deadlines == 1  # once per route: the boat holds at its end
        rig.planner.gate.set()
        await eventually("the late plan spliced", lambda: len(rig.routes) == 2)
        assert rig.follower.state == "following"
        assert (rig.status.replans, rig.status.missed_replan_deadlines) == (1, 1)


async def test_an_overridden_boat_gets_no_plan() -> None:
    """Taken over while a plan is made, the plan is dropped; while overridden, none is asked for."""
    async with replanning(gate_open=False) as rig:
        rig.follower.drive_to(due_left_m(rig.initial.length_m) - 0.5)
        await rig.advance(POLL_S)  # the planning loop waits for the plan now: it will not sleep again yet
        await eventually("the plan asked for", lambda: len(rig.planner.asked) == 1)
        rig.follower.state = "overridden"
        rig.follower.link.status = SimpleNamespace(mode="MANUAL", armed=True)
        rig.planner.gate.set()
        await eventually("the plan made", lambda: not math.isnan(rig.status.last_replan_seconds))
        for _ in range(5):
            await rig.poll()
        rig.follower.finish()
        rig.follower.state = "overridden"
        for _ in range(5):
            await rig.poll()
        assert len(rig.planner.asked) == 1
        assert len(rig.follower.paths) == 1
        assert len(rig.routes) == 1
        assert rig.status.replans == 0


@pytest.mark.network  # the SITL talks MAVLink over loopback UDP
async def test_with_the_real_follower_on_a_lockstep_sitl_the_route_never_runs_out() -> None:
    """The follower drives each spliced plan; the next comes at the fraction, and no deadline is missed."""
    config = load_config(None)
    port = free_udp_port()
    link_options = dataclasses.replace(config.link, url=f"udpin:127.0.0.1:{port}", allow_arm=True)
    clock, status = LockstepClock(), MissionStatus("usv1")
    planner = build_planner(PLANNER, WORKSPACE)
    routes: list[NDArray[np.float64]] = []
    sim = SitlSimulator(config.sitl, config.vessel, SyntheticField())
    async with SitlServer(sim, f"udpout:127.0.0.1:{port}") as server:
        step = Lockstep(clock, server, 0.2)  # the follower's setpoint period
        stack = contextlib.AsyncExitStack()
        try:
            await _fly_three_plans(step, clock, stack, link_options, config, planner, status, routes)
        finally:
            await step.until(stack.aclose())  # the follower's HOLD waits for its ACK in lockstep time


async def _fly_three_plans(
    step: Lockstep,
    clock: LockstepClock,
    stack: contextlib.AsyncExitStack,
    link_options: LinkOptions,
    config: MissionConfig,
    planner: Planner,
    status: MissionStatus,
    routes: list[NDArray[np.float64]],
) -> None:
    """Connect, start on a first plan, and tick until three more are spliced; the checks at the end."""
    link = MavlinkLink(link_options, clock)
    entering = asyncio.ensure_future(stack.enter_async_context(link))
    await eventually("the link's socket open", lambda: link.transport.is_open or entering.done())
    await step.until(entering)
    follower = await step.until(stack.enter_async_context(PathFollower(link, config.guidance, clock)))
    fix = await step.until(anext(aiter(link.positions())))
    watched = WatchedClock(clock)
    replanner = Replanner(
        planner,
        follower,
        watched,
        status,
        belief=FlatBelief,
        replan_at_fraction=FRACTION,
        budget_m=BUDGET_M,
        on_route=lambda route, whole: routes.append(whole),
        speed_mps=config.guidance.cruise_speed_mps,
    )
    initial = planner.plan(WORKSPACE.nearest_free_point(fix.xy), FlatBelief(), 30.0)
    replanner.set_initial(initial)
    await step.until(follower.start(initial.waypoints.tolist()))
    task = asyncio.create_task(replanner.run())
    try:
        while status.replans < 3:
            assert clock.now_s() < 600.0, f"three plans not spliced in 600 s of mission time: {status}"
            await step.tick()
            # the clock stands still while the planner works (the bench's lockstep): wait for it
            await eventually("the replanner's look done", watched.asleep)
            assert follower.state == "following"  # the route never ran out
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
    assert status.missed_replan_deadlines == 0
    assert status.replans_failed == 0
    np.testing.assert_array_equal(follower.guidance.waypoints, routes[-1])
    assert follower.progress.path_version == 4  # the survey and three spliced plans
    assert follower.progress.travelled_m > initial.length_m
