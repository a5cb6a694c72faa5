"""The mapper alone: a real zenoh bus, a real GP worker process, the store in a temp dir, a lockstep clock.

The clock moves only when the test advances it, so each update period forms exactly one batch; the
worker learns in wall time, which the test waits for as events (bounded), never as fixed sleeps.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
import os
import signal
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from missiond.bus import ZenohBus
from missiond.clock import LockstepClock
from missiond.config import MissionConfig, load_config
from missiond.gp import ExactGP
from missiond.mission.mapper import Belief, Mapper
from missiond.mission.samples import Reading, SampleLedger, Validator
from missiond.mission.status import MissionStatus
from missiond.mission.store import MissionStore
from missiond.mission.worker import WorkerReply
from missiond.planning import Workspace
from missiond.ports import free_tcp_port
from tests.daemon.support import eventually

pytestmark = [pytest.mark.network, pytest.mark.slow, pytest.mark.timeout(900)]

BOUNDS = (0.0, 0.0, 100.0, 100.0)
WORKSPACE = Workspace(bounds_m=BOUNDS, obstacles=[], clearance_m=1.0)
WAIT_S = 60.0
"""What only a bug would exceed: a worker importing torch on two busy cores takes a few seconds."""


@dataclass
class Rig:
    """One mapper and what it was built from; `beliefs` are those `on_update` saw, in order."""

    mapper: Mapper
    config: MissionConfig
    clock: LockstepClock
    ledger: SampleLedger
    store: MissionStore
    status: MissionStatus
    beliefs: list[Belief] = field(default_factory=list)
    _t_s: float = 0.0

    def offer(self, n: int) -> None:
        """`n` accepted readings along a line through the workspace (a smooth field)."""
        for i in range(n):
            self._t_s += 0.2
            x_m = 5.0 + (self._t_s * 7.0) % 90.0
            y_m = 10.0 + i % 80
            value = math.sin(x_m / 15.0) + 0.5 * math.cos(y_m / 20.0)
            sample = self.ledger.offer(Reading("t", value, x_m, y_m, self._t_s))
            assert not isinstance(sample, str), sample

    def period(self) -> None:
        """One update period of mission time: the mapper forms its batch."""
        self.clock.advance(self.config.gp.update_period_s)

    async def learned(self, batch_id: int) -> Belief:
        """The belief once it ends with `batch_id`."""
        await eventually(
            f"belief of batch {batch_id}",
            lambda: self.mapper.belief is not None and self.mapper.belief.batch_id >= batch_id,
            timeout_s=300.0,  # a worker process's start and first update, on a loaded machine
        )
        assert self.mapper.belief is not None
        return self.mapper.belief


@contextlib.asynccontextmanager
async def mapping(tmp_path: Path) -> AsyncIterator[Rig]:
    """A running mapper (its worker answered); on exit the mapper is cancelled and its worker stopped."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    # Stall detection is not under test: on a loaded machine a restarted worker importing torch can be
    # silent for longer than the default 30 s, and a second restart would only make the test slower.
    overrides = [f'zenoh.listen=["{endpoint}"]', 'zenoh.mode="peer"', "mission.worker_timeout_s=600.0"]
    config = load_config(None, overrides)
    clock = LockstepClock()
    ledger = SampleLedger(Validator(BOUNDS, (-50.0, 50.0), fix_max_age_s=2.0))
    store = MissionStore.open(tmp_path / "state", resume=False)
    status = MissionStatus("usv1")
    async with ZenohBus(config.zenoh) as bus:
        mapper = Mapper(config, clock, ledger, store, bus, status, WORKSPACE)
        rig = Rig(mapper, config, clock, ledger, store, status)
        mapper.on_update = rig.beliefs.append
        task = asyncio.create_task(mapper.run())
        try:
            await eventually(
                "the worker's first answer", lambda: mapper.ready.is_set() or task.done(), timeout_s=300.0
            )
            assert not task.done(), task
            yield rig
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            store.close()


async def test_each_period_forms_one_batch_the_worker_learns_and_the_store_checkpoints(
    tmp_path: Path,
) -> None:
    """A period's samples become one batch; its belief, checkpoint and counters follow, batch by batch."""
    async with mapping(tmp_path) as rig:
        assert rig.mapper.belief is None
        rig.offer(30)
        rig.clock.advance(rig.config.gp.update_period_s / 2)
        for _ in range(10):
            await asyncio.sleep(0)  # whatever a half period woke has run: nothing did
        assert (rig.status.gp_batches, rig.ledger.buffered) == (0, 30)
        rig.clock.advance(rig.config.gp.update_period_s / 2)
        first = await rig.learned(1)
        assert first.batch_id == 1
        await eventually("the first checkpoint", lambda: rig.store.latest_checkpoint() is not None)
        checkpoint = rig.store.latest_checkpoint()
        assert checkpoint is not None
        assert (checkpoint.batch_id, checkpoint.samples_used, checkpoint.state) == (1, 30, first.state)
        assert (rig.status.gp_batches, rig.status.gp_updates, rig.status.samples_used) == (1, 1, 30)

        rig.offer(20)
        rig.period()
        second = await rig.learned(2)
        assert second.batch_id == 2
        assert second.version > first.version
        assert (rig.status.gp_batches, rig.status.gp_updates, rig.status.samples_used) == (2, 2, 50)
        assert [b.batch_id for b in rig.beliefs] == [1, 2]
        assert rig.store.unlearned_samples() == []
        learning = rig.store.learning()  # each update's learning runs, stored with its checkpoint
        assert sorted(learning) == [1, 2]
        assert [len(runs) for runs in learning.values()] == [1, 2]  # warm-up: then from last and fresh
        assert all(run.evaluations > 0 for runs in learning.values() for run in runs)
        assert rig.ledger.balanced()
        assert rig.ledger.pending == 0
        mean, var = second.predict(np.array([[50.0, 50.0], [20.0, 70.0]]))
        assert mean.shape == var.shape == (2,)
        assert bool((var > 0.0).all())


