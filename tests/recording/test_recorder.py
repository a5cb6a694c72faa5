"""The recorder's file: what it writes, a copy cut mid-write, its size bound, a queue dropping the oldest."""

from __future__ import annotations

import shutil
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from missiond.recording import (
    Header,
    Job,
    JobAbandonedError,
    McapFile,
    Recorder,
    RecordingOptions,
    ViewerOptions,
    iter_recorded,
)
from missiond.recording import channels as ch
from tests.recording.support import messages_by_chunk_end

WAIT_S = 60.0
"""Ends only a failing test."""


def _header() -> Header:
    return Header(
        records={"missiond": {"version": "test"}, "frame": {"local_crs": "+proj=ortho"}},
        channel_metadata={ch.MAP.name: {"frame_id": ch.FRAME_LOCAL}},
        attachments={"config.json": ("application/json", b'{"mission": {}}')},
        created_ns=1,
    )


def _recorder(path: Path, **options: object) -> Recorder:
    return Recorder(RecordingOptions(**options), ViewerOptions(), path, _header())  # type: ignore[arg-type]


def _job(topic: str, payload: bytes, t_ns: int) -> Job:
    return lambda: [(topic, payload, t_ns)]


def _samples(recorder: Recorder, first: int, count: int) -> None:
    for i in range(first, first + count):
        payload = ch.json_message({"sample_id": i, "value": float(i)})
        recorder.offer(ch.SAMPLES.name, _job(ch.SAMPLES.name, payload, i))


