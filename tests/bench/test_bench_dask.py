"""`missiond bench --scheduler`: the grid on a Dask scheduler started here (two worker processes on
loopback) gives the same results.json as the runs flown in the bench's own process, and resumes as a local
run does. (The local cluster of `--jobs 2` is test_bench_quick's fixture.)"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from missiond.bench.command import check_scheduler

pytestmark = [pytest.mark.network, pytest.mark.slow, pytest.mark.timeout(2400)]

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "bench-synthetic.toml"
TIMING = {"gp_s", "planning_s", "compute_s", "eval_s", "wall_s", "cpu_s"}
"""A run's seconds (wall and CPU): the only figures that depend on where and how fast it ran."""


def bench(out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    """The quickest bench there is: --quick cut to 60 s, ours and the lawnmower (a run per worker).

    The figures only have to be the same on both sides, not a good map: 60 s of mission is enough
    for several GP updates and replans, at a fifth of the quick preset's cost (the suite's budget)."""
    args = [
        sys.executable,
        "-m",
        "missiond",
        "bench",
        str(CONFIG),
        "--quick",
        "--set",
        "mission.duration_s=60.0",
        "--set",
        "mission.budget_m=60.0",
        "--planners",
        "rrtstar,lawnmower",
    ]
    return subprocess.run(
        [*args, "--out", str(out), "--no-progress", *extra],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=1800,
        check=False,
    )


@pytest.fixture(scope="module")
def scheduler() -> Iterator[str]:
    """A Dask scheduler and two single-threaded worker processes on 127.0.0.1, for this module."""
    from distributed import LocalCluster

    with LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address="127.0.0.1:0",
        memory_limit=0,
    ) as cluster:  # type: ignore[no-untyped-call]
        address = str(cluster.scheduler_address)
        assert address.startswith("tcp://127.0.0.1:")
        yield address


def _without_timing(run: dict[str, Any]) -> dict[str, Any]:
    kept = {k: v for k, v in run.items() if k not in TIMING}
    kept["update_times"] = [[n, m, steps] for n, m, _, steps in run["update_times"]]  # drop the seconds
    return kept


def test_a_scheduler_gives_the_results_of_the_bench_process_and_resumes(
    scheduler: str, tmp_path: Path
) -> None:
    """Every figure of every run but its seconds is the same on the scheduler's workers as in the bench;
    a second call against the scheduler keeps both runs."""
    local = bench(tmp_path / "local", "--jobs", "1")  # no cluster: the runs in the bench's process
    assert local.returncode == 0, local.stderr[-3000:]
    remote = bench(tmp_path / "remote", "--scheduler", scheduler)
    assert remote.returncode == 0, remote.stderr[-3000:]
    assert "2 run(s) done, 0 kept, 0 failed" in remote.stdout
    ours, theirs = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("remote", "local"))
    assert [r["run_id"] for r in ours["runs"]] == [r["run_id"] for r in theirs["runs"]]
    assert [r["run_id"] for r in ours["runs"]] == ["lawnmower-streaming-s0", "rrtstar-e0.1-streaming-s0"]
    for mine, other in zip(ours["runs"], theirs["runs"], strict=True):
        assert _without_timing(mine) == _without_timing(other), mine["run_id"]
    assert {k: v for k, v in ours.items() if k != "runs"} == {k: v for k, v in theirs.items() if k != "runs"}
    again = bench(tmp_path / "remote", "--scheduler", scheduler)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "0 run(s) done, 2 kept" in again.stdout


@pytest.mark.parametrize("address", ["127.0.0.1:8786", "tcp://127.0.0.1", "http://h:1", "tcp://:8786"])
def test_a_scheduler_address_that_is_not_tcp_host_port_is_refused(address: str) -> None:
    """`--scheduler` takes tcp://HOST:PORT (or tls://): anything else is a ValueError naming the flag."""
    with pytest.raises(ValueError, match="--scheduler"):
        check_scheduler(address)
    assert check_scheduler("tcp://127.0.0.1:8786") == "tcp://127.0.0.1:8786"
