"""The mission's recording: what the daemon already produces, fed to `missiond.recording` as it goes.

Hooks, called on the event loop by the wiring (`runner.py`): each accepted sample, each posterior (the
mapper's new belief), each route, each event. A loop of its own samples the boat's pose, the driven
track and the status at `[recording]`'s periods (wall seconds). Each hook only queues a closure over
data it already holds: the recorder's thread predicts the map grid and encodes every message, so the
mission's loop never waits for its recording (`status.recording` counts what was dropped).

Times are the survey files' (UTC from the mission clock: `epoch_s + clock.now_s()`); JSON messages
also carry the mission time.
"""

from __future__ import annotations

import asyncio
import json
import math
import threading
import time
from collections import deque
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import numpy as np
from numpy.typing import NDArray

from missiond import __version__
from missiond.clock import Clock
from missiond.config import MissionConfig
from missiond.geo import Frame
from missiond.mission.mapper import Belief
from missiond.mission.samples import Sample
from missiond.mission.status import MissionStatus
from missiond.mission.status_aggregator import MissionTime
from missiond.planning import Route, Workspace
from missiond.recording import Header, Job, JobAbandonedError, Message, Recorder, geometry_over, next_segment
from missiond.recording import channels as ch
from missiond.vehicle.link import MavlinkLink, PositionFix

TRACK_STEP_M = 2.0
"""The recorded track keeps one point every this far (the reporter's `path` track does the same)."""
TRACK_POINTS = 5000
"""Past this many points the track's resolution is halved rather than its start forgotten."""
MAX_WAITING_MAPS = 4
"""Queued posterior maps that keep their beliefs (a restored model and its state, a few MB each)."""
PREDICT_CHUNK = 128
"""Map cells predicted at once. Between chunks the recorder's thread gives the GIL back: on a loaded
2-core machine a 64 x 64 grid predicted at once, twice a wall second, raised the loop's lag p99 from 4 to
24 ms; 512 cells at a time to 16 ms, 128 at a time in the reniced thread to 8-9 ms
(`benchmarks/bench_recording.py`, docs/recording.md)."""


@dataclass(eq=False)  # found in the waiting queue by identity
class _WaitingMap:
    """A queued map job's belief; None once the job took it or a newer posterior replaced it."""

    belief: Belief | None


