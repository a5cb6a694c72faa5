"""The other boats' routes in the daemon (`fleet.share` holds "routes"): heard, trimmed, planned around.

    <fleet prefix>/*/path  (JSON waypoints, each replan; asked once when a boat appears)
    <fleet prefix>/*/pose  (5 Hz)                      --FleetListener--> FleetRoutes (pure)
    liveliness <fleet prefix>/*/alive                       --peers()--> Replanner --> FleetPlanner

`FleetRoutes` is the synchronous core: it parses each payload (a bad one is rejected with a reason and
counted, never raised), keeps every other boat's newest route and pose, trims the route to the part not
yet driven (from the pose, never going back along it), and hands the boats to plan around from a
`PeerBook`: a boat whose liveliness token is gone for `fleet.peer_timeout_s` mission seconds leaves the
plan (its samples stay in the map, its area becomes unknown to plan again); heard again, it is back.
`FleetListener` is the thin asyncio adapter: zenoh's callbacks reach the loop through the bus's bounded
queues, and the replanner asks `peers()` on the loop before each plan. Before the first plan (after the
survey, or the resumed one) it awaits `settled()`: the boats whose tokens are there at that moment (one
liveliness query) are in the book with their routes, or `PEERS_WAIT_S` wall seconds have passed (a lone
boat waits for one round trip only). `planned()` records what each plan kept from the others
(`fleet_min_route_separation_m`, `fleet_starts_in_zone`) in the status.

All boats of a fleet share one frame: a pose whose latitude and longitude lie more than
`FRAME_TOLERANCE_M` from its x, y in our frame is rejected (`other_frame`): its route would be elsewhere.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh
from numpy.typing import NDArray

from missiond.bus import VehicleKeys, ZenohBus
from missiond.clock import Clock
from missiond.errors import PayloadError
from missiond.mission.status import MissionStatus
from missiond.planning import Route
from missiond.planning.fleet import CoordinationOptions, FleetPlanner, PeerBook, PeerRoute, min_separation_m
from missiond.planning.protocol import Belief, Planner, PointLike
from missiond.vehicle.geodesy import LocalFrame

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

MAX_ROUTE_POINTS = 5000
"""Waypoints of a peer's route at most (a day's route at a few metres a waypoint)."""
MAX_COORDINATE_M = 1.0e7
"""|x|, |y| at most: beyond, the payload is not of this planet's local frame."""
MAX_PAYLOAD_BYTES = 512 * 1024
"""A peer's `path` or `pose` payload at most: a route of `MAX_ROUTE_POINTS` waypoints as JSON fits."""
FRAME_TOLERANCE_M = 5.0
ASK_TIMEOUT_S = 2.0
"""Wall seconds a boat's `path` query waits for its reply (a boat without a route yet: none comes)."""
OWN_POSE_PERIOD_S = 0.2
"""Wall seconds between two poses published under another fleet prefix (the reporter's 5 Hz)."""
STATUS_PERIOD_S = 1.0
"""Wall seconds between two refreshes of `fleet_peers` in the status."""
PEERS_WAIT_S = 2.0
"""Wall seconds the first plan waits at most for the boats already there (their token seen, their route
heard): zenoh's round trips, not mission time. A boat declares its token just before its first route, so
one whose route is not in by then is still starting (its worker importing torch): it plans around us."""


def _points(value: Any, what: str) -> FloatArray:
    """An (n, 2) array of finite, bounded coordinates, or PayloadError."""
    try:
        pts = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise PayloadError("bad_waypoints", f"{what} is not a list of [x, y]") from None
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] == 0:
        raise PayloadError("bad_waypoints", f"{what} is not a non-empty list of [x, y]")
    if not np.all(np.isfinite(pts)) or np.any(np.abs(pts) > MAX_COORDINATE_M):
        raise PayloadError("bad_waypoints", f"{what} holds a coordinate that is not finite or too far")
    return pts


def _object(payload: bytes) -> dict[str, Any]:
    try:
        value = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        raise PayloadError("not_json", "the payload is not JSON") from None
    if not isinstance(value, dict):
        raise PayloadError("not_an_object", "the payload is not a JSON object")
    return value


