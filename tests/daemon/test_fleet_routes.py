"""The other boats' routes in the daemon: heard over a real zenoh router, trimmed, planned around, dropped.

The core (`FleetRoutes`) is asked directly first; then the adapter (`FleetListener`) on real zenoh
sessions, clients of an in-process router on a free loopback port, on a lockstep clock: a boat's loss is
an event (its session closed), its drop after `peer_timeout_s` an advance of the clock, never a wait.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
from collections.abc import AsyncIterator, Iterator
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import pytest

from missiond.bus import VehicleKeys, ZenohBus, ZenohOptions
from missiond.bus.client import format_fleet
from missiond.bus.router import Router
from missiond.clock import LockstepClock
from missiond.config import load_config
from missiond.gp import ExactGP
from missiond.mission.fleet_routes import (
    MAX_ROUTE_POINTS,
    FleetListener,
    FleetRoutes,
    parse_pose,
    route_to_come,
)
from missiond.mission.initial_survey import SurveyPlan, initial_route
from missiond.mission.mapper import Belief
from missiond.mission.planner_process import ProcessPlanner
from missiond.mission.replanner import Replanner
from missiond.mission.status import MissionStatus
from missiond.planning import InformativeRRTStar, PlanInfo, PlanningError, Route, RRTStarOptions, Workspace
from missiond.planning.fleet import CoordinationOptions, FleetPlanner, PeerRoute, min_separation_m
from missiond.ports import free_tcp_port
from missiond.vehicle.geodesy import LocalFrame
from tests.daemon.support import REPO_ROOT, eventually
from tests.daemon.test_replanner import StandInFollower

PREFIX = "fleet"
TIMEOUT_S = 10.0
SEPARATION_M = 10.0
WAIT_S = 30.0
"""Wall seconds only a failing test waits (a message crosses a loopback router in milliseconds)."""
FRAME = LocalFrame(-31.9775, 115.8735)
SOUTH_NORTH = [[50.0, 5.0], [50.0, 50.0], [50.0, 95.0]]
"""usv2's route: up the middle of the 100 m square."""


def _path(waypoints: list[list[float]]) -> bytes:
    return json.dumps({"waypoints": waypoints, "info": {"planner": "test", "x_star": [50.0, 95.0]}}).encode()


def _pose(x_m: float, y_m: float) -> bytes:
    lat, lon, _ = FRAME.to_geodetic(x_m, y_m)
    return json.dumps({"t_s": 0.0, "x_m": x_m, "y_m": y_m, "lat_deg": lat, "lon_deg": lon}).encode()


# -- the core -------------------------------------------------------------------------------------


def test_the_route_to_come_keeps_the_legs_before_a_later_leg_that_turns_back_past_the_boat() -> None:
    """A plan turning back passes nearer the boat further on: the legs before it are still to come.

    The follower drives a spliced route from its first segment, so the route to come starts on the
    boat's own leg, not on the globally nearest one (which would hide 28 m of route from the planner).
    """
    route = np.array([[0.0, 0.0], [0.0, 20.0], [10.0, 20.0], [10.0, 10.5], [1.0, 10.5]])
    to_come, segment = route_to_come(route, (1.5, 10.0), 0)
    assert segment == 0
    np.testing.assert_allclose(to_come, [[0.0, 10.0], *route[1:]])


def test_the_route_to_come_starts_where_the_boat_is_and_never_goes_back() -> None:
    """Trimmed at the boat's foot on its segment; a route crossing itself is not cut at the older leg."""
    route = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [5.0, -5.0]])
    to_come, segment = route_to_come(route, (4.0, 1.0), 0)
    assert segment == 0
    np.testing.assert_allclose(to_come, [[4.0, 0.0], [10.0, 0.0], [10.0, 10.0], [5.0, -5.0]])
    # Later on the last leg, near where it crosses the first: still on the last leg.
    to_come, segment = route_to_come(route, (6.0, -1.5), 2)
    assert segment == 2
    assert to_come.shape == (2, 2)
    np.testing.assert_allclose(to_come[-1], [5.0, -5.0])


