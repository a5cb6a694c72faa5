"""A replay's files: the same a mission leaves (with the mission's own writers), and `replay.json`.

`gp-state.bin`, `map.npz`, `map.tif`, `map.nc`, `samples.csv`, `track.geojson` and `status.json` come
from `missiond.mission.outputs.Outputs` fed with the logged samples and plans, as the mission fed it, so
a GIS or `missiond map`'s reader opens them alike. The RMSE is the mission's (100 x 100 water cells
against the field) when the field is known: the mission simulated its boat (`mission.vehicle = "sitl"`)
or its sensor (`sensor.kind = "virtual"`). `replay.json` adds what the replay was: its settings, its
updates, and, with the mission's own settings, how far its map is from the mission's last checkpoint.
"""

from __future__ import annotations

import asyncio
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from missiond.config import MissionConfig
from missiond.field import build_field
from missiond.field.types import ScalarField, grid_points
from missiond.geo import Frame, SurveyRecorder
from missiond.gp import Regressor, load_state
from missiond.mission.boat import sensor_name
from missiond.mission.mapper import ENTROPY_GRID, Belief
from missiond.mission.outputs import Outputs
from missiond.mission.status import MissionStatus
from missiond.mission.store import Checkpoint
from missiond.mission.world import build_frame, build_workspace
from missiond.planning import Workspace
from missiond.planning.entropy import entropy_from_variance
from missiond.replay.log import MissionLog
from missiond.replay.recording import write_recording
from missiond.replay.relearn import Relearned

MAP_CELLS = 50
"""Cells a side of `map.npz`'s grid (`missiond.mission.mapper.map_npz`): where a checkpoint is compared."""
REPRODUCED_TOLERANCE = 1e-9


@dataclass(frozen=True)
class CheckpointMatch:
    """The replayed map against the mission's last checkpoint, on `map.npz`'s grid."""

    batch_id: int
    max_abs_mean: float
    max_abs_var: float

    @property
    def reproduced(self) -> bool:
        """Mean and variance equal to `REPRODUCED_TOLERANCE` everywhere on the grid."""
        return max(self.max_abs_mean, self.max_abs_var) <= REPRODUCED_TOLERANCE


def map_grid_points(workspace: Workspace) -> np.ndarray[Any, np.dtype[np.float64]]:
    """The cell centres of `map.npz` (a grid over the workspace's bounds)."""
    _, _, points = grid_points(workspace.bounds_m, MAP_CELLS, MAP_CELLS)
    return points


def compare_checkpoint(model: Regressor, checkpoint: Checkpoint, workspace: Workspace) -> CheckpointMatch:
    """How far `model`'s mean and variance are from the checkpoint's on the map grid."""
    points = map_grid_points(workspace)
    mean, var = model.predict(points)
    logged_mean, logged_var = load_state(checkpoint.state).predict(points)
    return CheckpointMatch(
        checkpoint.batch_id,
        float(np.max(np.abs(np.asarray(mean) - logged_mean))),
        float(np.max(np.abs(np.asarray(var) - logged_var))),
    )


def mean_entropy(model: Regressor, workspace: Workspace) -> float:
    """The status's mean entropy over free water, on the mapper's grid (`Mapper._mean_entropy`)."""
    _, _, points = grid_points(workspace.bounds_m, ENTROPY_GRID, ENTROPY_GRID)
    free = workspace.points_free(points)
    if not free.any():
        return math.nan
    _, var = model.predict(points[free])
    return float(entropy_from_variance(np.maximum(var, 1e-12)).mean())


@dataclass(frozen=True)
class ReplayWorld:
    """The mission's frame, field and workspace, built from its config as the mission built them."""

    frame: Frame
    field: ScalarField
    workspace: Workspace


def replay_world(config: MissionConfig) -> ReplayWorld:
    """The world of `config` (a raster field is read from the path the config names)."""
    frame = build_frame(config)
    field = build_field(config.field, frame)
    return ReplayWorld(frame, field, build_workspace(config, field, frame))


def known_truth(config: MissionConfig, field: ScalarField) -> ScalarField | None:
    """The field a mission's samples came from, when it was simulated (else None: no RMSE)."""
    return field if config.mission.vehicle == "sitl" or config.sensor.kind == "virtual" else None


def write_replay(
    out_dir: Path,
    log: MissionLog,
    config: MissionConfig,
    relearned: Relearned,
    batches: int,
    overrides: tuple[str, ...] = (),
    world: ReplayWorld | None = None,
) -> dict[str, Any]:
    """Write the mission's files for the relearned model into `out_dir`, and `replay.json`; its content.

    With the relearned model's snapshots, `mission.mcap` too (`missiond.replay.recording`).
    """
    world = world or replay_world(config)
    frame, field, workspace = world.frame, world.field, world.workspace
    out_dir.mkdir(parents=True, exist_ok=True)
    outputs = Outputs(
        out_dir,
        SurveyRecorder(out_dir, frame),
        workspace,
        epoch_s=log.epoch_s,
        gp_model=config.gp.model,
        sensor_name=sensor_name(config),
        vehicle_id=config.mission.vehicle_id,
        truth=known_truth(config, field),
    )
    for sample in sorted(log.samples, key=lambda s: s.sample_id):  # samples.csv in the mission's order
        outputs.sample(sample)
    for plan in log.plans:
        outputs.planned(plan.t_s, np.asarray(plan.waypoints, dtype=np.float64), plan.info)
    model = load_state(relearned.state)
    status = _status(config, log, relearned, batches)
    status.mean_entropy_nats = mean_entropy(model, workspace)
    asyncio.run(outputs.save(Belief(model, batches, relearned.state, 1), status))
    own = config == log.config()
    match = compare_checkpoint(model, log.checkpoint, workspace) if own and log.checkpoint else None
    report = {
        "source": log.source,
        "overrides": list(overrides),
        "model": config.gp.model,
        "own_settings": own,
        "batches": batches,
        "rmse": _finite(status.rmse),
        "mean_entropy_nats": _finite(status.mean_entropy_nats),
        "samples_used": relearned.samples_used,
        "samples_not_learned_by_the_mission": len(log.unlearned),
        "gp_updates": relearned.updates,
        "gp_updates_failed": relearned.failed,
        "inducing_points": relearned.inducing_points,
        "learning_steps": relearned.learning_steps,
        "learning_stop_reasons": relearned.stop_reasons,
        "learning_replayed": {
            "capped_at_recorded_evaluations": relearned.capped_updates,
            "not_recorded": relearned.unrecorded_updates,
            "mismatches": relearned.learning_mismatches,
        },
        "cpu_s": relearned.cpu_s,
        "hyperparameters": relearned.hyperparameters,
        "checkpoint": None if match is None else {**asdict(match), "reproduced": match.reproduced},
    }
    if relearned.snapshots:
        report["recording"] = write_recording(out_dir, log, config, relearned, frame, workspace).name
    (out_dir / "replay.json").write_text(json.dumps(report, indent=2))
    return report


def _status(config: MissionConfig, log: MissionLog, relearned: Relearned, batches: int) -> MissionStatus:
    status = MissionStatus(config.mission.vehicle_id, phase="done", reason="replay")
    accepted = len(log.samples) + len(log.unlearned)
    status.samples_received = status.samples_accepted = accepted
    status.samples_used = relearned.samples_used
    status.samples_pending = accepted - relearned.samples_used
    status.gp_batches = batches
    status.gp_updates = relearned.updates
    status.gp_updates_failed = relearned.failed
    status.inducing_points = relearned.inducing_points
    status.hyperparameters = relearned.hyperparameters
    return status


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None