def parse_route(payload: bytes) -> tuple[FloatArray, tuple[float, float] | None]:
    """The waypoints of a `path` payload and its x* (`info.x_star`, when the planner had one)."""
    body = _object(payload)
    waypoints = body.get("waypoints")
    if isinstance(waypoints, list) and len(waypoints) > MAX_ROUTE_POINTS:
        raise PayloadError("too_many_waypoints", f"{len(waypoints)} waypoints, over {MAX_ROUTE_POINTS}")
    pts = _points(waypoints, "waypoints")
    info = body.get("info")
    star = info.get("x_star") if isinstance(info, dict) else None
    goal = None
    if star is not None:
        try:
            goal_pt = _points([star], "info.x_star")[0]
        except PayloadError:  # a route is still a route without its x*
            goal_pt = None
        goal = None if goal_pt is None else (float(goal_pt[0]), float(goal_pt[1]))
    return pts, goal


def parse_pose(payload: bytes, frame: LocalFrame | None) -> tuple[float, float]:
    """(x_m, y_m) of a `pose` payload; checked against `frame` by its lat/lon when it carries them."""
    body = _object(payload)
    xy = body.get("x_m"), body.get("y_m")
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in xy):
        raise PayloadError("bad_pose", "x_m and y_m must be numbers")
    x, y = float(xy[0]), float(xy[1])  # type: ignore[arg-type]
    if not (math.isfinite(x) and math.isfinite(y)) or max(abs(x), abs(y)) > MAX_COORDINATE_M:
        raise PayloadError("bad_pose", "x_m or y_m is not finite or too far")
    lat, lon = body.get("lat_deg"), body.get("lon_deg")
    if frame is not None and isinstance(lat, int | float) and isinstance(lon, int | float):
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise PayloadError("bad_pose", "lat_deg or lon_deg out of range")
        ours = frame.to_local(float(lat), float(lon))
        off_m = math.dist((x, y), ours[:2])
        if off_m > FRAME_TOLERANCE_M:
            raise PayloadError("other_frame", f"its x, y lie {off_m:.0f} m from its lat/lon in our frame")
    return x, y


def route_to_come(route: FloatArray, position: Sequence[float], from_segment: int) -> tuple[FloatArray, int]:
    """The part of `route` not yet driven by a boat at `position`, and the segment it is on.

    The boat is put on the first segment, from `from_segment` on, nearer to it than the next one: where
    the distance along the route stops falling. Never back along a route that crosses itself, and never
    ahead to a later leg that turns back past the boat (the globally nearest): its follower drives the
    legs between (a spliced route is followed from its first segment), so they are still to come. A boat
    heard late, several legs on, is put at most too early: more route to keep clear of, never less.
    """
    if route.shape[0] == 1:
        return route.copy(), 0
    here = np.asarray(position, dtype=np.float64)
    a, b = route[from_segment:-1], route[from_segment + 1 :]
    step = b - a
    length2 = np.maximum(np.einsum("ij,ij->i", step, step), 1e-12)
    t = np.clip(np.einsum("ij,ij->i", here - a, step) / length2, 0.0, 1.0)
    feet = a + t[:, None] * step
    distances = np.linalg.norm(feet - here, axis=1)
    stops_falling = np.flatnonzero(distances[:-1] <= distances[1:])
    on = int(stops_falling[0]) if stops_falling.size else len(distances) - 1
    segment = from_segment + on
    return np.vstack([feet[on], route[segment + 1 :]]), segment


@dataclass
class _Heard:
    """One other boat as last heard: its whole route, the segment it is on, where it is."""

    route: FloatArray | None = None
    goal: tuple[float, float] | None = None
    segment: int = 0
    position: tuple[float, float] | None = None
    heard_s: float = math.nan
    alive: bool = False

    def peer(self, vehicle_id: str) -> PeerRoute | None:
        if self.route is None:
            return None  # nothing to plan around yet: a pose alone is no route (the zone is kept by x*)
        position = self.position or (float(self.route[0, 0]), float(self.route[0, 1]))
        to_come, self.segment = route_to_come(self.route, position, self.segment)
        return PeerRoute(vehicle_id, position, to_come, self.goal)


