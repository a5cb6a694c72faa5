"""The GP worker: a process of its own (spawn context) that learns batches from zenoh.

    daemon --gp/batch {batch_id, x, y}--> worker: update(x, y)
    worker --gp/posterior {header, state}--> daemon

It is its own zenoh session, connected to the daemon's endpoints. Every message both ways is sealed
(`missiond.bus.sealed`: HMAC-SHA256 under the run's secret, which comes in the `WorkerSpec` through the
spawn pipe, and a rising sequence number): a batch that is not sealed by the daemon, or is a replay, is
dropped on zenoh's thread and counted in the next reply's `rejected`.

Batches carry consecutive ids; the worker learns them strictly in id order, each once (a batch that
arrives early waits for the ones before it). A worker that is behind learns its whole backlog in one
update: every consecutive batch that has arrived, concatenated (the online bound takes a batch of any
size, and with fixed hyperparameters and inducing points one update of A + B is exactly A then B), so
at most the batches of one update wait. Each reply lists the batches its update learned
(`merged_ids`) and every id its lineage has learned or failed, so one lost reply is settled by the
next; a resend of a done batch is answered with the newest reply. It starts from the checkpoint and
the next id its supervisor gives it. An update that fails leaves the model as it was and is answered
`ok: false`: the daemon puts its samples back. The worker exits when its parent dies (it polls the
parent pid), so it never outlives the daemon.

The payloads are `.npz` bytes (no pickle), behind the seal's 52-byte header.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import logging
import os
import queue
import threading
import time
import zipfile
from collections import Counter
from collections.abc import Callable, Iterator, MutableMapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from missiond.bus.options import ZenohOptions
from missiond.bus.sealed import MessageRejectedError, Opener, Sealer
from missiond.mission.samples import Batch

logger = logging.getLogger(__name__)

_MALFORMED = (OSError, KeyError, ValueError, TypeError, EOFError, zipfile.BadZipFile)
"""What numpy raises on bytes that are not the `.npz` we wrote."""
POLL_S = 0.5
"""How often the worker checks that its parent is alive when no batch comes."""
READY_PERIOD_S = 0.2
RESEND_REPLY_S = 0.5
"""A burst of resends is answered once: the newest reply settles them all."""
SETTLE_IDS = 256
"""Ids a reply lists (the newest): enough to settle any run of lost replies short of a dead link."""
BUSY_PERIOD_S = 0.5
"""While an update runs, a sealed `busy` reply this often: a long (merged) update is not a stall."""
MAX_UPDATE_SAMPLES = 2000
"""Samples one update learns at most: a longer backlog is learned in several, one reply each. Measured
(m = 280, load 15): an update's peak memory grows about 20 MB every 1,000 samples (2,000: +38 MB; 5,000:
+102; 8,000: +164) and some of it stays; its throughput is the same from 2,000 on (250-330 samples/s), so
a worker behind still catches up, and its memory stays bounded."""
INBOX_SIZE = 4096
"""Authentic batches queued at most (a lost one is resent by the daemon); only sealed ones get in."""

Batches = MutableMapping[int, tuple[NDArray[np.float64], NDArray[np.float64]]]


@dataclasses.dataclass(frozen=True)
class WorkerReply:
    """What the worker says about one batch: learned (with the new state) or failed (with why)."""

    batch_id: int
    ok: bool
    kind: str = "batch"
    """`batch`; `ready`: sent while the worker waits for its first batch (batch_id is the next id);
    `busy`: sent while an update runs (batch_id is the first it learns)."""
    error: str = ""
    seconds: float = 0.0
    n_batch: int = 0
    m_inducing: int = 0
    hyperparameters: dict[str, Any] = dataclasses.field(default_factory=dict)
    pid: int = 0
    learned_ids: list[int] = dataclasses.field(default_factory=list)
    """Every batch this worker has learned since its checkpoint (its state includes them all)."""
    failed_ids: list[int] = dataclasses.field(default_factory=list)
    """Every batch whose update failed in this worker."""
    merged_ids: list[int] = dataclasses.field(default_factory=list)
    """The batches this update learned (or failed), in order: more than one when the worker was behind."""
    rejected: dict[str, int] = dataclasses.field(default_factory=dict)
    """`gp/batch` messages this worker refused so far, by reason (not sealed, bad tag, replayed, ...)."""
    learning_evaluations: list[int] = dataclasses.field(default_factory=list)
    """The objective evaluations of each learning run of this update, in order (a warm-up update makes
    two): with `learning_stop_reasons`, what a replay needs to stop where a wall-clock cap stopped it."""
    learning_stop_reasons: list[str] = dataclasses.field(default_factory=list)
    """How each of those runs ended (`converged`, `max_steps`, `max_seconds`, ...)."""
    state: bytes = b""


def encode_batch(batch: Batch) -> bytes:
    """`gp/batch` payload."""
    buffer = io.BytesIO()
    np.savez(buffer, batch_id=np.int64(batch.batch_id), x=batch.xy, y=batch.values)
    return buffer.getvalue()


def decode_batch(payload: bytes) -> tuple[int, NDArray[np.float64], NDArray[np.float64]]:
    """(batch_id, x, y) from a `gp/batch` payload; ValueError when malformed."""
    try:
        with np.load(io.BytesIO(payload), allow_pickle=False) as data:
            batch_id = int(data["batch_id"])
            x = np.asarray(data["x"], dtype=np.float64).reshape(-1, 2)
            y = np.asarray(data["y"], dtype=np.float64).reshape(-1)
    except _MALFORMED as exc:
        raise ValueError(f"malformed batch: {exc}") from exc
    if len(x) != len(y):
        raise ValueError(f"batch {batch_id}: {len(x)} positions for {len(y)} values")
    return batch_id, x, y


def encode_reply(reply: WorkerReply) -> bytes:
    """`gp/posterior` payload: a JSON header and the state bytes."""
    header = {k: v for k, v in dataclasses.asdict(reply).items() if k != "state"}
    buffer = io.BytesIO()
    np.savez(
        buffer,
        header=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8),
        state=np.frombuffer(reply.state, dtype=np.uint8),
    )
    return buffer.getvalue()


def decode_reply(payload: bytes) -> WorkerReply:
    """The reply in a `gp/posterior` payload; ValueError when malformed."""
    try:
        with np.load(io.BytesIO(payload), allow_pickle=False) as data:
            header: dict[str, Any] = json.loads(bytes(data["header"]).decode())
            state = bytes(data["state"])
        return WorkerReply(**header, state=state)
    except _MALFORMED as exc:
        raise ValueError(f"malformed posterior: {exc}") from exc


def worker_endpoints(options: ZenohOptions) -> ZenohOptions:
    """The worker's session: a peer that listens nowhere and connects to where the daemon is reachable."""
    targets = [e.replace("/0.0.0.0:", "/127.0.0.1:").replace("/[::]:", "/127.0.0.1:") for e in options.listen]
    if options.mode == "client" or not targets:
        return dataclasses.replace(options, listen=[])
    return dataclasses.replace(options, mode="peer", listen=[], connect=targets)


