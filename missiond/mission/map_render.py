"""Heavy `map` grids answered by a child process on its own zenoh session, off the daemon's GIL.

A res-1000 grid is a million cells and, as JSON, some 70 MB of text (predicted at the posterior's scale
and interpolated: `mapquery.prediction_grid`). Rendered in a child but sent from the daemon, the reply
still stalled the daemon's loop for over a second: zenoh-python holds the GIL while it copies a reply.
So the renderer (`missiond-map`, spawn, one torch thread, at the idle priority: `lower_priority`)
declares the `map` queryable on a session of its own, next to the daemon's:

- both see every `map` query and decide by the same rule (`mapquery.renders_in_child`) who answers it:
  the renderer a heavy grid within `map_max_bytes` at least, the daemon everything else; the other one
  drops the query without a reply. The renderer answers only after the daemon has taken the handover
  (`declared` -> `go` over the pipe), and the daemon answers again only once the child is gone, so a
  query gets one reply, or none in the instant of a handover (a client asks again);
- the child takes the newest posterior from the daemon over the spawn pipe (never the public bus),
  restored once a version;
- it is a zenoh client of the daemon (`renderer_endpoints`): its replies are routed by the daemon's
  zenoh runtime, which copies on its own threads without the GIL;
- one heavy render at a time (another grid is busy, two more queries for the same grid wait for it),
  bounded by `map_max_bytes` and `map_timeout_s`: a render past it is refused to every waiter, then
  the child exits and the daemon starts another (a torch call cannot be interrupted); a child that does
  not say so in `map_timeout_s` + `STOP_GRACE_S` is killed.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import logging
import math
import os
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import Any, Literal

from missiond.bus.options import ZenohOptions
from missiond.launcher import setup_for, spawn_process, trim_heap
from missiond.mission.mapquery import (
    MapLimitError,
    MapLimits,
    MapQueryError,
    MapRequest,
    MapSelectorError,
    Posterior,
    check_size,
    describe,
    map_grid,
    parse_selector,
    render,
    renders_in_child,
)
from missiond.mission.worker import worker_endpoints
from missiond.planning.workspace import Workspace

logger = logging.getLogger(__name__)

Priority = Literal["idle", "low"]

RENDER_NICENESS = {"idle": 19, "low": 10}
"""Nice of each `RendererSpec.priority` (for `idle` where SCHED_IDLE is missing: the lowest, below the
GP worker's 10; `low` is the worker's)."""
STOP_TIMEOUT_S = 10.0
"""A child told to stop exits at once, but on a loaded machine it may take seconds to be scheduled."""
STOP_GRACE_S = 15.0
"""Past `map_timeout_s` and this, a child that has not stopped its render itself is killed."""
POLL_S = 0.5
"""How often the daemon's keeper looks at a quiet pipe (close, the kill deadline, a dead child)."""
RETIRE_GRACE_S = 1.0
"""Seconds the retired child's queryable drops queries before it is undeclared, and its session stays
open after."""
PULL_TIMEOUT_S = 30.0
"""How long the child waits for the daemon to send the newest posterior."""
MAX_JOINERS = 2
"""Queries that wait for the same heavy grid at most: the other threads stay free."""
QUERY_THREADS = 4
PENDING_QUERIES = 8
MAX_QUERY_PAYLOAD = 4096
"""As the daemon's bus (`zenoh_bus.MAX_QUERY_PAYLOAD`): a longer payload is the daemon's to refuse."""


def lower_priority(pid: int = 0, priority: Priority = "idle") -> str:
    """Run `pid` (0: this process) at `priority`; returns what was set.

    `idle`: only on CPU time nothing else wants, Linux's SCHED_IDLE (a weight of 3 against a nice-0
    task's 1,024, the planner's), else nice 19 (15, below the GP worker's nice 10 at 110). At nice 10 the
    renderer still took its share of a core beside the planner on 2 cores, and its start-up (importing
    torch: seconds of a core) ran at nice 0. `low`: nice 10, as the GP worker. Threads inherit it from
    the thread that starts them, so it is set before the child starts any.
    """
    idle = getattr(os, "SCHED_IDLE", None)
    if priority == "idle" and idle is not None:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(pid, idle, os.sched_param(0))
            return "SCHED_IDLE"
    niceness = RENDER_NICENESS[priority]
    with contextlib.suppress(OSError):
        os.setpriority(os.PRIO_PROCESS, pid, max(niceness, os.getpriority(os.PRIO_PROCESS, pid)))
        return f"nice {niceness}"
    return "unchanged"