def test_bad_payloads_are_rejected_with_a_reason_and_counted() -> None:
    """Each malformed route or pose is refused under its reason; none reaches the plan or raises."""
    routes = FleetRoutes("usv1", TIMEOUT_S, FRAME)
    routes.liveliness("usv2", True, 0.0)
    bad_routes = [
        b"\xff not json",
        b"[1, 2]",
        json.dumps({"waypoints": [[0.0, float("nan")]]}).encode(),
        json.dumps({"waypoints": []}).encode(),
        json.dumps({"waypoints": [[1.0, 2.0, 3.0]]}).encode(),
        json.dumps({"waypoints": [[1.0, 2.0]] * (MAX_ROUTE_POINTS + 1)}).encode(),
    ]
    assert not any(routes.route("usv2", payload, 1.0) for payload in bad_routes)
    bad_poses = [json.dumps({"x_m": "east", "y_m": 1.0}).encode(), b'{"x_m": 1e300, "y_m": 0}']
    lat, lon, _ = FRAME.to_geodetic(500.0, 0.0)  # x, y of another frame's origin
    bad_poses.append(json.dumps({"x_m": 0.0, "y_m": 0.0, "lat_deg": lat, "lon_deg": lon}).encode())
    assert not any(routes.pose("usv2", payload, 1.0) for payload in bad_poses)
    assert dict(routes.rejected) == {
        "not_json": 1,
        "not_an_object": 1,
        "bad_waypoints": 3,
        "too_many_waypoints": 1,
        "bad_pose": 2,
        "other_frame": 1,
    }
    assert routes.current(1.0) == ()
    assert parse_pose(_pose(10.0, 20.0), FRAME) == pytest.approx((10.0, 20.0))


def test_a_flood_of_vehicle_ids_is_bounded_by_max_peers() -> None:
    """Past `max_peers` boats, a new id is refused (`too_many_peers`); the boats kept are still heard."""
    routes = FleetRoutes("usv1", TIMEOUT_S, max_peers=2)
    assert all(routes.liveliness(f"usv{i}", True, 0.0) for i in (2, 3))
    assert not routes.liveliness("usv4", True, 0.0)
    assert not routes.route("usv5", _path(SOUTH_NORTH), 0.0)
    assert routes.route("usv2", _path(SOUTH_NORTH), 0.0)
    assert set(routes.heard) == {"usv2", "usv3"}
    assert routes.rejected == {"too_many_peers": 2}
    assert [p.vehicle_id for p in routes.current(0.0)] == ["usv2"]


def test_a_lost_boat_stays_in_the_plan_until_the_timeout_and_a_late_pose_does_not_keep_it() -> None:
    """Lost at t: planned around until t + timeout, dropped then (counted); its token back brings it back."""
    routes = FleetRoutes("usv1", TIMEOUT_S)
    routes.liveliness("usv2", True, 0.0)
    assert routes.route("usv2", _path(SOUTH_NORTH), 0.0)
    assert routes.pose("usv2", _pose(50.0, 30.0), 1.0)
    [peer] = routes.current(1.0)
    np.testing.assert_allclose(peer.waypoints[0], [50.0, 30.0])  # trimmed: the part driven is gone
    assert peer.goal == (50.0, 95.0)
    routes.liveliness("usv2", False, 2.0)
    routes.pose("usv2", _pose(50.0, 31.0), 2.5)  # queued before the token went: must not revive it
    assert [p.vehicle_id for p in routes.current(2.0 + TIMEOUT_S - 0.1)] == ["usv2"]
    assert routes.current(2.0 + TIMEOUT_S) == ()
    assert routes.dropped == 1
    routes.liveliness("usv2", True, 20.0)
    routes.route("usv2", _path(SOUTH_NORTH), 20.0)
    assert [p.vehicle_id for p in routes.current(20.0)] == ["usv2"]


