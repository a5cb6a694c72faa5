"""The mapper: batches -> the GP worker process -> posterior -> checkpoint and the newest belief.

Three loops under one TaskGroup:

- `_batches`: every `gp.update_period_s` of mission time, commit the accepted samples, take them as one
  batch (its own id) and put it on `gp/batch`. A worker that is behind learns every batch that has
  arrived in one update (its reply's `merged_ids`), so it catches up instead of falling behind for good.
- `_posteriors`: each reply on `gp/posterior` for a batch in flight is checked (the batches it learned
  are the ones in flight, its sample count is theirs, its state restores into a model) and only then
  marks its samples used, writes the checkpoint (atomically with "these samples are learned") and
  becomes the newest belief (the replanner and the `map` query read only that). A failed update puts
  its samples back; a reply that fails a check restarts the worker from the last good checkpoint.
- `_supervise`: a worker that died (kill -9) or has not answered within `mission.worker_timeout_s` while
  batches wait is killed and started again from the newest checkpoint; every batch it had not answered is
  sent again (the worker skips ids it has learned, so nothing is learned twice). From the restart's
  first step no reply is taken until the new pid is set, and a reply whose state was restoring when
  the restart began is dropped: the new worker starts from the batches then in flight.

Both keys are on the public bus, so both ways are sealed (`missiond.bus.sealed`) under a secret drawn
for this run and handed to the worker through the spawn pipe. A message that is not sealed, forged or
replayed is dropped on zenoh's thread before it can take a queue slot, and counted by reason in
`status.worker_rejected_messages` (the worker's own refusals come in its replies); the mission goes on.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import io
import logging
import math
import os
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.process import BaseProcess

import numpy as np
from numpy.typing import NDArray

from missiond.bus import VehicleKeys, ZenohBus
from missiond.bus.sealed import MessageRejectedError, Opener, Sealer, new_secret
from missiond.clock import Clock
from missiond.config import MissionConfig
from missiond.field.types import grid_points
from missiond.gp import MapperOptions, Regressor, load_state
from missiond.launcher import setup_for, spawn_process
from missiond.mission.samples import Batch, Sample, SampleLedger
from missiond.mission.status import MissionStatus
from missiond.mission.store import LearningRun, MissionStore
from missiond.mission.worker import (
    WorkerReply,
    WorkerSpec,
    decode_reply,
    encode_batch,
    worker_endpoints,
    worker_main,
)
from missiond.planning import Workspace
from missiond.planning.entropy import entropy_from_variance

logger = logging.getLogger(__name__)

POSTERIOR_QUEUE = 8
RESEND_S = 1.0
"""Wall seconds without a reply after which batches in flight are put on the bus again."""
SUPERVISE_S = 0.2
REPLY_KINDS = ("batch", "ready", "busy")
START_TIMEOUT_S = 180.0
"""Wall seconds a (re)started worker may take to answer at all, when that is more than the stall bound:
measured at a load average of 20 on two cores, a worker at nice 10 took 62-68 s to import torch and
answer, so a resumed mission (batches waiting from the start) restarted it every 30 s and learned
nothing in 4 minutes. A worker that is still starting has not stalled; restarting it starts over."""
ENTROPY_GRID = 50


@dataclass(frozen=True)
class Belief:
    """The newest posterior: the restored model, the batch it ends with, its bytes."""

    model: Regressor
    batch_id: int
    state: bytes
    version: int

    def predict(self, xs: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The model's predictive mean and variance (a planner's belief; a `ProcessPlanner` sends `state`)."""
        mean, var = self.model.predict(xs)
        return np.asarray(mean), np.asarray(var)


