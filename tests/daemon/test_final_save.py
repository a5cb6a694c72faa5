"""The final save under signals, and the status as one snapshot, on real `missiond run` processes.

The daemon logs `final save: <phase>` as each phase of the save begins; these tests deliver a SIGTERM
when they read phase k (one daemon is signalled in every phase in turn), then check what is left:
exit 0, every file whole and readable, the phase `stopped` or `done`, and
`received == used + rejected + pending` in every status seen and saved.
"""

from __future__ import annotations

import asyncio
import csv
import json
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from missiond.gp import load_state
from missiond.mission.outputs import PAUSE_ENV, SAVE_PHASES
from tests.daemon.support import Daemon, balanced, children, daemon, eventually, process_name

pytestmark = [pytest.mark.network, pytest.mark.slow, pytest.mark.timeout(900)]
STARTED_S = 400.0
"""Wall seconds for a daemon to learn its first batch: generous, a loaded 2-core machine takes minutes."""

PAUSED = {PAUSE_ENV: "3"}
"""Each save phase waits 3 s after it is logged: the signal sent on reading phase k arrives inside it."""
KEY_HEX = "5a" * 32
"""A GCS signing key given by environment (issue 21: it must not reach any child's environment)."""


def _saw(run: Daemon, phase: str) -> bool:
    return (
        f"final save: {phase}\n" in run.stderr.decode(errors="replace") or run.process.returncode is not None
    )


def _environ(pid: int) -> bytes:
    return Path(f"/proc/{pid}/environ").read_bytes()


def _files_whole(state: Path) -> dict[str, Any]:
    """Open every file of the state dir as its reader would; the saved status."""
    import rasterio
    import xarray as xr

    load_state((state / "gp-state.bin").read_bytes())
    with np.load(state / "map.npz") as grid:
        assert grid["mean"].size > 0
    with rasterio.open(state / "map.tif") as raster:
        assert raster.read(1).size > 0
    with xr.open_dataset(state / "map.nc", engine="h5netcdf") as dataset:
        assert dataset.sizes
    with (state / "samples.csv").open(newline="") as stream:
        rows = list(csv.reader(stream))
    assert len(rows) > 1
    assert all(len(row) == len(rows[0]) for row in rows)
    assert json.loads((state / "track.geojson").read_text())["type"] == "FeatureCollection"
    assert not list(state.glob("*.tmp")), "a temporary file left behind"
    status: dict[str, Any] = json.loads((state / "status.json").read_text())
    return status


async def _signal_at(run: Daemon, phase: str) -> None:
    await eventually(f"final save reaches {phase}", lambda: _saw(run, phase), timeout_s=300)
    if run.process.returncode is None:
        run.signal(signal.SIGTERM)


async def test_a_sigterm_at_every_phase_of_the_final_save_changes_nothing(tmp_path: Path) -> None:
    """Stopped by SIGTERM, then signalled again as the save reaches each of its phases in turn (one
    daemon, a signal inside every phase): exit 0, files whole, `stopped`, every status balanced."""
    state = tmp_path / "state"
    phases = [*SAVE_PHASES, "record"]
    async with daemon(state, env=PAUSED, mission__duration_s=3000.0) as (run, _):
        await run.wait_status(lambda s: s["gp_updates"] >= 1, timeout_s=STARTED_S)
        run.signal(signal.SIGTERM)
        for phase in phases:
            await _signal_at(run, phase)
        code = await run.wait(timeout_s=180.0)
    log = run.log_tail(20000)
    assert code == 0, log
    for phase in phases:
        assert f"final save: {phase}\n" in log, (phase, log)
    assert log.count("signal during the final save") >= len(phases), log
    saved = _files_whole(state)
    assert saved["phase"] == "stopped"
    assert saved["follower"] == "stopped"
    assert saved["link_up"] is False
    assert balanced(saved)
    assert saved["samples_used"] > 0
    assert all(balanced(s) for s in run.statuses)


async def test_a_mission_over_by_time_signalled_in_its_save_is_done_and_no_child_holds_the_key(
    tmp_path: Path,
) -> None:
    """Over by time, a SIGTERM during the survey files: `done`, exit 0. The signing key given by environment
    is in no child's /proc/PID/environ (the SITL's and the GP worker's)."""
    state = tmp_path / "state"
    env = {"MISSIOND_GCS__SIGNING_KEY_HEX": KEY_HEX, **PAUSED}
    async with daemon(state, env=env, mission__duration_s=60.0) as (run, _):
        await run.wait_status(lambda s: s["gp_updates"] >= 1, timeout_s=STARTED_S)
        kids = children(run.process.pid)
        names = {process_name(pid) for pid in kids}
        assert {"missiond-sitl", "missiond-gp"} <= names, names
        for pid in kids:
            environ = _environ(pid)
            assert KEY_HEX.encode() not in environ, process_name(pid)
            assert b"MISSIOND_GCS__SIGNING_KEY_HEX" not in environ, process_name(pid)
        await _signal_at(run, "survey files")
        code = await run.wait(timeout_s=240.0)
    assert code == 0, run.log_tail(20000)
    assert "signal during the final save" in run.log_tail(20000)
    saved = _files_whole(state)
    assert saved["phase"] == "done"
    assert saved["samples_used"] == saved["samples_accepted"] > 0
    assert balanced(saved)
    assert all(balanced(s) for s in run.statuses)


async def test_the_status_a_second_signal_leaves_is_one_snapshot(tmp_path: Path) -> None:
    """Two signals in a row: the forced exit's status.json is `failed`, balanced, its follower not
    `following`."""
    state = tmp_path / "state"
    async with daemon(state, mission__duration_s=3000.0) as (run, _):
        await run.wait_status(
            lambda s: s["gp_updates"] >= 1 and s["samples_pending"] > 0, timeout_s=STARTED_S
        )
        run.signal(signal.SIGTERM)
        await asyncio.sleep(0.05)
        run.signal(signal.SIGTERM)
        code = await run.wait(timeout_s=60.0)
    assert code != 0, run.log_tail()
    saved = json.loads((state / "status.json").read_text())
    assert saved["phase"] == "failed"
    assert saved["reason"] == "stopped by a second signal"
    assert saved["follower"] != "following"
    assert balanced(saved), saved
    assert all(balanced(s) for s in run.statuses)
