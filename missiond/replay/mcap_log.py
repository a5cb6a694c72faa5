"""A mission's log read from its recording (`FILE.mcap`, `docs/recording.md`) instead of its database.

The config is the file's `config.json` attachment, the epoch its `missiond` metadata record, the samples
its `/samples` channel. The batches are cut from the `/posterior` messages: posterior k learned the
first `samples_used` samples in id order. That is the mission's own batching unless an update failed
(its samples were then learned with a later batch: `mission.sqlite`'s `samples.batch_id` is the exact
record), and unless the recorder dropped messages when it fell behind (`status.recording.dropped`):
a gap in the sample ids is refused. A recording holds the maps at float32, not the model's state, so
there is no checkpoint to compare with: replay the state directory for that.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader

from missiond.mission.samples import Batch, Sample
from missiond.recording import TOPICS, iter_recorded
from missiond.replay.log import MissionLog, ReplayError

SAMPLES, POSTERIOR = "/samples", "/posterior"
_CUT = (McapError, ValueError, EOFError, struct.error)


def read_mcap(path: Path) -> MissionLog:
    """The mission recorded in `path` (a finished file, or one cut mid-write up to its last chunk)."""
    if not path.exists():
        raise ReplayError(path, "no such file")
    if SAMPLES not in TOPICS or POSTERIOR not in TOPICS:
        raise ReplayError(path, "this missiond's recordings have no /samples and /posterior channels")
    config, epoch_s = _header(path)
    samples: dict[int, Sample] = {}
    learned: list[tuple[int, int]] = []  # (batch_id, samples_used) of each posterior, in file order
    for message in iter_recorded(path, {SAMPLES, POSTERIOR}):
        data = message.json()
        if message.topic == SAMPLES:
            sample = Sample(
                int(data["sample_id"]),
                float(data["t_s"]),
                float(data["x_m"]),
                float(data["y_m"]),
                float(data["value"]),
                str(data["source"]),
            )
            samples[sample.sample_id] = sample
        elif int(data.get("version", 1)) > 0:  # version 0: a resumed mission's restored belief
            learned.append((int(data["batch_id"]), int(data["samples_used"])))
    ordered = [samples[k] for k in sorted(samples)]
    if ordered and ordered[0].sample_id != 1:
        raise ReplayError(path, "a resumed run's segment (its samples start later): replay the state dir")
    if ordered and ordered[-1].sample_id - ordered[0].sample_id + 1 != len(ordered):
        missing = ordered[-1].sample_id - ordered[0].sample_id + 1 - len(ordered)
        raise ReplayError(path, f"{missing} samples are missing from /samples (the recorder dropped them)")
    batches, start = [], 0
    for batch_id, used in learned:
        if used > start:
            batches.append(Batch(batch_id, tuple(ordered[start:used])))
            start = used
    return MissionLog(
        source=str(path),
        config_data=config,
        batches=tuple(batches),
        unlearned=tuple(ordered[start:]),
        checkpoint=None,
        epoch_s=epoch_s,
        outcome="recorded",
    )


def _header(path: Path) -> tuple[dict[str, Any], float]:
    """The `config.json` attachment and the `missiond` record's epoch (both written first in the file)."""
    config: dict[str, Any] | None = None
    epoch_s = 0.0
    with path.open("rb") as stream:
        try:
            for metadata in NonSeekingReader(stream).iter_metadata():
                if metadata.name == "missiond":
                    epoch_s = float(metadata.metadata.get("epoch_s", "0"))
        except _CUT:
            pass
    with path.open("rb") as stream:
        try:
            for attachment in NonSeekingReader(stream).iter_attachments():
                if attachment.name == "config.json":
                    config = json.loads(attachment.data)
                    break
        except _CUT:
            pass
    if config is None:
        raise ReplayError(path, "the recording has no config.json attachment")
    return config, epoch_s
