"""The GP worker as the daemon runs it: a spawned process with its own zenoh session."""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import queue

import numpy as np
import pytest

from missiond.bus import VehicleKeys, ZenohBus, ZenohOptions
from missiond.bus.sealed import Opener, Sealer, new_secret
from missiond.config import load_config
from missiond.mission.samples import Batch, Sample
from missiond.mission.worker import (
    WorkerReply,
    WorkerSpec,
    _Heartbeat,
    decode_reply,
    encode_batch,
    worker_main,
)
from missiond.ports import free_tcp_port

pytestmark = [pytest.mark.network, pytest.mark.slow]

KEYS = VehicleKeys("missiond", "worker-test")


def _batch(batch_id: int, n: int, *, value: float | None = None) -> Batch:
    rng = np.random.default_rng(batch_id)
    xy = rng.uniform(0.0, 100.0, (n, 2))
    values = np.sin(xy[:, 0] / 15.0) if value is None else np.full(n, value)
    return Batch(
        batch_id,
        tuple(
            Sample(batch_id * 1000 + i, 0.0, x, y, v, "t")
            for i, ((x, y), v) in enumerate(zip(xy, values, strict=True))
        ),
    )


async def test_worker_learns_in_id_order_settles_resends_and_reports_failures() -> None:
    """An early batch waits for its predecessor and both are learned in one update; a resend is
    answered; a failed update says so; unsealed, forged and replayed batches are refused and counted."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    secret = new_secret()
    daemon = Sealer(secret, os.getpid())
    spec = WorkerSpec(
        gp=load_config(None).gp,
        zenoh=ZenohOptions(listen=[], connect=[endpoint]),
        batch_key=KEYS.gp_batch,
        posterior_key=KEYS.gp_posterior,
        checkpoint=None,
        next_batch_id=1,
        parent_pid=os.getpid(),
        secret=secret,
    )
    assert secret.hex() not in repr(spec)
    replies: asyncio.Queue[WorkerReply] = asyncio.Queue()
    opener = Opener(secret)
    process = multiprocessing.get_context("spawn").Process(target=worker_main, args=(spec,), daemon=True)
    async with ZenohBus(ZenohOptions(listen=[endpoint])) as bus:

        def put(batch: Batch) -> bytes:
            sealed = daemon.seal(KEYS.gp_batch, encode_batch(batch))
            bus.put(KEYS.gp_batch, sealed, must_arrive=True)
            return sealed

        async def listen() -> None:
            async for message in bus.subscribe(KEYS.gp_posterior):
                opened = opener.open(message.key, message.payload)  # a reply that is not sealed fails here
                await replies.put(decode_reply(opened.payload))

        listener = asyncio.create_task(listen())
        await asyncio.to_thread(process.start)
        try:

            async def next_batch_reply() -> WorkerReply:
                while (reply := await asyncio.wait_for(replies.get(), 120)).kind in ("ready", "busy"):
                    pass
                return reply

            ready = await asyncio.wait_for(replies.get(), 120)
            assert (ready.kind, ready.batch_id, ready.pid) == ("ready", 1, process.pid)
            # batch training yields the CPU to the daemon's deadlines (loop, planner, SITL)
            ours = os.getpriority(os.PRIO_PROCESS, 0)
            assert process.pid is not None
            assert os.getpriority(os.PRIO_PROCESS, process.pid) == min(ours + 10, 19)
            put(_batch(2, 30))
            first_sealed = put(_batch(1, 30))
            both = await next_batch_reply()  # batch 2 waited for 1: the backlog is one update
            assert (both.batch_id, both.ok, both.merged_ids, both.learned_ids) == (2, True, [1, 2], [1, 2])
            assert both.n_batch == 60
            assert both.state
            # one update, so one learning run (a first warm-up fit), its evaluations and end recorded
            assert len(both.learning_evaluations) == len(both.learning_stop_reasons) == 1
            assert both.learning_evaluations[0] > 0
            assert both.learning_stop_reasons[0] in ("converged", "max_steps", "max_seconds")

            put(_batch(1, 30))  # a resend
            again = await next_batch_reply()
            assert (again.batch_id, again.learned_ids) == (2, [1, 2])

            put(_batch(3, 30, value=float("nan")))
            failed = await next_batch_reply()
            assert (failed.batch_id, failed.ok, failed.failed_ids, failed.merged_ids) == (3, False, [3], [3])
            assert failed.error
            forged = Sealer(new_secret(), os.getpid(), seq=10**6)
            bus.put(KEYS.gp_batch, b"garbage", must_arrive=True)
            bus.put(KEYS.gp_batch, daemon.seal(KEYS.gp_batch, b"garbage"), must_arrive=True)  # ours, broken
            bus.put(KEYS.gp_batch, encode_batch(_batch(4, 50, value=99.0)), must_arrive=True)  # unsealed
            bus.put(KEYS.gp_batch, forged.seal(KEYS.gp_batch, encode_batch(_batch(4, 50))), must_arrive=True)
            bus.put(KEYS.gp_batch, first_sealed, must_arrive=True)  # a real one, replayed
            bus.put(KEYS.gp_batch, daemon.seal("elsewhere", encode_batch(_batch(4, 50))), must_arrive=True)
            put(_batch(4, 20))
            fourth = await next_batch_reply()
            assert (fourth.batch_id, fourth.ok, fourth.learned_ids, fourth.failed_ids) == (
                4,
                True,
                [1, 2, 4],
                [3],
            )
            assert fourth.n_batch == 20  # none of the refused ones was learned
            assert len(fourth.learning_evaluations) == 2  # a warm-up refit: from the last and from fresh
            assert fourth.rejected == {
                "not sealed": 2,
                "bad tag": 2,
                "replayed": 1,
                "malformed batch": 1,
            }
        finally:
            listener.cancel()
            process.kill()
            await asyncio.to_thread(process.join, 10)


def test_the_heartbeat_says_busy_while_an_update_runs() -> None:
    """A long (merged) update is announced as `busy` with the first batch it learns: not a stall."""
    beats: queue.Queue[bytes] = queue.Queue()
    heartbeat = _Heartbeat(lambda payload, block=True: beats.put(payload))
    with heartbeat.busy(7):
        beat = decode_reply(beats.get(timeout=60))  # the body waits for it: an update that lasts
    assert (beat.kind, beat.batch_id, beat.ok, beat.pid) == ("busy", 7, True, os.getpid())