def test_status_fleet_prints_one_row_a_boat() -> None:
    """`missiond status --fleet`: a header, then each boat's row in vehicle order; unknown figures are '-'."""
    usv2 = {"vehicle_id": "usv2", "phase": "mapping", "travelled_m": 120.4, "fleet_rejected": {"bad_pose": 2}}
    usv1 = {
        "vehicle_id": "usv1",
        "phase": "paused",
        "fleet_peers": {"usv2": {"in_plan": True}, "usv3": {"in_plan": False}},
        "fleet_min_route_separation_m": 12.6,
        "fleet_starts_in_zone": 1,
    }
    header, first, second = format_fleet([usv2, usv1]).splitlines()
    assert header.split()[:2] == ["vehicle", "phase"]
    assert first.split() == ["usv1", "paused", "-", "-", "-", "-", "-", "1", "13", "1", "0"]
    assert second.split() == ["usv2", "mapping", "-", "-", "120", "-", "-", "0", "-", "-", "2"]


# -- over zenoh -------------------------------------------------------------------------------------


@pytest.fixture
def router() -> Iterator[str]:
    """A zenoh router on a free loopback port; its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    with Router([endpoint]):
        yield endpoint


def _client(endpoint: str) -> ZenohBus:
    return ZenohBus(ZenohOptions(mode="client", listen=[], connect=[endpoint], key_prefix=PREFIX))


@dataclass
class _Listening:
    listener: FleetListener
    clock: LockstepClock
    status: MissionStatus


@contextlib.asynccontextmanager
async def _listening(
    endpoint: str, vehicle: str = "usv1", own_keys: VehicleKeys | None = None
) -> AsyncIterator[_Listening]:
    """`vehicle`'s `FleetListener` (at 5, 5) on its own client session, running until the block ends."""
    clock, status = LockstepClock(), MissionStatus(vehicle)
    async with _client(endpoint) as bus:
        listener = FleetListener(
            bus,
            FleetRoutes(vehicle, TIMEOUT_S, FRAME),
            PREFIX,
            clock,
            status,
            separation_m=SEPARATION_M,
            own_xy=lambda: (5.0, 5.0),
            own_keys=own_keys,
        )
        task = asyncio.create_task(listener.run())
        try:
            yield _Listening(listener, clock, status)
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task


def _planner() -> FleetPlanner:
    ws = Workspace(bounds_m=(0, 0, 100, 100), clearance_m=1.0)
    options = RRTStarOptions(n_max=300, decision_radius_m=30.0, completion="x_star", seed=0)
    return FleetPlanner(InformativeRRTStar(ws, options), CoordinationOptions(separation_m=SEPARATION_M))


