"""Sensor readings become training data: checked, numbered, batched, and accounted for until learned.

A reading that cannot be trusted (NaN or infinite value or position, a value outside the sensor's range,
a position outside the workspace, a stale fix, a timestamp that goes backwards or repeats) is rejected
with a reason, counted, and never reaches the GP. Every accepted sample gets an id and stays in the
ledger until the model has learned it; a batch whose update failed is put back in front. So, at every
moment,

    received == used + rejected + pending

where `pending` is what is buffered or in a batch the worker has not yet learned.

In a fleet (`fleet.share` with "samples") the ledger also takes the other boats' accepted samples
(`take_peer`): a peer sample counts once it is taken (received, then pending, then used) and the
identity holds over both. What never enters the ledger is counted by the fleet component instead
(a malformed or invalid peer payload: `fleet_rejected`; one already held: `fleet_duplicates`), so
`rejected` stays this boat's own readings' rejections. A sample's identity is `(vehicle_id,
origin_id)`: this boat numbers its own samples 1, 2, 3, ... (`next_own_id`, what it publishes), and
every sample, its own and the peers', also gets a local `sample_id` (the store's row, the batches').
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from missiond.field.types import Bounds

PEER_SOURCE = "fleet:"
"""The source of another boat's sample begins so (`fleet:mavlink`): never taken for this boat's own."""
BUFFER_LIMIT = 200_000
"""Samples held between two GP batches at most (11 hours at 5 Hz): past it, readings are rejected."""


@dataclass(frozen=True)
class Reading:
    """One raw reading of the mapped quantity, from MAVLink or the zenoh `sensor` key."""

    source: str
    value: float
    x_m: float
    y_m: float
    t_s: float
    """Mission time the reading was taken (the source's own clock)."""
    fix_age_s: float = 0.0
    """How old the position was when the reading was paired with it."""


@dataclass(frozen=True, slots=True)  # 232 B a sample, not 280: a backlog may hold BUFFER_LIMIT
class Sample:
    """An accepted reading: an id, where, when and the value in the map's quantity."""

    sample_id: int
    t_s: float
    x_m: float
    y_m: float
    value: float
    source: str
    vehicle_id: str = ""
    """The boat that measured it ("" before fleets: this boat)."""
    origin_id: int = 0
    """Its id on that boat (what the boat publishes; 0: the same as `sample_id`)."""

    @property
    def origin(self) -> int:
        """The id on the boat that measured it."""
        return self.origin_id or self.sample_id


def sample_payload(sample: Sample, utc_s: float, vehicle_id: str) -> dict[str, Any]:
    """What a boat publishes on `samples` (and serves in its history) of one of its own committed samples."""
    return {
        "id": sample.origin,
        "t_s": sample.t_s,
        "utc_s": utc_s,
        "x_m": sample.x_m,
        "y_m": sample.y_m,
        "value": sample.value,
        "source": sample.source,
        "vehicle_id": vehicle_id,
    }


@dataclass(frozen=True)
class Batch:
    """Samples the worker learns in one `update`; `batch_id` orders batches and makes resends idempotent."""

    batch_id: int
    samples: tuple[Sample, ...]

    @property
    def xy(self) -> NDArray[np.float64]:
        """(n, 2) positions in metres."""
        return np.array([(s.x_m, s.y_m) for s in self.samples], dtype=np.float64).reshape(-1, 2)

    @property
    def values(self) -> NDArray[np.float64]:
        """(n,) values."""
        return np.array([s.value for s in self.samples], dtype=np.float64)

    @property
    def sample_ids(self) -> list[int]:
        """The ids of the samples in this batch."""
        return [s.sample_id for s in self.samples]


@dataclass(frozen=True)
class Validator:
    """The checks of one mapped sensor: its valid range, the workspace, how old a fix may be."""

    bounds_m: Bounds
    value_range: tuple[float, float] = (-1.0e4, 1.0e4)
    fix_max_age_s: float = 2.0

    def problem(self, reading: Reading, last_t_s: float | None) -> str | None:
        """Why `reading` is rejected, or None; `last_t_s` is the time of the source's previous reading."""
        if not math.isfinite(reading.value):
            return "non-finite value"
        if not (math.isfinite(reading.x_m) and math.isfinite(reading.y_m)):
            return "non-finite position"
        if not math.isfinite(reading.t_s):
            return "non-finite time"
        low, high = self.value_range
        if not low <= reading.value <= high:
            return "value out of range"
        x0, y0, width, height = self.bounds_m
        if not (x0 <= reading.x_m <= x0 + width and y0 <= reading.y_m <= y0 + height):
            return "outside workspace"
        if reading.fix_age_s > self.fix_max_age_s:
            return "stale fix"
        if reading.fix_age_s < -self.fix_max_age_s:
            return "timestamp in the future"
        if last_t_s is not None and reading.t_s == last_t_s:
            return "repeated timestamp"
        if last_t_s is not None and reading.t_s < last_t_s:
            return "timestamp backwards"
        return None


@dataclass
class SampleLedger:
    """Every reading offered, and where each accepted sample is: buffered, in a batch, or learned."""

    validator: Validator
    vehicle_id: str = ""
    """This boat's id, stamped on its own samples."""
    received: int = 0
    used: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    accepted_by_source: Counter[str] = field(default_factory=Counter)
    used_by_vehicle: Counter[str] = field(default_factory=Counter)
    """Samples learned by the boat that measured them (this boat's own under `vehicle_id`)."""
    peer_taken: int = 0
    """Peer samples taken into the ledger (part of `received`)."""
    next_sample_id: int = 1
    next_own_id: int = 1
    """The id of this boat's next own sample (contiguous: the fleet's catch-up asks by it)."""
    next_batch_id: int = 1
    _buffer: list[Sample] = field(default_factory=list)
    _in_flight: dict[int, Batch] = field(default_factory=dict)
    _last_t_s: dict[str, float] = field(default_factory=dict)
    _unsaved: list[Sample] = field(default_factory=list)

    def offer(self, reading: Reading, *, depth: bool = False) -> Sample | str:
        """Take one reading: the accepted sample, or the reason it was rejected.

        `depth` readings (DISTANCE_SENSOR, positive down) become elevation, the quantity the field holds.
        """
        self.received += 1
        reason = self.validator.problem(reading, self._last_t_s.get(reading.source))
        if reason is None and len(self._buffer) >= BUFFER_LIMIT:
            reason = "buffer full"
        if reason is not None:
            self.rejected[reason] += 1
            return reason
        self._last_t_s[reading.source] = reading.t_s
        self.accepted_by_source[reading.source] += 1
        value = -reading.value if depth else reading.value
        sample = Sample(
            self.next_sample_id,
            reading.t_s,
            reading.x_m,
            reading.y_m,
            value,
            reading.source,
            self.vehicle_id,
            self.next_own_id,
        )
        self.next_sample_id += 1
        self.next_own_id += 1
        self._buffer.append(sample)
        self._unsaved.append(sample)
        return sample

    def peer_problem(self, reading: Reading) -> str | None:
        """Why a peer's sample is refused (its value, position, time), or None.

        Neither the fix age nor the order of its timestamps is checked: the boat that measured it did,
        and a catch-up delivers a peer's samples out of order with the live ones.
        """
        return self.validator.problem(dataclasses.replace(reading, fix_age_s=0.0), None)

    def take_peer(self, reading: Reading, vehicle_id: str, origin_id: int) -> Sample:
        """A peer's sample, checked by `peer_problem` and not yet held, into the buffer under a local id.

        Its source is `fleet:<the peer's source>` and its time UTC seconds: only this boat's own
        `mavlink` samples carry mission-clock time (the survey files and replays read them so).
        """
        self.received += 1
        self.peer_taken += 1
        sample = Sample(
            self.next_sample_id,
            reading.t_s,
            reading.x_m,
            reading.y_m,
            reading.value,
            f"{PEER_SOURCE}{reading.source}",
            vehicle_id,
            origin_id,
        )
        self.next_sample_id += 1
        self._buffer.append(sample)
        self._unsaved.append(sample)
        return sample

    def reject(self, reason: str) -> None:
        """Count an input that never became a reading (a malformed zenoh payload)."""
        self.received += 1
        self.rejected[reason] += 1

    def restore_pending(self, samples: list[Sample]) -> None:
        """On resume: samples already accepted (and saved) that the checkpoint had not learned."""
        self.received += len(samples)
        self._buffer = [*samples, *self._buffer]
        if samples:
            self.next_sample_id = max(self.next_sample_id, max(s.sample_id for s in samples) + 1)

    def take_unsaved(self) -> list[Sample]:
        """Accepted samples not yet handed to the store (a group commit takes them all)."""
        unsaved, self._unsaved = self._unsaved, []
        return unsaved

    def take_batch(self, through_id: int | None = None) -> Batch | None:
        """The buffered samples (with ids up to `through_id`: the committed ones) as the next batch.

        None when there are none; the batch is in flight until learned. Samples are only learned once
        saved, so a checkpoint never knows a sample the database does not.
        """
        taken = [s for s in self._buffer if through_id is None or s.sample_id <= through_id]
        if not taken:
            return None
        batch = Batch(self.next_batch_id, tuple(taken))
        self.next_batch_id += 1
        self._buffer = [s for s in self._buffer if through_id is not None and s.sample_id > through_id]
        self._in_flight[batch.batch_id] = batch
        return batch

    def learned(self, batch_id: int) -> Batch | None:
        """The worker learned `batch_id`: its samples are used. None if it was not in flight (a resend)."""
        batch = self._in_flight.pop(batch_id, None)
        if batch is not None:
            self.used += len(batch.samples)
            self.used_by_vehicle.update(s.vehicle_id or self.vehicle_id for s in batch.samples)
        return batch

    def failed(self, batch_id: int) -> None:
        """The update of `batch_id` failed: its samples go back in front, learned with the next batch."""
        batch = self._in_flight.pop(batch_id, None)
        if batch is not None:
            self._buffer = [*batch.samples, *self._buffer]

    def in_flight(self) -> list[Batch]:
        """Batches sent and not yet learned, oldest first."""
        return [self._in_flight[k] for k in sorted(self._in_flight)]

    @property
    def buffered(self) -> int:
        """Accepted samples not yet in a batch."""
        return len(self._buffer)

    @property
    def pending(self) -> int:
        """Accepted samples not yet learned: buffered or in flight."""
        return self.buffered + sum(len(b.samples) for b in self._in_flight.values())

    @property
    def rejected_total(self) -> int:
        """All rejections, whatever the reason."""
        return sum(self.rejected.values())

    def balanced(self) -> bool:
        """The accounting identity `received == used + rejected + pending`."""
        return self.received == self.used + self.rejected_total + self.pending
