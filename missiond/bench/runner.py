"""Run a grid of episodes: resumable, here or on Dask (a local cluster or a scheduler), with a progress bar.

Each run is computed where `missiond.bench.cluster` puts it and comes back as its record and maps; this
process writes it at once to `DIR/runs/<run_id>.json` (and its maps to `DIR/maps/`), so an interrupted
bench loses at most the runs in flight; a second call skips what is there. A run that raises is logged
to `DIR/runs/<run_id>.error.txt` and retried by the next call.
"""

from __future__ import annotations

import asyncio
import dataclasses
import io
import json
import logging
import os
import sys
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from missiond.bench.episode import Episode, EpisodeOptions, World
from missiond.bench.grid import ExactReduction, RunSpec
from missiond.bench.mapping import Evaluator
from missiond.config import MissionConfig, load_config

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class BenchJob:
    """What every run of one bench shares: the config (path and overrides) and the bench's own options."""

    config_path: str
    overrides: tuple[str, ...]
    out_dir: str
    episode: EpisodeOptions = field(default_factory=EpisodeOptions)
    reduction: ExactReduction = field(default_factory=ExactReduction)
    torch_threads: int = 1

    def config(self) -> MissionConfig:
        """The mission config of every run, with the link's and the SITL's origin the mission frame's.

        As the mission aligns them: the link converts fixes with its origin and the SITL simulates around
        its own, so a config that moves the SITL's home (to place a raster) must move the link's too.
        """
        from missiond.mission.world import align_origins, build_frame

        config = load_config(Path(self.config_path), list(self.overrides))
        return align_origins(config, build_frame(config))


_WORLDS: dict[tuple[str, tuple[str, ...]], World] = {}


def world_of(job: BenchJob) -> World:
    """The field, workspace and scoring grid of `job`'s config, built once per process."""
    key = (job.config_path, job.overrides)
    if key not in _WORLDS:
        from missiond.field import build_field
        from missiond.mission.world import build_frame, build_workspace

        config = job.config()
        frame = build_frame(
            config
        )  # a raster is placed by its CRS in the mission's frame, as the mission does
        field_ = build_field(config.field, frame)
        workspace = build_workspace(config, field_, frame)
        _WORLDS[key] = World(field_, workspace, Evaluator(field_, workspace))
    return _WORLDS[key]


def run_path(out_dir: Path, spec: RunSpec) -> Path:
    """Where a finished run's record goes."""
    return out_dir / "runs" / f"{spec.run_id}.json"


@dataclass(frozen=True)
class RunResult:
    """What one run computed: its record and its maps (`.npz` bytes), written by the caller."""

    record: dict[str, Any]
    maps_npz: bytes


def compute_run(job: BenchJob, spec: RunSpec) -> RunResult:
    """One run, wherever it is computed (this process or a cluster's worker): nothing is written."""
    import torch

    torch.set_num_threads(job.torch_threads)  # reductions in a fixed order: the same seed, the same bits
    torch.optim.Adam([torch.zeros(1, requires_grad=True)])  # its first use imports torch._dynamo (~5 s):
    # paid here, not in the first run's GP time
    logging.getLogger("missiond").setLevel(logging.WARNING)
    world = world_of(job)
    config = job.config()
    if spec.kernel is not None:  # a row pinned to a kernel (the paper's stationary one)
        config = dataclasses.replace(config, gp=dataclasses.replace(config.gp, kernel=spec.kernel))
    episode = Episode(config, spec, world, job.episode, job.reduction)
    record = asyncio.run(episode.run())
    record["budget_fraction"] = spec.budget_fraction  # the config's overrides cut the mission short
    maps = {"final": episode.final_map(), "truth": world.evaluator.truth_grid()}
    if episode.rec.snapshot is not None:
        maps["at_snapshot"] = episode.rec.snapshot
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **maps)  # type: ignore[arg-type]
    return RunResult(record, buffer.getvalue())


def save_run(out_dir: Path, spec: RunSpec, result: RunResult) -> Path:
    """Write a finished run's maps, then its record (atomically: a run is there whole or not at all)."""
    (out_dir / "maps").mkdir(parents=True, exist_ok=True)
    (out_dir / "maps" / f"{spec.run_id}.npz").write_bytes(result.maps_npz)
    path = run_path(out_dir, spec)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(result.record))
    os.replace(tmp, path)
    path.with_suffix(".error.txt").unlink(missing_ok=True)
    return path