class FleetRoutes:
    """The other boats to plan around, from their `path`, `pose` and liveliness (see the module docstring)."""

    def __init__(
        self, own_id: str, timeout_s: float, frame: LocalFrame | None = None, max_peers: int = 16
    ) -> None:
        self.own_id = own_id
        self.frame = frame
        self.max_peers = max_peers
        """Other boats kept at most (`fleet.max_peers`): a flood of ids is refused, `too_many_peers`."""
        self.book = PeerBook(timeout_s)
        self.heard: dict[str, _Heard] = {}
        self.rejected: Counter[str] = Counter()
        self.dropped = 0
        """Boats dropped from the plan after their liveliness was gone for `timeout_s`."""
        self._planned: set[str] = set()
        """The boats given to the book and not dropped since (to count the drops)."""

    def _boat(self, vehicle_id: str) -> _Heard | None:
        boat = self.heard.get(vehicle_id)
        if boat is None:
            if len(self.heard) >= self.max_peers:
                self.rejected["too_many_peers"] += 1
                return None
            boat = self.heard[vehicle_id] = _Heard()
        return boat

    def _reject(self, vehicle_id: str, exc: PayloadError) -> None:
        self.rejected[exc.reason] += 1
        logger.debug("fleet: %s from %s rejected (%s)", exc.reason, vehicle_id, exc)

    def route(self, vehicle_id: str, payload: bytes, now_s: float) -> bool:
        """A `path` payload of `vehicle_id`; False (and counted) when rejected."""
        try:
            waypoints, goal = parse_route(payload)
        except PayloadError as exc:
            self._reject(vehicle_id, exc)
            return False
        boat = self._boat(vehicle_id)
        if boat is None:
            return False
        boat.route, boat.goal, boat.segment, boat.heard_s = waypoints, goal, 0, now_s
        self._offer(vehicle_id, boat, now_s)
        return True

    def pose(self, vehicle_id: str, payload: bytes, now_s: float) -> bool:
        """A `pose` payload of `vehicle_id`; False (and counted) when rejected."""
        try:
            position = parse_pose(payload, self.frame)
        except PayloadError as exc:
            self._reject(vehicle_id, exc)
            return False
        boat = self._boat(vehicle_id)
        if boat is None:
            return False
        boat.position, boat.heard_s = position, now_s
        self._offer(vehicle_id, boat, now_s)
        return True

    def liveliness(self, vehicle_id: str, alive: bool, now_s: float) -> bool:
        """`vehicle_id`'s token appeared (`alive`) or went away; False when past `max_peers`."""
        boat = self._boat(vehicle_id)
        if boat is None:
            return False
        boat.alive = alive
        if alive:
            self._offer(vehicle_id, boat, now_s)
        else:
            self.book.lost(vehicle_id, now_s)
        return True

    def _offer(self, vehicle_id: str, boat: _Heard, now_s: float) -> None:
        """The newest route and pose to the book, unless the token is gone.

        A pose queued before the token went away must not bring a lost boat back (the book would then
        keep it for ever: no second loss comes); its token coming back does.
        """
        if not boat.alive:
            return
        peer = boat.peer(vehicle_id)
        if peer is not None:
            self.book.heard(peer, now_s)
            self._planned.add(vehicle_id)

    def current(self, now_s: float) -> tuple[PeerRoute, ...]:
        """The boats to plan around at `now_s` (those lost for `timeout_s` are dropped, and counted)."""
        peers = self.book.current(now_s)
        kept = {p.vehicle_id for p in peers}
        gone, self._planned = self._planned - kept, kept
        for vehicle_id in sorted(gone):
            self.dropped += 1
            logger.info(
                "fleet: %s dropped from the plan (no liveliness for %.0f s)", vehicle_id, self.book.timeout_s
            )
            boat = self.heard.get(vehicle_id)
            if boat is not None and not boat.alive:
                del self.heard[vehicle_id]
        return peers

    def report(self, now_s: float, own_xy: tuple[float, float] | None) -> dict[str, dict[str, Any]]:
        """Per boat heard: seconds since last heard, alive, in the plan, route to come and distance (m)."""
        planned = {p.vehicle_id: p for p in self.current(now_s)}
        rows: dict[str, dict[str, Any]] = {}
        for vehicle_id in sorted(self.heard):
            boat, peer = self.heard[vehicle_id], planned.get(vehicle_id)
            to_come = peer.track if peer is not None else None
            rows[vehicle_id] = {
                "silent_s": None if math.isnan(boat.heard_s) else round(now_s - boat.heard_s, 2),
                "alive": boat.alive,
                "in_plan": peer is not None,
                "route_to_come_m": None if to_come is None else round(_length_m(to_come), 1),
                "distance_m": (
                    None
                    if own_xy is None or boat.position is None
                    else round(math.dist(own_xy, boat.position), 1)
                ),
            }
        return rows


