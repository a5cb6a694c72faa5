"""One map: peer samples checked, deduplicated by (vehicle, id), stored with their origin, caught up."""

from __future__ import annotations

import asyncio
import contextlib
import csv
import json
import random
import signal
import sqlite3
from collections import Counter
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any, cast

import numpy as np
import pytest
import rasterio

from missiond.bus import VehicleKeys, ZenohBus, ZenohOptions
from missiond.bus.keys import vehicle_of
from missiond.bus.router import Router
from missiond.bus.zenoh_bus import QueryRejectedError, Request
from missiond.config import MissionConfig
from missiond.config.fleet_options import FleetOptions
from missiond.geo.samples_log import SampleLog
from missiond.mission import fleet_samples
from missiond.mission.fleet_samples import (
    DUPLICATE,
    TOO_MANY_PEERS,
    FleetSamples,
    PeerSamples,
    Seen,
    after_parameter,
    history_reply,
    peer_samples,
)
from missiond.mission.resume import open_record
from missiond.mission.samples import Reading, Sample, SampleLedger, Validator, sample_payload
from missiond.mission.status import MissionStatus
from missiond.mission.store import MissionStore
from missiond.ports import free_tcp_port
from tests.daemon.support import balanced, daemon, eventually

BOUNDS = (0.0, 0.0, 100.0, 100.0)
PREFIX = "fleettest"
DAEMON_S = 300.0
"""Wall seconds only a failing test waits for the daemon (torch and a SITL start on shared cores)."""


def _ledger(vehicle_id: str = "usv1") -> SampleLedger:
    return SampleLedger(Validator(BOUNDS, (-50.0, 50.0), fix_max_age_s=2.0), vehicle_id=vehicle_id)


def _body(origin_id: int, value: float = 1.0, x_m: float = 10.0, **extra: Any) -> dict[str, Any]:
    return {"id": origin_id, "t_s": 5.0, "utc_s": 1.7e9 + origin_id, "x_m": x_m, "y_m": 20.0, "value": value,
            "source": "mavlink", **extra}  # fmt: skip


def _own(ledger: SampleLedger, n: int, t0_s: float = 0.0) -> list[Sample]:
    out = []
    for k in range(n):
        got = ledger.offer(Reading("mavlink", float(k % 7), 5.0 + k % 90, 50.0, t0_s + k))
        assert isinstance(got, Sample)
        out.append(got)
    return out


# -- the store ---------------------------------------------------------------------------------------


def test_a_pre_fleet_database_is_migrated_and_resumes_with_its_samples_as_this_boats(tmp_path: Path) -> None:
    """An old `samples` table gets `vehicle_id` and `origin_id` (this boat's, its own ids), and resumes."""
    path = tmp_path / "mission.sqlite"
    db = sqlite3.connect(path)
    db.executescript(
        "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);"
        "CREATE TABLE samples (id INTEGER PRIMARY KEY, t_s REAL, x_m REAL, y_m REAL, value REAL, "
        "source TEXT, batch_id INTEGER);"
        "INSERT INTO meta VALUES ('state', 'running');"
        "INSERT INTO samples VALUES (1, 0.0, 1.0, 1.0, 0.5, 'mavlink', 1), "
        "(2, 1.0, 2.0, 2.0, 0.6, 'mavlink', NULL);"
    )  # fmt: skip
    db.commit()
    db.close()
    store = MissionStore.open(tmp_path, resume=True, vehicle_id="usv1")
    assert store.migrated
    assert store.committed_by_vehicle == {"usv1": 2}
    assert [(s.vehicle_id, s.origin) for s in store.unlearned_samples()] == [("usv1", 2)]
    assert store.last_origin_id("usv1") == 2
    assert store.learned_by_vehicle(1) == {"usv1": 1}
    assert [(s.origin, utc) for s, utc in store.history("usv1", 0, 10)] == [(1, None), (2, None)]
    store.close()
    again = MissionStore.open(tmp_path, resume=True, vehicle_id="usv1")
    assert not again.migrated  # once is enough
    again.close()