def _maps(recorder: Recorder, count: int, cells: int = 8, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    geometry = ch.MapGeometry(0.0, 0.0, 1.0, 1.0)
    for i in range(count):
        mean, sd = rng.normal(size=(cells, cells)), rng.uniform(size=(cells, cells))
        recorder.offer(ch.MAP.name, _job(ch.MAP.name, ch.map_grid(i, geometry, mean, sd), i))


def _wait(what: str, predicate: Callable[[], bool]) -> None:
    deadline = time.monotonic() + WAIT_S
    while not predicate():
        assert time.monotonic() < deadline, f"not within {WAIT_S} s: {what}"
        time.sleep(0.01)


def test_every_offered_message_is_in_the_file_with_its_records(tmp_path: Path) -> None:
    """Counts by topic as the status reports them; metadata, channel metadata and the config attachment."""
    path = tmp_path / "mission.mcap"
    recorder = _recorder(path)
    _samples(recorder, 0, 50)
    _maps(recorder, 3)
    recorder.close()
    figures = recorder.figures()
    assert figures["messages"][ch.SAMPLES.name] == 50
    assert figures["messages"][ch.MAP.name] == 3
    assert figures["dropped"] == figures["skipped"] == figures["errors"] == 0
    with path.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None
        assert summary.statistics is not None
        counts = {summary.channels[i].topic: n for i, n in summary.statistics.channel_message_counts.items()}
        assert counts == {ch.SAMPLES.name: 50, ch.MAP.name: 3}
        topics = {c.topic: c for c in summary.channels.values()}
        assert topics[ch.MAP.name].metadata == {"frame_id": ch.FRAME_LOCAL}
        assert summary.schemas[topics[ch.MAP.name].schema_id].name == "foxglove.Grid"
        assert {m.name: m.metadata for m in reader.iter_metadata()} == _header().records
        assert [(a.name, a.data) for a in reader.iter_attachments()] == [("config.json", b'{"mission": {}}')]
    ids = [m.json()["sample_id"] for m in iter_recorded(path, {ch.SAMPLES.name})]
    assert ids == list(range(50))


def test_a_file_cut_anywhere_reads_up_to_its_last_complete_chunk(tmp_path: Path) -> None:
    """Copies truncated at many offsets give exactly the messages of the chunks they hold whole."""
    path = tmp_path / "mission.mcap"
    recorder = _recorder(path, chunk_bytes=4096)
    _samples(recorder, 0, 400)
    _maps(recorder, 4, cells=16)
    _samples(recorder, 400, 400)
    recorder.close()
    chunks = messages_by_chunk_end(path)
    assert len(chunks) >= 10
    size = path.stat().st_size
    cut = tmp_path / "cut.mcap"
    for offset in sorted({*np.linspace(0, size - 1, 37).astype(int).tolist(), *(e - 1 for e, _ in chunks)}):
        cut.write_bytes(path.read_bytes()[:offset])
        expected = sum(n for end, n in chunks if end <= offset)
        got = list(iter_recorded(cut))
        assert len(got) == expected, f"cut at {offset} of {size}"
    samples = [m.json()["sample_id"] for m in iter_recorded(path, {ch.SAMPLES.name})]
    assert samples == list(range(800))


def test_a_copy_of_the_file_while_it_is_written_holds_what_was_flushed(tmp_path: Path) -> None:
    """A crash now: the copy of the open file reads every message up to the last periodic flush."""
    path = tmp_path / "mission.mcap"
    recorder = _recorder(path, flush_period_s=0.05)
    try:
        _samples(recorder, 0, 30)
        copy = tmp_path / "crash.mcap"

        def flushed() -> bool:
            shutil.copy(path, copy)
            return len(list(iter_recorded(copy))) == 30

        _wait("the 30 samples flushed to disk", flushed)
        assert not recorder.figures()["closed"]
    finally:
        recorder.close()


def test_past_max_bytes_the_file_is_closed_whole_and_the_rest_is_counted(tmp_path: Path) -> None:
    """Incompressible 512 KB grids past a 1 MiB bound: the file closes with its summary; skips counted."""
    path = tmp_path / "mission.mcap"
    recorder = _recorder(path, max_bytes=1024 * 1024, flush_period_s=0.05, chunk_bytes=64 * 1024)
    _maps(recorder, 3, cells=256)
    _wait("the file closed at max_bytes", lambda: recorder.figures()["closed"])
    _maps(recorder, 2, cells=256, seed=1)
    recorder.close()
    figures = recorder.figures()
    assert figures["messages"][ch.MAP.name] >= 2
    assert figures["skipped"] == 5 - figures["messages"][ch.MAP.name]
    with path.open("rb") as stream:
        assert make_reader(stream).get_summary() is not None  # closed normally: the summary is there
    assert 1024 * 1024 <= path.stat().st_size < 4 * 1024 * 1024


def test_a_full_queue_drops_the_oldest_and_counts_it(tmp_path: Path) -> None:
    """While the thread is stuck on one job, the queue keeps the newest `queue_size`; the rest is counted."""
    recorder = _recorder(tmp_path / "mission.mcap", queue_size=16)
    started, release = threading.Event(), threading.Event()

    def stuck() -> list[tuple[str, bytes, int]]:
        started.set()
        release.wait(WAIT_S)
        return []

    recorder.offer(ch.EVENTS.name, stuck)
    assert started.wait(WAIT_S)
    _samples(recorder, 0, 100)
    figures = recorder.figures()
    assert figures["dropped"] == 100 - 16
    assert figures["queue_max"] == 16
    release.set()
    recorder.close()
    ids = [m.json()["sample_id"] for m in iter_recorded(tmp_path / "mission.mcap")]
    assert ids == list(range(100 - 16, 100))  # the newest kept, in order


def test_bad_data_is_counted_and_the_recorder_goes_on(tmp_path: Path) -> None:
    """A job that raises (a grid of the wrong shape) is an error counted; later messages are written."""
    recorder = _recorder(tmp_path / "mission.mcap")
    geometry = ch.MapGeometry(0.0, 0.0, 1.0, 1.0)
    recorder.offer(
        ch.MAP.name, lambda: [(ch.MAP.name, ch.map_grid(0, geometry, np.zeros((2, 2)), np.zeros(3)), 0)]
    )
    _samples(recorder, 0, 3)
    recorder.close()
    assert recorder.figures()["errors"] == 1
    assert recorder.figures()["messages"][ch.SAMPLES.name] == 3


def test_an_unwritable_recording_leaves_the_mission_without_a_file(tmp_path: Path) -> None:
    """A path in a missing directory: no file, the reason in the figures, offers still accepted."""
    recorder = _recorder(tmp_path / "missing" / "mission.mcap")
    _samples(recorder, 0, 3)
    recorder.close()
    figures = recorder.figures()
    assert figures["file"] == ""
    assert "recording:" in figures["problems"][0]


def test_a_queue_that_does_not_drain_in_time_is_dropped_and_the_file_closed(tmp_path: Path) -> None:
    """close() is bounded: what is left after the drain's time is counted dropped; the file is whole."""
    path = tmp_path / "mission.mcap"
    recorder = _recorder(path)

    def slow(i: int) -> Job:
        def job() -> list[tuple[str, bytes, int]]:
            time.sleep(0.2)
            return [(ch.SAMPLES.name, ch.json_message({"sample_id": i}), i)]

        return job

    for i in range(20):
        recorder.offer(ch.SAMPLES.name, slow(i))
    recorder.close(timeout_s=0.3)
    figures = recorder.figures()
    written = figures["messages"][ch.SAMPLES.name]
    assert written + figures["dropped"] == 20
    assert written <= 5
    with path.open("rb") as stream:
        assert make_reader(stream).get_summary() is not None
    assert [m.json()["sample_id"] for m in iter_recorded(path)] == list(range(written))


def test_a_long_job_watching_abandoned_ends_when_the_close_gives_up(tmp_path: Path) -> None:
    """A job of many chunks (a map grid) stops at the next chunk once the drain gives up: no thread is left
    running (a process exiting with it inside torch aborts), and the job is counted dropped."""
    path = tmp_path / "mission.mcap"
    recorder = _recorder(path)
    started = threading.Event()

    def endless() -> list[tuple[str, bytes, int]]:
        started.set()
        while True:  # a chunked job: one short step, then a look at the flag
            if recorder.abandoned.is_set():
                raise JobAbandonedError
            time.sleep(0.01)

    recorder.offer(ch.MAP.name, endless)
    _wait("the job to start", started.is_set)
    recorder.close(timeout_s=0.2)
    assert recorder.abandoned.is_set()
    assert not recorder._thread.is_alive()
    figures = recorder.figures()
    assert figures["dropped"] == 1
    assert figures["errors"] == 0
    with path.open("rb") as stream:
        assert make_reader(stream).get_summary() is not None


class _FullDisk(McapFile):
    """The file's edge fails as a full disk does, after a few messages."""

    left = 3

    def write(self, topic: str, payload: bytes, t_ns: int) -> None:
        if self.left == 0:
            raise OSError(28, "No space left on device")
        self.left -= 1
        super().write(topic, payload, t_ns)


def test_a_file_that_fails_is_given_up_with_the_reason_and_the_recorder_goes_on(tmp_path: Path) -> None:
    """A write error closes the file (readable, what it had), says why, and later offers are harmless."""
    path = tmp_path / "mission.mcap"
    recorder = Recorder(RecordingOptions(), ViewerOptions(), None, _header())
    recorder.file = _FullDisk(path, RecordingOptions(), _header())
    _samples(recorder, 0, 10)
    recorder.close()
    figures = recorder.figures()
    assert figures["file"] == ""
    assert figures["problems"] == ["recording: [Errno 28] No space left on device"]
    assert [m.json()["sample_id"] for m in iter_recorded(path)] == [0, 1, 2]