class MapRenderError(MapQueryError):
    """The renderer failed this query (the posterior did not come or did not restore)."""


@dataclass(frozen=True)
class RendererSpec:
    """What the renderer's process needs; picklable, passed through the spawn pipe."""

    workspace: Workspace
    limits: MapLimits
    zenoh: ZenohOptions
    """Its own session (`renderer_endpoints`)."""
    key: str
    """The `map` key it answers heavy grids on."""
    log_level: str = "WARNING"
    log_format: str = "text"
    priority: Priority = "idle"
    """`lower_priority`'s: `idle` in the daemon; `low` where other jobs keep every core busy (tests on a
    shared machine), which would leave an idle-priority child unstarted."""


def renderer_endpoints(options: ZenohOptions) -> ZenohOptions:
    """The renderer's session: a zenoh client of the daemon (or of the daemon's router), listening nowhere.

    Its replies are routed by the daemon's zenoh runtime, which copies them on its own threads, without
    the GIL (measured: 70 MB replies, the daemon's loop lag max 14.9 ms at load 12, against 1.27 s sent
    from the daemon's Python). A peer listening beside the daemon would let clients reach it directly,
    but zenoh 1.10.2 then leaves a stale route when its process ends: a client's next query waited its
    whole timeout, in every try (eclipse-zenoh/zenoh#2454 is the kind); routed, the daemon's runtime ends
    such a query at once. A client of the daemon also reaches any client the daemon serves.
    """
    return dataclasses.replace(worker_endpoints(options), mode="client", listen=[])


# -- the child ----------------------------------------------------------------------------------------


class _Pipe:
    """The child's end: sends from any thread; the main thread reads, handing posteriors to `pull`."""

    def __init__(self, conn: Connection) -> None:
        self.conn = conn
        self._send_lock = threading.Lock()
        self._pull_lock = threading.Lock()
        self._replies: queue.Queue[tuple[str, int, bytes | None]] = queue.Queue()
        self.go = threading.Event()

    def send(self, *message: object) -> None:
        """Tell the daemon something (thread-safe); a closed pipe is ignored: the child is ending."""
        with self._send_lock, contextlib.suppress(OSError):
            self.conn.send(message)

    def read(self) -> None:
        """The main thread: until the pipe closes (the daemon ends this child)."""
        while True:
            try:
                kind, *rest = self.conn.recv()
                if kind == "go":
                    self.go.set()
                elif kind == "posterior":
                    self._replies.put(("posterior", rest[0], self.conn.recv_bytes()))
                else:  # "same" or "none"
                    self._replies.put((kind, rest[0] if rest else -1, None))
            except (EOFError, OSError):
                return

    def pull(self, have: int) -> tuple[str, int, bytes | None]:
        """The daemon's newest posterior: (`posterior`, version, state), (`same`, version) or (`none`)."""
        with self._pull_lock:
            self.send("newest", have)
            try:
                return self._replies.get(timeout=PULL_TIMEOUT_S)
            except queue.Empty:
                raise MapRenderError("the daemon did not send its posterior: ask again") from None


class _Model:
    """The newest posterior restored here, once a version."""

    def __init__(self, pipe: _Pipe) -> None:
        self._pipe = pipe
        self._lock = threading.Lock()
        self.version = -1
        self.model: Any = None

    def newest(self) -> tuple[int, Any]:
        """(version, regressor) of the daemon's newest posterior; MapQueryError when there is none."""
        from missiond.gp import load_state

        with self._lock:
            kind, version, state = self._pipe.pull(self.version)
            if kind == "none":
                raise MapQueryError("no map yet: the first GP update has not been learned")
            if kind == "posterior":
                assert state is not None
                self.model = None  # the old one's memory goes before the new one is built
                try:
                    self.model, self.version = load_state(state), version
                except Exception as exc:  # whatever the bytes make the loader raise: never a model here
                    self.version = -1
                    raise MapRenderError(f"the posterior did not restore: {exc}") from None
            return self.version, self.model


