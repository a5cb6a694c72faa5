"""The mission's state directory: one SQLite database in WAL mode that survives SIGKILL and power cuts.

What it holds, and why each is enough to resume:

- `samples`: every accepted sample (group commits; a sample counts as *accepted* once committed), with
  the id of the batch that taught it to the model once a checkpoint covers it, and whose it is: the
  boat that measured it and its id there (`vehicle_id`, `origin_id`, unique together, so a fleet
  peer's sample delivered twice, or again after a restart, is one row), and its UTC time (`utc_s`,
  for the fleet's sample history). A database from before fleets gets the columns when it is opened:
  its rows are this boat's, under their own ids, their UTC time unknown;
- `checkpoints`: the model's `state_bytes()` after each update, written in the same transaction that
  marks its samples learned, so a checkpoint and "which samples it knows" can never disagree;
- `learning`: how each update's hyperparameter learning ended (per learning run: its objective
  evaluations and stop reason), kept for every update, not pruned with the checkpoints: a replay stops
  a run the wall-clock cap cut at the same evaluation (a database from before it has no rows: "not
  recorded");
- `plans`, `events`: what the mission did; `meta`: the resolved config, the missiond version, the
  mission's state (`running`, `done`, `failed`) and its progress (mission time, distance driven).

The class is synchronous and thread-safe (one connection behind a lock); the daemon calls it through
`asyncio.to_thread` so the event loop never waits on the disk.
"""

from __future__ import annotations

import contextlib
import json
import logging
import sqlite3
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from missiond.errors import MissiondError
from missiond.mission.samples import Sample

logger = logging.getLogger(__name__)

DATABASE = "mission.sqlite"
KEEP_CHECKPOINTS = 3
"""Older checkpoints are deleted: the newest is what a resume needs, two more guard a torn disk."""

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS samples (
    id INTEGER PRIMARY KEY, t_s REAL, x_m REAL, y_m REAL, value REAL, source TEXT, batch_id INTEGER,
    vehicle_id TEXT NOT NULL DEFAULT '', origin_id INTEGER, utc_s REAL
);
CREATE INDEX IF NOT EXISTS samples_unlearned ON samples (batch_id) WHERE batch_id IS NULL;
CREATE TABLE IF NOT EXISTS checkpoints (
    batch_id INTEGER PRIMARY KEY, written_s REAL, samples_used INTEGER, state BLOB NOT NULL
);
CREATE TABLE IF NOT EXISTS learning (batch_id INTEGER PRIMARY KEY, runs TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS plans (
    id INTEGER PRIMARY KEY AUTOINCREMENT, t_s REAL, waypoints TEXT, info TEXT
);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT, t_s REAL, event TEXT, detail TEXT
);
"""
_ORIGIN_INDEX = "CREATE UNIQUE INDEX IF NOT EXISTS samples_origin ON samples (vehicle_id, origin_id)"
"""A sample's identity: the boat that measured it and its id there (made after a migration adds them)."""
_SAMPLE_COLUMNS = "id, t_s, x_m, y_m, value, source, vehicle_id, origin_id"


class StateDirError(MissiondError):
    """The state directory cannot be used as asked (unfinished mission without --resume, unwritable)."""


@dataclass(frozen=True)
class Checkpoint:
    """The newest saved posterior: the batch it ends with, how many samples it learned, its bytes."""

    batch_id: int
    samples_used: int
    state: bytes


@dataclass(frozen=True)
class LearningRun:
    """One learning run of an update: the objective evaluations it made and why it stopped."""

    evaluations: int
    stop_reason: str


def encode_runs(runs: Sequence[LearningRun]) -> str:
    """The `learning.runs` column: `[[evaluations, stop_reason], ...]`."""
    return json.dumps([[r.evaluations, r.stop_reason] for r in runs])


