"""`missiond replay` of a real (short) mission: its own settings give its checkpoint, `--mapper exact`
gives the exact GP's map, a grid writes one row per combination and resumes, bad settings exit 2."""

from __future__ import annotations

import json
import math
import sqlite3
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from missiond.gp import load_state
from tests.daemon.support import REPO_ROOT, run_args

pytestmark = [pytest.mark.network, pytest.mark.slow, pytest.mark.timeout(1200)]

MISSION = {
    "mission.duration_s": 60.0,
    "clock.mode": "scaled:8",
    # The mission learns its hyperparameters under a wall-clock cap so small that it cuts learning runs
    # (`max_seconds`) wherever the machine's load puts the cut; the mission records each run's
    # evaluations, and the replay stops those runs at the same evaluation: the checkpoint is exact.
    "gp.learn_hyperparameters": True,
    "gp.max_learning_s": 0.1,  # 0.05 s a warm-up fit: 50 L-BFGS steps take longer even on a fast core
}


@pytest.fixture(scope="module")
def mission(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished mission's state dir (the SITL boat on the synthetic field, 60 s of mission at 8x)."""
    state = tmp_path_factory.mktemp("mission") / "state"
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    done = subprocess.run(
        run_args(state, endpoint, **{k.replace(".", "__"): v for k, v in MISSION.items()}),
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    # What replay needs is a finished record; how the process exits is the daemon tests' subject.
    status = json.loads((state / "status.json").read_text()) if (state / "status.json").exists() else {}
    assert status.get("phase") == "done", f"exit {done.returncode}\n{done.stderr[-3000:]}"
    return state


def _free_port() -> int:
    from missiond.ports import free_tcp_port

    return free_tcp_port()


def replay(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "missiond", "replay", *args, "--no-progress"],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )


def _checkpoint(state: Path) -> tuple[int, bytes]:
    with sqlite3.connect(state / "mission.sqlite") as db:
        row = db.execute("SELECT batch_id, state FROM checkpoints ORDER BY batch_id DESC LIMIT 1").fetchone()
    return int(row[0]), bytes(row[1])


def _learned(state: Path) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]]:
    with sqlite3.connect(state / "mission.sqlite") as db:
        rows = db.execute(
            "SELECT x_m, y_m, value FROM samples WHERE batch_id IS NOT NULL ORDER BY id"
        ).fetchall()
    data = np.asarray(rows, dtype=np.float64)
    return data[:, :2], data[:, 2]


def _map_points(path: Path) -> tuple[np.ndarray[Any, Any], dict[str, np.ndarray[Any, Any]]]:
    with np.load(path) as grid:
        maps = {k: grid[k] for k in grid.files}
    gx, gy = np.meshgrid(maps["x_m"], maps["y_m"]) if maps["x_m"].ndim == 1 else (maps["x_m"], maps["y_m"])
    return np.column_stack([gx.ravel(), gy.ravel()]), maps


def test_own_settings_give_the_missions_last_checkpoint(mission: Path, tmp_path: Path) -> None:
    """Mean and variance on the map grid equal the checkpoint in mission.sqlite to 1e-9; the files are
    the mission's (maps, samples, track, status) and the RMSE is the mission's."""
    out = tmp_path / "own"
    done = replay(str(mission), "--out", str(out))
    assert done.returncode == 0, done.stderr[-3000:]
    assert ": reproduced" in done.stdout
    for name in (
        "map.npz",
        "map.tif",
        "map.nc",
        "samples.csv",
        "track.geojson",
        "status.json",
        "gp-state.bin",
    ):
        assert (out / name).stat().st_size > 0, name
    points, maps = _map_points(out / "map.npz")
    _, state = _checkpoint(mission)
    mean, var = load_state(state).predict(points)
    assert np.max(np.abs(maps["mean"].ravel() - mean)) <= 1e-9
    assert np.max(np.abs(maps["var"].ravel() - var)) <= 1e-9
    report = json.loads((out / "replay.json").read_text())
    assert report["own_settings"]
    assert report["checkpoint"]["reproduced"]
    replayed = report["learning_replayed"]
    assert replayed["capped_at_recorded_evaluations"] > 0  # the wall cap did cut the mission's learning
    assert report["learning_steps"] > 0  # and before its cut, learning moved the hyperparameters
    assert (replayed["not_recorded"], replayed["mismatches"]) == (0, 0)
    status = json.loads((out / "status.json").read_text())
    mission_status = json.loads((mission / "status.json").read_text())
    assert status["samples_used"] == mission_status["samples_used"] == len(_learned(mission)[1])
    assert status["rmse"] == pytest.approx(mission_status["rmse"], abs=1e-9)
    assert math.isfinite(status["rmse"])


