"""A finished (or stopped) mission as replay reads it: its config, the batches it learned, its checkpoint.

Read from the state directory's `mission.sqlite` (`missiond.mission.store`), opened read-only: the
resolved config the mission wrote at its start, every accepted sample with the id of the checkpoint
that learned it, the newest checkpoint, the plans. The samples a checkpoint learned are grouped by that
id: one group per update the worker made, in id order, which is what the model actually learned (a
batch whose update failed went back and was learned with a later one, and carries that one's id).
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from missiond.config import MissionConfig
from missiond.config.loader import parse_value, set_key, split_assignment
from missiond.config.validate import build
from missiond.errors import MissiondError
from missiond.geo.samples_log import read_samples_csv
from missiond.mission.samples import Batch, Sample
from missiond.mission.store import DATABASE, Checkpoint, LearningRun, decode_runs


class ReplayError(MissiondError):
    """The mission log cannot be replayed as asked (no database, no config, nothing learned)."""

    def __init__(self, where: Path | str, reason: str) -> None:
        self.where = str(where)
        self.reason = reason
        super().__init__(f"{where}: {reason}")


@dataclass(frozen=True)
class LoggedPlan:
    """A route the mission planned: when (mission time), its waypoints, what the planner said of it."""

    t_s: float
    waypoints: list[list[float]]
    info: dict[str, Any]


@dataclass(frozen=True)
class MissionLog:
    """What a mission left that replay needs; picklable, so a grid sends it to a cluster's workers."""

    source: str
    config_data: dict[str, Any]
    """The resolved config as the mission recorded it (JSON), which `--set` overrides are applied to."""
    batches: tuple[Batch, ...]
    """The learned samples, one batch per update the mission made, in id order."""
    unlearned: tuple[Sample, ...]
    """Accepted samples no checkpoint learned (a mission stopped with a backlog): not replayed."""
    checkpoint: Checkpoint | None
    plans: tuple[LoggedPlan, ...] = ()
    epoch_s: float = 0.0
    """Mission clock -> UTC seconds for the survey files (from the mission's own samples.csv)."""
    outcome: str = ""
    learning: dict[int, tuple[LearningRun, ...]] = field(default_factory=dict)
    """Each update's learning runs as the mission recorded them, by batch id (none: not recorded)."""

    def config(self, overrides: Sequence[str] = ()) -> MissionConfig:
        """The mission's config with `overrides` (`gp.kernel="rbf"`) applied, validated again."""
        data = json.loads(json.dumps(self.config_data))
        for item in overrides:
            key, text = split_assignment(item)
            set_key(data, key, parse_value(text))
        return build(MissionConfig, data)

    @property
    def samples(self) -> list[Sample]:
        """Every learned sample, in the order the mission learned them."""
        return [s for batch in self.batches for s in batch.samples]


def read_log(path: Path) -> MissionLog:
    """The mission in `path`: a state directory (its `mission.sqlite`), the database, or a `FILE.mcap`."""
    if path.suffix == ".mcap":
        from missiond.replay.mcap_log import read_mcap

        return read_mcap(path)
    database = path / DATABASE if path.is_dir() else path
    if not database.exists():
        raise ReplayError(path, f"no {DATABASE} here (give a mission's state directory or a FILE.mcap)")
    # Read-only, and without a trace: a database closed cleanly has no WAL, and is opened immutable (no
    # -wal and -shm files left beside it); one still written (or crashed) is read with its WAL.
    wal = database.with_name(database.name + "-wal").exists()
    try:
        uri = f"{database.resolve().as_uri()}?{'mode=ro' if wal else 'immutable=1'}"
        db = sqlite3.connect(uri, uri=True)
    except sqlite3.Error as exc:
        raise ReplayError(database, f"cannot be opened: {exc}") from exc
    try:
        return _read(db, path, database.parent)
    except sqlite3.Error as exc:
        raise ReplayError(database, f"is not a mission database: {exc}") from exc
    finally:
        db.close()


def _read(db: sqlite3.Connection, path: Path, state_dir: Path) -> MissionLog:
    meta = {str(k): str(v) for k, v in db.execute("SELECT key, value FROM meta").fetchall()}
    if "config" not in meta:
        raise ReplayError(path, "the database holds no mission config")
    rows = db.execute("SELECT id, t_s, x_m, y_m, value, source, batch_id FROM samples ORDER BY id").fetchall()
    groups: dict[int, list[Sample]] = {}
    unlearned: list[Sample] = []
    for r in rows:
        sample = Sample(int(r[0]), float(r[1]), float(r[2]), float(r[3]), float(r[4]), str(r[5]))
        (unlearned if r[6] is None else groups.setdefault(int(r[6]), [])).append(sample)
    row = db.execute(
        "SELECT batch_id, samples_used, state FROM checkpoints ORDER BY batch_id DESC LIMIT 1"
    ).fetchone()
    checkpoint = None if row is None else Checkpoint(int(row[0]), int(row[1]), bytes(row[2]))
    plans = tuple(
        LoggedPlan(float(t), json.loads(w), json.loads(i))
        for t, w, i in db.execute("SELECT t_s, waypoints, info FROM plans ORDER BY id").fetchall()
    )
    in_id_order = sorted([*unlearned, *(s for group in groups.values() for s in group)], key=_id)
    return MissionLog(
        source=str(path),
        config_data=json.loads(meta["config"]),
        batches=tuple(Batch(batch_id, tuple(group)) for batch_id, group in sorted(groups.items())),
        unlearned=tuple(unlearned),
        checkpoint=checkpoint,
        plans=plans,
        epoch_s=_epoch_s(state_dir, in_id_order),
        outcome=meta.get("outcome", meta.get("state", "")),
        learning=_learning(db),
    )


def _learning(db: sqlite3.Connection) -> dict[int, tuple[LearningRun, ...]]:
    """The `learning` table; empty for a database from before it (or a malformed row: not recorded)."""
    tables = db.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'learning'")
    if tables.fetchone() is None:
        return {}
    recorded: dict[int, tuple[LearningRun, ...]] = {}
    for batch_id, runs in db.execute("SELECT batch_id, runs FROM learning").fetchall():
        try:
            recorded[int(batch_id)] = decode_runs(str(runs))
        except ValueError:
            continue
    return recorded


def _id(sample: Sample) -> int:
    return sample.sample_id


def _epoch_s(state_dir: Path, samples: Sequence[Sample]) -> float:
    """UTC seconds at mission time 0, from the mission's samples.csv (its first row is the first sample).

    0 when the first sample is not the autopilot's (an external driver stamps Unix seconds itself).
    """
    first = samples[0] if samples else None
    csv_path = state_dir / "samples.csv"
    if first is None or first.source != "mavlink" or not csv_path.exists():
        return 0.0
    try:
        table = read_samples_csv(csv_path)
    except (OSError, ValueError):
        return 0.0
    if not len(table):
        return 0.0
    return float(table.time_s[0]) - first.t_s
