"""Ingest: readings from MAVLink and the zenoh `sensor` key -> validated samples -> the ledger and log.

Both sources end in `SampleLedger.offer`, so a reading from an external driver is checked exactly like
one from the autopilot. The ledger hands accepted samples to the store in group commits
(`commit_period_s`); a sample counts as accepted once committed, and is then published on `samples`
(`publish`, with the boat's id and its time in UTC: what a fleet's other boats learn from).

A `sensor` payload is JSON `{"t_s", "value", "x_m", "y_m"}` (or `lat_deg`/`lon_deg` instead of x/y),
with an optional `"source"` naming the driver (timestamps are checked per source). `t_s` is the time the
reading was taken in Unix seconds (UTC), the clock an external driver has; a reading older than
`fix_max_age_s` (wall seconds) is stale. Anything else is rejected by reason: `oversized payload`,
`malformed payload`, `too many sources`, and the ledger's own reasons.

Every name a sender makes up would otherwise be a row of the status (`samples_by_source`) and of the
ledger's per-source clocks for as long as the daemon runs: the first `max_sources` names are taken
(`sensor.max_sources`), and a reading that names one more is rejected as `too many sources`. Likewise
the MAVLink sensors ignored are counted by name for the first `MAX_IGNORED_NAMES` names, the rest
together under `OTHER_SENSORS`.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from collections.abc import Callable
from typing import Any

from missiond.bus import VehicleKeys, ZenohBus
from missiond.clock import Clock
from missiond.errors import PayloadError
from missiond.mission.samples import Reading, Sample, SampleLedger, sample_payload
from missiond.vehicle.geodesy import LocalFrame
from missiond.vehicle.link import MavlinkLink

logger = logging.getLogger(__name__)

_SOURCE_CHARS = 32
DEFAULT_MAX_SOURCES = 16
"""`sensor.max_sources`' default: distinct `source` names taken from the zenoh `sensor` key."""
TOO_MANY_SOURCES = "too many sources"
MAX_IGNORED_NAMES = 16
"""Ignored MAVLink sensor names counted one by one; the rest are counted together."""
OTHER_SENSORS = "other sensors (more names)"


def parse_sensor_payload(payload: bytes, now_s: float, frame: LocalFrame | None, max_bytes: int) -> Reading:
    """A `sensor` payload as a Reading (not yet validated); PayloadError when it is not one."""
    body = decode_json(payload, max_bytes)
    if not isinstance(body, dict):
        raise PayloadError("malformed payload", "not a JSON object")
    t_s = number(body, "t_s")
    value = number(body, "value")
    if "x_m" in body or "y_m" in body:
        x_m, y_m = number(body, "x_m"), number(body, "y_m")
    elif "lat_deg" in body and "lon_deg" in body:
        if frame is None:
            raise PayloadError("malformed payload", "lat/lon without a local frame")
        x_m, y_m = _local(frame, number(body, "lat_deg"), number(body, "lon_deg"))
    else:
        raise PayloadError("malformed payload", "needs x_m, y_m or lat_deg, lon_deg")
    source = body.get("source", "sensor")
    if not isinstance(source, str) or not 0 < len(source) <= _SOURCE_CHARS:
        raise PayloadError("malformed payload", "source must be a string of 1-32 characters")
    age_s = now_s - t_s if math.isfinite(t_s) else math.inf
    return Reading(f"zenoh:{source}", value, x_m, y_m, t_s, fix_age_s=age_s)


def decode_json(payload: bytes, max_bytes: int) -> Any:
    """A payload's JSON; PayloadError when it is over `max_bytes` or not JSON."""
    if len(payload) > max_bytes:
        raise PayloadError("oversized payload", f"{len(payload)} bytes > {max_bytes}")
    try:
        return json.loads(payload)
    except (ValueError, RecursionError) as exc:  # ValueError: also bad UTF-8, or a huge integer
        raise PayloadError("malformed payload", f"not JSON: {exc}") from None


def number(body: dict[str, Any], name: str) -> float:
    """`body[name]` as a float (an overflowing integer as inf); PayloadError when it is not a number."""
    value = body.get(name)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise PayloadError("malformed payload", f"{name} must be a number")
    try:
        return float(value)
    except OverflowError:
        return math.inf


def _local(frame: LocalFrame, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)) or abs(lat_deg) > 90 or abs(lon_deg) > 180:
        return math.nan, math.nan  # the ledger rejects it as a non-finite position
    x_m, y_m, _ = frame.to_local(lat_deg, lon_deg)
    return x_m, y_m