def test_a_resumed_fleet_ledger_numbers_its_own_samples_on_and_knows_whose_were_learned(
    tmp_path: Path,
) -> None:
    """`--resume`: own ids go on after the last committed one (peers' rows between them change nothing),
    and `used_by_vehicle` is the checkpoint's."""
    store = MissionStore.open(tmp_path, resume=False, vehicle_id="usv1")
    ledger = _ledger()
    open_record(store, MissionConfig(), ledger, MissionStatus("usv1"), resume=False)
    core = PeerSamples(ledger, "usv1", max_peers=4)
    _own(ledger, 2)
    core.offer("usv2", _body(1))
    _own(ledger, 1, t0_s=10.0)
    store.add_samples(ledger.take_unsaved())
    store.checkpoint(1, [1, 2, 3], 3, _model_state())  # the first two own ones and the peer's
    store.close()
    reopened = MissionStore.open(tmp_path, resume=True, vehicle_id="usv1")
    resumed = _ledger()
    open_record(reopened, MissionConfig(), resumed, MissionStatus("usv1"), resume=True)
    assert resumed.next_own_id == 4
    assert resumed.next_sample_id == 5
    assert resumed.used_by_vehicle == {"usv1": 2, "usv2": 1}
    assert [(s.vehicle_id, s.origin) for s in resumed.take_unsaved() + _pending(resumed)] == [("usv1", 3)]
    assert resumed.balanced()
    reopened.close()


def _pending(ledger: SampleLedger) -> list[Sample]:
    batch = ledger.take_batch()
    return list(batch.samples) if batch is not None else []


def _model_state() -> bytes:
    """A real posterior's bytes (a resume takes only a checkpoint that restores)."""
    from missiond.gp import StreamingSGP, StreamingSGPOptions

    gp = StreamingSGP(StreamingSGPOptions())
    gp.update(np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 1.0]]), np.array([0.5, 0.4, 0.6]))
    return gp.state_bytes()


def test_the_same_sample_of_a_vehicle_is_one_row_however_often_it_is_added(tmp_path: Path) -> None:
    """(vehicle, origin id) is unique: a duplicate is not added again, another boat's same id is."""
    store = MissionStore.open(tmp_path, resume=False, vehicle_id="usv1")
    peer = Sample(1, 0.0, 1.0, 2.0, 3.0, "mavlink", "usv2", 7)
    same_again = Sample(2, 0.0, 1.0, 2.0, 3.0, "mavlink", "usv2", 7)
    other = Sample(3, 0.0, 1.0, 2.0, 3.0, "mavlink", "usv3", 7)
    own = Sample(4, 0.0, 1.0, 2.0, 3.0, "mavlink", "usv1", 1)
    assert store.add_samples([peer, same_again, other, own]) == 3
    assert store.committed_by_vehicle == {"usv1": 1, "usv2": 1, "usv3": 1}
    assert store.origin_ids(exclude="usv1") == {"usv2": [7], "usv3": [7]}
    assert store.count("samples") == 3
    store.close()


def test_the_history_serves_the_utc_time_kept_with_each_sample(tmp_path: Path) -> None:
    """A sample's UTC time is kept at its commit: a later run (another epoch) serves that one."""
    store = MissionStore.open(tmp_path, resume=False, vehicle_id="usv1")
    store.utc_of = lambda s: 1000.0 + s.t_s  # the first run's epoch
    ledger = _ledger()
    store.add_samples(_own(ledger, 2))
    store.utc_of = lambda s: 5000.0 + s.t_s  # a resumed run's
    store.add_samples(_own(ledger, 1, t0_s=100.0))
    reply = json.loads(history_reply(store, "usv1", 0, 10, lambda s: -1.0))
    assert [s["utc_s"] for s in reply["samples"]] == [1000.0, 1001.0, 5100.0]
    store.close()


