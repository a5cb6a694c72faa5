"""One map: a fleet boat learns every other boat's committed samples, each once, in its own batches.

With `fleet.share` holding "samples", each boat publishes its own samples on `<prefix>/<vid>/samples`
once they are committed (so a sample a crash lost was never heard), and serves its committed history
on `<prefix>/<vid>/samples/history?after=<id>` in chunks of at most `fleet.history_chunk`. It hears
`<prefix>/*/samples` (never its own, never a key outside the fleet's prefix) and takes each peer
sample that is valid and new into its ledger, from where its own mapper batches it to its own worker.

A sample's identity is `(vehicle_id, origin_id)`. `PeerSamples` (synchronous, the loop's thread only)
knows which ids of each peer this boat has seen: every id up to `through` and the ones above it. It is
filled from the store when the daemon starts, so a restart, a `--resume`, a duplicate delivery or a
catch-up that overlaps the live stream never takes a sample twice (`fleet_duplicates`); the store's
unique index on the identity is the second guard.

Catch-up asks a peer for its history after `through`: when the peer's liveliness token appears (at
start, a late join or a resume: the tokens already there; after a router restart: the tokens again),
when a live sample leaves a gap (a dropped or lost message), every `fleet.catchup_period_s` from each
boat alive (a boat's last samples lost leave no gap to see), and once more at the daemon's end
(`final_catch_up`, bounded). The replies are chunked: the client
asks again from the last id while the peer says there is more. The history is the peer's word on what
exists: once a catch-up ends, `through` moves to the peer's last id, so a hole there (ids it never
committed) is not asked for again and again.

A payload that is not a sample, or a sample this boat refuses (outside its workspace, a value out of
range), is counted by reason in `fleet_samples_rejected` and marked seen (it is not asked for again); neither
enters the ledger, whose identity `received == used + rejected + pending` counts the peer samples it
takes and nothing else of the fleet's (see `missiond.mission.samples`).

zenoh-python has no asyncio API: the subscriptions hand their samples to the loop through the bus's
bounded queues (`call_soon_threadsafe`), the history is answered on a thread of the bus from the
store (thread-safe), and the catch-up queries run in a thread (`ZenohBus.query`), so the loop never
waits on the network.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import re
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import parse_qs

from missiond.bus import VehicleKeys, ZenohBus
from missiond.bus.keys import alive_of_every_vehicle, samples_of_every_vehicle, vehicle_of
from missiond.bus.zenoh_bus import QueryRejectedError, Request
from missiond.config import MissionConfig
from missiond.config.fleet_options import FleetOptions
from missiond.errors import PayloadError
from missiond.mission.ingest import decode_json, number
from missiond.mission.samples import BUFFER_LIMIT, Reading, Sample, SampleLedger, sample_payload
from missiond.mission.status import MissionStatus
from missiond.mission.store import MissionStore

logger = logging.getLogger(__name__)

VEHICLE_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")
MAX_ORIGIN_ID = 2**53
"""Ids above it are refused: JSON numbers past it are not exact, and they would never be contiguous."""
MAX_PAYLOAD_BYTES = 4096
"""One live sample is about 200 bytes."""
MAX_HISTORY_BYTES = 8_000_000
"""A history reply at most (10,000 samples of ~200 bytes is 2 MB)."""
_SOURCE_CHARS = 32
DUPLICATE = "duplicate"
BUFFER_FULL = "buffer full"
TOO_MANY_PEERS = "too many peers"
MAX_CHUNKS = 100_000
"""Chunks one catch-up asks for at most (each must advance; this only bounds a misbehaving peer)."""


def parse_peer_sample(body: Any, vehicle_id: str) -> tuple[int, Reading]:
    """A peer's sample as (origin id, reading); PayloadError when it is not one.

    The reading's time is the sample's UTC seconds (`utc_s`; `t_s` if the peer sent none): a peer's own
    `t_s` may be its mission clock, which means nothing here.
    """
    if not isinstance(body, dict):
        raise PayloadError("malformed payload", "not a JSON object")
    origin_id = body.get("id")
    if isinstance(origin_id, bool) or not isinstance(origin_id, int) or not 0 < origin_id <= MAX_ORIGIN_ID:
        raise PayloadError("malformed payload", f"id must be an integer in 1..{MAX_ORIGIN_ID}")
    claimed = body.get("vehicle_id", vehicle_id)
    if claimed != vehicle_id:
        raise PayloadError("vehicle mismatch", f"{claimed!r} published under {vehicle_id!r}")
    source = body.get("source", "peer")
    if not isinstance(source, str) or not 0 < len(source) <= _SOURCE_CHARS:
        raise PayloadError("malformed payload", "source must be a string of 1-32 characters")
    t_s = number(body, "utc_s") if "utc_s" in body else number(body, "t_s")
    reading = Reading(source, number(body, "value"), number(body, "x_m"), number(body, "y_m"), t_s)
    return origin_id, reading


@dataclass
class Seen:
    """The origin ids of one peer seen so far: all up to `through`, and `above` it."""

    through: int = 0
    above: set[int] = field(default_factory=set)

    def __contains__(self, origin_id: int) -> bool:
        return origin_id <= self.through or origin_id in self.above

    def add(self, origin_id: int) -> None:
        """One more id seen."""
        if origin_id not in self:
            self.above.add(origin_id)
            self._fold()

    def skip_through(self, origin_id: int) -> None:
        """Every id up to `origin_id` is known (the peer's history has no more of them)."""
        if origin_id > self.through:
            self.through = origin_id
            self.above = {i for i in self.above if i > origin_id}
            self._fold()

    @property
    def gap(self) -> bool:
        """Some id above `through` is seen while `through + 1` is not: something was missed."""
        return bool(self.above)

    def _fold(self) -> None:
        while self.through + 1 in self.above:
            self.through += 1
            self.above.discard(self.through)

    @classmethod
    def of(cls, origin_ids: Iterable[int]) -> Seen:
        """The ids held of one peer (from the store)."""
        seen = cls()
        for origin_id in origin_ids:
            seen.add(origin_id)
        return seen


@dataclass
class FleetCounters:
    """What the fleet component counts, for the status."""

    received: int = 0
    """Peer payloads heard (live and in catch-up replies)."""
    rejected: Counter[str] = field(default_factory=Counter)
    duplicates: int = 0
    catchups: int = 0
    """Catch-ups completed (every chunk asked for answered)."""
    catchup_failures: int = 0
    catchup_samples: int = 0
    """Peer samples taken from catch-up replies (the others came live)."""
    history_served: int = 0
    """History queries this boat answered."""


class PeerSamples:
    """The synchronous core: peer samples checked, deduplicated and taken into the ledger."""

    def __init__(
        self,
        ledger: SampleLedger,
        vehicle_id: str,
        *,
        max_peers: int,
        held: dict[str, list[int]] | None = None,
        on_sample: Callable[[Sample], Any] | None = None,
    ) -> None:
        self.ledger = ledger
        self.vehicle_id = vehicle_id
        self.max_peers = max_peers
        self.on_sample = on_sample
        self.counters = FleetCounters()
        self.seen: dict[str, Seen] = {vid: Seen.of(ids) for vid, ids in (held or {}).items()}

    def offer(self, vehicle_id: str, body: Any) -> Sample | str:
        """One peer sample (a decoded payload): the sample taken, or why not (`DUPLICATE` or a reason)."""
        self.counters.received += 1
        seen = self._peer(vehicle_id)
        if seen is None:
            return self._reject(TOO_MANY_PEERS)
        try:
            origin_id, reading = parse_peer_sample(body, vehicle_id)
        except PayloadError as exc:
            return self._reject(exc.reason)
        if origin_id in seen:
            self.counters.duplicates += 1
            return DUPLICATE
        if self.ledger.buffered >= BUFFER_LIMIT:  # the worker is far behind: bounded, and not marked seen
            return self._reject(BUFFER_FULL)
        seen.add(origin_id)
        problem = self.ledger.peer_problem(reading)
        if problem is not None:
            return self._reject(problem)  # seen all the same: it is refused again, not asked for again
        sample = self.ledger.take_peer(reading, vehicle_id, origin_id)
        if self.on_sample is not None:
            self.on_sample(sample)
        return sample

    def refuse(self, reason: str) -> None:
        """A peer payload refused before it named a sample (oversized, not JSON)."""
        self.counters.received += 1
        self._reject(reason)

    def through(self, vehicle_id: str) -> int:
        """The highest id of `vehicle_id` up to which every sample has been seen."""
        seen = self.seen.get(vehicle_id)
        return seen.through if seen is not None else 0

    def has_gap(self, vehicle_id: str) -> bool:
        """Some of `vehicle_id`'s samples were missed (a later one was seen)."""
        seen = self.seen.get(vehicle_id)
        return seen is not None and seen.gap

    def covered(self, vehicle_id: str, last_id: int) -> None:
        """A catch-up ended: `vehicle_id` has nothing more up to `last_id` than what was seen."""
        seen = self._peer(vehicle_id)
        if seen is not None:
            seen.skip_through(min(last_id, MAX_ORIGIN_ID))

    def _peer(self, vehicle_id: str) -> Seen | None:
        seen = self.seen.get(vehicle_id)
        if seen is None and len(self.seen) < self.max_peers:
            seen = self.seen[vehicle_id] = Seen()
        return seen

    def _reject(self, reason: str) -> str:
        self.counters.rejected[reason] += 1
        count = self.counters.rejected[reason]
        if count & (count - 1) == 0:  # the 1st, 2nd, 4th, ...: a flood must not flood the log too
            logger.warning("fleet: refused a peer sample (%s), %d so far", reason, count)
        return reason


def history_reply(store: MissionStore, vehicle_id: str, after_id: int, limit: int, utc: UtcOf) -> bytes:
    """One chunk of `vehicle_id`'s committed samples after `after_id` (JSON)."""
    # The last id first: a sample committed meanwhile is then in this chunk or the next, never skipped.
    last_id = store.last_origin_id(vehicle_id)
    samples = store.history(vehicle_id, after_id, limit + 1)
    more = len(samples) > limit
    samples = samples[:limit]
    body = {
        "vehicle_id": vehicle_id,
        "after": after_id,
        "last_id": last_id,
        "more": more,
        "samples": [sample_payload(s, utc(s) if kept is None else kept, vehicle_id) for s, kept in samples],
    }
    return json.dumps(body, default=float).encode()


UtcOf = Callable[[Sample], float]
"""A sample's time in UTC seconds (the autopilot's samples carry mission-clock time)."""


def after_parameter(parameters: str) -> int:
    """The `after` of a history selector (`after=<id>`, 0 when absent); QueryRejectedError if malformed."""
    values = parse_qs(parameters, keep_blank_values=True).get("after", ["0"])
    try:
        after = int(values[-1])
    except ValueError:
        raise QueryRejectedError(f"after must be an integer, not {values[-1][:32]!r}") from None
    if not 0 <= after <= MAX_ORIGIN_ID:
        raise QueryRejectedError(f"after must be in 0..{MAX_ORIGIN_ID}")
    return after


class FleetSamples:
    """The asyncio adapter: publishes and serves this boat's samples, hears and catches up the others'."""

    def __init__(
        self,
        bus: ZenohBus,
        core: PeerSamples,
        store: MissionStore,
        options: FleetOptions,
        prefix: str,
        *,
        utc: UtcOf,
    ) -> None:
        self.bus = bus
        self.core = core
        self.store = store
        self.options = options
        self.prefix = prefix
        self.keys = VehicleKeys(prefix, core.vehicle_id)
        self.utc = utc
        self._wanted: asyncio.Queue[str] = asyncio.Queue()
        self._queued: set[str] = set()
        self.alive: set[str] = set()
        """The other boats whose liveliness token is there now."""

    def figures(self, status: MissionStatus) -> None:
        """The fleet's sample counters into `status` (the aggregator's refresh: one snapshot)."""
        counters = self.core.counters
        status.fleet_samples_received = counters.received
        status.fleet_samples_rejected = dict(counters.rejected)
        status.fleet_duplicates = counters.duplicates
        status.fleet_samples_dropped = self.bus.dropped[self.samples_key]
        status.fleet_samples_through = {vid: seen.through for vid, seen in sorted(self.core.seen.items())}
        status.fleet_catchups = counters.catchups
        status.fleet_catchup_failures = counters.catchup_failures
        status.fleet_catchup_samples = counters.catchup_samples
        status.fleet_history_served = counters.history_served

    @property
    def samples_key(self) -> str:
        """Where the peers' samples are heard."""
        return samples_of_every_vehicle(self.prefix)

    def serve(self, own_alive: str = "") -> None:
        """Answer history queries (on a thread of the bus: the store is thread-safe).

        Under a fleet prefix other than the daemon's (`own_alive` its token), the boat's liveliness token
        is declared there too: that is where the others look for it.
        """
        self.bus.serve_in_thread(self.keys.samples_history, self._history, threads=1, pending=4)
        if own_alive and self.keys.alive != own_alive:
            self.bus.declare_alive(self.keys.alive)

    def _history(self, request: Request) -> bytes:
        after = after_parameter(request.parameters)
        self.core.counters.history_served += 1  # an int's += on another thread: a count, never a decision
        chunk = self.options.history_chunk
        return history_reply(self.store, self.core.vehicle_id, after, chunk, self.utc)

    def publish(self, committed: Iterable[Sample], own_key: str) -> None:
        """This boat's own samples of a group commit on its fleet `samples` key, unless that is `own_key`.

        The daemon publishes on `own_key` (its `zenoh.key_prefix`) anyway; a fleet under another prefix
        hears them here.
        """
        own = self.core.vehicle_id
        if self.keys.samples == own_key:
            return
        for sample in committed:
            if sample.vehicle_id in ("", own):
                self.bus.put_json(self.keys.samples, sample_payload(sample, self.utc(sample), own))

    async def run(self) -> None:
        """Until cancelled: the live samples, the peers' liveliness, the catch-ups."""
        async with asyncio.TaskGroup() as group:
            group.create_task(self._live(), name="fleet samples")
            group.create_task(self._alive(), name="fleet liveliness")
            group.create_task(self._catchups(), name="fleet catch-up")
            group.create_task(self._periodic(), name="fleet periodic catch-up")

    async def _live(self) -> None:
        queue_size = self.options.samples_queue_size
        async for message in self.bus.subscribe(self.samples_key, queue_size):
            vehicle_id = vehicle_of(message.key, self.prefix)
            if vehicle_id is None or vehicle_id == self.core.vehicle_id:
                continue  # our own samples come back to us: the ledger has them
            self.take(vehicle_id, message.payload)

    def take(self, vehicle_id: str, payload: bytes) -> Sample | str:
        """One live payload of `vehicle_id`; a gap it reveals asks for a catch-up."""
        if not VEHICLE_ID.fullmatch(vehicle_id):
            self.core.refuse("malformed vehicle id")
            return "malformed vehicle id"
        try:
            body = decode_json(payload, MAX_PAYLOAD_BYTES)
        except PayloadError as exc:
            self.core.refuse(exc.reason)
            return exc.reason
        result = self.core.offer(vehicle_id, body)
        if self.core.has_gap(vehicle_id):
            self.want(vehicle_id)
        return result

    async def _alive(self) -> None:
        async for key, alive in self.bus.liveliness(alive_of_every_vehicle(self.prefix)):
            vehicle_id = vehicle_of(key, self.prefix)
            if vehicle_id is None or vehicle_id == self.core.vehicle_id:
                continue
            if not alive:
                self.alive.discard(vehicle_id)
            elif VEHICLE_ID.fullmatch(vehicle_id) and len(self.alive) < self.options.max_peers:
                self.alive.add(vehicle_id)
                self.want(vehicle_id)  # there at our start, joined, or back after a router restart

    async def _periodic(self) -> None:
        # A boat's last samples lost in transit leave no gap to see: a periodic ask finds them (an
        # answer with nothing new is a few bytes).
        period_s = self.options.catchup_period_s
        while period_s > 0:
            await asyncio.sleep(period_s)
            for vehicle_id in sorted(self.alive):
                self.want(vehicle_id)

    def want(self, vehicle_id: str) -> None:
        """Ask `vehicle_id` for what this boat lacks (once: a request already waiting covers it)."""
        if vehicle_id not in self._queued:
            self._queued.add(vehicle_id)
            self._wanted.put_nowait(vehicle_id)

    async def _catchups(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            vehicle_id = await self._wanted.get()
            self._queued.discard(vehicle_id)
            if await self.catch_up(vehicle_id):
                continue
            # Failed: again after a while, not in the way of the other boats' catch-ups; a boat whose
            # token is gone is not asked again until it is back (its token's return asks).
            if vehicle_id in self.alive:
                loop.call_later(self.options.catchup_retry_s, self.want, vehicle_id)

    async def final_catch_up(self, timeout_s: float) -> int:
        """At the mission's end: one last ask of every boat alive, within `timeout_s`; samples taken.

        A boat that ended before this one may have had its last samples lost in transit, with no gap
        to show it and the next periodic ask too late: this boat learns them with its final update.
        """
        before = self.core.counters.catchup_samples
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout_s):
                for vehicle_id in sorted(self.alive):
                    await self.catch_up(vehicle_id)
        return self.core.counters.catchup_samples - before

    async def catch_up(self, vehicle_id: str) -> bool:
        """Everything `vehicle_id` has committed after what this boat has seen; False if it failed."""
        counters = self.core.counters
        after = self.core.through(vehicle_id)
        for _ in range(MAX_CHUNKS):
            body = await self._ask(vehicle_id, after)
            if body is None:
                counters.catchup_failures += 1
                return False
            samples, last_id, more = body
            results = [self.core.offer(vehicle_id, item) for item in samples]
            counters.catchup_samples += sum(isinstance(r, Sample) for r in results)
            if BUFFER_FULL in results:  # not taken, not seen: asked for again later, never skipped
                counters.catchup_failures += 1
                return False
            ids = [i["id"] for i in samples if isinstance(i, dict) and isinstance(i.get("id"), int)]
            advanced = max(ids, default=after)
            if not more or advanced <= after:
                self.core.covered(vehicle_id, max(last_id, advanced) if not more else advanced)
                counters.catchups += 1
                return True
            after = advanced
        return True

    async def _ask(self, vehicle_id: str, after: int) -> tuple[list[Any], int, bool] | None:
        """One chunk of `vehicle_id`'s history after `after`: (samples, its last id, more); None if none."""
        selector = f"{self.prefix}/{vehicle_id}/samples/history?after={after}"
        try:
            replies = await self.bus.query(selector, self.options.catchup_timeout_s)
        except Exception as exc:  # zenoh's errors are not typed: a failed query is a failed catch-up
            logger.warning("fleet: history of %s not asked: %r", vehicle_id, exc)
            return None
        for reply in replies:
            if not reply.ok:
                logger.warning("fleet: history of %s refused: %s", vehicle_id, reply.payload[:200])
                continue
            parsed = self._chunk(vehicle_id, reply.payload)
            if parsed is not None:
                return parsed
        return None

    def _chunk(self, vehicle_id: str, payload: bytes) -> tuple[list[Any], int, bool] | None:
        try:
            body = decode_json(payload, MAX_HISTORY_BYTES)
        except PayloadError as exc:
            self.core.refuse(exc.reason)
            return None
        if not isinstance(body, dict) or body.get("vehicle_id") != vehicle_id:
            self.core.refuse("malformed history")
            return None
        samples, last_id, more = body.get("samples"), body.get("last_id"), body.get("more")
        if not isinstance(samples, list) or not isinstance(last_id, int) or not isinstance(more, bool):
            self.core.refuse("malformed history")
            return None
        return samples, last_id, more


def peer_samples(
    ledger: SampleLedger, store: MissionStore, options: FleetOptions, **kwargs: Any
) -> PeerSamples:
    """The core, with every peer sample the store holds already seen (a restart or `--resume`)."""
    held = store.origin_ids(exclude=ledger.vehicle_id)
    return PeerSamples(ledger, ledger.vehicle_id, max_peers=options.max_peers, held=held, **kwargs)


def build_fleet_samples(
    config: MissionConfig,
    bus: ZenohBus,
    ledger: SampleLedger,
    store: MissionStore,
    *,
    utc: UtcOf,
    on_sample: Callable[[Sample], Any] | None = None,
) -> FleetSamples | None:
    """The fleet's samples for the daemon when `fleet.share` holds "samples", else None."""
    fleet = config.fleet
    if not fleet.shares_samples:
        return None
    core = peer_samples(ledger, store, fleet, on_sample=on_sample)
    store.utc_of = utc  # kept with each sample: this run's epoch is not the one of a resumed run's first
    return FleetSamples(bus, core, store, fleet, fleet.prefix(config.zenoh.key_prefix), utc=utc)
