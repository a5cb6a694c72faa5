"""Memory over a long mission: a 4-hour default mission at `scaled:40` (about 6 minutes of wall time).

A real `missiond run` process; this script is the second process. Once a wall second it asks `status`
and `map?res=100` (as a ground station would) and reads the resident set size (psutil) of the daemon
and of its GP worker (the pid the status names), and of the daemon's other children together (planner,
SITL, map renderer). At the end it writes the figures to `docs/benchmarks/soak.md`.

Goal: for the daemon and for the worker, RSS after the first 10 % of the mission grows by less than
10 % (the largest RSS from the 10 % mark to the end of the drain, over the RSS at the mark; the mark
waits for the first GP update when that comes later, as it does on a loaded machine); the mission ends
`done`. Exit 1 when a goal fails.

    .venv/bin/python benchmarks/bench_soak.py [--mission-s 14400] [--clock scaled:40] [--no-write]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import psutil  # type: ignore[import-untyped]  # no stubs in the venv

from missiond.bus import VehicleKeys, ZenohBus, ZenohOptions
from missiond.ports import free_tcp_port, free_udp_port

ROOT = Path(__file__).resolve().parents[1]
KEYS = VehicleKeys("missiond", "usv1")
REPORT = ROOT / "docs" / "benchmarks" / "soak.md"
MB = 1024 * 1024
GROWTH_LIMIT = 0.10
MARK_FRACTION = 0.10


@dataclass(frozen=True)
class Sample:
    """One wall second of the run."""

    wall_s: float
    mission_s: float
    phase: str
    daemon_mb: float
    worker_mb: float
    others_mb: float
    inducing: int
    updates: int


@dataclass
class Soak:
    """What the run measured."""

    mission_s: float
    clock: str
    samples: list[Sample] = field(default_factory=list)
    map_ok: int = 0
    map_failed: int = 0
    status: dict[str, Any] = field(default_factory=dict)
    exit_code: int = -1
    wall_s: float = 0.0
    load: list[tuple[float, float, float]] = field(default_factory=list)
    """The load average at the start and at the end (the machine may be shared)."""


def _rss_mb(pid: int) -> float:
    try:
        return float(psutil.Process(pid).memory_info().rss) / MB
    except (psutil.NoSuchProcess, psutil.AccessDenied, ValueError):
        return float("nan")


def _others_mb(daemon: int, worker: int) -> float:
    try:
        children = psutil.Process(daemon).children(recursive=True)
    except psutil.NoSuchProcess:
        return float("nan")
    return sum(_rss_mb(c.pid) for c in children if c.pid != worker)


def _daemon_args(soak: Soak, endpoint: str, state: Path) -> list[str]:
    settings = {
        "mission.state_dir": str(state),
        "mission.duration_s": soak.mission_s,
        "mission.budget_m": soak.mission_s * 2.0,  # time ends the mission, not the path budget
        "clock.mode": soak.clock,
        "zenoh.listen": [endpoint],
        "gcs.url": f"udpout:127.0.0.1:{free_udp_port()}",
        "logging.level": "WARNING",
    }
    args = [sys.executable, "-m", "missiond", "run", "configs/default.toml"]
    for key, value in settings.items():
        args += ["--set", f"{key}={json.dumps(value)}"]
    return args


async def _poll(bus: ZenohBus, soak: Soak, daemon: asyncio.subprocess.Process, began: float) -> None:
    """Once a wall second until the daemon exits: status, map, and the RSS of each process."""
    status: dict[str, Any] = {}
    while daemon.returncode is None:
        tick = time.monotonic()
        found = await bus.get(KEYS.status, timeout_s=1.0)
        if found:
            status = json.loads(found[-1].payload)
        replies = await bus.query(KEYS.map + "?res=100", timeout_s=2.0)
        if replies and replies[0].ok:
            soak.map_ok += 1
        elif status.get("gp_updates"):
            soak.map_failed += 1
        worker = int(status.get("worker_pid") or 0)
        soak.samples.append(
            Sample(
                wall_s=tick - began,
                mission_s=float(status.get("mission_time_s") or 0.0),
                phase=str(status.get("phase", "starting")),
                daemon_mb=_rss_mb(daemon.pid),
                worker_mb=_rss_mb(worker) if worker else float("nan"),
                others_mb=_others_mb(daemon.pid, worker),
                inducing=int(status.get("inducing_points") or 0),
                updates=int(status.get("gp_updates") or 0),
            )
        )
        await asyncio.sleep(max(0.0, 1.0 - (time.monotonic() - tick)))


async def run(soak: Soak) -> None:
    """The mission, polled until the daemon exits."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    state = Path(tempfile.mkdtemp(prefix="bench-soak-"))
    began = time.monotonic()
    soak.load.append(psutil.getloadavg())
    args = _daemon_args(soak, endpoint, state)
    daemon = await asyncio.create_subprocess_exec(*args, cwd=ROOT, stdout=asyncio.subprocess.DEVNULL)
    try:
        async with ZenohBus(ZenohOptions(listen=[], connect=[endpoint])) as bus:
            await _poll(bus, soak, daemon, began)
        soak.exit_code = await asyncio.wait_for(daemon.wait(), soak.mission_s + 600)
    finally:
        if daemon.returncode is None:
            daemon.kill()
            await daemon.wait()
    soak.wall_s = time.monotonic() - began
    soak.load.append(psutil.getloadavg())
    status_file = state / "status.json"
    soak.status = json.loads(status_file.read_text()) if status_file.exists() else {}