@dataclass
class _Job:
    """One heavy render in flight; the queries for the same grid wait on `done`."""

    request: MapRequest
    version: int
    started_s: float
    done: threading.Event = field(default_factory=threading.Event)
    body: bytes | None = None
    error: MapQueryError | None = None
    waiters: int = 1
    stopped: bool = False


class HeavyRenders:
    """One heavy render at a time, bounded by `map_timeout_s`; the same grid joins it, another is busy.

    `serve(request, reply)` renders (or joins, or refuses) and calls `reply(body, error)` once. A render
    past the timeout is refused to each of its waiters; once they all have their reply, `on_stopped`
    runs (the child then ends: its render cannot be interrupted) and every later query is refused.
    """

    def __init__(
        self,
        limits: MapLimits,
        newest: Callable[[], tuple[int, Any]],
        rendering: Callable[[MapRequest, Any], bytes],
        on_stopped: Callable[[], None] = lambda: None,
    ) -> None:
        self.limits = limits
        self._newest = newest
        self._rendering = rendering
        self._on_stopped = on_stopped
        self._lock = threading.Lock()
        self._job: _Job | None = None
        self._kept: tuple[MapRequest, int, bytes] | None = None
        """The last reply, for the same query again on the same posterior (dropped on the next)."""
        self._stopping = False
        self.renders = 0

    def waiting(self) -> int:
        """Queries waiting for the render in flight (0 when none renders)."""
        with self._lock:
            return 0 if self._job is None else self._job.waiters

    def serve(self, request: MapRequest, reply: Callable[[bytes | None, MapQueryError | None], None]) -> None:
        """Answer one query: `reply(body, None)` or `reply(None, error)`, exactly once."""
        try:
            version, model = self._newest()
            job, mine, kept = self._join(request, version)
        except MapQueryError as exc:
            reply(None, exc)
            return
        except Exception as exc:  # whatever a posterior's bytes make the loader raise: this query fails
            reply(None, MapRenderError(f"the posterior did not restore: {type(exc).__name__}: {exc}"))
            return
        if kept is not None:
            reply(kept, None)
            return
        assert job is not None
        if mine:
            threading.Thread(target=self._run, args=(job, model), name="map render", daemon=True).start()
        self._wait(job)
        reply(job.body, job.error)
        self._leave(job)

    def _join(self, request: MapRequest, version: int) -> tuple[_Job | None, bool, bytes | None]:
        with self._lock:
            if self._stopping:
                raise MapLimitError(
                    f"the map renderer is restarting after a render past zenoh.map_timeout_s ="
                    f" {self.limits.timeout_s:g} s: ask again"
                )
            kept = self._kept
            if kept is not None and kept[1] != version:
                kept = self._kept = None  # a newer posterior: the old reply's memory goes
            if kept is not None and kept[0] == request:
                return None, False, kept[2]
            job = self._job
            if job is None:
                job = self._job = _Job(request, version, time.monotonic())
                return job, True, None
            if job.request == request and job.version == version and job.waiters <= MAX_JOINERS:
                job.waiters += 1
                return job, False, None
            raise MapLimitError(
                f"busy: a {describe(job.request)} map is rendering (one grid over"
                f" zenoh.map_heavy_cells = {self.limits.heavy_cells:,} cells at a time): ask again"
            )

    def _run(self, job: _Job, model: Any) -> None:
        try:
            body = self._rendering(job.request, model)
            check_size(len(body), self.limits)
        except MapQueryError as exc:
            result: tuple[bytes | None, MapQueryError | None] = (None, exc)
        except Exception as exc:  # a failed prediction fails this query, not the child
            result = (None, MapRenderError(f"map render failed: {type(exc).__name__}: {exc}"))
        else:
            result = (body, None)
        with self._lock:
            if not job.stopped:
                job.body, job.error = result
                if job.body is not None:
                    self.renders += 1
                    self._kept = (job.request, job.version, job.body)
                if self._job is job:
                    self._job = None
                job.done.set()
        del result

    def _wait(self, job: _Job) -> None:
        if job.done.wait(max(0.0, job.started_s + self.limits.timeout_s - time.monotonic())):
            return
        with self._lock:
            if not job.done.is_set():
                job.stopped, self._stopping = True, True
                job.error = MapLimitError(
                    f"map render took over zenoh.map_timeout_s = {self.limits.timeout_s:g} s: stopped;"
                    " ask for a smaller res or a bbox"
                )
                job.done.set()

    def _leave(self, job: _Job) -> None:
        with self._lock:
            job.waiters -= 1
            last = job.waiters == 0 and job.stopped
        if last:
            self._on_stopped()