class MissionRecorder:
    """`async with MissionRecorder(...)`: the mission's MCAP file and live view, opened and closed."""

    def __init__(
        self,
        config: MissionConfig,
        frame: Frame,
        workspace: Workspace,
        status: MissionStatus,
        clock: Clock,
        mission_time: MissionTime,
        *,
        epoch_s: float,
        resume: bool,
    ) -> None:
        self.config = config
        self.options = config.recording
        self.frame = frame
        self.status = status
        self.clock = clock
        self.mission_time = mission_time
        self.epoch_s = epoch_s
        self.resume = resume
        self.state_dir = Path(config.mission.state_dir)
        cells = self.options.map_cells
        self.geometry = geometry_over(workspace.bounds_m, cells)
        self._cells = cells
        self._centres = self.geometry.centres(cells, cells)
        self._water = np.asarray(workspace.points_free(self._centres), dtype=bool)
        self.track: list[tuple[float, float]] = []
        self._route = np.zeros((0, 2))
        self.recorder: Recorder | None = None
        self._waiting_maps: deque[_WaitingMap] = deque()
        """Posteriors whose maps are queued, not started, oldest first (the recorder's thread takes them)."""
        self._maps_lock = threading.Lock()
        self.maps_superseded = 0

    # -- lifecycle ---------------------------------------------------------------------------------

    async def __aenter__(self) -> Self:
        if self.recorder is not None:
            raise RuntimeError("MissionRecorder entered twice")
        enabled = self.options.enabled
        path = next_segment(self.state_dir, resume=self.resume) if enabled else None
        header = self._header(path)
        # Opening the file and binding the server touch the disk and the network: not on the loop.
        self.recorder = await asyncio.to_thread(Recorder, self.options, self.config.viewer, path, header)
        self.status.recording = self._figures(self.recorder)
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self._status()  # the last status the loop had not taken yet
        recorder, self.recorder = self.recorder, None
        if recorder is not None:
            await asyncio.to_thread(recorder.close)
            self.status.recording = self._figures(recorder)

    def _header(self, path: Path | None) -> Header:
        frame = self.frame
        local_crs = frame.local_crs.srs  # the PROJ string it was made from (exact, unlike to_proj4)
        output = frame.output_crs
        authority = output.to_authority()
        crs = {
            "frame_id": ch.FRAME_LOCAL,
            "local_crs": local_crs,
            "output_crs": ":".join(authority) if authority else output.to_wkt(),
            "output_crs_name": output.name,
        }
        g = self.geometry
        map_record = {
            **crs,
            "columns": str(self._cells),
            "rows": str(self._cells),
            "x0_m": repr(g.x0_m),
            "y0_m": repr(g.y0_m),
            "cell_x_m": repr(g.cell_x_m),
            "cell_y_m": repr(g.cell_y_m),
            "fields": "mean,sd",
            "quantity": self.config.mission.sensor_name,
        }
        record = replace(self.config, gcs=self.config.gcs.redacted())  # the signing key stays in its file
        config_json = json.dumps(asdict(record), default=str, indent=2).encode()
        return Header(
            records={
                "missiond": {
                    "version": __version__,
                    "vehicle_id": self.config.mission.vehicle_id,
                    "segment": path.name if path is not None else "",
                    "resumed": str(self.resume).lower(),
                    "epoch_s": repr(self.epoch_s),
                    "mission_time_offset_s": repr(self.mission_time.offset_s),
                },
                "frame": {
                    **crs,
                    "origin_lat_deg": repr(frame.origin_lat_deg),
                    "origin_lon_deg": repr(frame.origin_lon_deg),
                    "origin_alt_m": repr(frame.origin_alt_m),
                },
                "map": map_record,
            },
            channel_metadata={ch.MAP.name: map_record, ch.ROUTE.name: crs, ch.TRACK.name: crs},
            attachments={"config.json": ("application/json", config_json)},
            created_ns=time.time_ns(),
        )

    def _figures(self, recorder: Recorder) -> dict[str, Any]:
        return {**recorder.figures(), "maps_superseded": self.maps_superseded}

    # -- hooks (on the loop: each only queues a job) -------------------------------------------------

    def _now_ns(self) -> int:
        return int((self.epoch_s + self.clock.now_s()) * 1e9)

    def _offer(self, topic: str, job: Job) -> None:
        if self.recorder is not None:
            self.recorder.offer(topic, job)

    def sample(self, sample: Sample) -> None:
        """An accepted sample."""
        t_ns, record = self._now_ns(), {**asdict(sample), "mission_time_s": self.mission_time.now_s()}
        self._offer(ch.SAMPLES.name, lambda: [(ch.SAMPLES.name, ch.json_message(record), t_ns)])

    def posterior(self, belief: Belief) -> None:
        """A new belief: its map on the grid (predicted in the recorder's thread) and its figures.

        At most `MAX_WAITING_MAPS` queued maps keep their beliefs: past them the oldest waiting one is
        released (its map skipped, counted in `status.recording["maps_superseded"]`), so a recorder
        thread that is behind holds a few restored models, not one per queued posterior (a queue of
        `recording.queue_size` jobs could otherwise hold hundreds).
        """
        s = self.status
        info = {
            "batch_id": belief.batch_id,
            "version": belief.version,
            "samples_used": s.samples_used,
            "inducing_points": s.inducing_points,
            "hyperparameters": s.hyperparameters,
            "mission_time_s": self.mission_time.now_s(),
        }
        t_ns, recorder = self._now_ns(), self.recorder
        if recorder is None:
            return
        slot = _WaitingMap(belief)
        with self._maps_lock:
            self._waiting_maps.append(slot)
            if len(self._waiting_maps) > MAX_WAITING_MAPS:
                self._waiting_maps.popleft().belief = None  # its map is skipped: newer ones wait
                self.maps_superseded += 1
        abandoned = recorder.abandoned
        recorder.offer(ch.MAP.name, lambda: self._map_messages(slot, info, t_ns, abandoned))

    def _map_messages(
        self, slot: _WaitingMap, info: dict[str, Any], t_ns: int, abandoned: threading.Event
    ) -> list[Message]:
        with self._maps_lock:
            belief, slot.belief = slot.belief, None
            if slot in self._waiting_maps:
                self._waiting_maps.remove(slot)
        if belief is None:
            return []  # superseded while it waited (counted when it was)
        mean, sd = np.full(len(self._centres), np.nan), np.full(len(self._centres), np.nan)
        water = np.flatnonzero(self._water)
        for start in range(0, len(water), PREDICT_CHUNK):
            if abandoned.is_set():
                raise JobAbandonedError
            cells = water[start : start + PREDICT_CHUNK]
            mean[cells], var = belief.predict(self._centres[cells])
            sd[cells] = np.sqrt(np.maximum(var, 0.0))
            time.sleep(0)  # the event loop may take the GIL between chunks
        shape = (self._cells, self._cells)
        mean, sd = mean.reshape(shape), sd.reshape(shape)
        return [
            (ch.MAP.name, ch.map_grid(t_ns, self.geometry, mean, sd), t_ns),
            (ch.POSTERIOR.name, ch.json_message(info), t_ns),
        ]

    def route(self, route: Route, whole: NDArray[np.float64]) -> None:
        """A new plan: the whole route the boat now follows, and the plan's figures."""
        t_ns, points = self._now_ns(), np.array(whole, dtype=np.float64).reshape(-1, 2)
        self._route = points
        info = {
            "planner": route.info.planner,
            "length_m": route.length_m,
            "seconds": route.info.seconds,
            "expected_information": route.info.expected_information,
            "mission_time_s": self.mission_time.now_s(),
        }
        track = np.array(self.track, dtype=np.float64).reshape(-1, 2)
        self._offer(
            ch.ROUTE.name,
            lambda: [
                (ch.ROUTE.name, ch.path_poses(t_ns, points), t_ns),
                (ch.PLAN.name, ch.json_message(info), t_ns),
                (ch.ROUTE_GEO.name, self._geojson(points, track), t_ns),
            ],
        )

    def event(self, event: str, detail: str) -> None:
        """A mission event."""
        t_ns = self._now_ns()
        self._offer(ch.EVENTS.name, lambda: [(ch.EVENTS.name, ch.event_log(t_ns, event, detail), t_ns)])

    def _geojson(self, route: NDArray[np.float64], track: NDArray[np.float64]) -> bytes:
        def lonlat(xy: NDArray[np.float64]) -> NDArray[np.float64]:
            lat, lon = self.frame.to_geodetic(xy[:, 0], xy[:, 1])
            return np.column_stack([lon, lat])

        return ch.paths_geojson(lonlat(route), lonlat(track))

    # -- the sampling loop -------------------------------------------------------------------------

    async def run(self, link: MavlinkLink | None) -> None:
        """Until cancelled: the pose, the driven track and the status at their periods (wall seconds)."""
        o = self.options
        step_s = min(o.pose_period_s, o.track_period_s, o.status_period_s)
        due = dict.fromkeys(("pose", "track", "status"), time.monotonic())
        last_fix: PositionFix | None = None
        while True:
            now = time.monotonic()
            fix = link.last_fix if link is not None else None
            if fix is not None and fix is not last_fix and now >= due["pose"]:
                last_fix, due["pose"] = fix, now + o.pose_period_s
                self._pose(fix)
            if now >= due["track"] and len(self.track) >= 2:
                due["track"] = now + o.track_period_s
                self._track()
            if now >= due["status"]:
                due["status"] = now + o.status_period_s
                self._status()
            await asyncio.sleep(step_s)

    def _pose(self, fix: PositionFix) -> None:
        last = self.track[-1] if self.track else None
        if last is None or math.dist(last, fix.xy) >= TRACK_STEP_M:
            self.track.append(fix.xy)
            if len(self.track) > TRACK_POINTS:
                self.track = self.track[::2]
        t_ns = self._now_ns()
        self._offer(
            ch.POSE_FIX.name,
            lambda: [
                (ch.POSE_FIX.name, ch.location_fix(t_ns, fix.lat_deg, fix.lon_deg, fix.heading_deg), t_ns),
                (ch.POSE_LOCAL.name, ch.local_pose(t_ns, fix.x_m, fix.y_m, fix.heading_deg), t_ns),
                (ch.TF.name, ch.boat_transform(t_ns, fix.x_m, fix.y_m, fix.heading_deg), t_ns),
            ],
        )

    def _track(self) -> None:
        t_ns, track, route = self._now_ns(), np.array(self.track, dtype=np.float64), self._route
        self._offer(
            ch.TRACK.name,
            lambda: [
                (ch.TRACK.name, ch.path_poses(t_ns, track), t_ns),
                (ch.ROUTE_GEO.name, self._geojson(route, track), t_ns),
            ],
        )

    def _status(self) -> None:
        if self.recorder is None:
            return
        self.status.recording = self._figures(self.recorder)
        t_ns, snapshot = self._now_ns(), self.status.to_dict()
        self._offer(ch.STATUS.name, lambda: [(ch.STATUS.name, ch.json_message(snapshot), t_ns)])