@dataclasses.dataclass(frozen=True)
class WorkerSpec:
    """Everything a worker process needs; picklable, passed through the spawn context."""

    gp: Any
    """The `[gp]` options (built into the regressor when there is no checkpoint)."""
    zenoh: ZenohOptions
    batch_key: str
    posterior_key: str
    checkpoint: bytes | None
    next_batch_id: int
    parent_pid: int
    """The daemon: the worker exits when it is gone, and takes batches sealed by it alone."""
    secret: bytes = dataclasses.field(repr=False)
    """The run's secret (never logged; it comes through the spawn pipe, not argv or the environment)."""
    batch_seq: int = 0
    """The daemon's last batch seq before this worker started: those at or below it are replays here."""
    log_level: str = "INFO"
    log_format: str = "text"
    warm_up: bool = False
    """Pay torch's first-call costs on a throwaway model before the first real batch."""


def worker_main(spec: WorkerSpec) -> None:
    """Entry point of the worker process (started by `missiond.launcher`, which configures its logging)."""
    _yield_to_the_daemon()
    import torch
    import zenoh

    # One thread: the daemon, the SITL and this worker share the machine's cores, and torch's default of a
    # thread per core oversubscribes them (measured: small updates 10-35x slower at 2 threads under load).
    torch.set_num_threads(1)

    from missiond.bus.zenoh_bus import zenoh_config
    from missiond.gp import load_state
    from missiond.mission.builders import build_regressor

    if spec.warm_up:
        _warm_up(build_regressor(spec.gp))
    regressor = load_state(spec.checkpoint) if spec.checkpoint else build_regressor(spec.gp)
    inbox = _Inbox(spec)
    sealer = Sealer(spec.secret, os.getpid())
    config = zenoh_config(spec.zenoh)
    # Its one link is to the daemon, whose access control filters what reaches it: its own would refuse
    # the daemon's puts (a listener does not authenticate to whoever connects to it), measured.
    config.insert_json5("access_control/enabled", "false")
    session: Any = zenoh.open(config)
    subscriber: Any = session.declare_subscriber(spec.batch_key, lambda s: inbox.offer(s.payload.to_bytes()))
    logger.info("GP worker %d up, next batch %d", os.getpid(), spec.next_batch_id)

    def put(reply: bytes, *, block: bool = True) -> None:
        sealed = sealer.seal(spec.posterior_key, reply)  # sealed at each put: a resend has its own seq
        if block:
            session.put(spec.posterior_key, sealed, congestion_control=zenoh.CongestionControl.BLOCK)
        else:
            session.put(spec.posterior_key, sealed)

    try:
        _serve(spec, regressor, inbox, put)
    finally:
        subscriber.undeclare()
        session.close()


