"""The mission's recorder: its hooks and loop write the file, with the frame, CRS, config, and segments."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import gc
import json
import threading
import weakref
from pathlib import Path
from types import SimpleNamespace
from typing import Any, cast

import numpy as np
from mcap.reader import make_reader

from missiond.clock import LockstepClock
from missiond.config import MissionConfig
from missiond.gp import ExactGP
from missiond.mission.mapper import Belief
from missiond.mission.recorder_task import MAX_WAITING_MAPS, MissionRecorder
from missiond.mission.samples import Sample
from missiond.mission.status import MissionStatus
from missiond.mission.status_aggregator import MissionTime
from missiond.mission.world import build_frame
from missiond.planning import PlanInfo, Route, Workspace
from missiond.recording import Message, iter_recorded
from missiond.recording import channels as ch
from missiond.vehicle.link import MavlinkLink, PositionFix
from tests.daemon.support import eventually
from tests.recording.support import protobuf_fields

OBSTACLE = [(20.0, 20.0), (40.0, 20.0), (40.0, 45.0)]


def _recorder(state_dir: Path, *, resume: bool = False, cells: int = 16) -> MissionRecorder:
    config = MissionConfig()
    config = dataclasses.replace(
        config,
        mission=dataclasses.replace(config.mission, state_dir=str(state_dir)),
        recording=dataclasses.replace(
            config.recording, map_cells=cells, pose_period_s=0.01, status_period_s=0.1
        ),
    )
    clock = LockstepClock()
    return MissionRecorder(
        config,
        build_frame(config),
        Workspace((0.0, 0.0, 100.0, 100.0), [OBSTACLE], 1.0),
        MissionStatus("usv1"),
        clock,
        MissionTime(clock),
        epoch_s=1.7e9,
        resume=resume,
    )


def _belief() -> Belief:
    rng = np.random.default_rng(0)
    x = rng.uniform(0.0, 100.0, (40, 2))
    model = ExactGP(learn_hyperparameters=False)
    model.update(x, np.sin(x[:, 0] / 20.0))
    return Belief(model, batch_id=3, state=b"", version=1)


async def test_hooks_record_samples_maps_routes_and_events_with_the_frame(tmp_path: Path) -> None:
    """One of each: the map is the belief's prediction on the grid, NaN on the obstacle; CRS and config."""
    belief = _belief()
    recorder = _recorder(tmp_path)
    async with recorder:
        recorder.sample(Sample(1, 0.5, 10.0, 12.0, 1.25, "mavlink"))
        recorder.posterior(belief)
        waypoints = np.array([[0.0, 0.0], [60.0, 10.0], [80.0, 80.0]])
        recorder.route(Route(waypoints, PlanInfo("RandomPlanner")), waypoints)
        recorder.event("started", "random")
    path = tmp_path / "mission.mcap"
    assert recorder.status.recording["file"] == "mission.mcap"
    with path.open("rb") as stream:
        reader = make_reader(stream)
        records = {m.name: m.metadata for m in reader.iter_metadata()}
        config = json.loads(next(iter(reader.iter_attachments())).data)
    assert records["frame"]["local_crs"].startswith("+proj=ortho")
    assert records["frame"]["output_crs"].startswith("EPSG:32")  # the origin's UTM zone
    assert records["map"]["columns"] == "16"
    assert records["missiond"]["resumed"] == "false"
    assert config["mission"]["state_dir"] == str(tmp_path)
    messages = {m.topic: m for m in iter_recorded(path)}
    assert set(messages) == {
        ch.SAMPLES.name,
        ch.MAP.name,
        ch.POSTERIOR.name,
        ch.ROUTE.name,
        ch.PLAN.name,
        ch.ROUTE_GEO.name,
        ch.EVENTS.name,
        ch.STATUS.name,  # the last status, at the end
    }
    assert messages[ch.SAMPLES.name].json()["value"] == 1.25
    assert messages[ch.POSTERIOR.name].json()["batch_id"] == 3
    assert messages[ch.PLAN.name].json()["planner"] == "RandomPlanner"
    cells = np.frombuffer(protobuf_fields(messages[ch.MAP.name].data)[9][0], dtype="<f4").reshape(-1, 2)
    centres = recorder.geometry.centres(16, 16)
    water = recorder._water
    assert 0 < (~water).sum() < len(water) / 4  # the obstacle's cells
    assert np.isnan(cells[~water]).all()
    mean, var = belief.predict(centres[water])
    np.testing.assert_allclose(cells[water, 0], mean, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(cells[water, 1], np.sqrt(var), rtol=1e-5, atol=1e-5)
    assert messages[ch.MAP.name].log_time_ns == int(1.7e9 * 1e9)  # the mission clock moved to UTC


async def test_a_recorder_behind_holds_the_newest_waiting_beliefs_only(tmp_path: Path) -> None:
    """Ten posteriors queued behind a stuck job: the newest MAX_WAITING_MAPS stay held and are recorded."""
    recorder = _recorder(tmp_path)
    beliefs = [dataclasses.replace(_belief(), batch_id=i) for i in range(10)]
    held = [weakref.ref(b) for b in beliefs]
    release = threading.Event()

    def stuck() -> list[Message]:
        release.wait(30.0)  # the recorder's thread is behind until the posteriors are queued
        return []

    async with recorder:
        assert recorder.recorder is not None
        recorder.recorder.offer(ch.EVENTS.name, stuck)
        for belief in beliefs:
            recorder.posterior(belief)
        del beliefs, belief
        gc.collect()
        assert [ref() is not None for ref in held] == [False] * 6 + [True] * MAX_WAITING_MAPS
        release.set()
    maps = [m for m in iter_recorded(tmp_path / "mission.mcap") if m.topic == ch.POSTERIOR.name]
    assert [m.json()["batch_id"] for m in maps] == [6, 7, 8, 9]
    assert recorder.status.recording["maps_superseded"] == 6
    assert recorder.status.recording["dropped"] == 0


async def test_a_resume_writes_a_new_segment_and_keeps_the_first(tmp_path: Path) -> None:
    """--resume: mission-1.mcap beside an untouched mission.mcap."""
    async with _recorder(tmp_path) as first:
        first.event("started", "random")
    before = (tmp_path / "mission.mcap").read_bytes()
    async with _recorder(tmp_path, resume=True) as second:
        second.event("started", "resumed")
    assert (tmp_path / "mission.mcap").read_bytes() == before
    with (tmp_path / "mission-1.mcap").open("rb") as stream:
        records = {m.name: m.metadata for m in make_reader(stream).iter_metadata()}
    assert records["missiond"]["resumed"] == "true"
    assert records["missiond"]["segment"] == "mission-1.mcap"


async def test_the_loop_records_pose_track_and_status(tmp_path: Path) -> None:
    """The boat's fixes become a location fix, a local pose and a transform; the status carries the counts."""
    fixes = [
        PositionFix(float(i), 0.0, -32.0, 115.8 + i * 1e-5, 90.0, 90.0, 1.0, float(i), i) for i in range(4)
    ]
    link = SimpleNamespace(last_fix=fixes[0])
    recorder = _recorder(tmp_path)
    async with recorder:
        loop = asyncio.create_task(recorder.run(cast(MavlinkLink, link)))
        for fix in fixes[1:]:
            await _recorded_pose(recorder, _offered(recorder, ch.POSE_FIX.name))
            link.last_fix = fix
        await _recorded_pose(recorder, _offered(recorder, ch.POSE_FIX.name))
        await eventually("a status recorded", lambda: _offered(recorder, ch.STATUS.name) > 0, 60.0)
        loop.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await loop
    topics = [m.topic for m in iter_recorded(tmp_path / "mission.mcap")]
    assert topics.count(ch.POSE_FIX.name) == topics.count(ch.POSE_LOCAL.name) == topics.count(ch.TF.name) >= 3
    assert ch.STATUS.name in topics
    status: dict[str, Any] = next(
        m.json() for m in iter_recorded(tmp_path / "mission.mcap") if m.topic == ch.STATUS.name
    )
    assert status["vehicle_id"] == "usv1"
    assert "messages" in status["recording"]


def _offered(recorder: MissionRecorder, topic: str) -> int:
    return recorder.recorder.offered[topic] if recorder.recorder is not None else 0


async def _recorded_pose(recorder: MissionRecorder, seen: int) -> None:
    await eventually("a new pose recorded", lambda: _offered(recorder, ch.POSE_FIX.name) > seen, 60.0)