def run_one(job: BenchJob, spec: RunSpec) -> dict[str, Any]:
    """One run in this process, written to the run directory; its record."""
    result = compute_run(job, spec)
    save_run(Path(job.out_dir), spec, result)
    return result.record


def _compute_safely(task: tuple[BenchJob, RunSpec]) -> RunResult | str:
    """A run's result, or its traceback (the worker's, which a cluster's error would not carry)."""
    job, spec = task
    try:
        return compute_run(job, spec)
    except Exception:  # one broken run must not stop the grid: logged, retried next time
        return traceback.format_exc()


def _save_error(out_dir: Path, spec: RunSpec, text: str) -> None:
    error = run_path(out_dir, spec).with_suffix(".error.txt")
    error.parent.mkdir(parents=True, exist_ok=True)
    error.write_text(text)


@dataclass
class Outcome:
    """What a bench call did."""

    done: int = 0
    skipped: int = 0
    failed: list[str] = field(default_factory=list)
    wall_s: float = 0.0


def run_grid(
    job: BenchJob,
    specs: Sequence[RunSpec],
    jobs: int = 1,
    show_progress: bool = True,
    scheduler: str | None = None,
) -> Outcome:
    """Run every spec that has no record yet; each is written here as soon as it comes back.

    Computed in this process (`jobs` 1), on a local Dask cluster of `jobs` workers, or on the workers of
    the Dask `scheduler` given.
    """
    from missiond.bench.cluster import run_tasks

    out_dir = Path(job.out_dir)
    todo = [s for s in specs if not run_path(out_dir, s).exists()]
    outcome = Outcome(skipped=len(specs) - len(todo))
    t0 = time.monotonic()
    with progress_bar(show_progress) as progress:
        task = progress.add_task("bench", total=len(todo))
        tasks = [(job, spec) for spec in todo]
        for done in run_tasks(_compute_safely, tasks, jobs=jobs, scheduler=scheduler, key=_task_key):
            spec = done.item[1]
            result = done.value if done.value is not None else done.error
            if isinstance(result, str):
                _save_error(out_dir, spec, result)
                outcome.failed.append(spec.run_id)
                progress.console.print(f"FAILED {spec.run_id}: {result.strip().splitlines()[-1]}")
            else:
                save_run(out_dir, spec, result)
                outcome.done += 1
                record = result.record
                progress.console.print(
                    f"{spec.run_id:<32} rmse {record['rmse']:.4f}  entropy {record['mean_entropy']:+.3f}  "
                    f"path {record['path_length_m']:.0f} m  compute {record['compute_s']:.1f} s  "
                    f"wall {record['wall_s']:.1f} s"
                )
            progress.advance(task)
    outcome.wall_s = time.monotonic() - t0
    return outcome


def _task_key(task: tuple[BenchJob, RunSpec]) -> str:
    return task[1].run_id


class _Quiet:
    """A stand-in for rich's progress when it is off (tests, logs)."""

    class _Console:
        def print(self, text: str) -> None:
            print(text, file=sys.stderr, flush=True)

    console = _Console()

    def __enter__(self) -> _Quiet:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def add_task(self, name: str, total: int) -> int:
        return 0

    def advance(self, task: int) -> None:
        return None


def progress_bar(show: bool) -> Any:
    """A grid's progress bar (rich's; bench and replay), or a stand-in printing lines to stderr."""
    if not show:
        return _Quiet()
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("runs"),
        TimeElapsedColumn(),
        TextColumn("left"),
        TimeRemainingColumn(),
    )


def collect(out_dir: Path) -> list[dict[str, Any]]:
    """Every finished run's record in `out_dir`, in a stable order."""
    records = [json.loads(p.read_text()) for p in sorted((out_dir / "runs").glob("*.json"))]
    return sorted(records, key=lambda r: (r["planner"], r["mapper"], r["epsilon"] or 0.0, r["seed"]))


def write_results(out_dir: Path, job: BenchJob, records: list[dict[str, Any]]) -> Path:
    """`results.json`: `{"runs": [...], "config": ..., "reduction": ...}`."""
    payload = {
        "config": job.config_path,
        "overrides": list(job.overrides),
        "reduction": job.reduction.describe(),
        "runs": records,
    }
    path = out_dir / "results.json"
    path.write_text(json.dumps(payload))
    return path