JITTER = 1e-8
"""`gp.jitter` (relative to the outputscale), the default the mission ran with."""


def _matern32(
    a: np.ndarray[Any, Any], b: np.ndarray[Any, Any], lengthscale_m: Any, outputscale: float
) -> Any:
    scaled = (a[:, None, :] - b[None, :, :]) / np.asarray(lengthscale_m)
    t = np.sqrt(3.0) * np.sqrt((scaled**2).sum(-1))
    return outputscale * (1.0 + t) * np.exp(-t)


def test_mapper_exact_gives_the_exact_gp_on_the_samples(mission: Path, tmp_path: Path) -> None:
    """`--mapper exact` (learning its hyperparameters): the map is an exact GP's posterior on every learned
    sample, computed here in closed form (numpy) with the replay's final hyperparameters."""
    out = tmp_path / "exact"
    done = replay(
        str(mission), "--mapper", "exact", "--set", "gp.learn_hyperparameters=true", "--out", str(out)
    )
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads((out / "replay.json").read_text())
    assert report["model"] == "exact"
    assert not report["own_settings"]
    assert report["checkpoint"] is None
    h = report["hyperparameters"]
    x, y = _learned(mission)
    points, maps = _map_points(out / "map.npz")
    nugget = h["noise_sd"] ** 2 + JITTER * h["outputscale"]  # the jitter ExactGP always adds
    k_xx = _matern32(x, x, h["lengthscale_m"], h["outputscale"]) + nugget * np.eye(len(y))
    k_px = _matern32(points, x, h["lengthscale_m"], h["outputscale"])
    mean = h["mean"] + k_px @ np.linalg.solve(k_xx, y - h["mean"])
    var = h["outputscale"] - np.einsum("ij,ji->i", k_px, np.linalg.solve(k_xx, k_px.T))
    var += (h["micro_scale_sd"] or 0.0) ** 2
    scale = float(np.std(y))
    assert np.max(np.abs(maps["mean"].ravel() - mean)) <= 1e-6 * scale
    assert np.max(np.abs(maps["var"].ravel() - var)) <= 1e-6 * h["outputscale"]
    assert json.loads((out / "status.json").read_text())["samples_used"] == len(y)


