"""A real mission records `mission.mcap` and serves its channels live (issue 22's acceptance tests)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from missiond.recording import channels as ch
from missiond.recording import iter_recorded
from tests.daemon.support import daemon
from tests.recording.support import foxglove_client, messages_by_chunk_end

pytestmark = [pytest.mark.network, pytest.mark.slow]

LOOPBACK_HEX = "0100007F"
"""127.0.0.1 as /proc/net/tcp writes it."""


def _listening(port: int) -> list[str]:
    """The local addresses (as /proc/net/tcp{,6} write them) of the sockets listening on `port`."""
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            address, hex_port = fields[1].split(":")
            if int(hex_port, 16) == port and fields[3] == "0A":  # 0A: LISTEN
                found.append(address)
    return found


def _file_counts(path: Path) -> dict[str, int]:
    with path.open("rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None
    assert summary.statistics is not None
    return {summary.channels[i].topic: n for i, n in summary.statistics.channel_message_counts.items()}


async def test_a_mission_serves_its_map_and_pose_live_and_records_every_channel(tmp_path: Path) -> None:
    """A Foxglove client gets the map grid and the pose on loopback; the file then holds every channel
    with the counts the status reports, and a copy cut mid-write reads up to its last chunk."""
    state = tmp_path / "state"
    overrides: dict[str, Any] = {
        "mission__duration_s": 200.0,
        "viewer__enabled": True,
        "viewer__port": 0,
        "recording__track_period_s": 1.0,
    }
    async with daemon(state, **overrides) as (run, _):
        first = await run.wait_status(lambda s: bool((s.get("recording") or {}).get("viewer")), 120.0)
        host, port = first["recording"]["viewer"].rsplit(":", 1)
        assert host == "127.0.0.1"
        assert _listening(int(port)) == [LOOPBACK_HEX]  # bound to loopback only, on IPv4 and IPv6 alike
        async with foxglove_client(f"ws://127.0.0.1:{port}") as client:
            await client.advertised(set(ch.TOPICS), 60.0)
            await client.subscribe(set(ch.TOPICS))
            await client.receive({ch.MAP.name, ch.POSE_FIX.name, ch.STATUS.name}, 120.0)
        code = await run.wait(timeout_s=180.0)
    assert code == 0, run.log_tail()
    grid = client.received[ch.MAP.name][-1][1]
    assert len(grid) > 64 * 64 * 8  # the default 64 x 64 cells of (mean, sd) float32

    status = json.loads((state / "status.json").read_text())
    recording = status["recording"]
    path = state / "mission.mcap"
    assert recording["file"] == path.name
    assert recording["closed"]
    assert recording["dropped"] == recording["skipped"] == recording["errors"] == 0
    counts = _file_counts(path)
    assert counts == {topic: n for topic, n in recording["messages"].items() if n}
    assert set(counts) == set(ch.TOPICS)  # every channel has messages
    assert counts[ch.SAMPLES.name] == status["samples_accepted"] > 0
    assert counts[ch.MAP.name] == counts[ch.POSTERIOR.name] >= 1
    assert counts[ch.MAP.name] <= status["gp_updates"]
    assert counts[ch.ROUTE.name] == counts[ch.PLAN.name] == status["replans"] + 1  # and the first survey
    posteriors = [m.json() for m in iter_recorded(path, {ch.POSTERIOR.name})]
    assert posteriors[-1]["samples_used"] == status["samples_used"]  # the final update is recorded
    samples = [m.json() for m in iter_recorded(path, {ch.SAMPLES.name})]
    assert [s["sample_id"] for s in samples] == list(range(1, len(samples) + 1))

    cut = tmp_path / "cut.mcap"
    chunks = messages_by_chunk_end(path)
    size = path.stat().st_size
    for offset in (size // 7, size // 3, size // 2, size - 100, chunks[len(chunks) // 2][0] - 1):
        shutil.copyfile(path, cut)
        with cut.open("r+b") as stream:
            stream.truncate(offset)
        assert len(list(iter_recorded(cut))) == sum(n for end, n in chunks if end <= offset)
