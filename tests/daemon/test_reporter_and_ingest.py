"""The reporter and the ingest alone, over a stand-in bus: what they publish, serve and count."""

from __future__ import annotations

import json
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from types import SimpleNamespace
from typing import Any, cast

import pytest

from missiond.bus import VehicleKeys
from missiond.bus.zenoh_bus import QueryRejectedError, Request
from missiond.clock import LockstepClock
from missiond.mission.ingest import MAX_IGNORED_NAMES, OTHER_SENSORS, TOO_MANY_SOURCES, Ingest
from missiond.mission.mapquery import MapServer
from missiond.mission.reporter import Reporter
from missiond.mission.samples import Sample, SampleLedger, Validator
from missiond.mission.status import MissionStatus
from missiond.planning import Workspace

KEYS = VehicleKeys("missiond", "usv1")
WORKSPACE = Workspace(bounds_m=(0.0, 0.0, 100.0, 100.0), obstacles=[], clearance_m=1.0)


class _Bus:
    """Records what is put and served."""

    def __init__(self) -> None:
        self.puts: list[tuple[str, bytes]] = []
        self.served: dict[str, Callable[[Request], Any]] = {}
        self.alive: list[str] = []

    def put(self, key: str, payload: bytes, *, must_arrive: bool = False) -> None:
        self.puts.append((key, payload))

    def put_json(self, key: str, value: object) -> None:
        self.put(key, json.dumps(value).encode())

    def serve(self, key: str, answer: Callable[[Request], bytes | None]) -> None:
        self.served[key] = answer

    def serve_async(self, key: str, answer: Callable[[Request], Awaitable[bytes]]) -> None:
        self.served[key] = answer

    def serve_in_thread(
        self, key: str, answer: Callable[[Request], bytes | None], *, threads: int = 2, pending: int = 8
    ) -> None:
        self.served[key] = answer

    def declare_alive(self, key: str) -> None:
        self.alive.append(key)

    async def subscribe(self, key: str, queue_size: int = 0) -> AsyncIterator[Any]:
        for _ in ():
            yield None

    def on(self, key: str) -> list[bytes]:
        return [payload for put_key, payload in self.puts if put_key == key]


def _reporter(bus: _Bus, status: MissionStatus, refreshed: list[int]) -> Reporter:
    async def save_progress(progress: dict[str, Any]) -> None:
        """Nothing to save."""

    mapper = cast(Any, type("NoBelief", (), {"belief": None})())
    return Reporter(
        cast(Any, bus),
        KEYS,
        status,
        mapper,
        MapServer(WORKSPACE),
        refresh=lambda: refreshed.append(1),
        healthy=lambda: True,
        save_progress=save_progress,
        figures=lambda: None,
    )


def test_the_reporter_serves_its_keys_and_cmd_only_when_commands_are_allowed() -> None:
    """status, map, map state and path always; `cmd` with a handler; the liveliness token."""
    for commands, with_cmd in ((None, False), (cast(Any, lambda request: b""), True)):
        bus = _Bus()
        _reporter(bus, MissionStatus("usv1"), []).serve(commands)
        assert {KEYS.status, KEYS.map, KEYS.map_state, KEYS.path} <= set(bus.served)
        assert (KEYS.cmd in bus.served) == with_cmd
        assert bus.alive == [KEYS.alive]


def test_a_published_status_is_refreshed_first_and_served_as_published() -> None:
    """`publish_status` refreshes, puts the status, and the `status` query answers the same bytes."""
    bus, status = _Bus(), MissionStatus("usv1", samples_used=5)
    refreshed: list[int] = []
    reporter = _reporter(bus, status, refreshed)
    reporter.serve(None)
    reporter.publish_status()
    [published] = bus.on(KEYS.status)
    assert refreshed == [1]
    assert json.loads(published)["samples_used"] == 5
    assert bus.served[KEYS.status](Request(KEYS.status, "", b"")) == published


def test_map_queries_before_the_first_update_are_refused_and_the_path_is_kept() -> None:
    """No belief: `map` is refused with why; a published path is what `path` answers."""
    bus = _Bus()
    reporter = _reporter(bus, MissionStatus("usv1"), [])
    reporter.serve(None)
    with pytest.raises(QueryRejectedError, match="no map yet"):
        bus.served[KEYS.map](Request(KEYS.map, "", b""))
    assert bus.served[KEYS.path](Request(KEYS.path, "", b"")) is None
    reporter.publish_path([[0.0, 0.0], [10.0, 0.0]], {"planner": "rrtstar"})
    answer = json.loads(bus.served[KEYS.path](Request(KEYS.path, "", b"")))
    assert answer["waypoints"] == [[0.0, 0.0], [10.0, 0.0]]
    assert answer["track"] == []