class _Inbox:
    """Batches from zenoh's thread: opened and checked there, so only the daemon's own are queued."""

    def __init__(self, spec: WorkerSpec) -> None:
        self._key = spec.batch_key
        self._daemon = spec.parent_pid
        self._opener = Opener(spec.secret, after={spec.parent_pid: spec.batch_seq})
        self._lock = threading.Lock()
        self._rejected: Counter[str] = Counter()
        self.queue: queue.Queue[bytes] = queue.Queue(INBOX_SIZE)

    def offer(self, blob: bytes) -> None:
        """Runs on zenoh's thread: queue the payload of an authentic batch, count the rest."""
        try:
            opened = self._opener.open(self._key, blob)
            if opened.sender != self._daemon:
                raise MessageRejectedError("not the daemon")
            self.queue.put_nowait(opened.payload)
        except MessageRejectedError as exc:
            self.reject(exc.reason)
        except queue.Full:
            self.reject("inbox full")

    def reject(self, reason: str) -> None:
        """Count one refused message."""
        with self._lock:
            self._rejected[reason] += 1

    def rejected(self) -> dict[str, int]:
        """The counts so far."""
        with self._lock:
            return dict(self._rejected)

    def take(self, timeout_s: float) -> list[bytes]:
        """Everything queued (waiting up to `timeout_s` for the first): a backlog is learned at once."""
        try:
            taken = [self.queue.get(timeout=timeout_s)]
        except queue.Empty:
            return []
        with contextlib.suppress(queue.Empty):
            while True:
                taken.append(self.queue.get_nowait())
        return taken


def _serve(spec: WorkerSpec, regressor: Any, inbox: _Inbox, put: Callable[..., None]) -> None:
    """Until the parent dies: take batches, learn each backlog in one update, reply."""
    next_id = spec.next_batch_id
    waiting: Batches = {}
    learned: list[int] = []
    failed: list[int] = []
    last: bytes | None = None
    last_resent_s = 0.0
    heard = False
    heartbeat = _Heartbeat(put)
    while os.getppid() == spec.parent_pid:
        if not heard:  # until the daemon is heard from, say we are here (a first put may be lost)
            ready = WorkerReply(next_id, ok=True, kind="ready", pid=os.getpid(), rejected=inbox.rejected())
            put(encode_reply(ready), block=False)
        behind = bool(backlog(waiting, next_id))  # a backlog longer than one update: go on at once
        payloads = inbox.take(0.0 if behind else READY_PERIOD_S if not heard else POLL_S)
        if not payloads and not behind:
            continue
        heard = heard or bool(payloads)
        resent = False
        for payload in payloads:
            try:
                batch_id, x, y = decode_batch(payload)
            except ValueError as exc:
                logger.warning("worker: %s", exc)
                inbox.reject("malformed batch")
                continue
            if batch_id < next_id:  # a resend: the reply was lost; the newest reply settles it too
                resent = True
            else:
                waiting[batch_id] = (x, y)
        with heartbeat.busy(next_id):
            outcome = learn_backlog(regressor, waiting, next_id)
        if outcome is None:
            if resent and last is not None and time.monotonic() - last_resent_s >= RESEND_REPLY_S:
                put(last)
                last_resent_s = time.monotonic()
            continue
        (learned if outcome.ok else failed).extend(outcome.merged_ids)
        next_id = outcome.merged_ids[-1] + 1
        outcome = dataclasses.replace(
            outcome,
            learned_ids=learned[-SETTLE_IDS:],
            failed_ids=failed[-SETTLE_IDS:],
            rejected=inbox.rejected(),
        )
        last = encode_reply(outcome)
        put(last)


