"""The mission's record in the state database: opened at the start (new, or resumed), closed at the end.

A new mission writes its version and config (without the GCS signing key, which only its own file
holds). `--resume` restores what the last run left: the counters, the time and distance spent, the
checkpoint and the accepted samples the model had not learned. At the end the record says how the
mission ended; only a finished (`done`) mission is closed, a stopped or failed one stays resumable.
"""

from __future__ import annotations

import json
import logging
from collections import Counter
from dataclasses import asdict, dataclass, replace

from missiond import __version__
from missiond.config import MissionConfig
from missiond.mission.samples import SampleLedger
from missiond.mission.status import MissionStatus
from missiond.mission.store import MissionStore

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ResumePoint:
    """Where a mission starts: from nothing, or where the last run of it ended."""

    checkpoint: tuple[int, bytes] | None = None
    """(batch id, model state) of the newest checkpoint."""
    offset_s: float = 0.0
    """Mission time already spent."""
    offset_m: float = 0.0
    """Distance already travelled."""


def open_record(
    store: MissionStore, config: MissionConfig, ledger: SampleLedger, status: MissionStatus, *, resume: bool
) -> ResumePoint:
    """Mark the mission running; on `resume`, restore `ledger` and `status` and say where it resumes."""
    if not resume:
        record = replace(config, gcs=config.gcs.redacted())
        store.set_meta(state="running", version=__version__, config=json.dumps(asdict(record), default=str))
        return ResumePoint()
    resumed = store.resumed(restores=state_restores)
    store.set_meta(state="running", resumed_version=__version__)
    used = resumed.checkpoint.samples_used if resumed.checkpoint else 0
    ledger.used = used
    ledger.received = used + sum(resumed.rejected.values())
    ledger.rejected = Counter(resumed.rejected)
    ledger.restore_pending(resumed.pending)
    checkpoint = None
    if resumed.checkpoint is not None:
        ledger.next_batch_id = resumed.checkpoint.batch_id + 1
        checkpoint = (resumed.checkpoint.batch_id, resumed.checkpoint.state)
    ledger.next_sample_id = max(ledger.next_sample_id, store.committed + 1, store.last_sample_id() + 1)
    # This boat's own ids go on from its last committed one: contiguous, as the fleet's catch-up assumes.
    ledger.next_own_id = max(ledger.next_own_id, store.last_origin_id(ledger.vehicle_id) + 1)
    if resumed.checkpoint is not None:
        ledger.used_by_vehicle = Counter(store.learned_by_vehicle(resumed.checkpoint.batch_id))
    point = ResumePoint(
        checkpoint,
        float(resumed.progress.get("mission_time_s", 0.0)),
        float(resumed.progress.get("travelled_m", 0.0)),
    )
    status.resumed = True
    status.samples_accepted = store.committed
    status.samples_used = used
    status.planned_m = point.offset_m
    logger.info(
        "resuming at %.0f s, %.0f m: %d samples learned, %d to learn",
        point.offset_s,
        point.offset_m,
        used,
        len(resumed.pending),
    )
    return point


def state_restores(state: bytes) -> bool:
    """The bytes deserialise into a model (a checkpoint that does not is never resumed from)."""
    from missiond.gp import load_state

    try:
        load_state(state)
    except Exception as exc:  # whatever torn or forged bytes make the loader raise
        logger.debug("state does not restore: %r", exc)
        return False
    return True


def close_record(store: MissionStore, status: MissionStatus) -> None:
    """The mission's end in the record (its final event and progress); the database is closed."""
    store.add_event(status.mission_time_s, status.phase, status.reason)
    store.set_meta(state="done" if status.phase == "done" else "running", outcome=status.phase)
    store.save_progress(
        {
            "mission_time_s": status.mission_time_s,
            "travelled_m": status.travelled_m,
            "samples_rejected": status.samples_rejected,
            "phase": status.phase,
        }
    )
    store.close()