def _at_mark(samples: list[Sample], mark_s: float) -> Sample | None:
    """The first sample past the 10 % mark with a model learned (on a loaded machine the first update
    can come later than the mark: the step to holding a posterior is not growth)."""
    return next(
        (s for s in samples if s.mission_s >= mark_s and s.updates >= 1 and s.worker_mb == s.worker_mb), None
    )


def _growth(samples: list[Sample], mark: Sample, name: str) -> tuple[float, float]:
    """(RSS at the mark, the largest after it) in MB for `daemon` or `worker`."""
    after = [getattr(s, f"{name}_mb") for s in samples if s.wall_s >= mark.wall_s]
    after = [v for v in after if v == v]  # NaN: the process was between restarts
    return getattr(mark, f"{name}_mb"), max(after) if after else float("nan")


def _drift(samples: list[Sample], mark: Sample, name: str) -> str:
    """The level, not the peaks: medians of the first and last five samples from the mark to the drain,
    and the range between (a render or a posterior restore in flight lifts a single sample)."""
    mapping = [
        v
        for s in samples
        if s.wall_s >= mark.wall_s and s.phase != "finishing" and (v := getattr(s, f"{name}_mb")) > 0
    ]  # NaN (and 0, a defunct process): between restarts
    if len(mapping) < 10:
        return f"  {name}: too few samples before the drain for a drift"
    first, last = statistics.median(mapping[:5]), statistics.median(mapping[-5:])
    return (
        f"  {name}: median of the first five samples after the mark {first:.0f} MB, of the last five"
        f" before the drain {last:.0f} MB ({last / first - 1.0:+.1%}); range {min(mapping):.0f}-"
        f"{max(mapping):.0f} MB"
    )