class _Heartbeat:
    """A thread that says `busy` every `BUSY_PERIOD_S` while the main thread is in an update.

    A merged backlog on a loaded machine took longer than `mission.worker_timeout_s` (measured: 2,282
    samples at a load average of 30), and a worker restarted for it starts the same update again, for
    ever. A stopped or dead process says nothing, so a real stall is still seen.
    """

    def __init__(self, put: Callable[..., None]) -> None:
        self._put = put
        self._learning: int | None = None
        self._wake = threading.Event()
        threading.Thread(target=self._run, name="worker heartbeat", daemon=True).start()

    @contextlib.contextmanager
    def busy(self, batch_id: int) -> Iterator[None]:
        """Beat while the body runs (it learns from `batch_id` on)."""
        self._learning = batch_id
        self._wake.set()
        try:
            yield
        finally:
            self._learning = None

    def _run(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            while (batch_id := self._learning) is not None:
                time.sleep(BUSY_PERIOD_S)
                if self._learning == batch_id:
                    self._put(
                        encode_reply(WorkerReply(batch_id, ok=True, kind="busy", pid=os.getpid())),
                        block=False,
                    )


def backlog(waiting: Batches, next_id: int, max_samples: int = MAX_UPDATE_SAMPLES) -> list[int]:
    """The consecutive ids from `next_id` that have arrived: what the next update learns.

    Up to `max_samples` samples, and at least one batch (a batch is never split).
    """
    ids: list[int] = []
    samples = 0
    while (batch := waiting.get(next_id + len(ids))) is not None:
        if ids and samples + len(batch[1]) > max_samples:
            break
        ids.append(next_id + len(ids))
        samples += len(batch[1])
    return ids


def learn_backlog(
    regressor: Any, waiting: Batches, next_id: int, max_samples: int = MAX_UPDATE_SAMPLES
) -> WorkerReply | None:
    """Learn the backlog from `next_id` in one update, up to `max_samples` (taking them out of `waiting`).

    None when batch `next_id` has not arrived. The reply's `batch_id` is the last batch learned.
    """
    ids = backlog(waiting, next_id, max_samples)
    if not ids:
        return None
    parts = [waiting.pop(i) for i in ids]
    x = np.concatenate([p[0] for p in parts]).reshape(-1, 2)
    y = np.concatenate([p[1] for p in parts])
    if len(ids) > 1:
        logger.info("worker behind: batches %d-%d (%d samples) in one update", ids[0], ids[-1], len(y))
    return dataclasses.replace(_learn(regressor, ids[-1], x, y), merged_ids=ids)


def _warm_up(regressor: Any) -> None:
    rng = np.random.default_rng(0)
    x = rng.uniform(0.0, 100.0, (40, 2))
    try:
        regressor.update(x, np.sin(x[:, 0] / 20.0))
        regressor.state_bytes()
    except (ValueError, RuntimeError, ArithmeticError) as exc:
        logger.debug("warm-up update failed (harmless): %s", exc)


WORKER_NICENESS = 10
"""The worker trains in batches; the daemon's loop, the planner and the SITL answer deadlines. On two shared
cores a worker (re)starting (importing torch, ~3 wall s) starved the planner until the boat reached the
end of its route."""


def _yield_to_the_daemon() -> None:
    """Lower this process's CPU priority (never fatal: a container may forbid it)."""
    with contextlib.suppress(OSError):
        os.nice(WORKER_NICENESS)


def _learn(regressor: Any, batch_id: int, x: NDArray[np.float64], y: NDArray[np.float64]) -> WorkerReply:
    """One update, atomic: on failure the model is unchanged and the reply says why."""
    from missiond.gp._base import learned_values
    from missiond.gp.learning import evaluation_budget

    began = time.monotonic()
    try:
        with evaluation_budget() as runs:  # no caps: it records each run's evaluations and stop
            report = regressor.update(x, y)
    except (ValueError, RuntimeError, ArithmeticError) as exc:
        logger.warning("GP update of batch %d (%d samples) failed: %s", batch_id, len(y), exc)
        return WorkerReply(batch_id, ok=False, error=str(exc)[:500], pid=os.getpid())
    return WorkerReply(
        batch_id,
        ok=True,
        seconds=time.monotonic() - began,
        n_batch=len(y),
        m_inducing=int(report.m_inducing),
        hyperparameters=learned_values(regressor),
        pid=os.getpid(),
        learning_evaluations=[run.evaluations for run in runs],
        learning_stop_reasons=[run.stop_reason for run in runs],
        state=regressor.state_bytes(),
    )
