"""Heavy `map` grids rendered in a child process (spawn), so no query holds the daemon's GIL or cores.

A res-1000 grid is a million predictions and, as JSON, some 70 MB of text: seconds to a minute of work
that, on a thread of the daemon, held the GIL between torch's operations and stalled the event loop for
seconds. Here the daemon's thread only waits on a pipe, the child runs at a lower CPU priority with one
torch thread (the planner and the GP worker come first), and a render past `map_timeout_s` is stopped by
killing the child (the next heavy query starts another). The child restores each posterior once (by
version) from its state bytes, checks the reply's size against `map_max_bytes` before sending it, and
gives its freed memory back to the system after each render.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import Any

from missiond.launcher import setup_for, spawn_process, trim_heap
from missiond.mission.mapquery import (
    MapLimitError,
    MapLimits,
    MapQueryError,
    MapRequest,
    check_size,
    map_grid,
    render,
)
from missiond.planning.workspace import Workspace

logger = logging.getLogger(__name__)

RENDER_NICENESS = 10
"""Below the daemon: a map a client waits for matters less than the next plan."""
STOP_TIMEOUT_S = 10.0
"""A killed child exits at once, but on a loaded machine it may take seconds to be scheduled and reaped."""


class MapRenderError(MapQueryError):
    """The renderer failed this query (its process died, or the posterior did not restore)."""


def _serve(conn: Connection, workspace: Workspace) -> None:
    """The child: answer (version, state | None, request, max_bytes) messages until the pipe closes."""
    import torch

    torch.set_num_threads(1)  # it shares the cores with the daemon, the worker, the planner, the SITL
    os.nice(RENDER_NICENESS)
    from missiond.gp import load_state

    model: tuple[int, Any] = (-1, None)
    conn.send(("ready", ""))
    while True:
        try:
            version, state, request, max_bytes = conn.recv()
        except EOFError:
            return
        try:
            if state is not None:
                model = (version, load_state(state))
            if model[0] != version:
                raise ValueError(f"posterior version {version} was not sent to the renderer")
            body = render(model[1], map_grid(workspace, request), request)
            check_size(len(body), MapLimits(max_bytes=max_bytes))
        except MapLimitError as exc:
            conn.send(("refused", str(exc)))
        except Exception as exc:  # a bad posterior or a failed prediction fails this query, not the child
            conn.send(("failed", f"{type(exc).__name__}: {exc}"))
        else:
            conn.send(("ok", ""))
            conn.send_bytes(body)
            del body
        trim_heap()  # a million-cell grid's temporaries would otherwise stay resident


class MapRenderer:
    """`render(state, version, request, limits)` in the child process; blocking, one render at a time.

    The child is started at the first render, from a thread of its own that lives as long as the child
    (the kernel's parent-death signal follows the starting thread, and a query's may end). Its start-up
    (imports) counts against the query's `map_timeout_s`; a start that takes longer is not killed, so
    the next query finds it ready.
    """

    def __init__(self, workspace: Workspace, log_level: str = "WARNING", log_format: str = "text") -> None:
        self.workspace = workspace
        self._setup = (log_level, log_format)
        self._lock = threading.Lock()
        self._process: BaseProcess | None = None
        self._conn: Connection | None = None
        self._ready = False
        self._sent_version: int | None = None
        self._keeper_stop = threading.Event()
        self._closed = False
        self.renders = 0
        self.stopped = 0
        """Renders stopped past the timeout (the child killed)."""

    @property
    def pid(self) -> int | None:
        """The child's pid, None before the first heavy render."""
        return None if self._process is None else self._process.pid

    def render(self, state: bytes, version: int, request: MapRequest, limits: MapLimits) -> bytes:
        """The reply's bytes; MapLimitError past a bound, MapRenderError when the child fails."""
        deadline = time.monotonic() + limits.timeout_s
        with self._lock:
            try:
                conn = self._started(deadline, limits)
                conn.send(
                    (version, None if version == self._sent_version else state, request, limits.max_bytes)
                )
                self._sent_version = version
                if not conn.poll(max(0.0, deadline - time.monotonic())):
                    self._stop()
                    self.stopped += 1
                    self._start()  # warm again for the next query: its imports take seconds
                    raise MapLimitError(
                        f"map render took over zenoh.map_timeout_s = {limits.timeout_s:g} s: stopped;"
                        " ask for a smaller res or a bbox"
                    )
                kind, detail = conn.recv()
                if kind == "ok":
                    self.renders += 1
                    return conn.recv_bytes()
            except (EOFError, OSError) as exc:  # OSError too when `close` shut the pipe under us
                self._stop()
                if self._closed:
                    raise MapRenderError("the map renderer is closed: the daemon is stopping") from None
                raise MapRenderError(f"the map renderer died ({type(exc).__name__}): ask again") from None
        if kind == "refused":
            raise MapLimitError(detail)
        raise MapRenderError(f"map render failed: {detail}")

    def _started(self, deadline: float, limits: MapLimits) -> Connection:
        """The pipe to a ready child, started now if there is none."""
        if self._closed:
            raise MapRenderError("the map renderer is closed: the daemon is stopping")
        if self._process is None or not self._process.is_alive():
            self._start()
        conn = self._conn  # a local: `close` (from another thread) may clear the attribute meanwhile
        if conn is None:
            raise MapRenderError("the map renderer is closed: the daemon is stopping")
        if not self._ready:
            if not conn.poll(max(0.0, deadline - time.monotonic())):
                raise MapLimitError(
                    f"the map renderer is still starting after zenoh.map_timeout_s = {limits.timeout_s:g} s:"
                    " ask again"
                )
            conn.recv()  # ("ready", "")
            self._ready = True
        return conn

    def _start(self) -> None:
        import multiprocessing

        ours, theirs = multiprocessing.get_context("spawn").Pipe()
        process = spawn_process(_serve, (theirs, self.workspace), setup_for("missiond-map", *self._setup))
        started, stop = threading.Event(), threading.Event()

        def keeper() -> None:  # the kernel's parent of the child: it lives until the child is stopped
            process.start()
            started.set()
            stop.wait()

        threading.Thread(target=keeper, name="map renderer", daemon=True).start()
        started.wait()
        theirs.close()
        self._process, self._conn, self._ready, self._sent_version = process, ours, False, None
        self._keeper_stop = stop
        logger.info("map renderer started (pid %s)", process.pid)

    def _stop(self) -> None:
        process, conn = self._process, self._conn
        self._process, self._conn, self._ready, self._sent_version = None, None, False, None
        self._keeper_stop.set()
        if conn is not None:
            conn.close()
        if process is not None:
            process.kill()  # mid-render: nothing of it is worth keeping
            process.join(STOP_TIMEOUT_S)

    def close(self) -> None:
        """Stop the child (a render in flight ends with MapRenderError); no child is started after."""
        self._closed = True
        self._stop()