def decode_runs(text: str) -> tuple[LearningRun, ...]:
    """The runs of a `learning.runs` value; ValueError when it is not one."""
    try:
        return tuple(LearningRun(int(e), str(reason)) for e, reason in json.loads(text))
    except (TypeError, ValueError) as exc:  # json.JSONDecodeError is a ValueError
        raise ValueError(f"malformed learning record: {text[:80]!r}") from exc


@dataclass(frozen=True)
class Resumed:
    """What a resumed mission starts from."""

    checkpoint: Checkpoint | None
    pending: list[Sample]
    progress: dict[str, Any]
    rejected: dict[str, int]


def start_refusal(state_dir: Path, *, resume: bool, existing: bool, state: str | None) -> str | None:
    """Why a run cannot start on this state dir, or None.

    Refused: an unfinished mission without `resume`, or `resume` with no mission there.
    """
    if state == "running" and not resume:
        return (
            f"state dir {state_dir} holds an unfinished mission: continue it with --resume "
            "or choose another --state-dir"
        )
    if resume and not existing:
        return f"state dir {state_dir} holds no mission to --resume"
    return None


def check_state_dir(state_dir: Path, *, resume: bool) -> None:
    """`MissionStore.open`'s refusals, read-only, before the mission's modules load; raises `StateDirError`.

    The CLI's first check: a refused start costs no torch, zenoh or child process.
    """
    path = state_dir / DATABASE
    state = None
    if path.exists():
        try:
            with contextlib.closing(sqlite3.connect(f"file:{path}?mode=ro", uri=True)) as db:
                row = db.execute("SELECT value FROM meta WHERE key = 'state'").fetchone()
        except sqlite3.Error:
            return  # not readable here: `MissionStore.open` says why, with the whole context
        state = None if row is None else str(row[0])
    refused = start_refusal(state_dir, resume=resume, existing=path.exists(), state=state)
    if refused:
        raise StateDirError(refused)


