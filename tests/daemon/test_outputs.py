"""The mission's outputs alone: the survey log as it goes, the state dir's files, the RMSE and the summary."""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import threading
from pathlib import Path
from typing import Any, cast

import numpy as np
import pytest
from numpy.typing import NDArray

from missiond.config import MissionConfig
from missiond.geo import SurveyRecorder
from missiond.mission.mapper import Belief
from missiond.mission.outputs import SAVE_PHASES, Outputs, summary, write_atomic
from missiond.mission.samples import Sample
from missiond.mission.status import MissionStatus
from missiond.mission.world import build_frame
from missiond.planning import Workspace
from missiond.vehicle.link import PositionFix

EPOCH_S = 1.7e9


class _Plane:
    """A field and a model of it: value = x / 10 (+ `bias`), unit variance."""

    def __init__(self, bias: float = 0.0) -> None:
        self.bias = bias

    def sample(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(points)[:, 0] / 10.0 + self.bias

    def predict(self, xs: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        mean = self.sample(np.asarray(xs).reshape(-1, 2))
        return mean, np.ones_like(mean)


def _outputs(tmp_path: Path, *, truth: bool = True) -> Outputs:
    frame = build_frame(MissionConfig())
    workspace = Workspace(bounds_m=(0.0, 0.0, 100.0, 100.0), obstacles=[], clearance_m=1.0)
    return Outputs(
        tmp_path,
        SurveyRecorder(tmp_path, frame),
        workspace,
        epoch_s=EPOCH_S,
        gp_model="streaming",
        sensor_name="depth",
        vehicle_id="usv1",
        truth=cast(Any, _Plane()) if truth else None,
    )


def _belief(bias: float) -> Belief:
    return Belief(cast(Any, _Plane(bias)), batch_id=3, state=b"model-bytes", version=1)


def _rows(path: Path) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(path.read_text())))


def test_mavlink_samples_are_stamped_in_utc_and_external_ones_as_they_came(tmp_path: Path) -> None:
    """An autopilot sample's mission time moves by the epoch and carries the fix type; a driver's does not."""
    outputs = _outputs(tmp_path)
    outputs.fixes = cast(
        Any, type("Fixes", (), {"last_fix": PositionFix(1, 2, 0, 0, 0, 0, 0, 0, 0, fix_type=3)})
    )
    outputs.sample(Sample(1, 5.0, 10.0, 20.0, -2.0, "mavlink"))
    outputs.sample(Sample(2, EPOCH_S + 9.0, 11.0, 21.0, -2.5, "zenoh:probe"))
    outputs.recorder.close()
    rows = _rows(tmp_path / "samples.csv")
    assert [float(row["time_s"]) for row in rows] == pytest.approx([EPOCH_S + 5.0, EPOCH_S + 9.0])
    assert [row["fix_quality"] for row in rows] == ["3", "-1"]


async def test_save_writes_the_model_map_and_status_and_scores_the_map(tmp_path: Path) -> None:
    """With a belief 0.5 off the truth everywhere: the files are there and the RMSE is 0.5."""
    outputs = _outputs(tmp_path)
    status = MissionStatus("usv1", phase="done", samples_used=12)
    await outputs.save(_belief(0.5), status)
    assert (tmp_path / "gp-state.bin").read_bytes() == b"model-bytes"
    with np.load(tmp_path / "map.npz") as grid:
        assert set(grid.files) >= {"x_m", "y_m", "mean", "var", "free"}
    assert status.rmse == pytest.approx(0.5)
    written = json.loads((tmp_path / "status.json").read_text())
    assert (written["phase"], written["samples_used"], written["rmse"]) == ("done", 12, pytest.approx(0.5))
    assert (tmp_path / "map.tif").exists()
    assert not (tmp_path / "status.tmp").exists()


async def test_save_without_a_belief_or_a_truth_writes_only_the_log_and_the_status(tmp_path: Path) -> None:
    """Nothing learned: no model or map files; a real boat's map has no RMSE (null in status.json)."""
    outputs = _outputs(tmp_path, truth=False)
    status = MissionStatus("usv1", phase="failed", reason="no link")
    await outputs.save(None, status)
    assert not (tmp_path / "gp-state.bin").exists()
    assert not (tmp_path / "map.npz").exists()
    assert json.loads((tmp_path / "status.json").read_text())["reason"] == "no link"
    assert math.isnan(outputs.rmse(_belief(0.0)))


def _temporary_files(directory: Path) -> list[Path]:
    return list(directory.glob("*.tmp"))


async def test_save_goes_through_its_phases_in_order_and_leaves_no_temporary_file(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Each phase logged as it begins, in `SAVE_PHASES` order; the status refreshed right before it is
    written; every file whole, nothing `.tmp` left."""
    outputs = _outputs(tmp_path)
    status = MissionStatus("usv1", phase="stopped", samples_used=3)

    def refresh() -> None:
        status.samples_used = 7  # the last moment's count is the one written

    with caplog.at_level(logging.INFO, logger="missiond.mission.outputs"):
        await outputs.save(_belief(0.0), status, refresh=refresh)
    phases = [m.removeprefix("final save: ") for m in caplog.messages if m.startswith("final save: ")]
    assert tuple(phases) == SAVE_PHASES
    assert json.loads((tmp_path / "status.json").read_text())["samples_used"] == 7
    assert not _temporary_files(tmp_path)
    for name in ("gp-state.bin", "map.npz", "map.tif", "map.nc", "track.geojson", "samples.csv"):
        assert (tmp_path / name).stat().st_size > 0, name


class _SlowPlane(_Plane):
    """A model whose predictions never come in time: the bound must end the save without them."""

    def __init__(self, release: threading.Event) -> None:
        super().__init__()
        self.release = release

    def predict(self, xs: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        self.release.wait(60.0)
        return super().predict(xs)


async def test_save_past_its_bound_keeps_the_files_it_has_and_still_writes_the_status(tmp_path: Path) -> None:
    """The map cannot be predicted within the bound: the model state is saved, map.npz is not half
    written, and status.json is written all the same."""
    outputs = _outputs(tmp_path)
    release = threading.Event()
    belief = Belief(cast(Any, _SlowPlane(release)), batch_id=3, state=b"model-bytes", version=1)
    status = MissionStatus("usv1", phase="stopped")
    try:
        await outputs.save(belief, status, bound_s=0.5)
        assert (tmp_path / "gp-state.bin").read_bytes() == b"model-bytes"
        assert not (tmp_path / "map.npz").exists()
        assert json.loads((tmp_path / "status.json").read_text())["phase"] == "stopped"
    finally:
        release.set()


def test_write_atomic_replaces_a_file_whole(tmp_path: Path) -> None:
    """The old content until the new one is complete; no temporary file afterwards."""
    path = tmp_path / "status.json"
    write_atomic(path, b"old")
    write_atomic(path, b"new" * 1000)
    assert path.read_bytes() == b"new" * 1000
    assert [p.name for p in tmp_path.iterdir()] == ["status.json"]


def test_summary_names_every_figure_in_one_aligned_table(tmp_path: Path) -> None:
    """One row a figure, the values aligned, the reason beside the phase."""
    status = MissionStatus("usv1", phase="stopped", reason="signal", samples_used=3, samples_received=4)
    lines = summary(status, tmp_path).splitlines()
    assert lines[0].split() == ["vehicle", "usv1"]
    assert lines[1].endswith("stopped (signal)")
    assert lines[-1].endswith(str(tmp_path))
    assert len({line.index(value) for line, value in zip(lines, ["usv1", "stopped"], strict=False)}) == 1
    assert any("3 / 0 / 4" in line for line in lines)
