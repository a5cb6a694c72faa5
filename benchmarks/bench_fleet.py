"""A fleet of real daemons: one `missiond router` and two `missiond run` boats on loopback (issue 23).

The router is `missiond router --listen tcp/127.0.0.1:PORT`; each boat is `missiond run
configs/fleet-usvN.toml` (its own SITL, GCS port, state dir and `mission.vehicle_id`, a zenoh client of
the router, `[fleet] share = ["samples", "routes"]`) at `scaled:20`. This script is a third zenoh client
of the router: it keeps every boat's `status`, `samples`, `path` and `pose` with the wall time they
arrived. While the boats map it

1. SIGKILLs the daemon of the second boat (its children die with it), then starts `missiond run
   --resume` on the same state dir; meanwhile the first boat must go on (phase running, samples rising);
2. SIGKILLs the router, waits `--outage-s` wall seconds and starts it again on the same port; both boats
   must go on and be heard again.

Then it waits for both to end and reads each state dir (`status.json`, `mission.sqlite`, `map.npz`).
Goals: both `done`; each learned every sample of both boats exactly once (a boat that ended first
cannot learn what the other accepted after it had stopped: those are counted and shown, not required);
the final maps agree (RMSE between them against the field's sd); planned routes kept
`fleet.separation_m` from the other boat (its position and the part of its route not yet driven, when
each plan was published); the first boat never stopped while the second was down; both boats heard
again after the router's restart. The figures go to docs/benchmarks/fleet-daemons.md; exit 1 when a
goal fails.

    .venv/bin/python benchmarks/bench_fleet.py [--mission-s 1800] [--clock scaled:20] [--no-kill]
        [--no-router-restart] [--outage-s 5] [--no-write]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import json
import os
import signal
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Coroutine, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import psutil  # type: ignore[import-untyped]  # no stubs in the venv
from shapely.geometry import LineString, Point
from shapely.ops import substring

from missiond.bus import ZenohBus, ZenohOptions
from missiond.config import MissionConfig, load_config
from missiond.field import build_field
from missiond.mission.fleet_routes import route_to_come
from missiond.ports import free_tcp_port, free_udp_port

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ("configs/fleet-usv1.toml", "configs/fleet-usv2.toml")
REPORT = ROOT / "docs" / "benchmarks" / "fleet-daemons.md"
RUNNING = ("surveying", "mapping")
START_TIMEOUT_S = 600.0
"""Wall seconds a daemon may take to map (two boats' imports and GP workers on a loaded 2-core machine)."""
HEARD_TIMEOUT_S = 120.0
"""Wall seconds for both boats to be heard again after the router's restart (zenoh retries its link)."""
MAP_AGREEMENT_GOAL = 0.1
"""RMSE between the two final maps, as a fraction of the field's sd."""
FLEET_SAMPLE_COUNTERS = (
    "fleet_samples_received",
    "fleet_catchups",
    "fleet_catchup_samples",
    "fleet_catchup_failures",
    "fleet_duplicates",
    "fleet_samples_dropped",
    "fleet_samples_rejected",
    "fleet_samples_through",
)
"""The final status's fleet-samples counters shown for each boat (this run's, since its last start)."""
STATUS_GAP_GOAL_S = 5.0
"""The most wall seconds between two statuses of the boat that goes on while the other is down."""


@dataclass
class Heard:
    """What the bench's zenoh client received from one boat, each with its wall time (monotonic)."""

    statuses: list[tuple[float, dict[str, Any]]] = field(default_factory=list)
    samples: dict[int, float] = field(default_factory=dict)
    """First arrival of each sample id this boat published."""
    paths: list[tuple[float, list[list[float]]]] = field(default_factory=list)
    """Each whole route published: the part of the old route the boat was still on, then the new plan."""
    plans: list[tuple[float, list[list[float]]]] = field(default_factory=list)
    """The new plan of each route: its last `info.length_m` metres, what the planner made among the peers."""
    poses: list[tuple[float, float, float]] = field(default_factory=list)


@dataclass
class Boat:
    """One `missiond run` and its state dir; every start of it appends its log to `log`."""

    vehicle_id: str
    config_path: str
    config: MissionConfig
    state: Path
    log: Path
    process: asyncio.subprocess.Process | None = None
    exit_codes: list[int] = field(default_factory=list)
    """Exit code of each start (-9: our SIGKILL)."""
    starts: list[float] = field(default_factory=list)
    """Wall time of each start: a route heard before the newest start is not the running daemon's."""
    children_left: int = 0
    """Children of a SIGKILLed daemon still alive 30 s after it (they should die with it)."""


@dataclass
class Fleet:
    """The whole run: router, boats, what was heard and what each step measured."""

    endpoint: str
    mission_s: float
    clock: str
    boats: list[Boat]
    heard: dict[str, Heard] = field(default_factory=dict)
    router: asyncio.subprocess.Process | None = None
    steps: dict[str, Any] = field(default_factory=dict)
    errors: dict[str, str] = field(default_factory=dict)
    """Steps that failed (a timeout, a boat gone), by name."""
    loads: list[float] = field(default_factory=list)
    """The 1-minute load average every 5 wall seconds of the run (the machine is shared)."""
    wall_s: float = 0.0

    def last_status(self, vehicle: str) -> dict[str, Any]:
        """The newest status heard from `vehicle` ({} before the first)."""
        statuses = self.heard[vehicle].statuses
        return statuses[-1][1] if statuses else {}


# -- processes -------------------------------------------------------------------------------------


async def start_router(fleet: Fleet) -> None:
    """`missiond router` on the fleet's endpoint, once it says it listens."""
    process = await asyncio.create_subprocess_exec(
        *[sys.executable, "-m", "missiond", "router", "--listen", fleet.endpoint, "--log-level", "WARNING"],
        cwd=ROOT,
        stdout=asyncio.subprocess.PIPE,
        start_new_session=True,
    )
    assert process.stdout is not None
    line = await asyncio.wait_for(process.stdout.readline(), START_TIMEOUT_S)
    if b"listening on" not in line:
        raise RuntimeError(f"the router did not start: {line!r}")
    fleet.router = process


def daemon_args(boat: Boat, fleet: Fleet, *, resume: bool) -> list[str]:
    """`missiond run` of one boat, on the bench's router, clock, duration and state dir."""
    settings = {
        "mission.state_dir": str(boat.state),
        "mission.duration_s": fleet.mission_s,
        "mission.budget_m": fleet.mission_s * 2.0,  # time ends the mission, not the path budget
        "clock.mode": fleet.clock,
        "zenoh.connect": [fleet.endpoint],
        "gcs.url": f"udpout:127.0.0.1:{free_udp_port()}",
        "logging.level": "WARNING",
    }
    args = [sys.executable, "-m", "missiond", "run", boat.config_path, *(["--resume"] if resume else [])]
    for key, value in settings.items():
        args += ["--set", f"{key}={json.dumps(value)}"]
    return args


async def start_boat(boat: Boat, fleet: Fleet, *, resume: bool = False) -> None:
    """Start the boat's daemon (a session of its own, so that cleaning up can end its whole group)."""
    boat.starts.append(time.monotonic())
    with boat.log.open("ab") as log:
        log.write(f"--- {'missiond run --resume' if resume else 'missiond run'}\n".encode())
        log.flush()
        boat.process = await asyncio.create_subprocess_exec(
            *daemon_args(boat, fleet, resume=resume),
            cwd=ROOT,
            stdout=asyncio.subprocess.DEVNULL,
            stderr=log,
            start_new_session=True,
        )


async def sigkill_daemon(boat: Boat) -> None:
    """SIGKILL the daemon alone, as a crash would; then count its children still alive after 30 s."""
    assert boat.process is not None
    children = psutil.Process(boat.process.pid).children(recursive=True)
    boat.process.send_signal(signal.SIGKILL)
    boat.exit_codes.append(await boat.process.wait())
    _, alive = await asyncio.to_thread(psutil.wait_procs, children, 30.0)
    boat.children_left += len(alive)
    for child in alive:  # not the bench's to keep: they would hold the boat's SITL and worker
        child.kill()


def end_everything(fleet: Fleet) -> None:
    """SIGKILL every process group the bench started that is still there (a failed run's cleanup)."""
    processes = [fleet.router, *(b.process for b in fleet.boats)]
    for process in processes:
        if process is not None:
            # the group too: a child the daemon left behind would hold its SITL port
            with contextlib.suppress(ProcessLookupError):
                os.killpg(process.pid, signal.SIGKILL)


# -- what the bench hears ----------------------------------------------------------------------------


async def listen(bus: ZenohBus, fleet: Fleet, prefix: str) -> None:
    """Keep every boat's status, samples, path and pose with their arrival times, until cancelled."""

    async def keep(topic: str, store: Callable[[Heard, float, Any], None]) -> None:
        async for message in bus.subscribe(f"{prefix}/*/{topic}", 65536):
            vehicle = message.key.split("/")[-2]  # <prefix>/<vehicle>/<topic>
            if vehicle in fleet.heard:
                store(fleet.heard[vehicle], time.monotonic(), json.loads(message.payload))

    def status(heard: Heard, now: float, body: Any) -> None:
        heard.statuses.append((now, body))

    def sample(heard: Heard, now: float, body: Any) -> None:
        heard.samples.setdefault(int(body["id"]), now)  # a boat publishes its own samples only

    def path(heard: Heard, now: float, body: Any) -> None:
        heard.paths.append((now, body["waypoints"]))
        plan_m = float((body.get("info") or {}).get("length_m", float("inf")))  # no info: all of it
        heard.plans.append((now, _plan_of(body["waypoints"], plan_m)))

    def pose(heard: Heard, now: float, body: Any) -> None:
        heard.poses.append((now, float(body["x_m"]), float(body["y_m"])))

    async with asyncio.TaskGroup() as group:
        for topic, store in (("status", status), ("samples", sample), ("path", path), ("pose", pose)):
            group.create_task(keep(topic, store))


async def wait_for(
    fleet: Fleet, vehicle: str, predicate: Callable[[dict[str, Any]], bool], timeout_s: float, after: float
) -> float:
    """The wall time of the first status of `vehicle` heard after `after` that matches; TimeoutError."""
    deadline = time.monotonic() + timeout_s
    seen = 0
    while time.monotonic() < deadline:
        statuses = fleet.heard[vehicle].statuses
        for wall, status in statuses[seen:]:
            if wall > after and predicate(status):
                return wall
        seen = len(statuses)
        boat = next(b for b in fleet.boats if b.vehicle_id == vehicle)
        if boat.process is not None and boat.process.returncode is not None:
            raise RuntimeError(f"{vehicle} exited ({boat.process.returncode}) before the status awaited")
        await asyncio.sleep(0.1)
    raise TimeoutError(f"{vehicle}: no status matched in {timeout_s:g} s (last {fleet.last_status(vehicle)})")


def mapping(status: dict[str, Any]) -> bool:
    """A boat mapping: a model learned and the mission under way."""
    return status.get("phase") == "mapping" and int(status.get("gp_updates") or 0) >= 1


# -- the two faults ----------------------------------------------------------------------------------


async def kill_and_resume(fleet: Fleet, kill_at: float) -> None:
    """SIGKILL the second boat at `kill_at` of its mission, `--resume` it; watch the first meanwhile.

    The second boat is down from the SIGKILL to its first status after it (the resumed daemon is up),
    and running again at its first resumed status surveying or mapping. The first boat's statuses in between,
    up to the end of its own mission (it may end by time meanwhile), must all be running, with its
    accepted samples rising and no status gap longer than `STATUS_GAP_GOAL_S`.
    """
    other, victim = fleet.boats
    at_s = kill_at * fleet.mission_s
    await wait_for(fleet, victim.vehicle_id, lambda s: s.get("mission_time_s", 0) >= at_s, START_TIMEOUT_S, 0)
    before = fleet.last_status(victim.vehicle_id)
    killed = time.monotonic()
    await sigkill_daemon(victim)
    await start_boat(victim, fleet, resume=True)
    up = await wait_for(fleet, victim.vehicle_id, lambda s: True, START_TIMEOUT_S, killed)
    up_status = next(s for w, s in fleet.heard[victim.vehicle_id].statuses if w >= up)
    # running again: a resumed daemon maps from its checkpoint before its own first update
    back = await wait_for(
        fleet,
        victim.vehicle_id,
        lambda s: bool(s.get("resumed")) and s.get("phase") in RUNNING,
        START_TIMEOUT_S,
        killed,
    )
    statuses = fleet.heard[other.vehicle_id].statuses
    ends = [w for w, s in statuses if s.get("phase") in RUNNING and w <= up]
    until = min(up, ends[-1]) if ends else up  # the other boat's mission may end by time meanwhile
    window = [(w, s) for w, s in statuses if killed <= w <= until]
    walls = [killed, *(w for w, _ in window), until]
    fleet.steps["kill"] = {
        "victim": victim.vehicle_id,
        "other": other.vehicle_id,
        "mission_s_at_kill": before.get("mission_time_s"),
        "accepted_at_kill": before.get("samples_accepted"),
        "down_wall_s": up - killed,
        "mapping_again_wall_s": back - killed,  # surveying or mapping, resumed
        "resumed_at_mission_s": up_status.get("mission_time_s"),
        "resumed_with_accepted": up_status.get("samples_accepted"),
        "other_watched_wall_s": until - killed,
        "other_phases": sorted({str(s.get("phase")) for _, s in window}),
        "other_accepted": [s.get("samples_accepted") for _, s in window[:1] + window[-1:]],
        "other_mission_s": [s.get("mission_time_s") for _, s in window[:1] + window[-1:]],
        "other_statuses": len(window),
        "other_largest_gap_s": float(np.max(np.diff(walls))),
        "children_left": victim.children_left,
    }
    print(f"kill step: {json.dumps(fleet.steps['kill'])}", flush=True)


def _later(mission_s: float, status: dict[str, Any]) -> bool:
    return float(status.get("mission_time_s") or 0.0) > mission_s


async def restart_router(fleet: Fleet, outage_s: float) -> None:
    """SIGKILL the router while both boats map, start it again after `outage_s`; both must be heard again."""
    assert fleet.router is not None
    for boat in fleet.boats:  # a boat just resumed holds its clock until its worker is up: not in that
        now, last = time.monotonic(), float(fleet.last_status(boat.vehicle_id).get("mission_time_s") or 0)
        with contextlib.suppress(TimeoutError):
            await wait_for(fleet, boat.vehicle_id, partial(_later, last + 1.0), 120.0, now)
    before = {b.vehicle_id: fleet.last_status(b.vehicle_id) for b in fleet.boats}
    fleet.router.send_signal(signal.SIGKILL)
    await fleet.router.wait()
    killed = time.monotonic()
    await asyncio.sleep(outage_s)
    await start_router(fleet)
    restarted = time.monotonic()
    heard: dict[str, Any] = {}
    for boat in fleet.boats:
        vid = boat.vehicle_id
        try:
            wall = await wait_for(fleet, vid, lambda s: s.get("phase") in RUNNING, HEARD_TIMEOUT_S, restarted)
        except (TimeoutError, RuntimeError) as exc:
            heard[vid] = {"error": str(exc)}
            continue
        after = next(s for w, s in fleet.heard[vid].statuses if w >= wall)
        heard[vid] = {
            "heard_after_s": wall - restarted,
            "mission_s": [before[vid].get("mission_time_s"), after.get("mission_time_s")],
            "accepted": [before[vid].get("samples_accepted"), after.get("samples_accepted")],
            "phase": after.get("phase"),
        }
    fleet.steps["router"] = {"outage_wall_s": restarted - killed, "boats": heard}
    print(f"router step: {json.dumps(fleet.steps['router'])}", flush=True)


# -- the run -----------------------------------------------------------------------------------------


async def run(fleet: Fleet, *, kill_at: float | None, outage_s: float | None) -> None:
    """Router, observer, boats; the faults asked for; until both boats have exited."""
    began = time.monotonic()
    prefix = fleet.boats[0].config.fleet.prefix(fleet.boats[0].config.zenoh.key_prefix)
    try:
        await start_router(fleet)
        async with ZenohBus(ZenohOptions(mode="client", listen=[], connect=[fleet.endpoint])) as bus:
            listener = asyncio.create_task(listen(bus, fleet, prefix))
            loads = asyncio.create_task(watch_load(fleet))
            await asyncio.sleep(1.0)  # the subscriptions reach the router before the first boat speaks
            for boat in fleet.boats:
                await start_boat(boat, fleet)
            for boat in fleet.boats:
                await wait_for(fleet, boat.vehicle_id, mapping, START_TIMEOUT_S, 0)
            await step(fleet, "status_cli", status_over_router(fleet))
            if kill_at is not None:
                await step(fleet, "kill", kill_and_resume(fleet, kill_at))
            if outage_s is not None:
                await step(fleet, "router", restart_router(fleet, outage_s))
            for boat in fleet.boats:
                assert boat.process is not None
                code = await asyncio.wait_for(boat.process.wait(), fleet.mission_s + START_TIMEOUT_S)
                boat.exit_codes.append(code)
            listener.cancel()
            loads.cancel()
    finally:
        end_everything(fleet)
        for process in [fleet.router, *(b.process for b in fleet.boats)]:
            if process is not None:
                await process.wait()
    fleet.wall_s = time.monotonic() - began


async def watch_load(fleet: Fleet) -> None:
    """The load average every 5 s, until cancelled."""
    while True:
        fleet.loads.append(os.getloadavg()[0])
        await asyncio.sleep(5.0)


async def step(fleet: Fleet, name: str, work: Coroutine[Any, Any, object]) -> None:
    """Run one step; a step that times out or finds a boat gone is a failed goal, not the end of the run."""
    try:
        result = await work
    except (TimeoutError, RuntimeError, OSError) as exc:
        fleet.errors[name] = f"{type(exc).__name__}: {exc}"
        print(f"{name} step failed: {fleet.errors[name]}", flush=True)
        return
    if result is not None:
        fleet.steps[name] = result


async def status_over_router(fleet: Fleet) -> list[str]:
    """The vehicles `missiond status --connect ROUTER --json` lists (every boat, over the router).

    Asked up to three times: on a loaded machine a boat can miss the command's 3 s deadline once.
    """
    args = [sys.executable, "-m", "missiond", "status", "--connect", fleet.endpoint, "--json"]
    wanted = sorted(b.vehicle_id for b in fleet.boats)
    listed: list[str] = []
    for _ in range(3):
        process = await asyncio.create_subprocess_exec(
            *args, cwd=ROOT, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.DEVNULL
        )
        out, _ = await asyncio.wait_for(process.communicate(), 60.0)
        lines = [json.loads(line) for line in out.decode().splitlines() if line.strip().startswith("{")]
        listed = sorted(str(s.get("vehicle_id")) for s in lines)
        if listed == wanted:
            break
    return listed


# -- what the state dirs say -------------------------------------------------------------------------


@dataclass(frozen=True)
class Learned:
    """One boat's state database: its samples by origin vehicle, which were learned, the plans."""

    by_origin: dict[str, dict[int, tuple[float, float, float]]]
    """(x_m, y_m, value) of every sample the boat holds, by origin vehicle and sample id."""
    learned: dict[str, set[int]]
    """Ids of the samples a checkpoint has learned, by origin vehicle."""
    plans: int


def read_store(boat: Boat) -> Learned:
    """The samples and plans of a boat's `mission.sqlite` (read-only).

    A sample's identity is (`vehicle_id`, `origin_id`): the boat that measured it and its id there; a
    database without them (before fleets) holds this boat's own samples under their own ids.
    """
    db = sqlite3.connect(f"file:{boat.state / 'mission.sqlite'}?mode=ro", uri=True)
    try:
        columns = {row[1] for row in db.execute("PRAGMA table_info(samples)")}
        owner = "vehicle_id" if "vehicle_id" in columns else "''"
        origin = "COALESCE(origin_id, id)" if "origin_id" in columns else "id"
        select = f"SELECT {owner}, {origin}, x_m, y_m, value, batch_id FROM samples"
        by_origin: dict[str, dict[int, tuple[float, float, float]]] = {}
        learned: dict[str, set[int]] = {}
        for vehicle, sid, x, y, value, batch in db.execute(select):
            vehicle = str(vehicle) or boat.vehicle_id  # '': a row from before its owner was recorded
            by_origin.setdefault(vehicle, {})[int(sid)] = (x, y, value)
            if batch is not None:
                learned.setdefault(vehicle, set()).add(int(sid))
        plans = int(db.execute("SELECT COUNT(*) FROM plans").fetchone()[0])
    finally:
        db.close()
    return Learned(by_origin, learned, plans)


def read_status(boat: Boat) -> dict[str, Any]:
    """The boat's final `status.json` ({} when it wrote none)."""
    path = boat.state / "status.json"
    return dict(json.loads(path.read_text())) if path.exists() else {}


def map_agreement(fleet: Fleet) -> tuple[float, float]:
    """(RMSE between the two boats' final `map.npz` means over water cells, the field's sd there)."""
    maps = []
    for boat in fleet.boats:
        with np.load(boat.state / "map.npz") as data:
            maps.append({name: data[name] for name in data.files})
    first, second = maps
    gx, gy = (
        np.meshgrid(first["x_m"], first["y_m"]) if first["x_m"].ndim == 1 else (first["x_m"], first["y_m"])
    )
    truth = build_field(fleet.boats[0].config.field).sample(np.column_stack([gx.ravel(), gy.ravel()]))
    water = first["free"].ravel() & second["free"].ravel() & np.isfinite(truth)
    diff = first["mean"].ravel()[water] - second["mean"].ravel()[water]
    return float(np.sqrt(np.mean(diff**2))), float(np.std(truth[water]))


# -- the goals ---------------------------------------------------------------------------------------


def ended_taking(fleet: Fleet, vehicle: str) -> float:
    """Wall time of the boat's last status still running: every sample heard before it must be learned."""
    running = [wall for wall, s in fleet.heard[vehicle].statuses if s.get("phase") in RUNNING]
    return running[-1] if running else 0.0


def sample_goals(
    fleet: Fleet, stores: dict[str, Learned], finals: dict[str, dict[str, Any]], lines: list[str]
) -> list[Goal]:
    """Each boat learned each boat's samples exactly once: none twice, none lost, none taken for another."""
    goals: list[Goal] = []
    for boat in fleet.boats:
        mine, final = stores[boat.vehicle_id], finals[boat.vehicle_id]
        learned_rows = sum(len(ids) for ids in mine.learned.values())
        goals.append(
            Goal(
                final.get("samples_used") == learned_rows,
                f"{boat.vehicle_id}: samples_used {final.get('samples_used')} = samples its checkpoints"
                f" learned in the state db {learned_rows} (none learned twice)",
            )
        )
        for origin in fleet.boats:
            goals.append(learned_from(fleet, boat, origin, stores))
            goals += counted_from(fleet, boat, origin, finals, lines)
    return goals


def counted_from(
    fleet: Fleet, boat: Boat, origin: Boat, finals: dict[str, dict[str, Any]], lines: list[str]
) -> list[Goal]:
    """The final statuses: `samples_used_by_vehicle[origin]` of `boat` against the origin's own accepted.

    Equal when the origin stopped taking samples before `boat` did (or is `boat`); otherwise `boat`
    ended first and the difference is what the origin accepted after it: shown, not a goal.
    """
    used = finals[boat.vehicle_id].get("samples_used_by_vehicle")
    accepted = finals[origin.vehicle_id].get("samples_accepted_by_vehicle")
    if used is None or accepted is None:
        return []  # a daemon without per-vehicle counts: the state db's check above is all there is
    n_used, n_accepted = int(used.get(origin.vehicle_id, 0)), int(accepted.get(origin.vehicle_id, 0))
    text = (
        f"{boat.vehicle_id}'s samples_used_by_vehicle[{origin.vehicle_id}] {n_used},"
        f" {origin.vehicle_id}'s own samples_accepted {n_accepted}"
    )
    first = ended_taking(fleet, origin.vehicle_id) <= ended_taking(fleet, boat.vehicle_id)
    if origin is boat or first:
        return [Goal(n_used == n_accepted, text)]
    lines.append(f"{text}: {boat.vehicle_id} stopped first (not a goal)")
    return []


def learned_from(fleet: Fleet, boat: Boat, origin: Boat, stores: dict[str, Learned]) -> Goal:
    """Did `boat` learn every sample `origin` accepted while `boat` was still taking samples?"""
    theirs = stores[origin.vehicle_id].by_origin.get(origin.vehicle_id, {})
    held = stores[boat.vehicle_id].by_origin.get(origin.vehicle_id, {})
    learned = stores[boat.vehicle_id].learned.get(origin.vehicle_id, set())
    until = ended_taking(fleet, boat.vehicle_id)
    arrivals = fleet.heard[origin.vehicle_id].samples
    # a sample the bench never heard (the router was down, or its boat was killed) was sent while this
    # boat was running too, unless this boat had stopped: its catch-up must bring it
    due = {sid for sid in theirs if arrivals.get(sid, 0.0) < until} if boat is not origin else set(theirs)
    missing, late = due - learned, set(theirs) - due - learned
    foreign = set(held) - set(theirs)
    changed = sum(1 for sid in set(held) & set(theirs) if not np.allclose(held[sid], theirs[sid]))
    ok = not missing and not foreign and not changed
    return Goal(
        ok,
        f"{boat.vehicle_id} learned {len(learned & set(theirs))} of {origin.vehicle_id}'s"
        f" {len(theirs)} samples: missing {len(missing)} of the {len(due)} due"
        f" ({len(missing - set(held))} never received, the rest held unlearned), {len(late)} accepted"
        f" after it stopped; {len(foreign)} unknown to {origin.vehicle_id}, {changed} with other values",
    )


@dataclass(frozen=True)
class Goal:
    """One verdict and its sentence."""

    ok: bool
    text: str


def separation(fleet: Fleet) -> tuple[float, int, int]:
    """(the closest a plan started clear came to the other boat, plans measured, plans started in its zone).

    The other boat is its position and the rest of its newest route from there, as the planner saw it
    when it planned. The bench knows only when the plan arrived: each of the other boat's poses of the
    `POSE_WINDOW_S` before is a candidate for what the planner saw, and the one the plan kept furthest
    from is taken (at scaled:20 a boat moves 4 m between two poses). A plan that started within
    `fleet.separation_m` of the other boat may not keep it (it only keeps from coming closer): counted apart.
    """
    wanted = fleet.boats[0].config.fleet.separation_m
    closest, measured, in_zone = float("inf"), 0, 0
    for boat, other in itertools.permutations(fleet.boats, 2):
        for wall, waypoints in fleet.heard[boat.vehicle_id].plans:
            since = max((t for t in other.starts if t <= wall), default=0.0)
            gaps = _gaps(waypoints, fleet.heard[other.vehicle_id], wall, since)
            if not gaps:
                continue
            start_m, gap_m = max(gaps, key=lambda g: g[1])
            if start_m < wanted:
                in_zone += 1
                continue
            closest, measured = min(closest, gap_m), measured + 1
    return closest, measured, in_zone


def _plan_of(waypoints: list[list[float]], plan_m: float) -> list[list[float]]:
    """The new plan at the end of a published route: its last `plan_m` metres.

    The route's head is the rest of the old route, planned earlier among where the other boats were
    then; only the new plan was made among them now, and that is what `fleet.separation_m` binds.
    """
    if len(waypoints) < 2:
        return waypoints
    line = LineString(waypoints)
    tail = substring(line, max(line.length - plan_m, 0.0), line.length)
    return [list(xy) for xy in tail.coords] if isinstance(tail, LineString) else waypoints[-1:]


POSE_WINDOW_S = 1.0
"""Wall seconds before a plan's arrival whose poses of the other boat may be what its planner saw."""


def _gaps(waypoints: list[list[float]], other: Heard, wall: float, since: float) -> list[tuple[float, float]]:
    """(start's distance, route's distance) to the other boat, for each candidate of what the planner saw.

    A candidate is one of the other boat's poses of the `POSE_WINDOW_S` before the plan arrived, with
    one of its routes then: the newest heard before the window, or one heard within it (the planner
    saw whichever its own daemon had heard when it planned). Only routes heard since the other daemon's
    last start (`since`) count: a resumed daemon does not drive the route its killed predecessor
    planned. A boat with no pose in the window (down) is no constraint: the daemons drop a boat whose
    liveliness is gone.
    """
    if len(waypoints) < 2:
        return []
    route, start = LineString(waypoints), Point(waypoints[0])
    heard = [(w, wp) for w, wp in other.paths if since <= w <= wall and len(wp) >= 2]
    before = [wp for w, wp in heard if w < wall - POSE_WINDOW_S][-1:]
    theirs = before + [wp for w, wp in heard if w >= wall - POSE_WINDOW_S]
    gaps = []
    for _, x, y in (p for p in other.poses if wall - POSE_WINDOW_S <= p[0] <= wall):
        here = Point(x, y)
        for near in _keep_clear_of(here, theirs) if theirs else [[here]]:
            gaps.append(
                (min(float(start.distance(g)) for g in near), min(float(route.distance(g)) for g in near))
            )
    return gaps


def _keep_clear_of(here: Point, routes: list[list[list[float]]]) -> list[list[Any]]:
    """For each route: the boat at `here` and its route to come as the daemons reckon it (first leg on)."""
    candidates = []
    for waypoints in routes:
        to_come, _ = route_to_come(np.asarray(waypoints, dtype=np.float64), (here.x, here.y), 0)
        candidates.append([here, LineString(to_come) if len(to_come) >= 2 else Point(*to_come[0])])
    return candidates


def goals_of(fleet: Fleet) -> tuple[list[str], list[Goal]]:
    """The table's lines and every goal."""
    finals = {b.vehicle_id: read_status(b) for b in fleet.boats}
    stores = {b.vehicle_id: read_store(b) for b in fleet.boats}
    lines = [
        f"{'boat':<6}{'exits':>10}{'phase':>8}{'mission s':>10}{'accepted':>9}{'used':>7}"
        f"{'own':>6}{'peer':>6}{'dup':>5}{'updates':>8}{'replans':>8}{'plans':>6}{'rmse':>7}{'lag p99':>8}"
    ]
    goals: list[Goal] = []
    for boat in fleet.boats:
        s, store = finals[boat.vehicle_id], stores[boat.vehicle_id]
        own = len(store.learned.get(boat.vehicle_id, set()))
        peer = sum(len(ids) for v, ids in store.learned.items() if v != boat.vehicle_id)
        lines.append(
            f"{boat.vehicle_id:<6}{','.join(map(str, boat.exit_codes)):>10}{s.get('phase', '-'):>8}"
            f"{s.get('mission_time_s') or 0:>10.0f}{s.get('samples_accepted', 0):>9}"
            f"{s.get('samples_used', 0):>7}{own:>6}{peer:>6}{s.get('fleet_duplicates', 0):>5}"
            f"{s.get('gp_updates', 0):>8}"
            f"{s.get('replans', 0):>8}{store.plans:>6}{s.get('rmse') or float('nan'):>7.3f}"
            f"{s.get('loop_lag_p99_ms') or float('nan'):>8.1f}"
        )
        goals.append(
            Goal(
                s.get("phase") == "done" and boat.exit_codes[-1:] == [0],
                f"{boat.vehicle_id} done, exit 0: {s.get('phase')} {s.get('reason') or ''}".rstrip(),
            )
        )
    for boat in fleet.boats:
        s = finals[boat.vehicle_id]
        counters = {k[len("fleet_") :]: s.get(k) for k in FLEET_SAMPLE_COUNTERS if k in s}
        if counters:
            lines.append(f"{boat.vehicle_id}: " + ", ".join(f"{k} {v}" for k, v in counters.items()))
    goals += sample_goals(fleet, stores, finals, lines)
    goals += map_goals(fleet, lines)
    goals += separation_goals(fleet, lines)
    goals += step_goals(fleet, lines)
    return lines, goals


def map_goals(fleet: Fleet, lines: list[str]) -> list[Goal]:
    """The two final maps agree."""
    try:
        rmse, sd = map_agreement(fleet)
    except (OSError, KeyError, ValueError) as exc:
        return [Goal(False, f"the final maps agree: not measured ({exc})")]
    lines.append(f"final maps: RMSE between them {rmse:.3f}, field sd {sd:.3f} ({rmse / sd:.3f} sd)")
    return [
        Goal(
            rmse / sd < MAP_AGREEMENT_GOAL,
            f"the final maps agree: RMSE between them {rmse / sd:.3f} sd (< {MAP_AGREEMENT_GOAL})",
        )
    ]


def separation_goals(fleet: Fleet, lines: list[str]) -> list[Goal]:
    """Every plan kept `fleet.separation_m` from the other boat: as the bench saw it, as each boat says."""
    closest, plans, in_zone = separation(fleet)
    wanted = fleet.boats[0].config.fleet.separation_m
    poses = sum(len(fleet.heard[b.vehicle_id].poses) for b in fleet.boats)
    lines.append(
        f"plans heard that started clear of the other boat: {plans} ({in_zone} started within"
        f" {wanted:g} m); the closest one came {closest:.1f} m (fleet.separation_m {wanted:g});"
        f" the boats' closest poses {closest_poses(fleet):.1f} m ({poses} poses)"
    )
    goals = [
        Goal(
            plans > 0 and closest >= wanted,
            f"plans kept {wanted:g} m from the other boat (the bench's view): {closest:.1f} m",
        )
    ]
    for boat in fleet.boats:
        s = read_status(boat)
        if "fleet_min_route_separation_m" not in s:
            continue  # a daemon before fleet routes
        own = s.get("fleet_min_route_separation_m")
        lines.append(
            f"{boat.vehicle_id}: fleet_plans_among_peers {s.get('fleet_plans_among_peers')},"
            f" fleet_min_route_separation_m {own}, fleet_starts_in_zone {s.get('fleet_starts_in_zone')},"
            f" fleet_peers_dropped {s.get('fleet_peers_dropped')}, fleet_rejected {s.get('fleet_rejected')}"
        )
        among = int(s.get("fleet_plans_among_peers") or 0)
        goals.append(
            Goal(
                own is not None and own >= wanted and among > 0,
                f"{boat.vehicle_id}'s plans among the other boat kept {wanted:g} m (its own figure): {own}",
            )
        )
    return goals


def _rounded(values: list[float | None]) -> list[int | None]:
    return [None if v is None else round(v) for v in values]


def closest_poses(fleet: Fleet) -> float:
    """The closest the two boats came (their poses heard within 0.5 s of each other)."""
    first, second = (fleet.heard[b.vehicle_id].poses for b in fleet.boats)
    if not first or not second:
        return float("nan")
    times = np.array([w for w, _, _ in second])
    xy = np.array([(x, y) for _, x, y in second])
    closest = float("inf")
    for wall, x, y in first:
        i = int(np.clip(np.searchsorted(times, wall), 1, len(times) - 1))
        j = i if abs(times[i] - wall) < abs(times[i - 1] - wall) else i - 1
        if abs(times[j] - wall) < 0.5:
            closest = min(closest, float(np.hypot(*(xy[j] - (x, y)))))
    return closest


def step_goals(fleet: Fleet, lines: list[str]) -> list[Goal]:
    """The other boat went on while one was down; both were heard again after the router's restart."""
    goals = [Goal(False, f"step {name}: {error}") for name, error in fleet.errors.items()]
    names = [b.vehicle_id for b in fleet.boats]
    got = fleet.steps.get("status_cli", [])
    goals.append(Goal(got == sorted(names), f"`missiond status --connect ROUTER` lists every boat: {got}"))
    kill = fleet.steps.get("kill")
    if kill is not None:
        lines.append(
            f"SIGKILL of {kill['victim']} at mission {kill['mission_s_at_kill']:.0f} s"
            f" ({kill['accepted_at_kill']} accepted): up again after {kill['down_wall_s']:.1f} wall s"
            f" (resumed at mission {kill['resumed_at_mission_s']:.0f} s, {kill['resumed_with_accepted']}"
            f" accepted), running after {kill['mapping_again_wall_s']:.1f} s; {kill['other']} over"
            f" {kill['other_watched_wall_s']:.1f} s of that: phases {kill['other_phases']}, accepted"
            f" {kill['other_accepted']}, mission {_rounded(kill['other_mission_s'])} s, largest status"
            f" gap {kill['other_largest_gap_s']:.1f} s"
        )
        accepted = [a for a in kill["other_accepted"] if a is not None]
        went_on = (
            set(kill["other_phases"]) <= set(RUNNING)
            and len(accepted) == 2
            and accepted[1] > accepted[0]
            and kill["other_largest_gap_s"] < STATUS_GAP_GOAL_S
        )
        goals.append(Goal(went_on, f"{kill['other']} went on while {kill['victim']} was down"))
        goals.append(
            Goal(kill["children_left"] == 0, f"children left by the SIGKILL: {kill['children_left']}")
        )
    router = fleet.steps.get("router")
    if router is not None:
        for vid, seen in router["boats"].items():
            if "error" in seen:
                lines.append(f"router restart: {vid} {seen['error']}")
                goals.append(Goal(False, f"{vid} heard again after the router's restart"))
                continue
            lines.append(
                f"router down {router['outage_wall_s']:.1f} wall s: {vid} heard {seen['heard_after_s']:.1f} s"
                f" after its restart, mission {_rounded(seen['mission_s'])} s, accepted {seen['accepted']}"
            )
            (t0, t1), (n0, n1) = seen["mission_s"], seen["accepted"]
            on = seen["phase"] in RUNNING and t1 > (t0 or 0.0) and n1 > (n0 or 0)
            goals.append(Goal(on, f"{vid} went on through the router's restart and was heard again"))
    return goals


# -- the report --------------------------------------------------------------------------------------


HISTORY_HEADING = "## Earlier runs"
"""The page's hand-written record from this heading on is kept as it is when the script rewrites it."""


def _history() -> str:
    """The report's section from `HISTORY_HEADING` on, or nothing."""
    text = REPORT.read_text() if REPORT.exists() else ""
    at = text.find(f"\n{HISTORY_HEADING}")
    return text[at:] if at >= 0 else ""


def write(fleet: Fleet, lines: list[str], goals: list[Goal], argv: Sequence[str]) -> None:
    """docs/benchmarks/fleet-daemons.md: how to run it, the table, the goals."""
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=False
    ).stdout.strip()
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    body = "\n".join(lines)
    verdicts = "\n".join(f"- {'PASS' if g.ok else 'FAIL'}: {g.text}" for g in goals)
    REPORT.write_text(
        f"""# A fleet of real daemons (`benchmarks/bench_fleet.py`)

Two boats, each a real `missiond run` with its own SITL, ground-station port and state dir, both zenoh
clients of one `missiond router` on loopback, sharing samples and routes (`configs/fleet-usv1.toml`,
`configs/fleet-usv2.toml`). Run it with:

```sh
.venv/bin/python benchmarks/bench_fleet.py   # a few minutes; exits 1 when a goal fails
```

## What it does

The bench is a third zenoh client of the router and keeps every boat's `status`, `samples`, `path` and
`pose` with their wall time of arrival. Once both boats map, it asks `missiond status --connect ROUTER`
for every boat; SIGKILLs the second boat's daemon (alone: its children die with it) and starts
`missiond run --resume` on its state dir at once, watching the first boat meanwhile; then SIGKILLs the
router, starts it again on the same port after the outage and waits to hear both boats again. At the
end it reads each state dir (`status.json`, `mission.sqlite`, `map.npz`).

- *Learned exactly once*: a boat's `samples_used` equals the rows its checkpoints marked learned in its
  database (none twice), and for each origin boat, every sample the origin accepted while this boat
  still took samples is learned, with the origin's own position and value (none lost, none confused
  with another). A boat that ended first cannot learn the other's later samples: those are counted.
- *Maps agree*: RMSE between the two `map.npz` means over water, against the field's sd there
  (goal < {MAP_AGREEMENT_GOAL}).
- *Separation*: each published plan against the other boat's positions (the poses of the second
  before it arrived) and the rest of its newest route from there (goal: at least `fleet.separation_m`;
  a plan that started within it only keeps from coming closer and is counted apart), beside each
  daemon's own `fleet_min_route_separation_m`.
- *The other boat goes on*: from the SIGKILL to the resumed daemon's first status (up to the end of
  its own mission), the first boat's statuses are all surveying or mapping, its accepted count rises
  and no two statuses are more than {STATUS_GAP_GOAL_S:g} s apart. *Through the router's restart*:
  each boat is heard again with its mission time and accepted count past those before the outage.

Two things the figures depend on. The boats start (imports, GP worker, SITL) at their own pace, and
a resumed boat's clock stands still while it is down, so the boats end at different wall times; a
boat stops taking the other's samples when it stops (docs/fleet.md), so the one that ends first
lacks the other's last samples: they are counted ("accepted after it stopped"), not required, and
the maps' agreement pays for them. And every boat learns both boats' samples: twice the GP work of
a boat alone, at `scaled:20`, on a machine shared with other sessions; a worker that falls behind
ends `stopped` with a backlog (`mission.drain_timeout_s`), and its map, the agreement and the
exactly-once goals fail with it. The load average during the run is in the table. (A 3600 s mission
at load 12-30, commit 383c1a1, ended both boats `stopped` with 9,860 and 12,937 accepted samples not
learned within the drain; every other goal passed. The default is 1800 s: 90 wall seconds of each
boat's mission, with the SIGKILL at 15 % and the router's outage after the resume.)

## Results (commit {commit}, `{" ".join(argv) or "defaults"}`, load average at the end {load})

Mission {fleet.mission_s:.0f} s at `{fleet.clock}`, wall {fleet.wall_s:.0f} s, load average
{min(fleet.loads, default=float("nan")):.1f}-{max(fleet.loads, default=float("nan")):.1f} during the run.

```text
{body}
```

{verdicts}
{_history()}"""
    )


