"""The default mission end to end, as `make run` runs it, watched and queried from other processes.

`missiond run` starts the SITL and the GP worker, drives the boat over MAVLink, learns the map in the
worker, replans, and serves zenoh; this test is the second process that queries `map` in every selector
form and `status` while the worker trains, kills the worker once with SIGKILL, and runs the
`missiond status` / `missiond map` clients against it.
"""

from __future__ import annotations

import asyncio
import io
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from missiond.config import load_config
from missiond.field import build_field
from missiond.gp import load_state
from tests.daemon.support import KEYS, REPO_ROOT, balanced, daemon

pytestmark = [pytest.mark.network, pytest.mark.slow]

BAD_SELECTORS = ["res=1", "res=abc", "layer=depth", "bbox=1,2,3", "bbox=5,5,1,1", "format=xml", "colour=red"]


def _rmse(grid: bytes) -> float:
    """RMSE of a served `mean` grid against the simulated field, over its free cells."""
    field = build_field(load_config(REPO_ROOT / "configs" / "default.toml").field)
    with np.load(io.BytesIO(grid), allow_pickle=False) as data:
        gx, gy = np.meshgrid(data["x_m"], data["y_m"])
        truth = field.sample(np.column_stack([gx.ravel(), gy.ravel()])).reshape(gx.shape)
        water = data["free"] & np.isfinite(truth)
        return float(np.sqrt(np.mean((data["mean"][water] - truth[water]) ** 2)))


def _client(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "missiond", *args], capture_output=True, text=True, timeout=30, cwd=REPO_ROOT
    )


async def test_mission_maps_serves_queries_and_survives_a_killed_worker(tmp_path: Path) -> None:
    """400 s at 20x: every map selector answers, bad ones get errors, a killed worker is replaced."""
    async with daemon(tmp_path / "state", mission__duration_s=400.0) as (run, bus):
        await run.wait_status(lambda s: s["gp_updates"] >= 2, timeout_s=90)
        first = await bus.query(KEYS.map + "?res=40;layer=mean")
        assert len(first) == 1, first
        assert first[0].ok, first[0].payload
        rmse_early = _rmse(first[0].payload)

        forms = {
            "": ("x_m", "y_m", "free", "mean", "var", "entropy"),
            "res=20;layer=mean": ("x_m", "y_m", "free", "mean"),
            "layer=var&res=10": ("x_m", "y_m", "free", "var"),
            "layer=entropy;bbox=10,20,60,50;res=8": ("x_m", "y_m", "free", "entropy"),
        }
        for selector, names in forms.items():
            [reply] = await bus.query(f"{KEYS.map}?{selector}")
            assert reply.ok, (selector, reply.payload)
            with np.load(io.BytesIO(reply.payload), allow_pickle=False) as grid:
                assert sorted(grid.files) == sorted((*names, "prediction"))
                assert json.loads(str(grid["prediction"]))["method"] == "exact"  # light grids: every cell
                res = 100 if "res" not in selector else int(selector.split("res=")[1].split(";")[0])
                assert grid["free"].shape == (res, res)
        [boxed] = await bus.query(f"{KEYS.map}?bbox=10,20,60,50;res=5;format=json")
        body = json.loads(boxed.payload)
        assert 10 < body["x_m"][0] < body["x_m"][-1] < 60
        assert 20 < body["y_m"][0] < body["y_m"][-1] < 50
        assert len(body["mean"]) == 5
        assert len(body["mean"][0]) == 5
        for selector in BAD_SELECTORS:
            [reply] = await bus.query(f"{KEYS.map}?{selector}")
            assert not reply.ok, selector
            assert selector.split("=")[0] in reply.payload.decode(), reply.payload

        before = await run.wait_status(lambda s: s["gp_updates"] >= 4, timeout_s=60)
        os.kill(before["worker_pid"], signal.SIGKILL)
        await run.wait_status(lambda s: s["worker_restarts"] >= 1, timeout_s=30)
        await run.wait_status(lambda s: s["gp_updates"] > before["gp_updates"] + 3, timeout_s=60)

        endpoint = run.endpoint
        status, human, *fetched = await asyncio.gather(  # the clients, as other processes, at once
            asyncio.to_thread(_client, "status", "--connect", endpoint, "--json"),
            asyncio.to_thread(_client, "status", "--connect", endpoint, "--vehicle", "usv1"),
            *(
                asyncio.to_thread(
                    _client, "map", "--connect", endpoint, "--res", "30", "--out", str(tmp_path / n)
                )
                for n in ("map.png", "map.json", "map.npz")
            ),
        )
        assert status.returncode == 0, status.stderr
        assert json.loads(status.stdout.splitlines()[0])["vehicle_id"] == "usv1"
        assert "samples used / accepted / received" in human.stdout
        for result in fetched:
            assert result.returncode == 0, result.stderr
        with np.load(tmp_path / "map.npz", allow_pickle=False) as grid:
            assert grid["mean"].shape == (30, 30)
        assert json.loads((tmp_path / "map.json").read_text())["var"][0][0] > 0
        assert (tmp_path / "map.png").read_bytes()[:4] == b"\x89PNG"

        code = await run.wait(timeout_s=120)

    assert code == 0, run.log_tail()
    assert run.statuses
    assert all(balanced(s) for s in run.statuses), "received != used + rejected + pending"
    summary = json.loads((tmp_path / "state" / "status.json").read_text())
    assert summary["phase"] == "done"
    assert summary["worker_restarts"] >= 1
    assert summary["samples_used"] == summary["samples_accepted"] > 1000
    assert summary["samples_pending"] == 0
    assert summary["replans"] >= 2
    assert summary["travelled_m"] > 200.0
    # the simulated sounder's noise is known: the learned noise beyond it is the field's, in the variance
    assert summary["hyperparameters"]["micro_scale_sd"] >= 0.0
    # ~390 m of track over the 100 m field (values: std 2.75 m): RMSE measured 0.6-2.9 in eight runs on a
    # loaded machine; a map that learned nothing scores about 4. The map must also beat its early self.
    assert summary["rmse"] < 3.2, summary["rmse"]
    model = load_state((tmp_path / "state" / "gp-state.bin").read_bytes())
    with np.load(tmp_path / "state" / "map.npz", allow_pickle=False) as data:
        saved = {name: data[name] for name in data.files}
    gx, gy = np.meshgrid(saved["x_m"], saved["y_m"])
    mean, _ = model.predict(np.column_stack([gx.ravel(), gy.ravel()]))
    np.testing.assert_allclose(mean.reshape(gx.shape), saved["mean"], atol=1e-9)
    final_grid = io.BytesIO()
    np.savez(final_grid, **saved)
    assert _rmse(final_grid.getvalue()) < rmse_early, "the map did not improve over the mission"