def test_the_history_is_chunked_and_says_whether_there_is_more(tmp_path: Path) -> None:
    """A history reply holds at most the chunk, in id order, this boat's samples only, and `more`."""
    store = MissionStore.open(tmp_path, resume=False, vehicle_id="usv1")
    ledger = _ledger()
    store.add_samples(_own(ledger, 25))
    store.add_samples([Sample(100, 0.0, 1.0, 2.0, 3.0, "mavlink", "usv2", 1)])

    def chunk(after: int) -> dict[str, Any]:
        reply: dict[str, Any] = json.loads(history_reply(store, "usv1", after, 10, lambda s: s.t_s))
        return reply

    first, last = chunk(0), chunk(20)
    assert [s["id"] for s in first["samples"]] == list(range(1, 11))
    assert first["more"]
    assert first["last_id"] == 25
    assert [s["id"] for s in last["samples"]] == [21, 22, 23, 24, 25]
    assert not last["more"]
    assert {s["vehicle_id"] for s in first["samples"]} == {"usv1"}
    assert after_parameter("after=12") == 12
    assert after_parameter("") == 0
    with pytest.raises(QueryRejectedError, match="integer"):
        after_parameter("after=x")
    store.close()


# -- the ledger and the core ---------------------------------------------------------------------------


def test_peer_samples_are_learned_in_batches_and_counted_by_vehicle() -> None:
    """Own and peer samples share batches; `used_by_vehicle` says whose; the identity balances."""
    ledger = _ledger()
    core = PeerSamples(ledger, "usv1", max_peers=4)
    _own(ledger, 3)
    for k in (1, 2):
        assert isinstance(core.offer("usv2", _body(k)), Sample)
    batch = ledger.take_batch()
    assert batch is not None
    assert len(batch.samples) == 5
    assert [s.source for s in batch.samples[3:]] == ["fleet:mavlink"] * 2  # its time is UTC
    ledger.learned(batch.batch_id)
    assert ledger.used_by_vehicle == {"usv1": 3, "usv2": 2}
    assert ledger.next_own_id == 4  # this boat's ids stay contiguous whatever the peers send
    assert ledger.received == 5
    assert ledger.balanced()


def test_duplicates_bad_payloads_and_refused_samples_never_enter_the_ledger() -> None:
    """A duplicate is counted apart; a malformed, mismatched or invalid sample is a reason; all balance."""
    ledger = _ledger()
    core = PeerSamples(ledger, "usv1", max_peers=2)
    assert isinstance(core.offer("usv2", _body(1)), Sample)
    assert core.offer("usv2", _body(1)) == DUPLICATE
    assert core.offer("usv2", {"id": "one"}) == "malformed payload"
    assert core.offer("usv2", [1, 2]) == "malformed payload"
    assert core.offer("usv2", _body(2, vehicle_id="usv9")) == "vehicle mismatch"
    assert core.offer("usv2", _body(3, x_m=1e6)) == "outside workspace"
    assert core.offer("usv2", _body(4, value=float("nan"))) == "non-finite value"
    assert core.offer("usv2", _body(5, id=True)) == "malformed payload"
    assert core.offer("usv3", _body(1)) != TOO_MANY_PEERS
    assert core.offer("usv4", _body(1)) == TOO_MANY_PEERS
    counters = core.counters
    assert counters.duplicates == 1
    assert counters.received == 10
    assert counters.rejected["malformed payload"] == 3
    assert core.offer("usv2", _body(3)) == DUPLICATE  # refused once is seen: not asked for again
    assert ledger.received == 2
    assert ledger.rejected_total == 0
    assert ledger.balanced()


async def test_mangled_peer_payloads_are_refused_by_reason_and_never_raise() -> None:
    """2,000 seeded mutations of a good payload (bytes flipped, cut, repeated, odd JSON values): each is
    a sample or a reason, and the ledger balances."""
    rng = random.Random(23)
    ledger = _ledger()
    store = MissionStore(Path(":memory:"), "usv1")
    options = FleetOptions(share=["samples"])
    fleet = FleetSamples(cast(Any, None), PeerSamples(ledger, "usv1", max_peers=4), store, options, PREFIX,
                         utc=lambda s: s.t_s)  # fmt: skip
    good = json.dumps(_body(1)).encode()
    odd: list[Any] = [None, True, "x", 1e308, -1, 2**70, [], {}, float("inf")]
    for k in range(2000):
        payload = bytearray(good)
        if k % 3 == 0:
            payload[rng.randrange(len(payload))] = rng.randrange(256)
        elif k % 3 == 1:
            payload = payload[: rng.randrange(len(payload))] * rng.randrange(1, 3)
        else:
            body = _body(rng.randrange(1, 50))
            body[rng.choice(list(body))] = rng.choice(odd)
            payload = bytearray(json.dumps(body).encode())
        result = fleet.take(rng.choice(["usv2", "usv3", "bad id!"]), bytes(payload))
        assert isinstance(result, Sample | str)
    assert ledger.balanced()
    assert fleet.core.counters.received == 2000
    store.close()