class _Recorded:
    """A `FleetPlanner` whose routes are recorded in the status as plans among its peers."""

    def __init__(self, planner: FleetPlanner, listener: FleetListener) -> None:
        self.planner = planner
        self.listener = listener

    def plan(self, start: PointLike, belief: Belief, budget_m: float) -> Route:
        route = self.planner.plan(start, belief, budget_m)
        if not route.is_empty:
            self.listener.planned(route, np.asarray(start, dtype=np.float64), self.planner.peers)
        return route

    def reset(self) -> None:
        self.planner.reset()


def _length_m(track: FloatArray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(track, axis=0), axis=1))) if track.shape[0] > 1 else 0.0


def alive_now(session: zenoh.Session, key_expr: str, timeout_s: float) -> list[str]:
    """The liveliness tokens on `key_expr` now (one query; blocking: run it in a thread)."""
    replies = session.liveliness().get(key_expr, timeout=timeout_s)
    return [str(reply.ok.key_expr) for reply in replies if reply.ok is not None]


def vehicle_of(key: str, prefix: str, topic: str) -> str | None:
    """`<prefix>/<vehicle>/<topic>` -> vehicle; None for any other key."""
    head, tail = f"{prefix}/", f"/{topic}"
    if not (key.startswith(head) and key.endswith(tail)):
        return None
    vehicle = key[len(head) : -len(tail)]
    return vehicle if vehicle and "/" not in vehicle else None


