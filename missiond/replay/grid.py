"""A grid of replay settings: `--grid KEY=V1,V2 ...` -> one replay per combination, one row each.

    runs = settings_grid(fixed=["gp.steps_per_update=20"], grid=parse_grid(["gp.kernel=rbf,matern52"]))

The settings are parsed and checked in `missiond.replay.settings`. Each combination is relearned where
`missiond.bench.cluster` puts it (here, a local Dask cluster, or a scheduler's workers: the task is a
pure function of the mission log and the settings) and written here as it comes back: its files in
`OUT/<run_id>/`, its row in `OUT/rows/<run_id>.json`. A second call skips the rows that are there, as
the bench resumes. The table is `results.csv` and `results.json`.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from missiond.replay.log import MissionLog
from missiond.replay.outputs import ReplayWorld, write_replay
from missiond.replay.relearn import Relearned, relearn, replay_batches
from missiond.replay.settings import ReplaySettings

ROW_KEYS = (
    "rmse",
    "mean_entropy_nats",
    "samples_used",
    "batches",
    "gp_updates",
    "gp_updates_failed",
    "inducing_points",
    "learning_steps",
    "cpu_s",
)
"""The figures of a row, after its settings."""


Task = tuple[MissionLog, ReplaySettings, "NDArray[np.float64] | None"]
"""A combination to relearn: the log, the settings, the points of its recording's map (None: no maps)."""


def learn(task: Task) -> tuple[Relearned, int]:
    """One combination's relearning (a cluster's task): the model and how many batches it was given."""
    log, settings, points = task
    config = log.config(settings.overrides)
    batches = replay_batches(log, config)
    # The mission's evaluation counts are its own settings' and batches': another model, kernel or
    # period learns another objective, where they mean nothing.
    recorded = log.learning if config == log.config() else None
    return relearn(config, batches, points, recorded), len(batches)


def row_path(out_dir: Path, settings: ReplaySettings) -> Path:
    """Where a finished combination's row goes."""
    return out_dir / "rows" / f"{settings.run_id}.json"


def save_row(
    out_dir: Path,
    log: MissionLog,
    settings: ReplaySettings,
    done: tuple[Relearned, int],
    world: ReplayWorld | None = None,
) -> dict[str, Any]:
    """Write the combination's files into `out_dir/<run_id>/` and its row (atomically); the row."""
    relearned, batches = done
    config = log.config(settings.overrides)
    report = write_replay(
        out_dir / settings.run_id, log, config, relearned, batches, settings.overrides, world
    )
    row = {"run_id": settings.run_id, **dict(settings.varied), **{k: report[k] for k in ROW_KEYS}}
    if report["checkpoint"] is not None:
        row["reproduces_checkpoint"] = report["checkpoint"]["reproduced"]
    path = row_path(out_dir, settings)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.with_suffix(".tmp").write_text(json.dumps(row))
    path.with_suffix(".tmp").replace(path)
    return row


def write_table(out_dir: Path, settings: Sequence[ReplaySettings]) -> list[dict[str, Any]]:
    """`results.json` and `results.csv`: the rows of `settings` that are done, in the grid's order."""
    rows = [json.loads(p.read_text()) for s in settings if (p := row_path(out_dir, s)).exists()]
    (out_dir / "results.json").write_text(json.dumps({"rows": rows}, indent=2))
    columns = list(dict.fromkeys(key for row in rows for key in row))
    with (out_dir / "results.csv").open("w", newline="") as stream:
        writer = csv.DictWriter(stream, columns)
        writer.writeheader()
        writer.writerows(rows)
    return rows


def summary(rows: Sequence[dict[str, Any]], keys: Sequence[str]) -> str:
    """The printed table: the varied settings, then RMSE, entropy, updates and CPU seconds."""
    header = [*keys, "rmse", "entropy", "updates", "inducing", "cpu s"]
    lines = [[*(str(row.get(k, "")) for k in keys), *_figures(row)] for row in rows]
    widths = [max(len(h), *(len(line[i]) for line in lines)) for i, h in enumerate(header)]
    out = ["  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True))]
    out += ["  ".join(c.ljust(w) for c, w in zip(line, widths, strict=True)) for line in lines]
    return "\n".join(out)


def _figures(row: dict[str, Any]) -> list[str]:
    rmse = row.get("rmse")
    entropy = row.get("mean_entropy_nats")
    return [
        "-" if rmse is None or not math.isfinite(rmse) else f"{rmse:.4f}",
        "-" if entropy is None else f"{entropy:+.3f}",
        f"{row['gp_updates']} ({row['gp_updates_failed']})",
        str(row["inducing_points"]),
        f"{row['cpu_s']:.1f}",
    ]
