"""The reporter: status (zenoh, GCS, systemd, the state database), pose, and the zenoh queryables.

Everything it publishes is read from the other components; it never changes the mission. Queries are
answered from what is already there: `map` predicts on the newest belief on a thread of the bus (never
waiting for training; large grids in the map renderer's process, bounded by `zenoh.map_*`), `status` and
`path` serve the last snapshot.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from collections.abc import Awaitable, Callable
from typing import Any

from missiond.bus import VehicleKeys, ZenohBus
from missiond.bus.zenoh_bus import QueryRejectedError, Request
from missiond.mission.mapper import Belief, Mapper
from missiond.mission.mapquery import MapQueryError, MapRequest, MapSelectorError, MapServer, parse_selector
from missiond.mission.status import MissionStatus
from missiond.systemd import notify, watchdog_period_s
from missiond.vehicle.link import MavlinkLink

logger = logging.getLogger(__name__)

STATUS_PERIOD_S = 1.0
POSE_PERIOD_S = 0.2
TRACK_STEP_M = 2.0
TRACK_POINTS = 5000


class Reporter:
    """Publishes and serves what the mission knows."""

    def __init__(
        self,
        bus: ZenohBus,
        keys: VehicleKeys,
        status: MissionStatus,
        mapper: Mapper,
        map_server: MapServer,
        *,
        refresh: Callable[[], None],
        healthy: Callable[[], bool],
        save_progress: Callable[[dict[str, Any]], Awaitable[None]],
        figures: Callable[[], None],
    ) -> None:
        self.bus = bus
        self.keys = keys
        self.status = status
        self.mapper = mapper
        self.map_server = map_server
        self.refresh = refresh
        self.healthy = healthy
        self.save_progress = save_progress
        self.figures = figures
        self.path: dict[str, Any] | None = None
        self.track: list[list[float]] = []
        self.map_queries = 0
        self._prerenders: set[asyncio.Task[None]] = set()
        self._render_next: Belief | None = None
        self.snapshot: bytes | None = None
        """The last published status: queries get a consistent copy, never one half refreshed."""

    # -- queryables ---------------------------------------------------------------------------------

    def serve(self, commands: Callable[[Request], Awaitable[bytes]] | None) -> None:
        """Declare the queryables (and `cmd` when commands are allowed) and the liveliness token."""
        self.bus.serve(self.keys.status, lambda _: self.snapshot)
        # A large grid takes seconds: one thread renders it, two may wait for it, one serves the rest.
        self.bus.serve_in_thread(self.keys.map, self._answer_map, threads=4)
        self.bus.serve(self.keys.map_state, lambda _: self._belief_state())
        self.bus.serve(self.keys.path, lambda _: self._path_reply())
        if commands is not None:
            self.bus.serve_async(self.keys.cmd, commands)
        self.bus.declare_alive(self.keys.alive)

    def _answer_map(self, request: Request) -> bytes | None:
        try:
            selector = parse_selector(request.parameters)
        except MapSelectorError as exc:
            raise QueryRejectedError(str(exc)) from None
        if self.map_server.declines(selector):
            return None  # a large grid: the map renderer's own session answers it (map_render.py)
        belief = self.mapper.belief
        if belief is None:
            raise QueryRejectedError("no map yet: the first GP update has not been learned")
        self.map_queries += 1
        try:
            return self.map_server.answer(belief, selector)
        except MapQueryError as exc:  # past a zenoh.map_* bound, or busy: the message names it
            raise QueryRejectedError(str(exc)) from None

    def prerender(self, belief: Belief) -> None:
        """Render the default `map` grid of a new posterior in a thread, so queries find it ready.

        One render at a time: posteriors that arrive while one renders are skipped but the newest (on a
        fast clock they come faster than a grid is predicted, and each render costs the daemon a core).
        """
        self._render_next = belief
        if not self._prerenders:
            task = asyncio.get_running_loop().create_task(self._prerender_newest(), name="map prerender")
            self._prerenders.add(task)
            task.add_done_callback(self._prerenders.discard)

    async def _prerender_newest(self) -> None:
        while (belief := self._render_next) is not None:
            self._render_next = None
            await asyncio.to_thread(self.map_server.render, belief.model, MapRequest(), belief.version)

    def _belief_state(self) -> bytes | None:
        belief = self.mapper.belief
        return None if belief is None else belief.state

    def _path_reply(self) -> bytes | None:
        """The route, and the track driven so far (one point every 2 m at most, for `missiond map`)."""
        if self.path is None:
            return None
        return json.dumps({**self.path, "track": self.track}, default=float).encode()

    def publish_path(self, waypoints: list[list[float]], info: dict[str, Any]) -> None:
        """Publish a new route on `path` and keep it for `path` queries."""
        self.path = {"waypoints": waypoints, "info": info}
        self.bus.put(self.keys.path, json.dumps(self.path, default=float).encode())

    def event(self, t_s: float, event: str, detail: str) -> None:
        """Publish a mission event."""
        self.bus.put_json(self.keys.events, {"t_s": t_s, "event": event, "detail": detail})

    # -- loops --------------------------------------------------------------------------------------

    async def run(self, link: MavlinkLink | None) -> None:
        """Until cancelled: status at 1 Hz, pose at 5 Hz, the systemd watchdog."""
        async with asyncio.TaskGroup() as group:
            group.create_task(self._status_loop(), name="reporter status")
            if link is not None:
                group.create_task(self._pose_loop(link), name="reporter pose")

    async def _status_loop(self) -> None:
        watchdog_s = watchdog_period_s()
        last_ping = time.monotonic()
        last_phase = ""
        while True:
            self.refresh()
            await self.save_progress(self.progress())  # saved first: a resume never goes back in time
            # Refreshed again: the mapper may have learned a batch while the progress was written, and a
            # status mixing the old pending count with the new used count would break the accounting.
            self.publish_status()
            self.figures()
            if watchdog_s is not None and time.monotonic() - last_ping >= watchdog_s and self.healthy():
                notify("WATCHDOG=1", f"STATUS={self.status.phase}, {self.status.samples_used} samples")
                last_ping = time.monotonic()
            elif self.status.phase != last_phase:
                notify(f"STATUS={self.status.phase}, {self.status.samples_used} samples")
            last_phase = self.status.phase
            await asyncio.sleep(min(STATUS_PERIOD_S, watchdog_s or STATUS_PERIOD_S))

    def publish_status(self, *, refresh: bool = True) -> None:
        """Refresh the status from the components and publish it."""
        if refresh:
            self.refresh()
        self.status.map_renderer = self.map_server.figures()
        self.snapshot = json.dumps(self.status.to_dict()).encode()
        self.bus.put(self.keys.status, self.snapshot)

    def progress(self) -> dict[str, Any]:
        """What a resume continues from."""
        s = self.status
        return {
            "mission_time_s": s.mission_time_s,
            "travelled_m": s.travelled_m,
            "planned_m": s.planned_m,
            "samples_rejected": s.samples_rejected,
            "gp_updates": s.gp_updates,
            "replans": s.replans,
            "phase": s.phase,
        }

    def _extend_track(self, x_m: float, y_m: float) -> None:
        last = self.track[-1] if self.track else None
        if last is None or math.dist(last, (x_m, y_m)) >= TRACK_STEP_M:
            self.track.append([x_m, y_m])
            if len(self.track) > TRACK_POINTS:
                self.track = self.track[::2]  # halve the resolution rather than forget the start

    async def _pose_loop(self, link: MavlinkLink) -> None:
        while True:
            fix = link.last_fix
            if fix is not None:
                self._extend_track(fix.x_m, fix.y_m)
                self.bus.put_json(
                    self.keys.pose,
                    {
                        "t_s": fix.time_s,
                        "x_m": fix.x_m,
                        "y_m": fix.y_m,
                        "lat_deg": fix.lat_deg,
                        "lon_deg": fix.lon_deg,
                        "heading_deg": fix.heading_deg,
                        "speed_mps": fix.speed_mps,
                    },
                )
            await asyncio.sleep(POSE_PERIOD_S)