def test_a_full_buffer_refuses_a_peer_sample_without_marking_it_seen(monkeypatch: pytest.MonkeyPatch) -> None:
    """Past the ledger's buffer limit a peer sample is `buffer full` and not seen: it is taken later."""
    monkeypatch.setattr(fleet_samples, "BUFFER_LIMIT", 2)
    ledger = _ledger()
    core = PeerSamples(ledger, "usv1", max_peers=4)
    _own(ledger, 2)
    assert core.offer("usv2", _body(1)) == "buffer full"
    assert core.through("usv2") == 0
    ledger.take_batch()
    assert isinstance(core.offer("usv2", _body(1)), Sample)
    assert ledger.balanced()


def test_a_gap_is_seen_and_a_history_that_covers_it_closes_it() -> None:
    """Ids 1, 2, 5 leave a gap at 3; the peer's history (`covered` through 5) closes it."""
    seen = Seen()
    for k in (1, 2, 5):
        seen.add(k)
    assert seen.gap
    assert seen.through == 2
    seen.add(3)
    assert seen.gap
    assert seen.through == 3
    seen.skip_through(5)  # the history said there is no 4
    assert not seen.gap
    assert seen.through == 5
    assert 4 in seen
    assert Seen.of([1, 2, 3, 7]).through == 3


def test_a_restarted_boat_holds_what_its_store_holds() -> None:
    """`peer_samples` fills the core from the store: a peer sample saved is a duplicate after a restart."""
    ledger = _ledger()
    with contextlib.closing(MissionStore(Path(":memory:"), "usv1")) as store:
        store.add_samples([Sample(k, 0.0, 1.0, 2.0, 3.0, "mavlink", "usv2", k) for k in (1, 2, 3)])
        core = peer_samples(ledger, store, FleetOptions(share=["samples"]))
        assert core.through("usv2") == 3
        assert core.offer("usv2", _body(2)) == DUPLICATE
        assert isinstance(core.offer("usv2", _body(4)), Sample)


def test_the_sample_log_says_whose_sample_each_row_is(tmp_path: Path) -> None:
    """`samples.csv` has a `vehicle_id` column."""
    from missiond.geo.frame import Frame

    frame = Frame(origin_lat_deg=50.0, origin_lon_deg=8.0)
    with SampleLog(tmp_path / "samples.csv", frame) as log:
        log.append(1.7e9, 1.0, 2.0, 3.0, vehicle_id="usv2")
    header, row = (tmp_path / "samples.csv").read_text().splitlines()
    assert header.endswith(",vehicle_id")
    assert row.endswith(",usv2")


def test_keys_under_another_prefix_name_no_vehicle() -> None:
    """`vehicle_of` reads the vehicle of a key under the prefix, and nothing of one outside it."""
    assert vehicle_of("fleet/usv2/samples", "fleet") == "usv2"
    assert vehicle_of("other/usv2/samples", "fleet") is None
    assert vehicle_of("fleet", "fleet") is None


# -- over real zenoh ----------------------------------------------------------------------------------