def _serve(conn: Connection, spec: RendererSpec) -> None:
    """The child: declare the heavy `map` queryable on a session of its own and answer until told to end."""
    lower_priority(0, spec.priority)  # the daemon set it at the start already; again, in case of a race
    import torch

    torch.set_num_threads(1)  # it shares the cores with the daemon, the worker, the planner, the SITL
    import zenoh

    from missiond.bus.zenoh_bus import zenoh_config

    pipe = _Pipe(conn)
    model = _Model(pipe)

    def rendering(request: MapRequest, regressor: Any) -> bytes:
        pipe.send("rendering")
        try:
            return render(regressor, map_grid(spec.workspace, request), request)
        finally:
            pipe.send("rendered")
            trim_heap()  # a million-cell grid's temporaries would otherwise stay resident

    config = zenoh_config(spec.zenoh)
    # Its one link is to the daemon, whose access control filters what reaches it (as the GP worker's).
    config.insert_json5("access_control/enabled", "false")
    session: Any = zenoh.open(config)
    retiring = _Retiring(pipe)
    renders = HeavyRenders(spec.limits, model.newest, rendering, on_stopped=retiring.stopped)
    answering = _Answering(spec, renders, pipe, retiring.retired)
    try:
        retiring.queryable = session.declare_queryable(spec.key, answering.on_query)
        pipe.send("declared", str(session.info.zid()))
        pipe.read()
        retiring.end()
    finally:
        answering.close()
        session.close()
    logging.shutdown()
    # A render past the timeout may still run on its thread: interpreter shutdown under it aborts the
    # process (torch's threads), so the child ends here, its session closed.
    os._exit(0)


class _Retiring:
    """The child's last steps: stop answering (the daemon answers from then on), then undeclare, then end.

    The queryable stays declared for `RETIRE_GRACE_S`, dropping every query unanswered (zenoh ends each
    at once, and the daemon has answered it), before it is undeclared, and the session stays open as
    long again after.
    """

    def __init__(self, pipe: _Pipe) -> None:
        self._pipe = pipe
        self._lock = threading.Lock()
        self.queryable: Any = None
        self.retired = threading.Event()

    def retire(self) -> None:
        """Answer no more queries and tell the daemon (once; from any thread)."""
        with self._lock:
            first = not self.retired.is_set()
            self.retired.set()
        if first:
            self._pipe.send("retired")

    def stopped(self) -> None:
        """A render was stopped past the timeout: retire, and ask the daemon for a new child."""
        self.retire()
        self._pipe.send("stopped")

    def end(self) -> None:
        """After the daemon closed the pipe: retire, wait, undeclare, wait (the session closes next)."""
        self.retire()
        time.sleep(RETIRE_GRACE_S)
        if self.queryable is not None:
            self.queryable.undeclare()
        time.sleep(RETIRE_GRACE_S)