@pytest.fixture(scope="module")
def by_steps(mission: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A replay with other settings than the mission's (learning capped by its steps only), for the
    tests below that replay the same way again (one replay fewer in the suite)."""
    out = tmp_path_factory.mktemp("replay") / "by-steps"
    done = replay(str(mission), "--set", "gp.steps_per_update=40", "--out", str(out))
    assert done.returncode == 0, done.stderr[-3000:]
    return out


def test_a_replays_recording_has_its_maps_and_replays_to_the_same_model(
    by_steps: Path, tmp_path: Path
) -> None:
    """The replay's mission.mcap has every learned sample and one /map and /posterior per update, and a
    replay of that file gives the same batches and the same model bytes as the state dir's replay.

    With other settings than the mission's: a recording does not carry the learning record (the
    evaluations where the wall cap cut a run), so both replays learn by their steps alone."""
    from missiond.recording import iter_recorded

    first, again = by_steps, tmp_path / "again"
    report = json.loads((first / "replay.json").read_text())
    topics = [m.topic for m in iter_recorded(first / "mission.mcap")]
    assert topics.count("/samples") == report["samples_used"]
    assert topics.count("/map") == topics.count("/posterior") == report["gp_updates"] > 1
    done = replay(str(first / "mission.mcap"), "--out", str(again))
    assert done.returncode == 0, done.stderr[-3000:]
    assert json.loads((again / "replay.json").read_text())["batches"] == report["batches"]
    assert (again / "gp-state.bin").read_bytes() == (first / "gp-state.bin").read_bytes()


def test_a_replay_that_learns_repeats_to_the_bit(mission: Path, by_steps: Path, tmp_path: Path) -> None:
    """With other settings (learning capped by its steps only: the mission's counts are not applied),
    two replays give the same model bytes and RMSE: a replay's figures do not depend on the load."""
    second = tmp_path / "second"
    done = replay(str(mission), "--set", "gp.steps_per_update=40", "--out", str(second))
    assert done.returncode == 0, done.stderr[-3000:]
    outs = [by_steps, second]
    first_bytes, second_bytes = ((out / "gp-state.bin").read_bytes() for out in outs)
    assert first_bytes == second_bytes
    reports = [json.loads((out / "replay.json").read_text()) for out in outs]
    assert reports[0]["learning_steps"] == reports[1]["learning_steps"] > 0
    assert reports[0]["learning_replayed"]["capped_at_recorded_evaluations"] == 0
    assert reports[0]["rmse"] == reports[1]["rmse"]


def test_a_database_from_before_the_learning_record_replays_by_steps(mission: Path, tmp_path: Path) -> None:
    """A mission database without the `learning` table (an older missiond) replays: every update is
    counted as not recorded and learned by its steps, nothing fails."""
    import shutil

    old = tmp_path / "old"
    shutil.copytree(mission, old)
    with sqlite3.connect(old / "mission.sqlite") as db:
        db.execute("DROP TABLE learning")
    db.close()
    out = tmp_path / "out"
    done = replay(str(old), "--out", str(out))
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads((out / "replay.json").read_text())
    assert report["learning_replayed"]["not_recorded"] == report["gp_updates"] > 0
    assert report["learning_replayed"]["capped_at_recorded_evaluations"] == 0


def test_grid_writes_a_row_per_combination_and_resumes(mission: Path, tmp_path: Path) -> None:
    """Two kernels: two rows in results.csv and results.json (the mission's own kernel reproduces its
    checkpoint), a summary printed; a second call keeps both rows."""
    out = tmp_path / "grid"
    done = replay(str(mission), "--grid", "gp.kernel=matern32,rbf", "--out", str(out))
    assert done.returncode == 0, done.stderr[-3000:]
    assert "2 replay(s) done, 0 kept" in done.stdout
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert [r["gp.kernel"] for r in rows] == ["matern32", "rbf"]
    assert rows[0]["reproduces_checkpoint"] is True
    assert "reproduces_checkpoint" not in rows[1]
    assert all(math.isfinite(r["rmse"]) for r in rows)
    assert rows[0]["rmse"] != rows[1]["rmse"]
    assert (out / "results.csv").read_text().splitlines()[0].startswith("run_id,gp.kernel,rmse")
    assert (out / rows[1]["run_id"] / "map.tif").exists()
    again = replay(str(mission), "--grid", "gp.kernel=matern32,rbf", "--out", str(out))
    assert again.returncode == 0, again.stderr[-3000:]
    assert "0 replay(s) done, 2 kept" in again.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--set", "planner.epsilon=0.2"], "only gp.* settings apply"),
        (["--set", 'gp.kernel="cosine"'], "config error: gp.kernel"),
        (["--grid", "gp.kernel"], "--grid: 'gp.kernel' is not KEY=V1,V2"),
    ],
    ids=["not-gp", "bad-value", "bad-grid"],
)
def test_bad_settings_exit_2_with_one_line(
    mission: Path, tmp_path: Path, args: list[str], message: str
) -> None:
    """A key outside [gp], a value the config refuses, a malformed grid: one line, exit 2, nothing written."""
    done = replay(str(mission), *args, "--out", str(tmp_path / "bad"))
    assert done.returncode == 2
    (line,) = done.stderr.strip().splitlines()
    assert message in line
    assert not (tmp_path / "bad").exists()


def test_a_directory_without_a_mission_is_refused(tmp_path: Path) -> None:
    """No mission.sqlite: one line naming it, exit 2."""
    done = replay(str(tmp_path), "--out", str(tmp_path / "out"))
    assert done.returncode == 2
    assert "no mission.sqlite here" in done.stderr