class FakePeer:
    """Another boat: its own store, its history served, its samples published, its liveliness token."""

    def __init__(self, bus: ZenohBus, vehicle_id: str, chunk: int, prefix: str = PREFIX) -> None:
        self.bus = bus
        self.keys = VehicleKeys(prefix, vehicle_id)
        self.ledger = _ledger(vehicle_id)
        self.store = MissionStore(Path(":memory:"), vehicle_id)
        self.chunk = chunk
        self.asked: list[str] = []

    def serve(self) -> None:
        def answer(request: Request) -> bytes:
            self.asked.append(request.parameters)
            after = after_parameter(request.parameters)
            return history_reply(self.store, self.ledger.vehicle_id, after, self.chunk, lambda s: s.t_s)

        self.bus.serve(self.keys.samples_history, answer)
        self.bus.declare_alive(self.keys.alive)

    def commit(self, n: int, *, publish: bool = True) -> list[Sample]:
        samples = _own(self.ledger, n, t0_s=float(self.ledger.next_own_id))
        self.store.add_samples(samples)
        for sample in samples if publish else []:
            self.put(self.keys.samples, sample)
        return samples

    def put(self, key: str, sample: Sample) -> None:
        self.bus.put_json(key, sample_payload(sample, sample.t_s, self.ledger.vehicle_id))


@contextlib.asynccontextmanager
async def _boat(tmp_path: Path, endpoint: str, period_s: float = 0.0) -> AsyncIterator[FleetSamples]:
    store = MissionStore.open(tmp_path / "usv1", resume=False, vehicle_id="usv1")
    options = FleetOptions(
        share=["samples"],
        history_chunk=10,
        catchup_timeout_s=10.0,
        catchup_retry_s=0.2,
        catchup_period_s=period_s,
    )
    async with ZenohBus(ZenohOptions(listen=[endpoint], key_prefix=PREFIX)) as bus:
        core = peer_samples(_ledger(), store, options)
        fleet = FleetSamples(bus, core, store, options, PREFIX, utc=lambda s: s.t_s)
        fleet.serve()
        task = asyncio.create_task(fleet.run())
        try:
            yield fleet
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
            store.close()


@pytest.mark.network
async def test_a_late_boat_catches_up_learns_each_sample_once_and_hears_no_outsider(tmp_path: Path) -> None:
    """Over real zenoh: 25 samples before the boat starts come by the history in chunks of 10; live
    samples, a duplicate, a gap (two samples never published) closed by a catch-up; the peer's second
    session (its token back) asks again and adds nothing; an outsider prefix, a non-fleet key and the
    boat's own id are not heard; the peer reads the boat's own history."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    peer_options = ZenohOptions(listen=[], connect=[endpoint], key_prefix=PREFIX)
    async with _boat(tmp_path, endpoint) as fleet:
        ledger = fleet.core.ledger
        store = fleet.store
        async with ZenohBus(peer_options) as peer_bus:
            peer = FakePeer(peer_bus, "usv2", chunk=10)
            peer.commit(25, publish=False)  # before the boat was up: only the history has them
            peer.serve()
            counters = fleet.core.counters
            await eventually("the history caught up", lambda: fleet.core.through("usv2") == 25, 30.0)
            assert len(peer.asked) == 3
            assert peer.asked[0] == "after=0"
            await eventually("the live stream is subscribed", lambda: _subscribed(peer_bus), 30.0)
            samples = peer.commit(2)  # 26, 27 live
            peer.put(peer.keys.samples, samples[-1])  # 27 again
            peer.commit(2, publish=False)  # 28, 29 lost
            outsider = VehicleKeys("otherfleet", "usv3")
            peer.put(outsider.samples, samples[0])  # another fleet
            peer.put(f"{PREFIX}/usv3/status", samples[0])  # not a samples key
            peer.put(f"{PREFIX}/usv1/samples", samples[0])  # our own id
            peer.commit(1)  # 30: a gap at 28
            await eventually("the gap closed", lambda: fleet.core.through("usv2") == 30, 30.0)
            await eventually("the catch-up ended", lambda: not fleet._queued, 30.0)
            assert counters.duplicates >= 2  # 27 again, and 30 in the gap's catch-up reply
            assert counters.catchup_samples == 25 + 2
            # The boat's own history is served to the peer.
            store.add_samples(_own(ledger, 3))
            replies = await peer_bus.get(f"{PREFIX}/usv1/samples/history?after=1", timeout_s=10.0)
            assert [s["id"] for s in json.loads(replies[0].payload)["samples"]] == [2, 3]
        asked = len(peer.asked)
        async with ZenohBus(peer_options) as again:  # the peer's token appears again
            peer.bus = again
            peer.serve()
            await eventually("asked again", lambda: len(peer.asked) > asked, 30.0)
            await eventually("the catch-up ended", lambda: not fleet._queued and counters.catchups >= 3, 30.0)
        peer_ids = [s.origin for s in ledger.take_unsaved() if s.vehicle_id == "usv2"]
        assert sorted(peer_ids) == list(range(1, 31))  # each once, none from usv3 or usv1
        assert counters.received == counters.duplicates + 30
        assert not counters.rejected
        assert ledger.balanced()


@pytest.mark.network
async def test_the_last_samples_lost_are_found_by_the_periodic_catch_up(tmp_path: Path) -> None:
    """Samples lost at the end of a peer's stream leave no gap; the periodic ask finds them, and so
    does the final one at the boat's end."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    async with _boat(tmp_path, endpoint, period_s=0.2) as fleet:
        async with ZenohBus(ZenohOptions(listen=[], connect=[endpoint], key_prefix=PREFIX)) as peer_bus:
            peer = FakePeer(peer_bus, "usv2", chunk=10)
            peer.serve()
            await eventually("the peer is alive", lambda: "usv2" in fleet.alive, 30.0)
            peer.commit(4, publish=False)  # never heard live, and nothing after them
            await eventually("found", lambda: fleet.core.through("usv2") == 4, 30.0)
            peer.commit(2, publish=False)  # lost again, just before the boat's end
            assert await fleet.final_catch_up(30.0) == 2
        await eventually("the peer is gone", lambda: "usv2" not in fleet.alive, 30.0)
    assert not fleet.core.has_gap("usv2")