class Mapper:
    """Feeds the GP worker and keeps the newest belief; `belief` is None before the first update."""

    def __init__(
        self,
        config: MissionConfig,
        clock: Clock,
        ledger: SampleLedger,
        store: MissionStore,
        bus: ZenohBus,
        status: MissionStatus,
        workspace: Workspace,
        checkpoint: tuple[int, bytes] | None = None,
    ) -> None:
        self.config = config
        self.clock = clock
        self.ledger = ledger
        self.store = store
        self.bus = bus
        self.status = status
        self.workspace = workspace
        self.keys = VehicleKeys(config.zenoh.key_prefix, config.mission.vehicle_id)
        self.belief: Belief | None = None
        self.on_update: Callable[[Belief], None] = lambda belief: None
        self.on_committed: Callable[[list[Sample]], None] = lambda samples: None
        """Called with each group commit's samples once they are in the database (on the loop)."""
        self._checkpoint = checkpoint
        self._process: BaseProcess | None = None
        self._started_wall = 0.0
        self._first_reply_pending = False
        self._last_reply_wall = time.monotonic()
        self._sent_wall: dict[int, float] = {}
        self._flushing = asyncio.Lock()
        self._committing: asyncio.Future[int] | None = None
        self._writing: asyncio.Future[None] | None = None
        self._settling: asyncio.Future[None] | None = None
        self._saved_through = max(0, ledger.next_sample_id - 1)  # on resume: every pending one is saved
        self.ready = asyncio.Event()
        """Set once the current worker has answered (cleared when it is restarted)."""
        self._replied = asyncio.Event()
        self._version = 0
        self._secret = new_secret()
        self._sealer = Sealer(self._secret, os.getpid())
        self._opener = Opener(self._secret)
        self._rejected: Counter[str] = Counter()
        self._worker_rejected: dict[int, dict[str, int]] = {}
        """Each worker's own refusals (cumulative in its replies), by pid."""
        self._fault: str | None = None
        """Why the current worker must be restarted (an authentic reply that failed a check)."""
        self._replacing = False
        """A restart is under way: no reply is taken until the new worker's pid is the status's."""
        status.inducing_cap = inducing_cap(config)

    # -- lifecycle ---------------------------------------------------------------------------------

    async def run(self) -> None:
        """Until cancelled: form batches, take replies, supervise the worker."""
        try:
            async with asyncio.TaskGroup() as group:
                group.create_task(self._posteriors(), name="mapper posteriors")
                if self._process is None:
                    await self._start_worker()
                group.create_task(self._supervise(), name="mapper supervisor")
                group.create_task(self._batches(), name="mapper batches")
        finally:
            if self._writing is not None:
                await asyncio.gather(asyncio.shield(self._writing), return_exceptions=True)
            await asyncio.shield(self._stop_worker())

    async def start_worker(self) -> None:
        """Start the worker process now (it takes a few seconds to import torch and warm up)."""
        if self._process is None:
            await self._start_worker(warm_up=True)

    async def wait_ready(self, timeout_s: float) -> bool:
        """Wait (wall seconds) until the worker has answered; False on timeout."""
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self.ready.wait(), timeout_s)
        return self.ready.is_set()

    async def restore(self) -> None:
        """Resume: the belief from the checkpoint the mission was started with."""
        if self._checkpoint is not None:
            batch_id, state = self._checkpoint
            model = await asyncio.to_thread(load_state, state)
            self._set_belief(Belief(model, batch_id, state, 0))

    async def flush(self) -> None:
        """Commit the accepted samples (a group commit; one at a time, in id order)."""
        async with self._flushing:
            if self._committing is not None and not self._committing.done():
                await asyncio.shield(self._committing)  # one a cancelled caller left running
            unsaved = self.ledger.take_unsaved()
            if unsaved:
                # Shielded, and counted as saved when the write ends, not when this caller resumes: a
                # caller cancelled meanwhile (ingest, at shutdown) left samples in the database that no
                # batch would ever take (the final status said so: 24 samples never learned).
                commit = asyncio.ensure_future(asyncio.to_thread(self.store.add_samples, unsaved))
                commit.add_done_callback(lambda done: self._saved(done, unsaved))
                self._committing = commit
                await asyncio.shield(commit)

    def _saved(self, commit: asyncio.Future[int], saved: list[Sample]) -> None:
        if not commit.cancelled() and commit.exception() is None:
            self._saved_through = max(self._saved_through, saved[-1].sample_id)
            self.on_committed(saved)  # published only now: a sample a crash loses was never heard

    def _take_batch(self) -> Batch | None:
        return self.ledger.take_batch(through_id=self._saved_through)

    async def final_update(self, timeout_s: float) -> bool:
        """The last batch, and every batch in flight learned, within `timeout_s` wall; False if not."""
        await self.flush()
        batch = self._take_batch()
        if batch is not None:
            self._send(batch)
        deadline = time.monotonic() + timeout_s
        while self.ledger.in_flight():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                logger.warning(
                    "final update: %d batch(es) not learned in %.1f s",
                    len(self.ledger.in_flight()),
                    timeout_s,
                )
                return False
            self._replied.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._replied.wait(), remaining)
        if self._settling is not None:
            await asyncio.shield(self._settling)  # the last reply's belief, not the one before it
        return True

    # -- batches -----------------------------------------------------------------------------------

    async def _batches(self) -> None:
        # Paced by deadlines, not by sleeps between them: the commit each period awaits never pushes the
        # next one later (at 50x, 30 ms a period lost one batch in six); a late period is caught up.
        period_s = self.config.gp.update_period_s
        due_s = self.clock.now_s() + period_s
        while True:
            await self.clock.sleep(due_s - self.clock.now_s())
            due_s += period_s
            await self.flush()
            batch = self._take_batch()
            if batch is not None:
                self._send(batch)

    def _send(self, batch: Batch) -> None:
        if not self.ledger.in_flight()[:-1]:  # nothing older waiting: the worker's clock starts now
            self._last_reply_wall = time.monotonic()
        self.status.gp_batches += 1
        self._sent_wall[batch.batch_id] = time.monotonic()
        self._put_batch(batch)

    def _put_batch(self, batch: Batch) -> None:
        key = self.keys.gp_batch
        self.bus.put(key, self._sealer.seal(key, encode_batch(batch)), must_arrive=True)

    def _resend(self, older_than_s: float = 0.0) -> None:
        """Put in-flight batches on the bus again (those sent more than `older_than_s` ago)."""
        now = time.monotonic()
        in_flight = self.ledger.in_flight()
        self._sent_wall = {b.batch_id: self._sent_wall.get(b.batch_id, 0.0) for b in in_flight}
        for batch in in_flight:
            if now - self._sent_wall[batch.batch_id] >= older_than_s:
                self._sent_wall[batch.batch_id] = now
                self._put_batch(batch)

    # -- replies -----------------------------------------------------------------------------------

    async def _posteriors(self) -> None:
        # The newest reply settles every earlier one of its worker, so a backlog keeps only the newest.
        key = self.keys.gp_posterior
        queue = POSTERIOR_QUEUE
        async for message in self.bus.subscribe(key, queue, keep_newest=True, admit=self._admit()):
            try:
                reply = decode_reply(message.payload)
            except ValueError as exc:
                logger.warning("ignored a posterior: %s", exc)
                self._reject("malformed posterior")
                continue
            await self._take(reply)

    def _admit(self) -> Callable[[str, bytes], bytes | None]:
        """The check of `gp/posterior` on zenoh's thread: authentic replies of one of our workers pass."""
        loop = asyncio.get_running_loop()

        def admit(key: str, blob: bytes) -> bytes | None:
            try:
                opened = self._opener.open(key, blob)
            except MessageRejectedError as exc:
                loop.call_soon_threadsafe(self._reject, exc.reason)
                return None
            return opened.payload

        return admit

    def _reject(self, reason: str) -> None:
        """Count one refused internal message (on the loop's thread)."""
        self._rejected[reason] += 1
        count = self._rejected[reason]
        if count & (count - 1) == 0:  # the 1st, 2nd, 4th, 8th...: a flood must not flood the log too
            logger.warning("GP channel: refused a message (%s), %d so far", reason, count)
        self._publish_rejected()

    def _publish_rejected(self) -> None:
        total = Counter(self._rejected)
        for counts in self._worker_rejected.values():
            total.update(counts)
        self.status.worker_rejected_messages = dict(sorted(total.items()))

    def _replaced(self, reply: WorkerReply) -> bool:
        """`reply` is of a worker being or already replaced (see `_take`)."""
        return self._replacing or reply.pid != self.status.worker_pid

    async def _take(self, reply: WorkerReply) -> None:
        if self._replaced(reply):
            # A replaced worker's late reply: the new worker started from the checkpoint taken before
            # it and learns these batches again, so taking this one would learn them twice.
            return
        if reply.kind not in REPLY_KINDS:
            self._reject("unknown reply kind")  # a worker of another version (spawn imports the code anew)
            return
        if reply.kind == "busy":  # a long update under way: not a stall, and nothing to resend
            self._last_reply_wall = time.monotonic()
            return
        if reply.rejected != self._worker_rejected.get(reply.pid, {}):
            self._worker_rejected[reply.pid] = dict(reply.rejected)
            self._publish_rejected()
        self.ready.set()
        if self._first_reply_pending:
            self._first_reply_pending = False
            self.status.worker_restart_seconds = time.monotonic() - self._started_wall
        self._last_reply_wall = time.monotonic()
        if reply.kind == "ready":
            if self.ledger.in_flight():
                self._resend()  # a new worker: everything it has not learned, now
            return
        if not reply.ok:
            for failed_id in {*reply.failed_ids, *reply.merged_ids, reply.batch_id}:
                if any(b.batch_id == failed_id for b in self.ledger.in_flight()):
                    self.ledger.failed(failed_id)
                    self.status.gp_updates_failed += 1
            self._replied.set()
            return
        problem = self._check(reply)
        if problem == "":
            return  # a resend's second answer: every batch it learned is settled already
        model = None
        if problem is None:
            try:
                model = await asyncio.to_thread(load_state, reply.state)
            except Exception as exc:  # whatever the bytes make the loader raise: never a checkpoint
                logger.warning("posterior of batch %d does not restore: %r", reply.batch_id, exc)
                problem = "state does not restore"
            if self._replaced(reply):
                # A restart began while the state restored (seconds under load): the new worker was told
                # to start from the batches in flight before this reply, and learns them again. Settled
                # now, they would be gone from the resend it waits for: no update until the next stall
                # restart, or its reply refused ("batch ids not awaited") and one more restart.
                logger.info("posterior of batch %d dropped: its worker is being replaced", reply.batch_id)
                return
        if model is None:
            self._refuse(reply, problem or "state does not restore")
            return
        # A task of its own: `final_update` waits for it, so the map saved at the end is this batch's.
        self._settling = asyncio.ensure_future(self._settle(reply, model))
        await asyncio.shield(self._settling)

    def _check(self, reply: WorkerReply) -> str | None:
        """Why an authentic `ok` reply cannot become a checkpoint; None if it can, "" if it is a duplicate."""
        in_flight = {b.batch_id: b for b in self.ledger.in_flight()}
        merged = reply.merged_ids or [reply.batch_id]
        if merged[-1] != reply.batch_id:
            return "batch id not the last learned"
        awaited = [i for i in merged if i in in_flight]
        if not awaited:
            return ""
        if len(awaited) != len(merged):
            return "batch ids not awaited"
        sent = sum(len(in_flight[i].samples) for i in merged)
        if reply.n_batch != sent:
            logger.warning(
                "posterior of batch %d: %d samples, %d were sent", reply.batch_id, reply.n_batch, sent
            )
            return "sample count mismatch"
        return None

    def _refuse(self, reply: WorkerReply, reason: str) -> None:
        """An authentic reply that fails a check: counted, and its worker restarted from the checkpoint."""
        logger.warning("GP worker %d: posterior of batch %d refused: %s", reply.pid, reply.batch_id, reason)
        self._reject(reason)
        self._fault = reason

    async def _settle(self, reply: WorkerReply, model: Regressor) -> None:
        # The worker learns in id order, so this reply also settles every earlier batch of its lineage
        # whose own reply was lost: the header lists them all. Synchronous: no await in between.
        for failed_id in reply.failed_ids:
            if any(b.batch_id == failed_id for b in self.ledger.in_flight()):
                self.ledger.failed(failed_id)
                self.status.gp_updates_failed += 1
        learned = [b for i in reply.learned_ids if (b := self.ledger.learned(i)) is not None]
        sample_ids = [i for b in learned for i in b.sample_ids]
        self.status.gp_updates += len(learned) - 1  # _count adds this reply's own update
        if len(reply.merged_ids) > 1:
            self.status.worker_merged_updates += 1
            self.status.worker_batches_merged += len(reply.merged_ids)
        self._count(reply)
        logger.debug("batch %d learned in %.3f s (%d samples)", reply.batch_id, reply.seconds, reply.n_batch)
        self._checkpoint = (reply.batch_id, reply.state)
        runs = learning_runs(reply)
        # Shielded: a shutdown that cancels the mapper still gets this checkpoint (run() waits for it).
        self._writing = asyncio.ensure_future(
            asyncio.to_thread(
                self.store.checkpoint, reply.batch_id, sample_ids, self.ledger.used, reply.state, runs
            )
        )
        await asyncio.shield(self._writing)
        self._version += 1
        self._set_belief(Belief(model, reply.batch_id, reply.state, self._version))
        self._replied.set()
        self.status.mean_entropy_nats = await asyncio.to_thread(self._mean_entropy, model)

    def _count(self, reply: WorkerReply) -> None:
        self.status.samples_used = self.ledger.used
        self.status.gp_updates += 1
        self.status.gp_last_update_s = self.clock.now_s()
        self.status.gp_last_update_seconds = reply.seconds
        self.status.inducing_points = reply.m_inducing
        self.status.hyperparameters = reply.hyperparameters

    def _set_belief(self, belief: Belief) -> None:
        self.belief = belief
        self.on_update(belief)

    def _mean_entropy(self, model: Regressor) -> float:
        """Mean differential entropy of the map over free water (the paper's figure of merit)."""
        _, _, points = grid_points(self.workspace.bounds_m, ENTROPY_GRID, ENTROPY_GRID)
        free = self.workspace.points_free(points)
        if not free.any():
            return math.nan
        _, var = model.predict(points[free])
        return float(entropy_from_variance(np.maximum(var, 1e-12)).mean())

    # -- the worker process ------------------------------------------------------------------------

    async def _supervise(self) -> None:
        timeout_s = self.config.mission.worker_timeout_s
        while True:
            await asyncio.sleep(SUPERVISE_S)
            process = self._process
            waiting = bool(self.ledger.in_flight())
            if process is not None and not process.is_alive():
                logger.warning("GP worker %s exited (code %s): restarting", process.pid, process.exitcode)
                await self._restart()
            elif self._fault is not None:
                logger.warning(
                    "GP worker %s: %s: restarting from the checkpoint", self.status.worker_pid, self._fault
                )
                await self._restart()
            elif waiting and time.monotonic() - self._last_reply_wall > self._stall_bound_s(timeout_s):
                logger.warning("GP worker stalled for %.1f s: restarting", self._stall_bound_s(timeout_s))
                await self._restart()
            elif waiting and time.monotonic() - self._last_reply_wall > RESEND_S:
                self._resend(older_than_s=RESEND_S)  # the worker is silent: it may have missed some

    def _stall_bound_s(self, timeout_s: float) -> float:
        """How long the worker may be silent while batches wait: longer until it has first answered."""
        return max(timeout_s, START_TIMEOUT_S) if self._first_reply_pending else timeout_s

    async def _restart(self) -> None:
        self._fault = None
        # No reply is taken from here until the new worker's pid is set: the new worker's first batch
        # is the oldest in flight when it is started, and a late reply of the old one settling batches
        # meanwhile would leave it waiting for a batch never sent again.
        self._replacing = True
        try:
            if self._settling is not None:  # a reply taken before this: settled first, in the new spec
                await asyncio.gather(asyncio.shield(self._settling), return_exceptions=True)
            await self._stop_worker()
            await self._start_worker()
        finally:
            self._replacing = False
        # Counted with the new pid in the same step: a status published while the new process starts
        # (seconds under load) must not say "restarted" beside the old worker's pid.
        self.status.worker_restarts += 1

    async def _start_worker(self, *, warm_up: bool = False) -> None:
        in_flight = self.ledger.in_flight()
        spec = WorkerSpec(
            gp=worker_gp_options(self.config),
            zenoh=worker_endpoints(self.config.zenoh),
            batch_key=self.keys.gp_batch,
            posterior_key=self.keys.gp_posterior,
            checkpoint=self._checkpoint[1] if self._checkpoint else None,
            next_batch_id=in_flight[0].batch_id if in_flight else self.ledger.next_batch_id,
            parent_pid=os.getpid(),
            secret=self._secret,
            batch_seq=self._sealer.seq,
            log_level=self.config.logging.level,
            log_format=self.config.logging.format,
            warm_up=warm_up,
        )
        process = spawn_process(
            worker_main, (spec,), setup_for("missiond-gp", spec.log_level, spec.log_format)
        )
        self._started_wall = time.monotonic()
        self.ready.clear()
        await asyncio.to_thread(process.start)
        self._process = process
        self._first_reply_pending = True
        self._last_reply_wall = time.monotonic()
        self.status.worker_pid = process.pid or 0
        logger.info("GP worker %s started", process.pid)

    async def _stop_worker(self) -> None:
        process, self._process = self._process, None
        if process is None:
            return
        if process.is_alive():
            process.kill()
        await asyncio.to_thread(process.join, 5.0)

    def kill_worker_now(self) -> None:
        """The forced exit: no waiting."""
        if self._process is not None and self._process.is_alive():
            self._process.kill()


