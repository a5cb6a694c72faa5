"""The mission's record alone: a new mission's meta, what `--resume` restores, how the end is recorded."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from missiond.config import MissionConfig
from missiond.gp import StreamingSGP, StreamingSGPOptions
from missiond.mission.resume import ResumePoint, close_record, open_record
from missiond.mission.samples import Sample, SampleLedger, Validator
from missiond.mission.status import MissionStatus
from missiond.mission.store import DATABASE, MissionStore, StateDirError, check_state_dir
from missiond.vehicle.options import GcsOptions

KEY = "cd" * 32


def _ledger() -> SampleLedger:
    return SampleLedger(Validator((0.0, 0.0, 100.0, 100.0), (-50.0, 50.0), fix_max_age_s=2.0))


def _model_state() -> bytes:
    """A real posterior's bytes (three samples learned)."""
    gp = StreamingSGP(StreamingSGPOptions())
    gp.update(np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 1.0]]), np.array([0.5, 0.4, 0.6]))
    return gp.state_bytes()


def _config() -> MissionConfig:
    return dataclasses.replace(MissionConfig(), gcs=GcsOptions(signing_key_hex=KEY))


def test_a_new_mission_records_its_config_without_the_signing_key(tmp_path: Path) -> None:
    """A new record is `running`, keeps the config, never the GCS key, and starts from nothing."""
    store = MissionStore.open(tmp_path, resume=False)
    status = MissionStatus("usv1")
    point = open_record(store, _config(), _ledger(), status, resume=False)
    assert point == ResumePoint()
    assert store.get_meta("state") == "running"
    config = store.get_meta("config")
    assert config is not None
    assert KEY not in config
    assert json.loads(config)["mission"]["vehicle_id"] == "usv1"
    assert not status.resumed
    store.close()


def test_resume_restores_the_counters_the_checkpoint_and_the_unlearned_samples(tmp_path: Path) -> None:
    """After a run that learned 3 of 7 samples, `--resume` puts back the 4 and the spent time and distance."""
    store = MissionStore.open(tmp_path, resume=False)
    open_record(store, _config(), _ledger(), MissionStatus("usv1"), resume=False)
    store.add_samples([Sample(i, float(i), 1.0, 2.0, 0.5, "a") for i in range(1, 8)])
    state = _model_state()  # a resume takes only a checkpoint that restores
    store.checkpoint(2, [1, 2, 3], 3, state)
    store.save_progress({"mission_time_s": 120.0, "travelled_m": 80.0, "samples_rejected": {"stale fix": 2}})
    store.close()

    reopened = MissionStore.open(tmp_path, resume=True)
    ledger, status = _ledger(), MissionStatus("usv1")
    point = open_record(reopened, _config(), ledger, status, resume=True)
    assert point == ResumePoint((2, state), 120.0, 80.0)
    assert (ledger.used, ledger.pending, ledger.rejected_total) == (3, 4, 2)
    assert ledger.balanced()
    assert ledger.next_batch_id == 3
    assert ledger.next_sample_id == 8
    assert (status.resumed, status.samples_accepted, status.samples_used, status.planned_m) == (
        True,
        7,
        3,
        80.0,
    )
    reopened.close()


def test_only_a_done_mission_closes_its_record(tmp_path: Path) -> None:
    """`done` closes the record; `stopped` leaves it resumable; both keep the final progress."""
    for phase, state in (("done", "done"), ("stopped", "running")):
        state_dir = tmp_path / phase
        store = MissionStore.open(state_dir, resume=False)
        open_record(store, _config(), _ledger(), MissionStatus("usv1"), resume=False)
        status = MissionStatus("usv1", phase=phase, mission_time_s=42.0, travelled_m=9.0)  # type: ignore[arg-type]
        close_record(store, status)
        reopened = MissionStore.open(state_dir, resume=True)
        assert reopened.get_meta("state") == state
        assert reopened.get_meta("outcome") == phase
        assert reopened.resumed().progress["mission_time_s"] == 42.0
        reopened.close()


def test_the_store_keeps_each_updates_learning_runs_and_resumes_an_old_database(tmp_path: Path) -> None:
    """Each checkpoint's learning runs are kept (past the checkpoints pruned) and read back; a database
    from before the `learning` table resumes, and has no record (not recorded, not an error)."""
    import sqlite3

    from missiond.mission.store import KEEP_CHECKPOINTS, LearningRun

    store = MissionStore.open(tmp_path / "new", resume=False)
    store.add_samples([Sample(i, float(i), 1.0, 2.0, 0.5, "a") for i in range(1, 8)])
    state = _model_state()
    runs = {
        1: [LearningRun(7, "max_seconds")],
        2: [LearningRun(12, "converged"), LearningRun(3, "max_seconds")],
        3: [],  # learning off in this update: recorded as no run
    }
    for batch_id in range(1, KEEP_CHECKPOINTS + 2):
        store.checkpoint(batch_id, [batch_id], batch_id, state, runs.get(batch_id))
    store.close()
    reopened = MissionStore.open(tmp_path / "new", resume=True)
    assert reopened.count("checkpoints") == KEEP_CHECKPOINTS
    assert reopened.learning() == {k: tuple(v) for k, v in runs.items()}  # batch 4 gave none: not recorded
    reopened.close()

    old = MissionStore.open(tmp_path / "old", resume=False)
    open_record(old, _config(), _ledger(), MissionStatus("usv1"), resume=False)
    old.add_samples([Sample(i, float(i), 1.0, 2.0, 0.5, "a") for i in range(1, 5)])
    old.checkpoint(1, [1, 2], 2, state)
    old.close()
    with sqlite3.connect(tmp_path / "old" / "mission.sqlite") as db:
        db.execute("DROP TABLE learning")  # the schema before it
    resumed = MissionStore.open(tmp_path / "old", resume=True)
    point = open_record(resumed, _config(), _ledger(), MissionStatus("usv1"), resume=True)
    assert point.checkpoint == (1, state)
    assert resumed.learning() == {}
    resumed.checkpoint(2, [3, 4], 4, state, [LearningRun(5, "max_steps")])
    assert resumed.learning() == {2: (LearningRun(5, "max_steps"),)}
    resumed.close()


def test_the_clis_state_dir_check_refuses_as_open_does_and_changes_nothing(tmp_path: Path) -> None:
    """`check_state_dir` (run before the mission's modules load) refuses what `MissionStore.open` refuses,
    with the same words, reads only: an unfinished mission without --resume keeps its database, and
    --resume on an empty directory creates none. A finished mission and a fresh one may start."""
    empty = tmp_path / "empty"
    with pytest.raises(StateDirError, match="holds no mission to --resume"):
        check_state_dir(empty, resume=True)
    assert not (empty / DATABASE).exists()
    check_state_dir(empty, resume=False)

    unfinished = tmp_path / "unfinished"
    store = MissionStore.open(unfinished, resume=False)
    store.set_meta(state="running")
    store.close()
    before = (unfinished / DATABASE).read_bytes()
    with pytest.raises(StateDirError, match="unfinished mission") as checked:
        check_state_dir(unfinished, resume=False)
    with pytest.raises(StateDirError) as opened:
        MissionStore.open(unfinished, resume=False)
    assert str(checked.value) == str(opened.value)
    assert (unfinished / DATABASE).read_bytes() == before
    check_state_dir(unfinished, resume=True)

    store = MissionStore.open(unfinished, resume=True)
    store.set_meta(state="done")
    store.close()
    check_state_dir(unfinished, resume=False)  # a new mission there: open() files the old one away
