"""The GP worker as the daemon runs it: a spawned process with its own zenoh session."""

from __future__ import annotations

import asyncio
import multiprocessing
import os

import numpy as np
import pytest

from missiond.bus import VehicleKeys, ZenohBus, ZenohOptions
from missiond.config import load_config
from missiond.mission.samples import Batch, Sample
from missiond.mission.worker import WorkerReply, WorkerSpec, decode_reply, encode_batch, worker_main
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
    """An early batch waits for its predecessor; a resend is answered; a failed update says so."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    spec = WorkerSpec(
        gp=load_config(None).gp,
        zenoh=ZenohOptions(listen=[], connect=[endpoint]),
        batch_key=KEYS.gp_batch,
        posterior_key=KEYS.gp_posterior,
        checkpoint=None,
        next_batch_id=1,
        parent_pid=os.getpid(),
    )
    replies: asyncio.Queue[WorkerReply] = asyncio.Queue()
    process = multiprocessing.get_context("spawn").Process(target=worker_main, args=(spec,), daemon=True)
    async with ZenohBus(ZenohOptions(listen=[endpoint])) as bus:

        async def listen() -> None:
            async for message in bus.subscribe(KEYS.gp_posterior):
                await replies.put(decode_reply(message.payload))

        listener = asyncio.create_task(listen())
        await asyncio.to_thread(process.start)
        try:

            async def next_batch_reply() -> WorkerReply:
                while (reply := await asyncio.wait_for(replies.get(), 120)).kind == "ready":
                    pass
                return reply

            ready = await asyncio.wait_for(replies.get(), 120)
            assert (ready.kind, ready.batch_id, ready.pid) == ("ready", 1, process.pid)
            # batch training yields the CPU to the daemon's deadlines (loop, planner, SITL)
            ours = os.getpriority(os.PRIO_PROCESS, 0)
            assert process.pid is not None
            assert os.getpriority(os.PRIO_PROCESS, process.pid) == min(ours + 10, 19)
            bus.put(KEYS.gp_batch, encode_batch(_batch(2, 30)), must_arrive=True)
            bus.put(KEYS.gp_batch, encode_batch(_batch(1, 30)), must_arrive=True)
            first, second = await next_batch_reply(), await next_batch_reply()
            assert (first.batch_id, second.batch_id) == (1, 2)
            assert (first.ok, second.ok) == (True, True)
            assert second.learned_ids == [1, 2]
            assert second.n_batch == 30
            assert second.state

            bus.put(KEYS.gp_batch, encode_batch(_batch(1, 30)), must_arrive=True)  # a resend
            again = await next_batch_reply()
            assert (again.batch_id, again.learned_ids) == (2, [1, 2])

            bus.put(KEYS.gp_batch, encode_batch(_batch(3, 30, value=float("nan"))), must_arrive=True)
            failed = await next_batch_reply()
            assert (failed.batch_id, failed.ok, failed.failed_ids) == (3, False, [3])
            assert failed.error
            bus.put(KEYS.gp_batch, b"garbage", must_arrive=True)
            bus.put(KEYS.gp_batch, encode_batch(_batch(4, 20)), must_arrive=True)
            fourth = await next_batch_reply()
            assert (fourth.batch_id, fourth.ok, fourth.learned_ids, fourth.failed_ids) == (
                4,
                True,
                [1, 2, 4],
                [3],
            )
        finally:
            listener.cancel()
            process.kill()
            await asyncio.to_thread(process.join, 10)