def learning_runs(reply: WorkerReply) -> list[LearningRun] | None:
    """The reply's learning runs for the store; None (not recorded) when the header's lists are malformed."""
    evaluations, reasons = reply.learning_evaluations, reply.learning_stop_reasons
    try:
        if len(evaluations) != len(reasons):
            raise ValueError("lists of different lengths")
        return [LearningRun(int(e), str(r)) for e, r in zip(evaluations, reasons, strict=True)]
    except (TypeError, ValueError) as exc:
        logger.warning("posterior of batch %d: learning runs not recorded: %s", reply.batch_id, exc)
        return None


def inducing_cap(config: MissionConfig) -> int:
    """The most inducing points the worker may keep: one update must fit in one period of wall time.

    An update's fixed cost (the summary's m x m factors, the posterior's bytes, the daemon's restore and
    renders) grows as m^2 and no learning cap bounds it, so m is capped at `mission.inducing_at_1s` times
    the square root of the update period in wall seconds (at 50x a 10 s period is 0.2 s: 250 points).
    """
    period_wall_s = config.gp.update_period_s / config.clock.spec.scale
    derived = max(1, math.floor(config.mission.inducing_at_1s * math.sqrt(period_wall_s)))
    return min(config.gp.max_inducing, derived)


def worker_gp_options(config: MissionConfig) -> MapperOptions:
    """The `[gp]` options the worker builds its regressor from.

    Learning and inducing fit the period; the sensor's own noise is known when the sensor is simulated.
    """
    learning = config.gp.at_clock(config.clock.spec.scale)
    return dataclasses.replace(
        learning, max_inducing=inducing_cap(config), sensor_noise_sd=sensor_noise_sd(config)
    )


def sensor_noise_sd(config: MissionConfig) -> float | None:
    """`gp.sensor_noise_sd`, or unset, the simulated sensor's noise (None for a real sensor: unknown)."""
    if config.gp.sensor_noise_sd is not None:
        return config.gp.sensor_noise_sd
    if config.sensor.kind == "virtual":
        return config.sensor.noise_sd
    if config.mission.vehicle == "sitl":
        return config.sitl.sensor_noise_sd
    return None


def map_npz(belief: Belief, workspace: Workspace, cells: int = 50) -> bytes:
    """The map on a grid over the workspace as `.npz` bytes (saved at the end of the mission)."""
    gx, gy, points = grid_points(workspace.bounds_m, cells, cells)
    mean, var = belief.model.predict(points)
    free = workspace.points_free(points)
    buffer = io.BytesIO()
    shape = (cells, cells)
    np.savez(
        buffer, x_m=gx, y_m=gy, mean=mean.reshape(shape), var=var.reshape(shape), free=free.reshape(shape)
    )
    return buffer.getvalue()
