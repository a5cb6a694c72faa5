"""The GP worker's keys are a trust boundary: forged, unsealed and replayed messages are refused.

The acceptance test is the mapper rig of `test_mapper` (a real zenoh bus, a real worker process) with a
second zenoh session on the daemon's port that captures the real traffic, then writes forged and
replayed `gp/batch` and `gp/posterior` messages. The other tests check the posterior's checks, the
store's resume past a checkpoint that does not restore, and the backlog merge, without processes.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import AsyncIterator
from pathlib import Path

import numpy as np
import pytest

from missiond.bus import VehicleKeys, ZenohBus, ZenohOptions
from missiond.bus.sealed import HEADER_BYTES, Sealer, new_secret
from missiond.clock import LockstepClock
from missiond.config import load_config
from missiond.gp import SGPR, Hyperparameters, SGPROptions, StreamingSGP, StreamingSGPOptions, load_state
from missiond.mission.mapper import START_TIMEOUT_S, Mapper
from missiond.mission.resume import open_record, state_restores
from missiond.mission.samples import Batch, Reading, Sample, SampleLedger, Validator
from missiond.mission.status import MissionStatus
from missiond.mission.store import MissionStore
from missiond.mission.worker import WorkerReply, decode_reply, encode_batch, encode_reply, learn_backlog
from tests.daemon.support import eventually
from tests.daemon.test_mapper import BOUNDS, WORKSPACE, Rig, mapping

FAKE_VALUE = 1000.0
"""What the forged batch claims the water is: a model that learned it would predict near it."""


def _fake_batch(batch_id: int, n: int = 50) -> Batch:
    rng = np.random.default_rng(batch_id)
    xy = rng.uniform(20.0, 80.0, (n, 2))
    return Batch(
        batch_id, tuple(Sample(10_000 + i, 0.0, x, y, FAKE_VALUE, "forged") for i, (x, y) in enumerate(xy))
    )


@contextlib.asynccontextmanager
async def intruder(rig: Rig) -> AsyncIterator[tuple[ZenohBus, dict[str, list[bytes]]]]:
    """A second zenoh session on the daemon's port, recording every `gp/*` message it sees."""
    keys = rig.mapper.keys
    # A client: the daemon's peer routes a client's puts to the worker and the worker's to it (another
    # peer would hear neither: peers route nothing for each other).
    options = ZenohOptions(mode="client", listen=[], connect=list(rig.config.zenoh.listen))
    captured: dict[str, list[bytes]] = {keys.gp_batch: [], keys.gp_posterior: []}
    async with ZenohBus(options) as bus:

        async def record() -> None:
            # One wildcard, as an eavesdropper would.
            async for message in bus.subscribe(keys.gp_batch.removesuffix("batch") + "**"):
                if message.key in captured:
                    captured[message.key].append(message.payload)

        async with asyncio.TaskGroup() as group:
            task = group.create_task(record())
            await asyncio.sleep(0)
            try:
                yield bus, captured
            finally:
                task.cancel()


def _batch_replies(captured: list[bytes]) -> list[bytes]:
    """The captured posteriors that answer a batch (not `ready`), as they were on the wire."""
    return [blob for blob in captured if decode_reply(blob[HEADER_BYTES:]).kind == "batch"]


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(900)
async def test_forged_and_replayed_gp_messages_are_refused_counted_and_mapping_goes_on(
    tmp_path: Path,
) -> None:
    """Unsealed, forged and replayed `gp/batch` and `gp/posterior` from another session: none is learned
    or checkpointed, `status` counts each by reason, the worker is not restarted and a resume works."""
    async with mapping(tmp_path) as rig, intruder(rig) as (bus, captured):
        keys: VehicleKeys = rig.mapper.keys
        batch_id = 0
        for _ in range(5):  # until the intruder's subscriptions have reached the daemon
            rig.offer(30 if batch_id == 0 else 20)
            rig.period()
            batch_id += 1
            await rig.learned(batch_id)
            if captured[keys.gp_batch] and _batch_replies(captured[keys.gp_posterior]):
                break
        assert captured[keys.gp_batch], "the intruder heard no batch"
        assert _batch_replies(captured[keys.gp_posterior]), "the intruder heard no posterior"
        real_batch, real_posterior = (
            captured[keys.gp_batch][0],
            _batch_replies(captured[keys.gp_posterior])[0],
        )
        worker_pid = rig.status.worker_pid
        fake = _fake_batch(batch_id + 1)  # the next id: what the worker would learn next
        forged_reply = encode_reply(
            WorkerReply(
                fake.batch_id, ok=True, pid=worker_pid, merged_ids=[fake.batch_id], n_batch=50, state=b"x"
            )
        )
        stranger = Sealer(new_secret(), worker_pid, seq=10**9)  # the right shape, the wrong secret
        for key, payload in (
            (keys.gp_batch, encode_batch(fake)),
            (keys.gp_posterior, forged_reply),
        ):
            bus.put(key, payload, must_arrive=True)  # not sealed at all
            bus.put(key, stranger.seal(key, payload), must_arrive=True)
        bus.put(keys.gp_batch, real_batch, must_arrive=True)  # real ones, captured and put again
        bus.put(keys.gp_posterior, real_posterior, must_arrive=True)
        await eventually(
            "the daemon's refusals counted",
            lambda: sum(rig.status.worker_rejected_messages.values()) >= 3,
        )
        expected = {"bad tag": 2, "not sealed": 2, "replayed": 2}
        for _ in range(5):  # the worker reports its refusals in its next reply (zenoh orders no two sessions)
            rig.offer(20)
            rig.period()
            batch_id += 1
            await rig.learned(batch_id)
            if rig.status.worker_rejected_messages == expected:
                break
        assert rig.status.worker_rejected_messages == expected
        belief = rig.mapper.belief
        assert belief is not None
        mean, _ = belief.predict(fake.xy)
        assert float(np.abs(mean).max()) < 10.0  # the forged 1000 m readings were not learned
        assert (rig.status.worker_pid, rig.status.worker_restarts) == (worker_pid, 0)
        used = 30 + 20 * (batch_id - 1)  # every real sample, and no other
        checkpoint = rig.store.latest_checkpoint()
        assert checkpoint is not None
        assert (checkpoint.batch_id, checkpoint.samples_used, rig.status.samples_used) == (
            batch_id,
            used,
            used,
        )
        assert state_restores(checkpoint.state)
    store = MissionStore.open(tmp_path / "state", resume=True)
    try:
        ledger = SampleLedger(Validator(BOUNDS, (-50.0, 50.0), fix_max_age_s=2.0))
        point = open_record(store, rig.config, ledger, MissionStatus("usv1"), resume=True)
        assert point.checkpoint is not None
        assert point.checkpoint[0] == batch_id
        assert (ledger.used, ledger.pending) == (used, 0)
        model = load_state(point.checkpoint[1])
        resumed_mean, _ = model.predict(fake.xy)
        np.testing.assert_allclose(resumed_mean, mean, atol=1e-9)
    finally:
        store.close()