class FleetListener:
    """The asyncio adapter of `FleetRoutes`: `run()` hears the fleet; `peers()` and `planned()` for plans.

    `own_xy` gives this boat's position now (for the distances in the status); `max_payload_bytes`
    bounds what a peer may send (longer is rejected as `too_large`, never parsed). `own_keys`: this
    boat's keys under the fleet prefix when it is not the daemon's own `zenoh.key_prefix` (the daemon
    publishes `path` and `pose` there); the listener then declares the `alive` token there too and
    publishes this boat's route (`own_route`) and pose (5 Hz, from `own_xy` in `frame`) under it.
    """

    def __init__(
        self,
        bus: ZenohBus,
        routes: FleetRoutes,
        prefix: str,
        clock: Clock,
        status: MissionStatus,
        *,
        separation_m: float,
        own_xy: Callable[[], tuple[float, float] | None] = lambda: None,
        max_payload_bytes: int = MAX_PAYLOAD_BYTES,
        own_keys: VehicleKeys | None = None,
    ) -> None:
        self.bus = bus
        self.routes = routes
        self.prefix = prefix
        self.clock = clock
        self.status = status
        self.separation_m = separation_m
        self.own_xy = own_xy
        self.max_payload_bytes = max_payload_bytes
        self.changed = asyncio.Event()
        """Set whenever something was heard (`settled()` and the tests wait on it)."""
        self._asking: set[str] = set()
        """Boats whose `path` is being asked (one query at a time a boat)."""
        self._group: asyncio.TaskGroup | None = None
        self.own_keys = own_keys
        self._own_path: bytes | None = None
        self._settling: asyncio.Future[bool] | None = None

    async def settled(self, timeout_s: float = PEERS_WAIT_S) -> bool:
        """Once: wait until every boat whose token is there now is in the book with its route.

        True when they all are (none there: at once), False after `timeout_s` wall seconds (logged).
        Later calls return the first call's answer at once: only the first plan waits.
        """
        if self._settling is None:
            self._settling = asyncio.ensure_future(self._wait_for_peers(timeout_s))
        return await asyncio.shield(self._settling)

    async def _wait_for_peers(self, timeout_s: float) -> bool:
        waiting: set[str] = set()
        try:
            async with asyncio.timeout(timeout_s):
                keys = await asyncio.to_thread(
                    alive_now, self.bus.session, f"{self.prefix}/*/alive", timeout_s
                )
                waiting = {v for k in keys if (v := vehicle_of(k, self.prefix, "alive")) is not None}
                waiting.discard(self.routes.own_id)
                while True:
                    self.changed.clear()
                    waiting = {v for v in waiting if not self._in_book(v)}
                    if not waiting:
                        return True
                    await self.changed.wait()
        except TimeoutError:
            logger.info(
                "fleet: first plan without %s (no route heard within %.1f s)",
                ", ".join(sorted(waiting)) or "the boats there (no liveliness answer)",
                timeout_s,
            )
        except (zenoh.ZError, RuntimeError) as exc:  # the session closing: plan with what was heard
            logger.info("fleet: asking which boats are there failed (%s)", exc)
        return False

    async def first_planner(
        self, inner: Planner, coordination: CoordinationOptions, vehicle_id: str
    ) -> Planner:
        """`inner` planning around the boats there once `settled()`: a resumed boat's first plan.

        That plan is made in the daemon before the replanner runs (`MissionRunner.begin`); it is
        recorded like every plan among the others (`planned`).
        """
        await self.settled()
        among = FleetPlanner(inner, coordination, vehicle_id)  # type: ignore[arg-type]
        among.set_peers(self.peers())
        return _Recorded(among, self)

    def _in_book(self, vehicle_id: str) -> bool:
        """`vehicle_id` is planned around (alive, a route heard), or will never be (past `max_peers`)."""
        boat = self.routes.heard.get(vehicle_id)
        if boat is None:
            return len(self.routes.heard) >= self.routes.max_peers
        return boat.alive and boat.route is not None

    def peers(self) -> tuple[PeerRoute, ...]:
        """The boats the next plan is made around (on the loop: the book changes only here)."""
        return self.routes.current(self.clock.now_s())

    def planned(self, route: Route, start: FloatArray, peers: Sequence[PeerRoute]) -> None:
        """What a plan among `peers` kept from them, in the status."""
        if not peers:
            return
        status = self.status
        status.fleet_plans_among_peers += 1
        begin = np.asarray(start, dtype=np.float64).reshape(1, 2)
        if any(min_separation_m(begin, peer) < self.separation_m for peer in peers):
            status.fleet_starts_in_zone += 1  # it may plan closer: it only keeps from coming closer
            return
        if route.waypoints.shape[0]:
            closest = min(min_separation_m(route.waypoints, peer) for peer in peers)
            if (
                math.isnan(status.fleet_min_route_separation_m)
                or closest < status.fleet_min_route_separation_m
            ):
                status.fleet_min_route_separation_m = closest

    def refresh_status(self) -> None:
        """`fleet_peers`, `fleet_rejected` and `fleet_peers_dropped` from the core."""
        self.status.fleet_peers = self.routes.report(self.clock.now_s(), self.own_xy())
        self.status.fleet_rejected = dict(self.routes.rejected)
        self.status.fleet_peers_dropped = self.routes.dropped

    def own_route(self, payload: bytes) -> None:
        """This boat's new `path` payload, published under the fleet prefix too when that is another."""
        if self.own_keys is not None:
            self._own_path = payload
            self.bus.put(self.own_keys.path, payload)

    async def run(self) -> None:
        """Until cancelled: hear the fleet's routes, poses and liveliness; refresh the status each second."""
        if self.own_keys is not None:  # the others look for this boat under the fleet prefix
            self.bus.serve(self.own_keys.path, lambda _: self._own_path)  # before the token: asked then
            self.bus.declare_alive(self.own_keys.alive)
        async with asyncio.TaskGroup() as group:
            self._group = group  # the asks for routes run in it: cancelled with the rest
            if self.own_keys is not None:
                group.create_task(self._own_pose(self.own_keys.pose), name="fleet own pose")
            group.create_task(self._hear("path", self.routes.route, keep_newest=False), name="fleet paths")
            group.create_task(self._hear("pose", self.routes.pose, keep_newest=True), name="fleet poses")
            group.create_task(self._alive(), name="fleet liveliness")
            group.create_task(self._status(), name="fleet status")

    def _admit(self, key: str, payload: bytes) -> bytes:
        # On zenoh's thread: an oversized payload is cut to one byte over the bound, so the loop
        # counts it as too large without ever holding (or parsing) the whole of it.
        del key
        return payload[: self.max_payload_bytes + 1]

    async def _hear(
        self, topic: str, take: Callable[[str, bytes, float], bool], *, keep_newest: bool
    ) -> None:
        messages = self.bus.subscribe(
            f"{self.prefix}/*/{topic}", 256, keep_newest=keep_newest, admit=self._admit
        )
        async for message in messages:
            vehicle = vehicle_of(message.key, self.prefix, topic)
            if vehicle is None or vehicle == self.routes.own_id:
                continue  # our own (the bus hears its own publications)
            if len(message.payload) > self.max_payload_bytes:
                self.routes.rejected["too_large"] += 1
                continue
            take(vehicle, message.payload, self.clock.now_s())
            self.changed.set()

    async def _alive(self) -> None:
        async for key, alive in self.bus.liveliness(f"{self.prefix}/*/alive"):
            vehicle = vehicle_of(key, self.prefix, "alive")
            if vehicle is None or vehicle == self.routes.own_id:
                continue
            logger.info("fleet: %s %s", vehicle, "is here" if alive else "is gone")
            kept = self.routes.liveliness(vehicle, alive, self.clock.now_s())
            # A boat that was here before us (or is back) has a route we have not heard.
            if kept and alive and vehicle not in self._asking and self._group is not None:
                self._asking.add(vehicle)
                self._group.create_task(self._ask_route(vehicle), name=f"fleet ask {vehicle}")
            self.changed.set()

    async def _ask_route(self, vehicle: str) -> None:
        """The route `vehicle` drives now, from its `path` queryable (it publishes only at its next plan)."""
        try:
            replies = await self.bus.get(f"{self.prefix}/{vehicle}/path", timeout_s=ASK_TIMEOUT_S)
        except (zenoh.ZError, RuntimeError) as exc:  # the session closing: its next route will come
            logger.info("fleet: asking %s for its route failed (%s)", vehicle, exc)
            replies = []
        finally:
            self._asking.discard(vehicle)
        for message in replies[:1]:
            if len(message.payload) > self.max_payload_bytes:
                self.routes.rejected["too_large"] += 1
            elif self.routes.heard.get(vehicle) is None or self.routes.heard[vehicle].route is None:
                self.routes.route(vehicle, message.payload, self.clock.now_s())  # a newer one may be in
        self.changed.set()

    async def _own_pose(self, key: str) -> None:
        while True:
            xy = self.own_xy()
            if xy is not None:
                pose: dict[str, float] = {"t_s": self.clock.now_s(), "x_m": xy[0], "y_m": xy[1]}
                if self.routes.frame is not None:
                    lat, lon, _ = self.routes.frame.to_geodetic(xy[0], xy[1])
                    pose |= {"lat_deg": lat, "lon_deg": lon}
                self.bus.put_json(key, pose)
            await asyncio.sleep(OWN_POSE_PERIOD_S)

    async def _status(self) -> None:
        while True:
            self.refresh_status()
            await asyncio.sleep(STATUS_PERIOD_S)