class _Answering:
    """The child's queryable: heavy grids on threads of its own; everything else is the daemon's."""

    def __init__(
        self, spec: RendererSpec, renders: HeavyRenders, pipe: _Pipe, retired: threading.Event
    ) -> None:
        self._spec = spec
        self._retired = retired
        self._renders = renders
        self._pipe = pipe
        self._pool = concurrent.futures.ThreadPoolExecutor(QUERY_THREADS, thread_name_prefix="map query")
        self._pending = threading.BoundedSemaphore(PENDING_QUERIES)

    def on_query(self, query: Any) -> None:
        """Zenoh's thread: take the query if it is ours (else drop it unanswered), answer it on a thread."""
        request = self._ours(query)
        if request is None:
            query.drop()
            return
        if not self._pending.acquire(blocking=False):
            query.reply_err(f"busy: {PENDING_QUERIES} large map queries are waiting: ask again".encode())
            query.drop()
            return
        try:
            self._pool.submit(self._respond, query, request)
        except RuntimeError:  # closing
            self._pending.release()
            query.drop()

    def _ours(self, query: Any) -> MapRequest | None:
        if not self._pipe.go.is_set() or self._retired.is_set():
            return None  # before the daemon handed heavy grids over, or after it took them back
        payload = query.payload
        if payload is not None and len(payload) > MAX_QUERY_PAYLOAD:
            return None  # the daemon refuses it
        try:
            request = parse_selector(str(query.parameters))
        except MapSelectorError:
            return None  # the daemon names the parameter
        return request if renders_in_child(request, self._spec.limits) else None

    def _respond(self, query: Any, request: MapRequest) -> None:
        def reply(body: bytes | None, error: MapQueryError | None) -> None:
            if body is not None:
                query.reply(self._spec.key, body)
                self._pipe.send("answered", True, len(body))
            else:
                query.reply_err(str(error).encode())
                self._pipe.send("answered", False, 0)
            query.drop()

        try:
            self._renders.serve(request, reply)
        except Exception:  # a failing answer must not end the thread
            logger.exception("map query failed")
        finally:
            self._pending.release()

    def close(self) -> None:
        """Stop taking queries (a reply in flight finishes on its own)."""
        self._pool.shutdown(wait=False, cancel_futures=True)


# -- the daemon's side --------------------------------------------------------------------------------