@pytest.mark.network
async def test_after_a_router_restart_a_boat_catches_up_what_was_lost(tmp_path: Path) -> None:
    """Both boats clients of a router: samples a peer commits while the router is down are caught up
    once it is back (the peer's token appears again), each once."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    client = ZenohOptions(mode="client", listen=[], connect=[endpoint], key_prefix=PREFIX)
    store = MissionStore.open(tmp_path / "usv1", resume=False, vehicle_id="usv1")
    options = FleetOptions(
        share=["samples"], catchup_timeout_s=10.0, catchup_retry_s=0.2, catchup_period_s=0.0
    )
    with contextlib.ExitStack() as first_router:
        first_router.enter_context(Router([endpoint]))
        async with ZenohBus(client) as boat_bus, ZenohBus(client) as peer_bus:
            core = peer_samples(_ledger(), store, options)
            fleet = FleetSamples(boat_bus, core, store, options, PREFIX, utc=lambda s: s.t_s)
            task = asyncio.create_task(fleet.run())
            peer = FakePeer(peer_bus, "usv2", chunk=10)
            peer.serve()
            await eventually("the peer is alive", lambda: "usv2" in fleet.alive, 30.0)
            first_router.close()  # the router stops; both sessions stay open
            await eventually("the router is gone", lambda: "usv2" not in fleet.alive, 60.0)
            peer.commit(6)  # published into nowhere
            with Router([endpoint]):  # the same endpoint: the clients reconnect to it
                await eventually("caught up", lambda: core.through("usv2") == 6, 120.0)
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
    assert core.counters.catchup_samples == 6  # by the history: the live ones were lost
    taken = [s.origin for s in fleet.core.ledger.take_unsaved() if s.vehicle_id == "usv2"]
    assert sorted(taken) == [1, 2, 3, 4, 5, 6]
    store.close()


@pytest.mark.network
async def test_a_failed_catch_up_is_tried_again_while_the_boat_is_alive(tmp_path: Path) -> None:
    """A history that is not there yet (no queryable) fails the catch-up; it is asked again after
    `catchup_retry_s` while the boat's token is there, and succeeds once its history is served."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    peer_options = ZenohOptions(listen=[], connect=[endpoint], key_prefix=PREFIX)
    async with _boat(tmp_path, endpoint) as fleet, ZenohBus(peer_options) as peer_bus:
        peer = FakePeer(peer_bus, "usv2", chunk=10)
        peer.commit(3, publish=False)
        peer_bus.declare_alive(peer.keys.alive)  # alive, but no history served yet
        await eventually("a failed catch-up", lambda: fleet.core.counters.catchup_failures >= 1, 60.0)
        peer.bus.serve(peer.keys.samples_history, lambda request: history_reply(
            peer.store, "usv2", after_parameter(request.parameters), 10, lambda s: s.t_s))  # fmt: skip
        await eventually("caught up on a retry", lambda: fleet.core.through("usv2") == 3, 60.0)