class MissionStore:
    """`MissionStore.open(state_dir, resume=...)`: the database of one mission."""

    def __init__(self, path: Path, vehicle_id: str = "") -> None:
        self.path = path
        self.vehicle_id = vehicle_id
        """This boat's id: the owner of the rows of a database from before fleets."""
        self._lock = threading.Lock()
        self._db = sqlite3.connect(path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")  # WAL + NORMAL: durable at each checkpoint of WAL
        self._db.executescript(_SCHEMA)
        self.utc_of: Callable[[Sample], float] | None = None
        """A sample's time in UTC seconds, kept with it (a history served after `--resume` needs the
        epoch of the run that took it); None: not kept."""
        self.migrated = self._migrate()
        """True when this open added the sample identity columns to an older database."""
        self.committed = self._count("SELECT COUNT(*) FROM samples")
        self.committed_by_vehicle: dict[str, int] = self._by_vehicle(
            "SELECT vehicle_id, COUNT(*) FROM samples"
        )
        """Committed samples by the boat that measured them."""

    def _migrate(self) -> bool:
        """Add `vehicle_id` and `origin_id` to a database from before fleets (its rows: this boat's)."""
        columns = {str(row[1]) for row in self._db.execute("PRAGMA table_info(samples)")}
        migrated = "origin_id" not in columns
        if migrated:
            with self._transaction():
                self._db.execute("ALTER TABLE samples ADD COLUMN vehicle_id TEXT NOT NULL DEFAULT ''")
                self._db.execute("ALTER TABLE samples ADD COLUMN origin_id INTEGER")
        if "utc_s" not in columns:  # unknown for the rows already there (NULL)
            with self._transaction():
                self._db.execute("ALTER TABLE samples ADD COLUMN utc_s REAL")
        # Rows without an owner are this boat's own, under their own ids (also a table made before
        # the owner was known: `vehicle_id` was "" then).
        if self.vehicle_id:
            with self._transaction():
                self._db.execute(
                    "UPDATE samples SET vehicle_id = ? WHERE vehicle_id = ''", (self.vehicle_id,)
                )
        with self._transaction():
            self._db.execute("UPDATE samples SET origin_id = id WHERE origin_id IS NULL")
        self._db.execute(_ORIGIN_INDEX)
        return migrated

    @classmethod
    def open(cls, state_dir: Path, *, resume: bool, vehicle_id: str = "") -> MissionStore:
        """Open (or create) the database; refuse an unfinished mission unless `resume`."""
        try:
            state_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StateDirError(f"state dir {state_dir}: {exc.strerror or exc}") from exc
        path = state_dir / DATABASE
        existing = path.exists()
        if not existing and (refused := start_refusal(state_dir, resume=resume, existing=False, state=None)):
            raise StateDirError(refused)  # --resume with nothing there: no database is created
        try:
            store = cls(path, vehicle_id)
        except sqlite3.Error as exc:
            raise StateDirError(f"state dir {state_dir}: {path.name} is not usable: {exc}") from exc
        state = store.get_meta("state") if existing else None
        if refused := start_refusal(state_dir, resume=resume, existing=existing, state=state):
            store.close()
            raise StateDirError(refused)
        if existing and not resume:
            store.close()
            path.rename(state_dir / f"mission-{int(time.time())}.sqlite")
            for suffix in ("-wal", "-shm"):
                (state_dir / (DATABASE + suffix)).unlink(missing_ok=True)
            store = cls(path, vehicle_id)
        return store

    def close(self) -> None:
        """Close the database (the WAL is folded back into it)."""
        with self._lock:
            self._db.close()

    # -- meta ----------------------------------------------------------------------------------------

    def get_meta(self, key: str) -> str | None:
        """One meta value, or None."""
        with self._lock:
            row = self._db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return None if row is None else str(row[0])

    def set_meta(self, **values: str) -> None:
        """Set meta values in one transaction."""
        with self._lock, self._transaction():
            self._db.executemany(
                "INSERT INTO meta (key, value) VALUES (?, ?) ON CONFLICT(key) DO UPDATE SET value = ?",
                [(k, v, v) for k, v in values.items()],
            )

    def save_progress(self, progress: dict[str, Any]) -> None:
        """Mission time, distance, rejections: what a resume continues from."""
        self.set_meta(progress=json.dumps(progress, default=float))

    # -- samples and checkpoints ---------------------------------------------------------------------

    def add_samples(self, samples: Sequence[Sample]) -> int:
        """Commit accepted samples (one group commit); the number committed so far.

        A sample whose row id or identity (vehicle, origin id) is already there is not added again.
        """
        added: Counter[str] = Counter()
        if samples:
            with self._lock, self._transaction():
                for s in samples:
                    owner = s.vehicle_id or self.vehicle_id
                    utc_s = self.utc_of(s) if self.utc_of is not None else None
                    cursor = self._db.execute(
                        f"INSERT OR IGNORE INTO samples ({_SAMPLE_COLUMNS}, utc_s) "
                        "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                        (s.sample_id, s.t_s, s.x_m, s.y_m, s.value, s.source, owner, s.origin, utc_s),
                    )
                    if cursor.rowcount > 0:
                        added[owner] += 1
            self.committed += added.total()
            for owner, n in added.items():
                self.committed_by_vehicle[owner] = self.committed_by_vehicle.get(owner, 0) + n
        return self.committed

    def history(self, vehicle_id: str, after_id: int, limit: int) -> list[tuple[Sample, float | None]]:
        """`vehicle_id`'s samples after `after_id` in id order (at most `limit`), with their kept UTC time.

        The time is None for a row committed without `utc_of` (before fleets, or a mission alone).
        """
        with self._lock:
            rows = self._db.execute(
                f"SELECT {_SAMPLE_COLUMNS}, utc_s FROM samples WHERE vehicle_id = ? AND origin_id > ? "
                "ORDER BY origin_id LIMIT ?",
                (vehicle_id, after_id, limit),
            ).fetchall()
        return [(_sample(r), None if r[8] is None else float(r[8])) for r in rows]

    def origin_ids(self, exclude: str) -> dict[str, list[int]]:
        """The origin ids held of every boat but `exclude`, sorted (what a fleet boat has of its peers)."""
        with self._lock:
            rows = self._db.execute(
                "SELECT vehicle_id, origin_id FROM samples WHERE vehicle_id != ? "
                "ORDER BY vehicle_id, origin_id",
                (exclude,),
            ).fetchall()
        held: dict[str, list[int]] = {}
        for vehicle_id, origin_id in rows:
            held.setdefault(str(vehicle_id), []).append(int(origin_id))
        return held

    def last_origin_id(self, vehicle_id: str) -> int:
        """The highest origin id committed of `vehicle_id` (0: none)."""
        with self._lock:
            row = self._db.execute(
                "SELECT MAX(origin_id) FROM samples WHERE vehicle_id = ?", (vehicle_id,)
            ).fetchone()
        return int(row[0] or 0)

    def last_sample_id(self) -> int:
        """The highest local sample id committed (0: none): a resumed ledger numbers on after it."""
        with self._lock:
            row = self._db.execute("SELECT MAX(id) FROM samples").fetchone()
        return int(row[0] or 0)

    def learned_by_vehicle(self, through_batch_id: int) -> dict[str, int]:
        """Samples learned by the checkpoint of `through_batch_id`, by the boat that measured them."""
        return self._by_vehicle(
            "SELECT vehicle_id, COUNT(*) FROM samples WHERE batch_id IS NOT NULL AND batch_id <= ?",
            (through_batch_id,),
        )

    def _by_vehicle(self, sql: str, parameters: tuple[Any, ...] = ()) -> dict[str, int]:
        with self._lock:
            rows = self._db.execute(sql + " GROUP BY vehicle_id", parameters).fetchall()
        return {str(r[0]): int(r[1]) for r in rows}

    def checkpoint(
        self,
        batch_id: int,
        sample_ids: Sequence[int],
        samples_used: int,
        state: bytes,
        learning: Sequence[LearningRun] | None = None,
    ) -> None:
        """Atomically: the new posterior, its batch's samples marked learned, its learning runs (if given)."""
        with self._lock, self._transaction():
            self._db.execute(
                "INSERT OR REPLACE INTO checkpoints (batch_id, written_s, samples_used, state) "
                "VALUES (?, ?, ?, ?)",
                (batch_id, time.time(), samples_used, state),
            )
            if learning is not None:
                self._db.execute(
                    "INSERT OR REPLACE INTO learning (batch_id, runs) VALUES (?, ?)",
                    (batch_id, encode_runs(learning)),
                )
            self._db.executemany(
                "UPDATE samples SET batch_id = ? WHERE id = ?", [(batch_id, i) for i in sample_ids]
            )
            self._db.execute(
                "DELETE FROM checkpoints WHERE batch_id NOT IN "
                "(SELECT batch_id FROM checkpoints ORDER BY batch_id DESC LIMIT ?)",
                (KEEP_CHECKPOINTS,),
            )

    def learning(self) -> dict[int, tuple[LearningRun, ...]]:
        """Each recorded update's learning runs, by batch id (an update missing here was not recorded)."""
        with self._lock:
            rows = self._db.execute("SELECT batch_id, runs FROM learning ORDER BY batch_id").fetchall()
        return {int(r[0]): decode_runs(str(r[1])) for r in rows}

    def latest_checkpoint(self) -> Checkpoint | None:
        """The newest checkpoint, or None before the first update."""
        checkpoints = self.checkpoints()
        return checkpoints[0] if checkpoints else None

    def checkpoints(self) -> list[Checkpoint]:
        """Every checkpoint kept, newest first."""
        with self._lock:
            rows = self._db.execute(
                "SELECT batch_id, samples_used, state FROM checkpoints ORDER BY batch_id DESC"
            ).fetchall()
        return [Checkpoint(int(r[0]), int(r[1]), bytes(r[2])) for r in rows]

    def restorable_checkpoint(self, restores: Callable[[bytes], bool]) -> Checkpoint | None:
        """The newest checkpoint whose state `restores`; each newer one that does not is logged."""
        for checkpoint in self.checkpoints():
            if restores(checkpoint.state):
                return checkpoint
            logger.warning(
                "checkpoint of batch %d (%d samples learned) does not restore: resuming from an older one",
                checkpoint.batch_id,
                checkpoint.samples_used,
            )
        return None

    def unlearned_samples(self, after_batch_id: int | None = None) -> list[Sample]:
        """Committed samples no checkpoint has learned, in id order.

        With `after_batch_id`, also those learned only by later checkpoints (when a resume starts from
        an older checkpoint than the newest, the samples of the ones it skips are to learn again).
        """
        later = 2**62 if after_batch_id is None else after_batch_id
        with self._lock:
            rows = self._db.execute(
                f"SELECT {_SAMPLE_COLUMNS} FROM samples WHERE batch_id IS NULL OR batch_id > ? ORDER BY id",
                (later,),
            ).fetchall()
        return [_sample(r) for r in rows]

    def resumed(self, restores: Callable[[bytes], bool] | None = None) -> Resumed:
        """What a resumed mission starts from: checkpoint, unlearned samples, saved progress.

        With `restores`, the checkpoint is the newest whose state restores (a torn or forged one is
        never resumed from), and the samples of any newer checkpoint are unlearned again.
        """
        progress = json.loads(self.get_meta("progress") or "{}")
        checkpoint = self.restorable_checkpoint(restores or (lambda state: True))
        return Resumed(
            checkpoint,
            self.unlearned_samples(checkpoint.batch_id if checkpoint is not None else 0),
            progress,
            {str(k): int(v) for k, v in progress.get("samples_rejected", {}).items()},
        )

    # -- plans and events ----------------------------------------------------------------------------

    def add_plan(self, t_s: float, waypoints: list[list[float]], info: dict[str, Any]) -> None:
        """Log a plan."""
        with self._lock, self._transaction():
            self._db.execute(
                "INSERT INTO plans (t_s, waypoints, info) VALUES (?, ?, ?)",
                (t_s, json.dumps(waypoints), json.dumps(info, default=float)),
            )

    def add_event(self, t_s: float, event: str, detail: str) -> None:
        """Log a mission event."""
        with self._lock, self._transaction():
            self._db.execute("INSERT INTO events (t_s, event, detail) VALUES (?, ?, ?)", (t_s, event, detail))

    def count(self, table: str) -> int:
        """Rows in one of the tables (for status and tests)."""
        if table not in ("samples", "checkpoints", "plans", "events"):
            raise ValueError(f"no table {table!r}")
        with self._lock:
            return self._count(f"SELECT COUNT(*) FROM {table}")

    def _count(self, sql: str) -> int:
        row = self._db.execute(sql).fetchone()
        return int(row[0])

    def _transaction(self) -> _Transaction:
        return _Transaction(self._db)


def _sample(row: Sequence[Any]) -> Sample:
    """A `samples` row (`_SAMPLE_COLUMNS`) as a Sample."""
    return Sample(int(row[0]), row[1], row[2], row[3], row[4], str(row[5]), str(row[6]), int(row[7]))


class _Transaction:
    """BEGIN IMMEDIATE ... COMMIT, or ROLLBACK on an exception (the connection is in autocommit mode)."""

    def __init__(self, db: sqlite3.Connection) -> None:
        self._db = db

    def __enter__(self) -> None:
        self._db.execute("BEGIN IMMEDIATE")

    def __exit__(self, exc_type: type[BaseException] | None, *_: object) -> None:
        self._db.execute("ROLLBACK" if exc_type is not None else "COMMIT")