async def test_a_killed_worker_is_restarted_and_learns_what_it_had_not_answered(tmp_path: Path) -> None:
    """kill -9 of the worker with a batch in flight: a new worker, and that batch is learned after all."""
    async with mapping(tmp_path) as rig:
        rig.offer(30)
        rig.period()
        await rig.learned(1)
        first_pid = rig.status.worker_pid
        rig.offer(25)
        rig.period()
        await eventually("the second batch sent", lambda: rig.status.gp_batches == 2)
        os.kill(first_pid, signal.SIGKILL)
        await eventually(
            "a restarted worker",
            lambda: rig.status.worker_restarts == 1 and rig.status.worker_pid not in (0, first_pid),
        )
        second = await rig.learned(2)
        assert second.batch_id == 2
        assert rig.status.samples_used == 55
        rig.offer(10)
        rig.period()
        third = await rig.learned(3)  # the new worker goes on learning
        assert third.batch_id == 3
        assert rig.status.samples_used == 65
        assert rig.status.worker_restarts == 1


async def test_final_update_learns_the_last_samples_and_every_batch_in_flight(tmp_path: Path) -> None:
    """A batch still in flight and samples no period took yet: `final_update` returns once all are learned."""
    async with mapping(tmp_path) as rig:
        rig.offer(30)
        rig.period()
        await eventually("the first batch sent", lambda: rig.status.gp_batches == 1)
        rig.offer(15)  # no period ends for these: only the final update takes them
        assert await rig.mapper.final_update(timeout_s=WAIT_S)
        assert rig.ledger.in_flight() == []
        assert rig.ledger.pending == 0
        assert rig.status.gp_batches == 2
        assert rig.status.samples_used == 45
        belief = rig.mapper.belief
        assert belief is not None
        assert belief.batch_id == 2
        checkpoint = rig.store.latest_checkpoint()
        assert checkpoint is not None
        assert (checkpoint.batch_id, checkpoint.samples_used) == (2, 45)


async def test_a_reply_restoring_while_its_worker_is_replaced_settles_nothing(tmp_path: Path) -> None:
    """A restart begins while an old worker's posterior restores: that reply is dropped, its batch stays in
    flight for the new worker (started from it), and the new worker's own reply of it is taken."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    config = load_config(None, [f'zenoh.listen=["{endpoint}"]', 'zenoh.mode="peer"'])
    ledger = SampleLedger(Validator(BOUNDS, (-50.0, 50.0), fix_max_age_s=2.0))
    store = MissionStore.open(tmp_path / "state", resume=False)
    status = MissionStatus("usv1")
    async with ZenohBus(config.zenoh) as bus:
        mapper = Mapper(config, LockstepClock(), ledger, store, bus, status, WORKSPACE)
        rig = Rig(mapper, config, LockstepClock(), ledger, store, status)
        rig.offer(20)
        store.add_samples(ledger.take_unsaved())
        batch = ledger.take_batch()
        assert batch is not None
        model = ExactGP(learn_hyperparameters=False)
        model.update(batch.xy, batch.values)
        status.worker_pid = 4242  # the worker that learned it (the reply is its; no process needed)
        reply = WorkerReply(
            batch.batch_id, ok=True, pid=4242, n_batch=20, merged_ids=[1], learned_ids=[1],
            state=model.state_bytes(),
        )  # fmt: skip
        taking = asyncio.create_task(mapper._take(reply))
        await asyncio.sleep(0)  # it restores the state in a thread now
        restarting = asyncio.create_task(mapper._restart())  # its first step runs before `taking` resumes
        try:
            await taking
            await restarting
            assert [b.batch_id for b in ledger.in_flight()] == [1]  # what the new worker starts from
            assert mapper.belief is None
            assert (status.gp_updates, status.samples_used) == (0, 0)
            assert status.worker_pid not in (0, 4242)
            await mapper._take(dataclasses.replace(reply, pid=status.worker_pid))  # the new one's
            assert ledger.in_flight() == []
            assert mapper.belief is not None
            assert (mapper.belief.batch_id, status.gp_updates, status.samples_used) == (1, 1, 20)
        finally:
            await mapper._stop_worker()
            store.close()