def _subscribed(peer_bus: ZenohBus, key: str = f"{PREFIX}/usv2/samples") -> bool:
    """The boat's subscription has reached the peer (zenoh declares it asynchronously)."""
    publisher: Any = peer_bus.session.declare_publisher(key)
    try:
        return bool(publisher.matching_status.matching)
    finally:
        publisher.undeclare()


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(900)
async def test_a_real_daemon_learns_a_peers_samples_once_and_says_whose_they_are(tmp_path: Path) -> None:
    """`missiond run` with `fleet.share = ["samples"]` and a fake peer: its 40 earlier samples by the
    history, 3 live ones and a duplicate; all 43 learned once by the daemon's own worker, in the state
    database once, in `samples.csv` under `usv2` and in the map's metadata; the daemon's own history is
    contiguous from 1."""
    state = tmp_path / "state"
    async with daemon(state, mission__duration_s=3000.0, fleet__share=["samples"]) as (run, bus):
        peer = FakePeer(bus, "usv2", chunk=16, prefix="missiond")
        peer.commit(40, publish=False)
        peer.serve()
        await run.wait_status(lambda s: s["fleet_samples_through"].get("usv2") == 40, DAEMON_S)
        await eventually("subscribed", lambda: _subscribed(bus, peer.keys.samples), DAEMON_S)
        live = peer.commit(3)
        peer.put(peer.keys.samples, live[0])
        peer.put("elsewhere/usv3/samples", live[1])  # outside the fleet's prefix
        await run.wait_status(lambda s: s["samples_used_by_vehicle"].get("usv2") == 43, DAEMON_S)
        replies = await bus.get("missiond/usv1/samples/history?after=0", timeout_s=30.0)
        own = json.loads(replies[0].payload)
        run.signal(signal.SIGTERM)
        assert await run.wait(timeout_s=DAEMON_S) == 0, run.log_tail()
    assert [s["id"] for s in own["samples"]] == list(range(1, len(own["samples"]) + 1))
    assert {s["vehicle_id"] for s in own["samples"]} == {"usv1"}
    final = json.loads((state / "status.json").read_text())
    assert final["samples_used_by_vehicle"]["usv2"] == 43
    assert final["samples_accepted_by_vehicle"]["usv2"] == 43
    assert final["fleet_duplicates"] >= 1
    assert final["fleet_samples_rejected"] == {}
    assert balanced(final)
    with contextlib.closing(sqlite3.connect(state / "mission.sqlite")) as db:
        rows = db.execute("SELECT origin_id FROM samples WHERE vehicle_id = 'usv2' ORDER BY origin_id")
        assert [r[0] for r in rows] == list(range(1, 44))
        assert db.execute(
            "SELECT COUNT(*) FROM samples WHERE vehicle_id NOT IN ('usv1', 'usv2')"
        ).fetchone() == (0,)
    with (state / "samples.csv").open() as stream:
        whose = Counter(row["vehicle_id"] for row in csv.DictReader(stream))
    assert whose["usv2"] == 43
    assert set(whose) == {"usv1", "usv2"}
    with rasterio.open(state / "map.tif") as dataset:
        tags = dataset.tags()
    assert tags["vehicles"] == "usv1,usv2"
    assert "usv2=43" in tags["samples_used_by_vehicle"].split(",")