def report(soak: Soak) -> tuple[list[str], list[tuple[bool, str]]]:
    """The report's lines and the goals."""
    lines = [
        f"mission {soak.mission_s:.0f} s at {soak.clock}: wall {soak.wall_s:.0f} s, exit {soak.exit_code},"
        f" phase {soak.status.get('phase')}, {soak.status.get('gp_updates')} GP updates,"
        f" {soak.status.get('inducing_points')} inducing points, map queries {soak.map_ok} ok /"
        f" {soak.map_failed} failed; load average {_load(soak)}",
        "",
        f"{'wall s':>7}{'mission s':>10}{'phase':>10}{'daemon MB':>11}{'worker MB':>11}{'others MB':>11}"
        f"{'inducing':>10}{'updates':>9}",
    ]
    step = max(1, len(soak.samples) // 24)
    shown = soak.samples[::step] + ([soak.samples[-1]] if soak.samples else [])
    for s in dict.fromkeys(shown):
        lines.append(
            f"{s.wall_s:>7.0f}{s.mission_s:>10.0f}{s.phase:>10}{s.daemon_mb:>11.0f}{s.worker_mb:>11.0f}"
            f"{s.others_mb:>11.0f}{s.inducing:>10}{s.updates:>9}"
        )
    goals = [(soak.exit_code == 0 and soak.status.get("phase") == "done", "mission done, exit 0")]
    mark = _at_mark(soak.samples, MARK_FRACTION * soak.mission_s)
    lines.append("")
    if mark is None:
        goals.append((False, "the mission reached its 10 % mark"))
        return lines, goals
    for name in ("daemon", "worker"):
        at, peak = _growth(soak.samples, mark, name)
        growth = peak / at - 1.0
        text = (
            f"{name} RSS at the mark ({mark.mission_s:.0f} s, {mark.updates} updates) {at:.0f} MB,"
            " largest after"
            f" {peak:.0f} MB: {growth:+.1%} (< {GROWTH_LIMIT:.0%})"
        )
        lines.append(text)
        goals.append((growth < GROWTH_LIMIT, text))
        before_drain = [
            getattr(s, f"{name}_mb")
            for s in soak.samples
            if s.wall_s >= mark.wall_s and s.phase != "finishing"
        ]
        before_drain = [v for v in before_drain if v == v]
        if before_drain:
            most = max(before_drain)
            lines.append(f"  {name}: largest before the drain {most:.0f} MB ({most / at - 1.0:+.1%})")
        lines.append(_drift(soak.samples, mark, name))
    return lines, goals


def _load(soak: Soak) -> str:
    """'start a / b / c, end a / b / c' (1, 5 and 15 minutes)."""
    named = zip(("start", "end"), soak.load, strict=False)
    return ", ".join(f"{when} {' / '.join(f'{v:.1f}' for v in avg)}" for when, avg in named)


HISTORY_HEADING = "## Earlier runs"
"""The page's hand-written record from this heading on (what grew, what bounded it) is kept as it is."""


def _history() -> str:
    """The report's section from `HISTORY_HEADING` on, or nothing."""
    text = REPORT.read_text() if REPORT.exists() else ""
    at = text.find(f"\n{HISTORY_HEADING}")
    return text[at:] if at >= 0 else ""


def write(lines: list[str], goals: list[tuple[bool, str]], soak: Soak) -> None:
    """docs/benchmarks/soak.md: how to run it, the table, the goals; the earlier runs' record kept."""
    load = ", ".join(f"{v:.1f}" for v in psutil.getloadavg())
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=False
    ).stdout.strip()
    body = "\n".join(lines)
    verdicts = "\n".join(f"- {'PASS' if ok else 'FAIL'}: {text}" for ok, text in goals)
    REPORT.write_text(
        f"""# Memory over a long mission (`benchmarks/bench_soak.py`)

Does the daemon's memory stay flat over a long mission with a ground station polling it? Run it with:

```sh
.venv/bin/python benchmarks/bench_soak.py   # about 6 minutes; exits 1 when a goal fails
```

## Setup

One real `missiond run configs/default.toml` process: a {soak.mission_s:.0f} s mission at `{soak.clock}`
(the path budget raised so that time ends it). Once a wall second the script asks `status` and
`map?res=100` and reads the RSS (psutil) of the daemon, of its GP worker, and of its other children
together (planner, SITL, map renderer). Goal: from the 10 % mark of the mission to the end of the
drain, the daemon's and the worker's RSS grow by less than {GROWTH_LIMIT:.0%} over their RSS at the mark
(the mark waits for the first GP update when that comes later: holding a posterior is not growth).

## Results (commit {commit}, load average at the end {load})

```text
{body}
```

{verdicts}
{_history()}"""
    )


async def main() -> int:
    """Run the soak, print the figures, write the report, exit 1 on a missed goal."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mission-s", type=float, default=14_400.0, help="mission time, seconds")
    parser.add_argument("--clock", default="scaled:40", help="clock.mode of the daemon")
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/ alone")
    args = parser.parse_args()
    soak = Soak(args.mission_s, args.clock)
    await run(soak)
    lines, goals = report(soak)
    print("\n".join(lines))
    print("\nGoals:")
    for ok, text in goals:
        print(f"  {'PASS' if ok else 'FAIL'}  {text}")
    if not args.no_write:
        write(lines, goals, soak)
    return 0 if all(ok for ok, _ in goals) else 1


if __name__ == "__main__":
    threading.current_thread().name = "bench"
    sys.exit(asyncio.run(main()))
