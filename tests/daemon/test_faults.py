"""Faults, commands and bad input against a running daemon: readings on the zenoh `sensor` key (good
and bad, each rejection counted by reason), `cmd` pause/resume (mapping goes on while paused), and a
GP worker that stalls (SIGSTOP: restarted after `mission.worker_timeout_s`), and a SITL that dies
mid-mission (the mission fails, saved, exit 1)."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest

from tests.daemon.support import KEYS, balanced, children, daemon, process_name

pytestmark = [pytest.mark.network, pytest.mark.slow]

BAD_PAYLOADS = {
    b"not json": "malformed payload",
    b'{"t_s": 1}': "malformed payload",
    b'["a", "list"]': "malformed payload",
    b'{"t_s": "now", "value": 1, "x_m": 1, "y_m": 1}': "malformed payload",
    b"{" + b" " * 5000 + b"}": "oversized payload",
}


def _reading(t_s: float, value: float = -3.0, x_m: float = 50.0, y_m: float = 50.0) -> bytes:
    return json.dumps({"t_s": t_s, "value": value, "x_m": x_m, "y_m": y_m, "source": "probe"}).encode()


async def test_sensor_key_readings_are_checked_and_a_dead_sitl_fails_the_mission(tmp_path: Path) -> None:
    """Good readings on `sensor` are learned; bad ones are counted by reason; killing the SITL ends the
    mission as failed, with the map, state and status saved and a non-zero exit."""
    state = tmp_path / "state"
    async with daemon(
        state, mission__duration_s=3000.0, mission__worker_timeout_s=3.0, zenoh__allow_commands=True
    ) as (run, bus):
        before = await run.wait_status(lambda s: s["gp_updates"] >= 1, timeout_s=90)
        [paused] = await bus.query(KEYS.cmd, timeout_s=10.0, payload=b"pause")
        assert json.loads(paused.payload) == {"command": "pause", "result": "accepted"}
        held = await run.wait_status(lambda s: s["phase"] == "paused", timeout_s=10)
        await run.wait_status(lambda s: s["samples_used"] > held["samples_used"], timeout_s=30)
        [bad] = await bus.query(KEYS.cmd, timeout_s=10.0, payload=b'{"command": "selfdestruct"}')
        assert not bad.ok
        [resumed] = await bus.query(KEYS.cmd, timeout_s=10.0, payload=b'{"command": "resume"}')
        assert json.loads(resumed.payload)["result"] == "accepted"
        await run.wait_status(lambda s: s["phase"] == "mapping" and s["follower"] == "following", 10)
        now = time.time()
        for index in range(20):
            bus.put(KEYS.sensor, _reading(now - 0.5 + index * 0.01))
        bus.put(KEYS.sensor, _reading(now - 0.1, value=float("nan")))
        bus.put(KEYS.sensor, _reading(now - 0.05, value=1e9))
        bus.put(KEYS.sensor, _reading(now, x_m=1e6))
        bus.put(KEYS.sensor, _reading(now - 3600.0))
        bus.put(KEYS.sensor, _reading(now - 0.5))  # earlier than the last reading of this source
        for payload in BAD_PAYLOADS:
            bus.put(KEYS.sensor, payload)
        expected = {
            "non-finite value": 1,
            "value out of range": 1,
            "outside workspace": 1,
            "stale fix": 1,
            "timestamp backwards": 1,
            "malformed payload": 4,
            "oversized payload": 1,
        }

        def counted(status: dict[str, object]) -> bool:
            rejected = status["samples_rejected"]
            assert isinstance(rejected, dict)
            return all(rejected.get(reason, 0) >= n for reason, n in expected.items())

        after = await run.wait_status(counted, timeout_s=30)
        received = after["samples_received"] - before["samples_received"]
        assert received >= 20 + 5 + len(BAD_PAYLOADS)

        stalled = run.last
        os.kill(stalled["worker_pid"], signal.SIGSTOP)  # alive but silent: a stall, not a death
        # A restart after this stall (an earlier one, e.g. a slow start under load, does not count).
        restarts_before = stalled["worker_restarts"]
        restarted = await run.wait_status(lambda s: s["worker_restarts"] > restarts_before, timeout_s=60)
        assert restarted["worker_pid"] != stalled["worker_pid"]
        assert "stalled" in run.log_tail(20000)

        [sitl] = [pid for pid in children(run.process.pid) if process_name(pid) == "missiond-sitl"]
        os.kill(sitl, signal.SIGKILL)
        code = await run.wait(timeout_s=30)
    assert code != 0, run.log_tail()
    assert "SITL" in run.log_tail()
    summary = json.loads((state / "status.json").read_text())
    assert summary["phase"] == "failed"
    assert "SITL" in summary["reason"] or "link" in summary["reason"]
    assert (state / "gp-state.bin").stat().st_size > 0
    assert (state / "map.npz").stat().st_size > 0
    for reason, count in expected.items():  # the boat's own fixes may also stray past the bounds
        seen = summary["samples_rejected"][reason]
        assert seen >= count if reason == "outside workspace" else seen == count, (reason, seen)
    assert balanced(summary)
    assert all(balanced(s) for s in run.statuses)