def dump_heard(fleet: Fleet, path: Path) -> None:
    """What the bench heard, for a look after the run: statuses (the main counters), plans, step figures."""
    keep = ("phase", "mission_time_s", "samples_accepted", "samples_used", "gp_updates", "resumed")
    heard = {
        vid: {
            "statuses": [[wall, {k: s.get(k) for k in keep}] for wall, s in h.statuses],
            "paths": h.paths,
            "samples": h.samples,
            "poses": h.poses,
        }
        for vid, h in fleet.heard.items()
    }
    path.write_text(json.dumps({"steps": fleet.steps, "errors": fleet.errors, "heard": heard}))


def main(argv: Sequence[str] | None = None) -> int:
    """Run the fleet, print the table and the goals, write the report; 1 when a goal fails."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--mission-s", type=float, default=1800.0, help="mission time of each boat, s")
    parser.add_argument("--clock", default="scaled:20")
    parser.add_argument("--kill-at", type=float, default=0.15, help="fraction of the mission: SIGKILL")
    parser.add_argument("--no-kill", action="store_true")
    parser.add_argument("--outage-s", type=float, default=5.0, help="wall seconds the router is down")
    parser.add_argument("--no-router-restart", action="store_true")
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/ alone")
    args = parser.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="bench-fleet-"))
    boats = [
        Boat(
            (config := load_config(ROOT / path, environ={})).mission.vehicle_id,
            path,
            config,
            tmp / config.mission.vehicle_id,
            tmp / f"{config.mission.vehicle_id}.log",
        )
        for path in CONFIGS
    ]
    fleet = Fleet(f"tcp/127.0.0.1:{free_tcp_port()}", args.mission_s, args.clock, boats)
    fleet.heard = {b.vehicle_id: Heard() for b in boats}
    print(f"state dirs and logs in {tmp}", flush=True)
    try:
        asyncio.run(
            run(
                fleet,
                kill_at=None if args.no_kill else args.kill_at,
                outage_s=None if args.no_router_restart else args.outage_s,
            )
        )
    except (TimeoutError, RuntimeError, OSError) as exc:  # no boat to measure: say why, show the logs
        print(f"the fleet did not run: {type(exc).__name__}: {exc}")
        for boat in boats:
            tail = boat.log.read_text(errors="replace").splitlines()[-15:] if boat.log.exists() else []
            print(f"--- {boat.log}\n" + "\n".join(tail))
        return 1
    dump_heard(fleet, tmp / "heard.json")
    lines, goals = goals_of(fleet)
    lines.append(
        f"wall {fleet.wall_s:.0f} s; load average {min(fleet.loads, default=float('nan')):.1f}"
        f"-{max(fleet.loads, default=float('nan')):.1f} during the run"
    )
    print("\n".join(lines))
    print("\nGoals:")
    for goal in goals:
        print(f"  {'PASS' if goal.ok else 'FAIL'}  {goal.text}")
    if not args.no_write:
        write(fleet, lines, goals, sys.argv[1:] if argv is None else list(argv))
    return 0 if all(g.ok for g in goals) else 1


if __name__ == "__main__":
    threading.current_thread().name = "bench"
    sys.exit(main())
