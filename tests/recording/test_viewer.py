"""The live view: a Foxglove WebSocket client receives the channels; a late one gets the newest map."""

from __future__ import annotations

import asyncio
import socket
import threading
from pathlib import Path

import numpy as np
import pytest

from missiond.recording import Header, Recorder, RecordingOptions, ViewerOptions
from missiond.recording import channels as ch
from tests.daemon.support import eventually
from tests.recording.support import foxglove_client, protobuf_fields

pytestmark = pytest.mark.network

TIMEOUT_S = 60.0


def _recorder(path: Path | None, port: int = 0) -> Recorder:
    header = Header({}, {ch.MAP.name: {"frame_id": ch.FRAME_LOCAL}}, {}, created_ns=0)
    return Recorder(RecordingOptions(), ViewerOptions(enabled=True, port=port), path, header)


def _map(recorder: Recorder, value: float) -> None:
    mean, sd = np.full((4, 4), value), np.ones((4, 4))
    geometry = ch.MapGeometry(0.0, 0.0, 1.0, 1.0)
    recorder.offer(ch.MAP.name, lambda: [(ch.MAP.name, ch.map_grid(5, geometry, mean, sd), 5)])


async def test_a_client_gets_every_channel_advertised_and_the_messages_it_subscribed_to(
    tmp_path: Path,
) -> None:
    """The channels with their foxglove schemas; a pose and a map as they are offered."""
    recorder = _recorder(tmp_path / "mission.mcap")
    try:
        host, port = recorder.figures()["viewer"].split(":")
        assert host == "127.0.0.1"
        async with foxglove_client(f"ws://127.0.0.1:{port}") as client:
            await client.advertised(set(ch.TOPICS), TIMEOUT_S)
            assert client.channels[ch.MAP.name]["schemaName"] == "foxglove.Grid"
            assert client.channels[ch.POSE_FIX.name]["schemaName"] == "foxglove.LocationFix"
            await client.subscribe({ch.MAP.name, ch.POSE_FIX.name})
            await _subscribed(recorder, 2)
            fix = ch.location_fix(9, -32.0, 115.8, 0.0)
            recorder.offer(ch.POSE_FIX.name, lambda: [(ch.POSE_FIX.name, fix, 9)])
            _map(recorder, 1.5)
            await client.receive({ch.MAP.name, ch.POSE_FIX.name}, TIMEOUT_S)
            assert client.received[ch.POSE_FIX.name][0] == (9, fix)
            log_time, grid = client.received[ch.MAP.name][0]
            assert log_time == 5
            data = np.frombuffer(protobuf_fields(grid)[9][0], dtype="<f4")
            assert data[0] == 1.5
    finally:
        recorder.close()


async def test_a_late_client_is_sent_the_newest_map_at_once() -> None:
    """The map changes rarely: subscribing after it was published still shows it (the newest one)."""
    recorder = _recorder(None)
    try:
        port = recorder.figures()["viewer"].split(":")[1]
        _map(recorder, 1.0)
        _map(recorder, 2.0)
        await _written(recorder)
        async with foxglove_client(f"ws://127.0.0.1:{port}") as client:
            await client.advertised({ch.MAP.name}, TIMEOUT_S)
            await client.subscribe({ch.MAP.name})
            await client.receive({ch.MAP.name}, TIMEOUT_S)
            grid = client.received[ch.MAP.name][0][1]
            assert np.frombuffer(protobuf_fields(grid)[9][0], dtype="<f4")[0] == 2.0
    finally:
        recorder.close()


def test_a_taken_port_leaves_the_mission_without_a_live_view(tmp_path: Path) -> None:
    """The file is still written; why there is no viewer is in the figures."""
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        recorder = _recorder(tmp_path / "mission.mcap", port=taken.getsockname()[1])
        recorder.close()
    figures = recorder.figures()
    assert figures["viewer"] == ""
    assert figures["problems"][0].startswith("viewer:")
    assert figures["file"] == "mission.mcap"


async def _subscribed(recorder: Recorder, count: int) -> None:
    await eventually(
        f"{count} subscriptions", lambda: recorder.figures()["viewer_subscriptions"] >= count, TIMEOUT_S
    )


async def _written(recorder: Recorder) -> None:
    """Every job queued so far has been run (jobs run in order: a marker job's turn came)."""
    done = threading.Event()

    def marker() -> list[tuple[str, bytes, int]]:
        done.set()
        return []

    recorder.offer(ch.EVENTS.name, marker)
    assert await asyncio.to_thread(done.wait, TIMEOUT_S)