# -- the posterior's checks, on a mapper without a worker ---------------------------------------------


def _offline_mapper(tmp_path: Path) -> tuple[Mapper, SampleLedger, MissionStore, MissionStatus]:
    """A mapper whose `_take` is driven by hand: no bus is opened, no worker started."""
    config = load_config(None, ['zenoh.listen=["tcp/127.0.0.1:1"]'])
    ledger = SampleLedger(Validator(BOUNDS, (-50.0, 50.0), fix_max_age_s=2.0))
    store = MissionStore.open(tmp_path / "state", resume=False)
    status = MissionStatus("usv1")
    mapper = Mapper(config, LockstepClock(), ledger, store, ZenohBus(config.zenoh), status, WORKSPACE)
    status.worker_pid = 4242
    return mapper, ledger, store, status


def _in_flight(ledger: SampleLedger, n: int, t0_s: float) -> Batch:
    for i in range(n):
        x_m, y_m = 10.0 + 2.0 * i, 20.0 + (i % 7)
        sample = ledger.offer(Reading("t", math.sin(x_m / 9.0), x_m, y_m, t0_s + 0.1 * i))
        assert not isinstance(sample, str), sample
    batch = ledger.take_batch()
    assert batch is not None
    return batch


def _learned(*batches: Batch) -> bytes:
    gp = StreamingSGP(StreamingSGPOptions())
    gp.update(np.concatenate([b.xy for b in batches]), np.concatenate([b.values for b in batches]))
    return gp.state_bytes()


async def test_a_posterior_becomes_a_checkpoint_only_when_its_ids_count_and_state_check_out(
    tmp_path: Path,
) -> None:
    """Wrong sample count, unknown batch, a state that does not restore: refused and counted, never a
    checkpoint (the worker is marked for a restart); then a merged reply for two batches is taken."""
    mapper, ledger, store, status = _offline_mapper(tmp_path)
    try:
        first, second = _in_flight(ledger, 12, 0.0), _in_flight(ledger, 8, 10.0)
        state = _learned(first, second)
        good = WorkerReply(
            2, ok=True, pid=4242, n_batch=20, learned_ids=[1, 2], merged_ids=[1, 2], state=state
        )
        await mapper._take(WorkerReply(**{**good.__dict__, "n_batch": 19}))
        await mapper._take(WorkerReply(**{**good.__dict__, "merged_ids": [1, 2, 3], "batch_id": 3}))
        await mapper._take(WorkerReply(**{**good.__dict__, "state": b"not a model"}))
        assert status.worker_rejected_messages == {
            "batch ids not awaited": 1,
            "sample count mismatch": 1,
            "state does not restore": 1,
        }
        assert store.latest_checkpoint() is None
        assert mapper.belief is None
        assert [b.batch_id for b in ledger.in_flight()] == [1, 2]
        assert mapper._fault is not None
        await mapper._take(good)
        checkpoint = store.latest_checkpoint()
        assert checkpoint is not None
        assert (checkpoint.batch_id, checkpoint.samples_used, checkpoint.state) == (2, 20, state)
        assert mapper.belief is not None
        assert mapper.belief.batch_id == 2
        assert (status.gp_updates, status.worker_merged_updates, status.worker_batches_merged) == (2, 1, 2)
        assert ledger.in_flight() == []
        assert ledger.balanced()
        before = dict(status.worker_rejected_messages)
        await mapper._take(WorkerReply(3, ok=True, kind="busy", pid=4242))  # a long update under way
        assert (status.gp_updates, status.worker_rejected_messages) == (2, before)
        await mapper._take(WorkerReply(3, ok=True, kind="newer", pid=4242, n_batch=5, state=state))
        assert status.worker_rejected_messages == {**before, "unknown reply kind": 1}
        before = dict(status.worker_rejected_messages)
        await mapper._take(good)  # its second answer (a resend's) changes nothing
        assert (status.gp_updates, status.worker_rejected_messages) == (2, before)
    finally:
        store.close()