class Ingest:
    """Feeds the ledger from the link and from zenoh, publishes accepted samples, commits them."""

    def __init__(
        self,
        ledger: SampleLedger,
        clock: Clock,
        bus: ZenohBus,
        keys: VehicleKeys,
        sensor_name: str,
        *,
        frame: LocalFrame | None,
        max_payload_bytes: int,
        queue_size: int,
        commit: Callable[[], Any],
        commit_period_s: float,
        on_sample: Callable[[Sample], Any] | None = None,
        max_sources: int = DEFAULT_MAX_SOURCES,
    ) -> None:
        self.ledger = ledger
        self.clock = clock
        self.bus = bus
        self.keys = keys
        self.sensor_name = sensor_name
        self.frame = frame
        self.max_payload_bytes = max_payload_bytes
        self.queue_size = queue_size
        self.commit = commit
        self.commit_period_s = commit_period_s
        self.on_sample = on_sample  # e.g. the survey's raw sample log, written as samples arrive
        self.max_sources = max_sources
        self.sources: set[str] = set()
        """The zenoh sources taken so far (at most `max_sources`; never forgotten, so never rotated)."""
        self.ignored: dict[str, int] = {}
        self.epoch_s = 0.0
        """UTC seconds at mission clock 0 (the survey files' epoch)."""

    async def run(self, link: MavlinkLink | None) -> None:
        """Until cancelled: both sources and the group commits."""
        async with asyncio.TaskGroup() as group:
            if link is not None:
                group.create_task(self.from_link(link), name="ingest mavlink")
            group.create_task(self.from_zenoh(), name="ingest zenoh")
            group.create_task(self._commits(), name="ingest commits")

    async def from_link(self, link: MavlinkLink) -> None:
        """Readings of the mapped sensor from the autopilot."""
        depth = self.sensor_name == "depth"
        async for reading in link.sensor_readings():
            if reading.name != self.sensor_name:
                self._ignore(f"other sensor {reading.name!r}"[:64])
                continue
            fix = link.last_fix
            age_s = max(0.0, reading.time_s - fix.time_s) if fix is not None else math.inf
            offered = Reading("mavlink", reading.value, reading.x_m, reading.y_m, reading.time_s, age_s)
            self._accept(self.ledger.offer(offered, depth=depth))

    async def from_zenoh(self) -> None:
        """Readings put on the `sensor` key by external drivers."""
        async for message in self.bus.subscribe(self.keys.sensor, self.queue_size):
            self.offer_payload(message.payload)

    def offer_payload(self, payload: bytes) -> Sample | str:
        """One `sensor` payload: the accepted sample, or the rejection reason."""
        try:
            reading = parse_sensor_payload(payload, time.time(), self.frame, self.max_payload_bytes)
        except PayloadError as exc:
            self.ledger.reject(exc.reason)
            return exc.reason
        if not self._admit(reading.source):
            self.ledger.reject(TOO_MANY_SOURCES)
            return TOO_MANY_SOURCES
        return self._accept(self.ledger.offer(reading))

    def _admit(self, source: str) -> bool:
        """A known source, or a new one while there is room for it."""
        if source in self.sources:
            return True
        if len(self.sources) >= self.max_sources:
            return False
        self.sources.add(source)
        return True

    def _ignore(self, key: str) -> None:
        if key not in self.ignored and len(self.ignored) >= MAX_IGNORED_NAMES:
            key = OTHER_SENSORS
        self.ignored[key] = self.ignored.get(key, 0) + 1

    def _accept(self, result: Sample | str) -> Sample | str:
        if isinstance(result, Sample) and self.on_sample is not None:
            self.on_sample(result)
        return result

    def publish(self, committed: list[Sample]) -> None:
        """This boat's own samples of a group commit on `samples` (a peer's are never published again).

        Published once committed, not when accepted: a sample a crash loses before its commit was never
        heard, so its id, used again after `--resume`, names one sample only (fleet peers rely on it).
        """
        own = self.ledger.vehicle_id
        for sample in committed:
            if sample.vehicle_id in ("", own):
                self.bus.put_json(self.keys.samples, sample_payload(sample, self.utc_s(sample), own))

    def utc_s(self, sample: Sample) -> float:
        """A sample's time in Unix seconds: the autopilot's readings carry mission-clock time."""
        return self.epoch_s + sample.t_s if sample.source == "mavlink" else sample.t_s

    async def _commits(self) -> None:
        while True:
            await asyncio.sleep(self.commit_period_s)  # wall time: durability does not scale with the clock
            await self.commit()