class _UnknownBeyond:
    """A map that knows everything but the area just east of usv2's route (a bump of variance there)."""

    def predict(self, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d2 = np.sum((np.asarray(xs).reshape(-1, 2) - [58.0, 45.0]) ** 2, axis=1)
        return np.zeros(d2.shape[0]), 0.01 + np.exp(-0.5 * d2 / 10.0**2)


@pytest.mark.network
async def test_a_peers_route_is_heard_and_the_next_plan_keeps_clear_of_it(router: str) -> None:
    """usv2's route and pose cross the router; a boat under another prefix is not heard; bad ones counted."""
    async with _listening(router) as here, _client(router) as there:
        there.declare_alive(f"{PREFIX}/usv2/alive")
        await _seen_alive(here.listener, "usv2")  # the listener's subscriptions are declared by then
        there.declare_alive("other/usv9/alive")  # another fleet, on the same router
        there.put("other/usv9/path", _path([[40.0, 5.0], [40.0, 95.0]]))
        there.put("other/usv9/pose", _pose(40.0, 5.0))
        there.put(f"{PREFIX}/usv1/path", _path([[0.0, 0.0], [1.0, 1.0]]))  # our own id: not a peer
        there.put(f"{PREFIX}/usv2/path", b"{not json")
        there.put(f"{PREFIX}/usv2/path", _path(SOUTH_NORTH))
        there.put(f"{PREFIX}/usv2/pose", _pose(50.0, 20.0))
        await eventually("usv2 heard at its pose", lambda: _at(here.listener, (50.0, 20.0)), timeout_s=WAIT_S)
        [peer] = here.listener.peers()  # usv9 published first, on the same session: never heard
        assert peer.vehicle_id == "usv2"
        np.testing.assert_allclose(peer.waypoints, [[50.0, 20.0], [50.0, 50.0], [50.0, 95.0]])
        here.listener.refresh_status()
        assert here.status.fleet_rejected == {"not_json": 1}
        row = here.status.fleet_peers["usv2"]
        assert row["alive"]
        assert row["silent_s"] == 0.0  # the lockstep clock has not moved
        assert row["in_plan"]
        assert row["route_to_come_m"] == pytest.approx(75.0)
        assert row["distance_m"] == pytest.approx(math.dist((5.0, 5.0), (50.0, 20.0)), abs=0.1)

        start = np.array([38.0, 40.0])  # 12 m west of usv2's route; what is unknown lies across it
        alone = _planner().plan(start, _UnknownBeyond(), 150.0)
        assert min_separation_m(alone.waypoints, peer) < SEPARATION_M  # alone, it would drive into usv2
        planner, peers = _planner(), here.listener.peers()
        route = planner.plan_among(peers, start, _UnknownBeyond(), 150.0)
        here.listener.planned(route, start, peers)
        assert route.waypoints.shape[0] > 1
        assert min_separation_m(route.waypoints, peer) >= SEPARATION_M - 0.5  # the zone's polygon
        assert here.status.fleet_plans_among_peers == 1
        assert here.status.fleet_starts_in_zone == 0
        assert here.status.fleet_min_route_separation_m == pytest.approx(
            min_separation_m(route.waypoints, peer)
        )


async def _seen_alive(listener: FleetListener, vehicle: str) -> None:
    """Wait until `listener` has seen `vehicle`'s token (history: however late it subscribed).

    Its `path` and `pose` subscriptions were declared before its liveliness one, on the same session,
    so a message put after this reaches it.
    """

    def alive() -> bool:
        boat = listener.routes.heard.get(vehicle)
        return boat is not None and boat.alive

    await eventually(f"{vehicle}'s token seen", alive, timeout_s=WAIT_S)


def _at(listener: FleetListener, xy: tuple[float, float]) -> bool:
    peers = listener.peers()
    return len(peers) == 1 and peers[0].position == pytest.approx(xy)


@pytest.mark.network
async def test_a_peer_that_disappears_is_dropped_after_peer_timeout_s(router: str) -> None:
    """usv2's session closes: still planned around until `peer_timeout_s` later, then dropped."""
    async with _listening(router) as here:
        async with _client(router) as there:
            there.declare_alive(f"{PREFIX}/usv2/alive")
            await _seen_alive(here.listener, "usv2")
            there.put(f"{PREFIX}/usv2/path", _path(SOUTH_NORTH))
            await eventually("usv2 heard", lambda: len(here.listener.peers()) == 1, timeout_s=WAIT_S)
        lost = here.listener.routes.heard["usv2"]
        await eventually("usv2's token gone", lambda: not lost.alive, timeout_s=WAIT_S)
        assert [p.vehicle_id for p in here.listener.peers()] == ["usv2"]  # within the grace
        here.clock.advance(TIMEOUT_S)
        assert here.listener.peers() == ()
        here.listener.refresh_status()
        assert here.status.fleet_peers_dropped == 1
        assert "usv2" not in here.status.fleet_peers


@pytest.mark.network
async def test_the_route_of_a_boat_already_under_way_is_asked_for(router: str) -> None:
    """A boat that published its route before we came is heard from its `path` queryable."""
    async with _client(router) as there:
        there.serve(f"{PREFIX}/usv2/path", lambda _: _path(SOUTH_NORTH))
        there.declare_alive(f"{PREFIX}/usv2/alive")
        async with _listening(router) as here:
            await eventually("usv2's route asked", lambda: len(here.listener.peers()) == 1, timeout_s=WAIT_S)
            [peer] = here.listener.peers()
            np.testing.assert_allclose(peer.waypoints, SOUTH_NORTH)


@pytest.mark.network
async def test_settled_waits_for_the_route_of_a_boat_already_there(router: str) -> None:
    """A boat under way (token and `path` queryable): `settled()` returns once its route is in the book."""
    async with _client(router) as there:
        there.serve(f"{PREFIX}/usv2/path", lambda _: _path(SOUTH_NORTH))
        there.declare_alive(f"{PREFIX}/usv2/alive")
        async with _listening(router) as here:
            assert await here.listener.settled(timeout_s=WAIT_S)
            [peer] = here.listener.peers()  # at once: no other wait between
            np.testing.assert_allclose(peer.waypoints, SOUTH_NORTH)
            assert await here.listener.settled(timeout_s=0.0)  # asked once: the first answer


@pytest.mark.network
async def test_settled_gives_up_on_a_boat_without_a_route_and_a_lone_boat_waits_for_nobody(
    router: str,
) -> None:
    """A token with no route yet: False after the bound (the plan goes on); nobody there: True."""
    async with _listening(router, "usv3") as lone:
        assert await lone.listener.settled(timeout_s=WAIT_S)  # no token but its own: nothing to wait for
    async with _client(router) as there:
        there.declare_alive(f"{PREFIX}/usv2/alive")
        async with _listening(router) as here:
            await _seen_alive(here.listener, "usv2")  # the router knows the token: the query sees it
            assert not await here.listener.settled(timeout_s=0.5)
            assert here.listener.peers() == ()
            there.put(f"{PREFIX}/usv2/path", _path(SOUTH_NORTH))  # its route, later: heard live
            await eventually("usv2's route", lambda: len(here.listener.peers()) == 1, timeout_s=WAIT_S)


@pytest.mark.network
async def test_the_first_plan_is_made_around_the_boats_already_there(router: str) -> None:
    """The replanner's first plan, asked as soon as the listener runs, is made among usv2's route."""
    async with _client(router) as there:
        there.serve(f"{PREFIX}/usv2/path", lambda _: _path(SOUTH_NORTH))
        there.declare_alive(f"{PREFIX}/usv2/alive")
        async with _listening(router) as here:
            follower = StandInFollower(here.clock)
            routes: list[np.ndarray] = []
            replanner = Replanner(
                _planner(),
                cast(Any, follower),
                here.clock,
                here.status,
                belief=_UnknownBeyond,
                replan_at_fraction=0.7,
                budget_m=400.0,
                on_route=lambda route, whole: routes.append(whole),
                fleet=here.listener,
            )
            replanner.set_initial(Route(np.array([[30.0, 40.0], [38.0, 40.0]]), PlanInfo(planner="survey")))
            follower.set_path(replanner.route.tolist())
            route = await replanner.replan_once()
            assert route is not None
            assert route.waypoints.shape[0] > 1
            assert here.status.fleet_plans_among_peers == 1
            [peer] = here.listener.peers()
            assert min_separation_m(route.waypoints, peer) >= SEPARATION_M - 0.5


@pytest.mark.network
async def test_a_resumed_boats_first_plan_is_made_around_the_boats_already_there(router: str) -> None:
    """`MissionRunner.begin` on a resumed belief: `first_planner` plans among usv2, recorded as such."""
    async with _client(router) as there:
        there.serve(f"{PREFIX}/usv2/path", lambda _: _path(SOUTH_NORTH))
        there.declare_alive(f"{PREFIX}/usv2/alive")
        async with _listening(router) as here:
            inner = _planner().inner
            coordination = CoordinationOptions(separation_m=SEPARATION_M)
            planner = await here.listener.first_planner(inner, coordination, "usv1")
            survey = SurveyPlan(40.0, 10.0, 1.0, seed=0)
            start = np.array([38.0, 40.0])
            route = initial_route(survey, inner.workspace, planner, start, _UnknownBeyond(), 150.0)
            [peer] = here.listener.peers()
            assert route.info.planner == "InformativeRRTStar"  # a plan, not the survey
            assert min_separation_m(route.waypoints, peer) >= SEPARATION_M - 0.5
            assert here.status.fleet_plans_among_peers == 1


@pytest.mark.network
async def test_a_fleet_under_its_own_prefix_hears_the_boats_published_there(router: str) -> None:
    """fleet.key_prefix other than zenoh's: the boat's token, pose and route are published under it too."""
    async with (
        _listening(router, "usv2") as there,
        _listening(router, "usv1", own_keys=VehicleKeys(PREFIX, "usv1")) as here,
    ):
        here.listener.own_route(_path([[5.0, 5.0], [5.0, 95.0]]))
        await eventually("usv1 heard by usv2", lambda: _at(there.listener, (5.0, 5.0)), timeout_s=WAIT_S)
        [peer] = there.listener.peers()
        assert peer.vehicle_id == "usv1"
        np.testing.assert_allclose(peer.waypoints, [[5.0, 5.0], [5.0, 95.0]])
        assert here.listener.peers() == ()  # usv2 publishes nothing of its own here: nothing heard
        assert there.listener.routes.rejected == {}


# -- the planner process ----------------------------------------------------------------------------


def _belief() -> Belief:
    """A small real GP that has mapped the west half (so the east is what a plan goes for)."""
    rng = np.random.default_rng(0)
    x = rng.uniform((0.0, 0.0), (45.0, 100.0), (80, 2))
    model = ExactGP(learn_hyperparameters=False)
    model.update(x, np.sin(x[:, 0] / 15.0))
    return Belief(model, batch_id=1, state=model.state_bytes(), version=1)


@pytest.mark.slow
def test_the_planner_process_plans_around_the_peers_sent_with_each_request() -> None:
    """With fleet.share "routes" the spawned planner is a FleetPlanner: the peers sent are kept clear.

    It plans as `mission.vehicle_id` (usv1): with the fleet's regions, the first of the two by id.
    """
    settings = ['fleet.share=["routes"]', "planner.n_max=150", "fleet.outside_region_variance=0.5"]
    config = load_config(REPO_ROOT / "configs/default.toml", settings)  # with the regions: usv1's the west
    peer = PeerRoute("usv2", (52.0, 5.0), np.array([[52.0, 5.0], [52.0, 50.0], [90.0, 50.0], [90.0, 95.0]]))
    planner = ProcessPlanner(config)
    try:
        assert planner.warm_up()
        belief, start = _belief(), np.array([40.0, 10.0])
        route = planner.plan_among([peer], start, belief, 200.0)
        assert route.waypoints.shape[0] > 1
        assert min_separation_m(route.waypoints, peer) >= config.fleet.separation_m - 0.5
        alone = planner.plan_among([], start, belief, 200.0)  # no peers: the configured planner's plan
        assert alone.waypoints.shape[0] > 1
        broken = PeerRoute("usv3", (50.0, 50.0), np.array([[50.0, 50.0], [math.nan, 60.0]]))
        with pytest.raises(PlanningError, match="among 1 other boats failed"):  # a failed plan, no crash
            planner.plan_among([broken], start, belief, 200.0)
        assert planner.plan_among([peer], start, belief, 200.0).waypoints.shape[0] > 1
    finally:
        planner.close()