def test_resume_skips_a_checkpoint_that_does_not_restore(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """The newest checkpoint is torn: the resume starts from the one before it, with a warning, and the
    samples only the torn one knew are to be learned again."""
    store = MissionStore.open(tmp_path / "state", resume=False)
    ledger = SampleLedger(Validator(BOUNDS, (-50.0, 50.0), fix_max_age_s=2.0))
    first, second = _in_flight(ledger, 12, 0.0), _in_flight(ledger, 8, 10.0)
    store.add_samples([*first.samples, *second.samples])
    store.checkpoint(1, first.sample_ids, 12, _learned(first))
    store.checkpoint(2, second.sample_ids, 20, b"torn bytes")
    store.set_meta(state="running")
    store.close()
    store = MissionStore.open(tmp_path / "state", resume=True)
    try:
        with caplog.at_level(logging.WARNING, logger="missiond.mission.store"):
            resumed = store.resumed(restores=state_restores)
        assert resumed.checkpoint is not None
        assert (resumed.checkpoint.batch_id, resumed.checkpoint.samples_used) == (1, 12)
        assert [s.sample_id for s in resumed.pending] == second.sample_ids
        assert "checkpoint of batch 2" in caplog.text
        assert "does not restore" in caplog.text
    finally:
        store.close()


# -- the backlog merge ------------------------------------------------------------------------------


def test_a_worker_behind_learns_its_backlog_in_one_update_exactly() -> None:
    """Batches 1-3 waiting (and 5, early): one update learns 1-3, equal to 1, 2, 3 one by one and to the
    batch SGPR on all of them (fixed hyperparameters and inducing points); 5 waits for 4."""
    rng = np.random.default_rng(7)
    hyper = Hyperparameters(lengthscale_m=(18.0, 25.0), outputscale=0.8, noise_sd=0.1, mean=0.0)
    z = rng.uniform(0.0, 100.0, (30, 2))
    parts = []
    for n in (40, 25, 60, 10):
        x = rng.uniform(0.0, 100.0, (n, 2))
        parts.append((x, np.sin(x[:, 0] / 15.0) + 0.05 * rng.standard_normal(n)))
    waiting = {1: parts[0], 2: parts[1], 3: parts[2], 5: parts[3]}

    def streaming() -> StreamingSGP:
        options = StreamingSGPOptions()
        return StreamingSGP(options, hyperparameters=hyper, learn_hyperparameters=False, inducing_points=z)

    merged = streaming()
    reply = learn_backlog(merged, waiting, 1)
    assert reply is not None
    assert (reply.ok, reply.batch_id, reply.merged_ids, reply.n_batch) == (True, 3, [1, 2, 3], 125)
    assert list(waiting) == [5]
    assert learn_backlog(merged, waiting, 4) is None  # 5 came early: it waits for 4
    one_by_one = streaming()
    for x, y in parts[:3]:
        one_by_one.update(x, y)
    batch = SGPR(SGPROptions(), hyperparameters=hyper, learn_hyperparameters=False, inducing_points=z)
    batch.update(np.concatenate([p[0] for p in parts[:3]]), np.concatenate([p[1] for p in parts[:3]]))
    xs = rng.uniform(0.0, 100.0, (200, 2))
    m_merged, v_merged = merged.predict(xs)
    for other in (one_by_one, batch):
        m, v = other.predict(xs)
        np.testing.assert_allclose(m_merged, m, rtol=0, atol=1e-6)
        np.testing.assert_allclose(v_merged, v, rtol=0, atol=1e-6)
    restored = load_state(reply.state)
    np.testing.assert_allclose(restored.predict(xs)[0], m_merged, rtol=0, atol=1e-9)


def test_a_worker_still_starting_is_not_declared_stalled(tmp_path: Path) -> None:
    """Before its first answer a worker gets `START_TIMEOUT_S` (a loaded machine's torch import), after
    it the stall bound is `mission.worker_timeout_s` again."""
    mapper, _, store, _ = _offline_mapper(tmp_path)
    try:
        timeout_s = mapper.config.mission.worker_timeout_s
        assert timeout_s < START_TIMEOUT_S
        mapper._first_reply_pending = True
        assert mapper._stall_bound_s(timeout_s) == START_TIMEOUT_S
        mapper._first_reply_pending = False
        assert mapper._stall_bound_s(timeout_s) == timeout_s
    finally:
        store.close()
