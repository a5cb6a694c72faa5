"""The pure core of replay: a mission's samples, batch by batch, through a regressor built as its worker's.

    config = log.config(settings.overrides)
    relearned = relearn(config, replay_batches(log, config))

The regressor is the GP worker's (`worker_gp_options` -> `build_regressor`: the same options, inducing
cap, sensor noise and seed), and each batch is one `update`, as the worker makes it, on one torch thread
as the worker runs. Learning is capped by its steps, never by wall seconds (the mission's worker also
stops at its share of the update period), so a replay gives the same numbers on any machine. Where the
mission's learning run was cut by that wall-clock cap (`max_seconds`), the mission recorded how many
objective evaluations it had made (`MissionLog.learning`), and a replay with the mission's own settings
stops that run at the same evaluation (`missiond.gp.learning.evaluation_budget`): the same point, so
the mission's posterior is reproduced (`ReplayReport.checkpoint` says whether it was).

With the mission's own `gp.update_period_s` the batches are the mission's own (`MissionLog.batches`);
with another period the learned samples are cut again into periods of that length from the first sample
(the mission's clock: the autopilot's readings carry mission time).
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from missiond.config import MissionConfig
from missiond.gp import Regressor
from missiond.mission.builders import build_regressor
from missiond.mission.mapper import worker_gp_options
from missiond.mission.samples import Batch, Sample
from missiond.mission.store import LearningRun
from missiond.replay.log import MissionLog

UPDATE_ERRORS = (ValueError, RuntimeError, ArithmeticError)
"""What a failed `update` raises (the worker's list): the model is unchanged, the batch is put back."""


@dataclass(frozen=True)
class Snapshot:
    """The map after one update, at the points asked for (float32: what a recording keeps)."""

    batch_id: int
    samples_used: int
    t_s: float
    """The time of the update's newest sample (the source's clock)."""
    mean: NDArray[np.float32]
    sd: NDArray[np.float32]
    inducing_points: int


@dataclass(frozen=True)
class Relearned:
    """What relearning gave: the model's state, and what its updates did."""

    state: bytes
    updates: int
    failed: int
    samples_used: int
    inducing_points: int
    hyperparameters: dict[str, Any]
    learning_steps: int
    cpu_s: float
    stop_reasons: dict[str, int] = field(default_factory=dict)
    """How the updates' learning ended (`converged`, `max_steps`, ...), counted."""
    snapshots: tuple[Snapshot, ...] = ()
    """The map after each update, when points were asked for (for the replay's recording)."""
    capped_updates: int = 0
    """Updates with a run the mission's wall-clock cap cut, replayed at its recorded evaluation count."""
    unrecorded_updates: int = 0
    """Updates whose learning the mission did not record (an older database), learned by steps."""
    learning_mismatches: int = 0
    """Updates whose runs did not end as recorded (another count, or another stop reason): 0 expected."""


def replay_regressor(config: MissionConfig) -> Regressor:
    """A regressor built as the mission's GP worker builds it, learning capped by steps only."""
    return build_regressor(worker_gp_options(config), capped_by_steps=True)


def replay_batches(log: MissionLog, config: MissionConfig) -> list[Batch]:
    """The batches to learn: the mission's own, or the learned samples cut at `config`'s period."""
    if config.gp.update_period_s == log.config().gp.update_period_s:
        return list(log.batches)
    return rebatch(log.samples, config.gp.update_period_s)


def rebatch(samples: Sequence[Sample], period_s: float) -> list[Batch]:
    """`samples` (in learning order) cut into batches of `period_s` of their time, from the first one."""
    if not samples:
        return []
    t0_s = min(s.t_s for s in samples)
    groups: dict[int, list[Sample]] = {}
    for sample in samples:
        groups.setdefault(math.floor((sample.t_s - t0_s) / period_s), []).append(sample)
    return [Batch(k + 1, tuple(groups[key])) for k, key in enumerate(sorted(groups))]


def capped_at(recorded: Sequence[LearningRun]) -> list[int | None]:
    """The evaluation cap of each run: its recorded count where the wall-clock cap stopped it, else none."""
    return [r.evaluations if r.stop_reason == "max_seconds" else None for r in recorded]


def _ends_as_recorded(runs: Sequence[Any], recorded: Sequence[LearningRun]) -> bool:
    """A replayed update's runs against the mission's: same count, same evaluations and ends."""
    if len(runs) != len(recorded):
        return False
    for run, logged in zip(runs, recorded, strict=True):
        want = "max_evaluations" if logged.stop_reason == "max_seconds" else logged.stop_reason
        if run.stop_reason != want or run.evaluations != logged.evaluations:
            return False
    return True


def relearn(
    config: MissionConfig,
    batches: Sequence[Batch],
    snapshot_at: NDArray[np.float64] | None = None,
    recorded: Mapping[int, Sequence[LearningRun]] | None = None,
) -> Relearned:
    """Learn `batches` in order, one `update` each, as the worker does; the final model and its story.

    A batch whose update fails leaves the model as it was and is learned with the next one, as the
    mission puts a failed batch's samples back in front of the next batch. With `snapshot_at` ((n, 2)
    points), the map there after each update is kept too (predicting never changes the model). With
    `recorded` (the mission's learning runs by batch id: only for the mission's own settings and
    batches), a run the mission's wall-clock cap cut stops at the evaluation the mission's did.
    """
    import torch

    torch.set_num_threads(1)  # the worker's own setting: the same reductions, the same bits
    from missiond.gp._base import learned_values
    from missiond.gp.learning import evaluation_budget

    regressor = replay_regressor(config)
    cpu0 = time.process_time()
    updates = failed = used = steps = inducing = 0
    reasons: Counter[str] = Counter()
    snapshots: list[Snapshot] = []
    carried: tuple[Sample, ...] = ()
    capped = unrecorded = mismatches = 0
    for batch in batches:
        todo = Batch(batch.batch_id, (*carried, *batch.samples))
        logged = None if recorded is None else recorded.get(batch.batch_id)
        caps = capped_at(logged or ())
        try:
            with evaluation_budget(caps) as runs:
                report = regressor.update(todo.xy, todo.values)
        except UPDATE_ERRORS:
            failed += 1
            carried = todo.samples
            continue
        carried = ()
        capped += any(cap is not None for cap in caps)
        unrecorded += recorded is not None and logged is None
        mismatches += logged is not None and not _ends_as_recorded(runs, logged)
        updates += 1
        used += len(todo.samples)
        steps += report.steps
        inducing = int(report.m_inducing)
        reasons[report.learning_stop_reason] += 1
        if snapshot_at is not None:
            snapshots.append(_snapshot(regressor, todo, used, inducing, snapshot_at))
    return Relearned(
        state=regressor.state_bytes(),
        updates=updates,
        failed=failed,
        samples_used=used,
        inducing_points=inducing,
        hyperparameters=learned_values(regressor),
        learning_steps=steps,
        cpu_s=time.process_time() - cpu0,
        stop_reasons=dict(reasons),
        snapshots=tuple(snapshots),
        capped_updates=capped,
        unrecorded_updates=unrecorded,
        learning_mismatches=mismatches,
    )


def _snapshot(
    regressor: Regressor, batch: Batch, used: int, inducing: int, points: NDArray[np.float64]
) -> Snapshot:
    mean, var = regressor.predict(points)
    sd = np.sqrt(np.maximum(np.asarray(var), 0.0))
    t_s = max(s.t_s for s in batch.samples)
    return Snapshot(batch.batch_id, used, t_s, np.asarray(mean, np.float32), sd.astype(np.float32), inducing)
