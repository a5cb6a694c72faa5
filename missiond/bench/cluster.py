"""Where a grid's runs are computed: in this process, on a local Dask cluster, or on an existing one.

    for done in run_tasks(compute, items, jobs=J, scheduler="tcp://HOST:8786", key=name_of):
        save(done.item, done.value)  # or log done.error

One task per item, each a pure function of its item (its seeds are in it), so a run gives the same
numbers wherever it is computed. Results come back to the caller, which writes them: a worker on another
machine needs no shared disk, and a grid cut short keeps every run whose result arrived. `jobs` 1 and no
scheduler runs in this process (no cluster started); `jobs` > 1 starts a `distributed.LocalCluster` of
that many single-threaded worker processes on loopback; `scheduler` connects to a running one (every
worker must import missiond and read the files the config names, at the same paths).
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

T = TypeVar("T")
R = TypeVar("R")

logger = logging.getLogger(__name__)

LOOPBACK = "127.0.0.1"


@dataclass(frozen=True)
class Done(Generic[T, R]):
    """One finished task: its item, and its value or the text of the error it raised."""

    item: T
    value: R | None
    error: str = ""


def run_tasks(
    function: Callable[[T], R],
    items: Sequence[T],
    *,
    jobs: int = 1,
    scheduler: str | None = None,
    key: Callable[[T], str] = str,
) -> Iterator[Done[T, R]]:
    """`function(item)` for each item, yielded as each finishes (in item order in this process).

    `key` names a task on the cluster (unique in the grid). A task that raises, or whose worker dies,
    is yielded with its error; the others go on.
    """
    if not items:
        return
    if scheduler is None and jobs <= 1:
        yield from _in_process(function, items)
        return
    jobs = min(jobs, len(items))  # no worker started that would get no run

    grid = uuid.uuid4().hex[:8]  # two grids on one scheduler never share a task
    with _client(jobs, scheduler) as client:
        futures = {
            client.submit(function, item, key=f"missiond-{grid}-{key(item)}", pure=False): item
            for item in items
        }
        for future in _distributed().as_completed(futures):
            item = futures[future]
            try:
                yield Done(item, future.result())
            except Exception as exc:  # a task's own error, or KilledWorker: reported, the grid goes on
                yield Done(item, None, f"{type(exc).__name__}: {exc}")


def _in_process(function: Callable[[T], R], items: Sequence[T]) -> Iterator[Done[T, R]]:
    for item in items:
        try:
            value = function(item)
        except Exception as exc:  # as on a cluster: one broken run does not stop the grid
            yield Done(item, None, f"{type(exc).__name__}: {exc}")
        else:
            yield Done(item, value)


@contextlib.contextmanager
def _client(jobs: int, scheduler: str | None) -> Iterator[Any]:
    """A Dask client of `scheduler`, or of a local cluster of `jobs` workers started for this grid."""
    dask = _distributed()
    if scheduler is not None:
        with dask.Client(scheduler, timeout="60s") as client:
            yield client
        return
    cluster = dask.LocalCluster(
        n_workers=jobs,
        threads_per_worker=1,  # one run per process: torch and BLAS are told one thread each
        processes=True,
        host=LOOPBACK,
        # The scheduler's HTTP endpoints (health, metrics; the dashboard where bokeh is installed) on a free
        # loopback port: None means 8787 (a warning when taken), and ":PORT" would mean every interface.
        dashboard_address=f"{LOOPBACK}:0",
        memory_limit=0,  # as the process pool it replaces: a large ExactGP run is not killed and retried
        silence_logs=logging.ERROR,  # a worker killed at close on a loaded machine is no news
    )
    with cluster, dask.Client(cluster) as client:
        yield client


def _distributed() -> Any:
    """`distributed`, imported when a grid goes to Dask (it has no type hints, and costs ~1 s to load)."""
    return importlib.import_module("distributed")