def _ingest(bus: _Bus, ledger: SampleLedger, logged: list[Sample], max_sources: int = 16) -> Ingest:
    return Ingest(
        ledger,
        LockstepClock(),
        cast(Any, bus),
        KEYS,
        "depth",
        frame=None,
        max_payload_bytes=512,
        queue_size=8,
        commit=lambda: None,
        commit_period_s=1.0,
        on_sample=logged.append,
        max_sources=max_sources,
    )


def test_a_good_sensor_payload_is_logged_and_published_and_a_bad_one_counted() -> None:
    """An accepted reading reaches the survey log at once and the `samples` key once committed (with the
    boat's id and its UTC time); a malformed one is a rejection."""
    bus = _Bus()
    logged: list[Sample] = []
    ledger = SampleLedger(Validator(WORKSPACE.bounds_m, (-50.0, 50.0), fix_max_age_s=2.0), vehicle_id="usv1")
    ingest = _ingest(bus, ledger, logged)
    reading = {"t_s": time.time(), "value": -3.0, "x_m": 10.0, "y_m": 20.0, "source": "probe"}
    sample = ingest.offer_payload(json.dumps(reading).encode())
    assert isinstance(sample, Sample)
    assert logged == [sample]
    assert bus.on(KEYS.samples) == []  # not before its commit: a crash could still lose it
    ingest.publish(ledger.take_unsaved())
    [published] = bus.on(KEYS.samples)
    body = json.loads(published)
    assert (body["value"], body["id"], body["vehicle_id"], body["utc_s"]) == (-3.0, 1, "usv1", reading["t_s"])
    assert ingest.offer_payload(b"not json") == "malformed payload"
    assert ledger.rejected == {"malformed payload": 1}
    assert ledger.balanced()


def test_distinct_source_names_past_the_bound_are_rejected_and_counted_not_kept() -> None:
    """The first `max_sources` names are taken; a reading naming one more is `too many sources`, and the
    status's per-source table stays at the bound however many names are made up."""
    bus = _Bus()
    ledger = SampleLedger(Validator(WORKSPACE.bounds_m, (-50.0, 50.0), fix_max_age_s=2.0))
    ingest = _ingest(bus, ledger, [], max_sources=3)
    now = time.time()

    def offer(source: str, k: int) -> Sample | str:
        reading = {"t_s": now - 1.0 + k * 1e-3, "value": 1.0, "x_m": 10.0, "y_m": 20.0, "source": source}
        return ingest.offer_payload(json.dumps(reading).encode())

    for k in range(500):
        offer(f"driver{k}", k)
    assert ledger.rejected == {TOO_MANY_SOURCES: 497}
    assert set(ledger.accepted_by_source) == {"zenoh:driver0", "zenoh:driver1", "zenoh:driver2"}
    assert isinstance(offer("driver1", 600), Sample)  # a source already taken keeps being taken
    assert offer("driver999", 601) == TOO_MANY_SOURCES
    assert ledger.balanced()


class _Link:
    """Readings of other MAVLink sensors than the mapped one, each under a new name."""

    last_fix = None

    def __init__(self, names: int) -> None:
        self.names = names

    async def sensor_readings(self) -> AsyncIterator[Any]:
        for k in range(self.names):
            yield SimpleNamespace(name=f"n{k}", value=1.0, x_m=1.0, y_m=1.0, time_s=float(k))


async def test_ignored_mavlink_sensor_names_are_counted_by_name_up_to_a_bound() -> None:
    """Past `MAX_IGNORED_NAMES` names the readings of other MAVLink sensors are counted together."""
    ledger = SampleLedger(Validator(WORKSPACE.bounds_m, (-50.0, 50.0), fix_max_age_s=2.0))
    ingest = _ingest(_Bus(), ledger, [])
    await ingest.from_link(cast(Any, _Link(MAX_IGNORED_NAMES + 40)))
    assert len(ingest.ignored) == MAX_IGNORED_NAMES + 1
    assert ingest.ignored["other sensor 'n0'"] == 1
    assert ingest.ignored[OTHER_SENSORS] == 40
    assert ledger.received == 0  # not the mapped quantity: never offered
