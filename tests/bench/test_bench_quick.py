"""`missiond bench --quick` as CI runs it: whole lockstep missions through the SITL, the MAVLink link,
the path follower, the GP and the planners; the outputs' structure, falling error, resuming (a run's
figures in another process: test_bench_dask)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

# Lockstep: the numbers do not depend on the machine's speed, only the wall time does, so the bounds on it
# are generous (a loaded 2-core machine runs the quick grid several times slower than a quiet one).
pytestmark = [pytest.mark.network, pytest.mark.slow, pytest.mark.timeout(1800)]

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "bench-synthetic.toml"
QUICK_S = 300.0
RUN_KEYS = {
    "planner", "mapper", "epsilon", "seed", "rmse", "mean_entropy", "path_length_m", "samples",
    "inducing_points", "gp_s", "planning_s", "compute_s", "wall_s", "missed_replan_deadlines",
    "stopped_s", "curve", "track", "update_times", "anytime_rmse", "field_sd",
    "checkpoints_not_below_field_sd", "budget_fraction", "checkpoints_not_below_track_constant",
}  # fmt: skip


def bench(out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    args = [sys.executable, "-m", "missiond", "bench", str(CONFIG), "--quick", "--out", str(out)]
    return subprocess.run(
        [*args, "--no-progress", *extra], cwd=REPO, capture_output=True, text=True, timeout=1200, check=False
    )


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("bench") / "quick"
    # two worker processes: the suite's critical path (the other xdist worker's daemon tests leave a core idle
    # much of the time), and the runs' numbers do not depend on which process flies them
    done = bench(out, "--jobs", "2")
    assert done.returncode == 0, done.stderr[-3000:]
    assert "4 run(s) done" in done.stdout
    return out, json.loads((out / "results.json").read_text())


def test_quick_writes_every_output(quick: tuple[Path, dict[str, Any]]) -> None:
    """results.json has one full record per method, summary.md both tables, and the four PNGs exist."""
    out, results = quick
    runs = results["runs"]
    assert sorted(r["method"] for r in runs) == [
        "lawnmower streaming", "random streaming", "rigtree streaming", "rrtstar eps=0.1 streaming",
    ]  # fmt: skip
    for run in runs:
        assert set(run) >= RUN_KEYS, RUN_KEYS - set(run)
        assert run["samples"] > 0.8 * 5.0 * QUICK_S  # a 5 Hz sensor for the whole mission
        assert 0.5 * QUICK_S < run["path_length_m"] < 1.2 * QUICK_S  # 1 m/s
        assert len(run["track"]) == pytest.approx(QUICK_S, abs=2)  # one fix a second
        assert run["compute_s"] == pytest.approx(run["gp_s"] + run["planning_s"])
        assert len(run["curve"]["t_s"]) == len(run["curve"]["rmse"]) >= 2
        assert run["curve"]["t_s"][-1] == pytest.approx(QUICK_S)
        below = [r < run["field_sd"] for r in run["curve"]["rmse"]]
        assert run["curve"]["below_field_sd"] == below
        assert run["checkpoints_not_below_field_sd"] == below.count(False)
        beat = [r < c for r, c in zip(run["curve"]["rmse"], run["curve"]["constant_rmse"], strict=True)]
        assert run["curve"]["below_track_constant"] == beat
        assert min(run["curve"]["rmse"]) <= run["anytime_rmse"] <= max(run["curve"]["rmse"])
    stop_and_go = next(r for r in runs if r["planner"] == "rigtree")
    assert stop_and_go["stops"] > 1
    assert stop_and_go["stopped_s"] > 0.0
    assert all(r["stopped_s"] == 0.0 for r in runs if r["planner"] != "rigtree")
    # the last seconds of the budget, when no plan could be driven any more, are no missed deadline
    assert [r["missed_replan_deadlines"] for r in runs if r["planner"] in ("rrtstar", "lawnmower")] == [0, 0]
    summary = (out / "summary.md").read_text()
    for text in ("## Table 1 layout", "## Table 2 layout", "Our method (ε = 0.1)", "RIG-tree Re.h (SSGP)",
                 "0.18 ± 0.04", "## Goals", "## Ours / lawnmower, per seed", "anytime RMSE",
                 "(goal: ours <= 0.8x the lawnmower)", "not below the field's sd",
                 "not below the constant at the mean of the field along the track"):  # fmt: skip
        assert text in summary
    for png in ("rmse_entropy", "maps", "gp_update_time", "compute_time"):
        assert (out / f"{png}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    maps = np.load(out / "maps" / f"{runs[0]['run_id']}.npz")
    assert maps["final"].shape == maps["truth"].shape == (100, 100)


def test_quick_error_falls(quick: tuple[Path, dict[str, Any]]) -> None:
    """Every method's map ends closer to the true field than its first map."""
    for run in quick[1]["runs"]:
        rmse = run["curve"]["rmse"]
        assert rmse[-1] < rmse[0], (run["method"], rmse)
        assert run["rmse"] == rmse[-1]


def test_quick_resumes_keeping_the_finished_runs(quick: tuple[Path, dict[str, Any]]) -> None:
    """A second call keeps the finished runs and leaves their records as they were.

    That a run's figures are the same in another process is test_bench_dask's subject (ours and the
    lawnmower on two local workers against a scheduler's)."""
    out, results = quick
    again = bench(out)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "0 run(s) done, 4 kept" in again.stdout
    kept = json.loads((out / "results.json").read_text())["runs"]
    assert [r["run_id"] for r in kept] == [r["run_id"] for r in results["runs"]]
    assert [r["rmse"] for r in kept] == [r["rmse"] for r in results["runs"]]


def test_bad_names_exit_2_with_one_line(tmp_path: Path) -> None:
    """An unknown planner is refused before anything runs."""
    done = bench(tmp_path / "bad", "--planners", "rrtstar,dijkstra")
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "missiond bench: --planners: dijkstra; choose from rrtstar, rigtree, random, lawnmower"
    ]
    assert not (tmp_path / "bad").exists()


def test_half_budget_runs_are_their_own(tmp_path: Path) -> None:
    """--budget-fraction 0.5 flies half the mission under its own run id, and the summary shows it."""
    # a 120 s quick mission (the suite's budget): the cut applies to whatever mission the options give
    short = ("--set", "mission.duration_s=120.0", "--set", "mission.budget_m=120.0")
    done = bench(tmp_path / "half", *short, "--planners", "lawnmower", "--budget-fraction", "0.5")
    assert done.returncode == 0, done.stderr[-3000:]
    (run,) = json.loads((tmp_path / "half" / "results.json").read_text())["runs"]
    assert run["run_id"] == "lawnmower-streaming-s0-b0.5"
    assert run["budget_fraction"] == 0.5
    assert run["curve"]["t_s"][-1] == pytest.approx(60.0)
    assert 0.5 * 60.0 < run["path_length_m"] <= 60.0 + 1.0
    assert "mission.duration_s=60.0" in (tmp_path / "half" / "summary.md").read_text()