class MapRenderer:
    """The daemon's side: starts the child, hands it the newest posterior, knows whether it serves.

    `start()` (at the first heavy query) starts the child from a keeper thread that lives as long as the
    child (the kernel's parent-death signal follows the starting thread) and serves its pipe. `serving`
    is True from the child's `declared` to its end: then the daemon declines heavy grids.
    """

    def __init__(self, spec: RendererSpec, newest: Callable[[], Posterior | None]) -> None:
        self.spec = spec
        self._newest = newest
        self._lock = threading.Lock()
        self._keeper: threading.Thread | None = None
        self._process: BaseProcess | None = None
        self._serving = False
        self._closed = threading.Event()
        self._started_at: float | None = None
        self.zid: str | None = None
        """The child's zenoh session id (its replies carry it)."""
        self.renders = 0
        """Heavy queries the child answered with a grid."""
        self.refused = 0
        """Heavy queries the child refused (busy, a bound, no map yet)."""
        self.stopped = 0
        """Renders stopped past the timeout (the child ended and another started)."""
        self.rendered = 0
        """Renders the child finished (one may answer up to three queries; stopped ones not counted)."""
        self.render_seconds = 0.0
        """Wall seconds of those renders, in total (`last_render_seconds`: the newest's)."""
        self.last_render_seconds = math.nan
        self.bytes_sent = 0
        """Bytes of the grids the child answered with."""
        self.starts = 0
        self.priority = ""
        """What `lower_priority` set on the child."""

    @property
    def serving(self) -> bool:
        """The child's session answers heavy grids now."""
        return self._serving

    def figures(self) -> dict[str, Any]:
        """The renderer's counters, for `status` (`map_renderer`)."""
        last = self.last_render_seconds
        return {
            "pid": self.pid,
            "serving": self._serving,
            "starts": self.starts,
            "priority": self.priority,
            "grids": self.renders,
            "refused": self.refused,
            "stopped": self.stopped,
            "renders": self.rendered,
            "render_seconds": round(self.render_seconds, 3),
            "last_render_seconds": None if math.isnan(last) else round(last, 3),
            "bytes": self.bytes_sent,
        }

    @property
    def starting_s(self) -> float | None:
        """Seconds since the running child started, until it declares its queryable (then None)."""
        since = self._started_at
        return None if since is None else time.monotonic() - since

    @property
    def closed(self) -> bool:
        """`close` was called: no child starts again."""
        return self._closed.is_set()

    @property
    def pid(self) -> int | None:
        """The child's pid, None while none runs."""
        process = self._process
        return None if process is None else process.pid

    def start(self) -> None:
        """Start the child if none runs (returns at once; `serving` turns True when it is ready)."""
        with self._lock:
            if self._closed.is_set() or self._keeper is not None:
                return
            self._keeper = threading.Thread(target=self._keep, name="map renderer", daemon=True)
            self._keeper.start()

    def _keep(self) -> None:
        """Run children while each ends by a stopped render (the next at once: its imports take seconds).

        A child that died or was closed is not restarted here (the next heavy query starts one).
        """
        try:
            while not self._closed.is_set():
                if self._run_one() != "stopped":
                    return
        finally:
            with self._lock:
                self._keeper = None

    def _run_one(self) -> str:
        import multiprocessing

        ours, theirs = multiprocessing.get_context("spawn").Pipe()
        process = spawn_process(
            _serve, (theirs, self.spec), setup_for("missiond-map", self.spec.log_level, self.spec.log_format)
        )
        process.start()
        self._started_at = time.monotonic()
        # At once: the child's imports (torch) take seconds of a core, which must not be the planner's.
        self.priority = lower_priority(process.pid, self.spec.priority) if process.pid else "unchanged"
        theirs.close()
        self._process = process
        self.starts += 1
        logger.info("map renderer started (pid %s, %s)", process.pid, self.priority)
        try:
            return self._serve_pipe(ours, process)
        finally:
            ours.close()  # the child's main thread sees the end and closes its session
            process.join(STOP_TIMEOUT_S)
            if process.is_alive():
                process.kill()
                process.join(STOP_TIMEOUT_S)
            self._serving, self._process, self.zid = False, None, None  # only once it is gone
            self._started_at = None

    def _serve_pipe(self, conn: Connection, process: BaseProcess) -> str:
        """Until the child stops, dies or the renderer closes: `stopped`, `died` or `closed`."""
        rendering_since: float | None = None
        while True:
            if self._closed.is_set():
                return "closed"
            try:
                if not conn.poll(POLL_S):
                    limit_s = self.spec.limits.timeout_s + STOP_GRACE_S
                    if rendering_since is not None and time.monotonic() - rendering_since > limit_s:
                        logger.warning("map renderer did not stop its render: killed")
                        self.stopped += 1
                        return "stopped"
                    if not process.is_alive():
                        return "died"
                    continue
                kind, *rest = conn.recv()
                if kind == "declared":
                    self.zid, self._serving, self._started_at = str(rest[0]), True, None
                    conn.send(("go",))  # after `serving`: a query in between gets no reply, never two
                elif kind == "newest":
                    self._send_newest(conn, int(rest[0]))
                elif kind == "rendering":
                    rendering_since = time.monotonic()
                elif kind == "retired":
                    self._serving = False  # the child takes no more queries: the daemon answers again
                elif kind == "rendered":
                    if rendering_since is not None:
                        self.last_render_seconds = time.monotonic() - rendering_since
                        self.render_seconds += self.last_render_seconds
                        self.rendered += 1
                    rendering_since = None
                elif kind == "answered":
                    if rest[0]:
                        self.renders += 1
                        self.bytes_sent += int(rest[1])
                    else:
                        self.refused += 1
                elif kind == "stopped":
                    self.stopped += 1
                    return "stopped"
            except (EOFError, OSError):
                return "died"

    def _send_newest(self, conn: Connection, have: int) -> None:
        posterior = self._newest()
        if posterior is None:
            conn.send(("none",))
        elif posterior.version == have:
            conn.send(("same", have))
        else:
            conn.send(("posterior", posterior.version))
            conn.send_bytes(posterior.state)

    def close(self) -> None:
        """End the child (its session closes) and start none after; bounded by STOP_TIMEOUT_S twice."""
        self._closed.set()
        keeper = self._keeper
        if keeper is not None:
            keeper.join(POLL_S + 2 * STOP_TIMEOUT_S)
