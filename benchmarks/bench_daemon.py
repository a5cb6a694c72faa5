"""The mission daemon under load: one default mission (scaled:20) and the Swan mission (scaled:50).

Each run is a real `missiond run` process; this script is the second process. While the worker trains
it queries `map` at res 100 every 50 ms (latency p50/p99), on the default run it puts readings on the
`sensor` key at 5, 50 and 500 Hz for 3 s each (accepted, dropped, deepest queue) and kills the GP worker
once (restart time, from the daemon's own status). At the end it reads the saved status: event-loop lag
p50/p99, missed replan deadlines, batches and updates, mission time / wall time.

Goals: loop lag p99 < 50 ms, map query p99 < 50 ms, 500 Hz ingested with nothing dropped, no
missed deadline at scaled:20, and the 2000 s Swan mission at scaled:50 with every 10 s batch learned on
its own (one update per batch, none failed) and no missed deadline. Exit 1 when a goal fails.

The `bigmap` case (`--only bigmap`) is the default mission (2400 s at scaled:20) asked for the largest
grids the `map` key takes while it runs: `map?res=1000;format=json`, then `format=npz`, in turn, each
awaited (the map renderer's process answers them on its own zenoh session at the idle CPU priority,
bounded by `zenoh.map_*`, each predicted on at most 200 x 200 nodes and interpolated). The table says
where each grid was predicted; the end prints the load average and the status's `map_renderer`.
Goals: every query answered by one reply (a grid, or a reply_err naming its `zenoh.map_*` bound; at
most two without one, at the renderer's handovers), loop lag p99 < 50 ms and no missed replan deadline.

The `planners` case (`--only planners [--seeds N]`) is issue 19's real-daemon check: the Swan mission
at scaled:50 flown with ours (`planner.kind = "rrtstar"`) and with the fitted lawnmower, seeds 0..N-1
(every generator of the mission set to the seed), each a real `missiond run`; the table gives each
run's final RMSE (status.json) and the ratio. Goal: ours' mean final RMSE below the lawnmower's: what
the daemon gives up to keep up at a fast clock must not undo the planner's advantage.

With `--cpu-hogs N` the Swan mission runs beside N CPU-bound processes (a busy loop each, started before
the daemon, killed after it): issue 21's loaded machine. Its goals are then the ones a loaded machine
must still meet: the mission ends `done`, exit 0, with every accepted sample learned within the drain;
the table's `merged` column shows how many updates learned a backlog at once. The quiet-machine goals
(each 10 s batch learned on its own, no missed deadline, lag) are printed as INFO for that run.

With `--viewer` the daemon also serves its live Foxglove view and this process subscribes to every
channel for the whole mission (messages and bytes received, the recorder's drops): the same goals hold.

    .venv/bin/python benchmarks/bench_daemon.py [--only CASE] [--viewer] [--cpu-hogs N] [--seeds N]
"""

from __future__ import annotations

import argparse
import asyncio
import io
import json
import os
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from missiond.bus import VehicleKeys, ZenohBus, ZenohOptions
from missiond.bus.zenoh_bus import Reply
from missiond.config import load_config
from missiond.field import build_field
from missiond.ports import free_tcp_port, free_udp_port

ROOT = Path(__file__).resolve().parents[1]
KEYS = VehicleKeys("missiond", "usv1")
RATES_HZ = (5, 50, 500)
BURST_S = 3.0


@dataclass
class Run:
    """What one mission measured."""

    name: str
    config: str
    clock: str
    duration_s: float
    map_ms: list[float] = field(default_factory=list)
    map_errors: int = 0
    ingest: list[tuple[int, int, int, int, int]] = field(default_factory=list)
    """(rate Hz, sent, accepted, dropped, deepest queue)."""
    restart_s: float = float("nan")
    status: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0
    exit_code: int = -1
    viewer: bool = False
    """Serve the live view, with a client subscribed to every channel."""
    live: dict[str, list[int]] = field(default_factory=dict)
    """Live-view messages and bytes received, by topic."""
    big_maps: list[tuple[str, bool, float, int, str]] = field(default_factory=list)
    """(format, ok, seconds, bytes, reply_err text, or for a grid where it was predicted) of each
    res-1000 `map` query (the bigmap case)."""
    cpu_hogs: int = 0
    """CPU-bound processes run beside the daemon (a loaded machine)."""
    load_avg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """The 1, 5 and 15 minute load averages at the mission's end."""
    settings: dict[str, Any] = field(default_factory=dict)
    """Config overrides of this run (`--set KEY=VALUE`), beside the bench's own."""
    load_at_start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """The same when the daemon was started."""


async def _wait_status(
    statuses: list[dict[str, Any]], predicate: Callable[[dict[str, Any]], Any], timeout_s: float
) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for status in reversed(statuses):
            if predicate(status):
                return dict(status)
        await asyncio.sleep(0.05)
    raise TimeoutError(f"no status matched in {timeout_s} s (last: {statuses[-1] if statuses else None})")


async def _query_map(bus: ZenohBus, run: Run, stop: asyncio.Event) -> None:
    while not stop.is_set():
        began = time.perf_counter()
        replies = await bus.query(KEYS.map + "?res=100;layer=all", timeout_s=2.0)
        if replies and replies[0].ok:
            run.map_ms.append((time.perf_counter() - began) * 1e3)
        else:
            run.map_errors += 1
        await asyncio.sleep(0.05)


def _put_readings(bus: ZenohBus, rate_hz: int, seconds: float) -> int:
    """Readings on `sensor` at `rate_hz` (paced by deadlines, from a thread): an external driver
    measuring the default mission's own field along a line across it."""
    field = build_field(load_config(ROOT / "configs" / "default.toml").field)
    count = int(rate_hz * seconds) + 1
    line = np.column_stack([np.linspace(10.0, 90.0, count), np.full(count, 15.0 + rate_hz / 20.0)])
    values = field.sample(line)
    period = 1.0 / rate_hz
    sent = 0
    began = time.monotonic()
    while (now := time.monotonic()) - began < seconds and sent < count:
        (x, y), value = line[sent], float(values[sent])
        body = {"t_s": time.time(), "value": value, "x_m": x, "y_m": y, "source": f"bench{rate_hz}"}
        bus.put(KEYS.sensor, json.dumps(body).encode())
        sent += 1
        time.sleep(max(0.0, began + sent * period - now - (time.monotonic() - now)))
    return sent


async def _watch_live(address: str, run: Run) -> None:
    """A Foxglove WebSocket client subscribed to every channel the daemon advertises, until it closes."""
    import websockets  # the live view's test client (a dev dependency)
    from websockets.typing import Subprotocol

    topics: dict[int, str] = {}  # by subscription id
    subscribed: set[int] = set()  # channel ids
    offered = [Subprotocol("foxglove.sdk.v1"), Subprotocol("foxglove.websocket.v1")]
    try:
        async with websockets.connect(f"ws://{address}", subprotocols=offered, max_size=None) as ws:
            async for frame in ws:
                if isinstance(frame, str):
                    message = json.loads(frame)
                    if message.get("op") == "advertise":
                        new = [c for c in message["channels"] if c["id"] not in subscribed]
                        ids = range(len(topics) + 1, len(topics) + 1 + len(new))
                        subscribed.update(c["id"] for c in new)
                        topics |= {i: c["topic"] for i, c in zip(ids, new, strict=True)}
                        subscriptions = [
                            {"id": i, "channelId": c["id"]} for i, c in zip(ids, new, strict=True)
                        ]
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
                elif frame[0] == 1:  # message data: subscription id, log time, payload
                    counts = run.live.setdefault(
                        topics.get(int.from_bytes(frame[1:5], "little"), "?"), [0, 0]
                    )
                    counts[0] += 1
                    counts[1] += len(frame) - 13
    except (OSError, websockets.ConnectionClosed):
        pass  # the mission is over: the server closed


async def _ingest(bus: ZenohBus, statuses: list[dict[str, Any]], run: Run) -> None:
    for rate in RATES_HZ:
        before = statuses[-1]
        sent = await asyncio.to_thread(_put_readings, bus, rate, BURST_S)
        await asyncio.sleep(1.5)  # the next 1 Hz status has counted them
        after = statuses[-1]
        accepted = after["samples_by_source"].get(f"zenoh:bench{rate}", 0)
        dropped = after["sensor_dropped"] - before["sensor_dropped"]
        run.ingest.append((rate, sent, accepted, dropped, after["sensor_queue_max"]))


BIG_MAP_WAIT_S = 120.0
"""Longer than the daemon's zenoh.map_timeout_s (60 s): it answers or refuses before this."""


def _zenoh_timeout(reply: Reply) -> bool:
    """Zenoh's own error reply when a queryable that got the query never ended it (not an answer)."""
    return not reply.ok and reply.payload == b"Timeout"


async def _query_big_maps(bus: ZenohBus, run: Run, stop: asyncio.Event) -> None:
    """`map?res=1000` as JSON, then as npz, in turn, each awaited, until the mission ends."""
    formats = ("json", "npz")
    while not stop.is_set():
        fmt = formats[len(run.big_maps) % 2]
        began = time.perf_counter()
        replies = await bus.query(KEYS.map + f"?res=1000;format={fmt}", timeout_s=BIG_MAP_WAIT_S)
        seconds = time.perf_counter() - began
        timed_out = any(_zenoh_timeout(r) for r in replies)
        if timed_out:  # zenoh's own: a session gone mid-query (zenoh#2454)
            run.big_maps.append((fmt, False, seconds, 0, "zenoh timeout"))
            replies = [r for r in replies if not _zenoh_timeout(r)]
        if not replies:  # the instant of a handover to or from the renderer's session; or the end
            if not timed_out:
                run.big_maps.append((fmt, False, seconds, 0, "no reply"))
            if [entry[4] for entry in run.big_maps[-3:]] == ["no reply"] * 3:
                del run.big_maps[-3:]  # the daemon is gone: these were asked after the mission
                break
            await asyncio.sleep(0.5)
            continue
        reply = replies[0]
        text = _predicted_on(reply.payload, fmt) if reply.ok else reply.payload.decode(errors="replace")
        if len(replies) > 1:  # the daemon and the renderer both answered: the handover is broken
            text = f"{len(replies)} replies: " + "; ".join(
                r.payload[:40].decode(errors="replace") for r in replies
            )
        run.big_maps.append(
            (fmt, reply.ok and len(replies) == 1, seconds, len(reply.payload) if reply.ok else 0, text)
        )
        if "the daemon is stopping" in text:
            break
        await asyncio.sleep(0.5)


def _predicted_on(payload: bytes, fmt: str) -> str:
    """Where a grid was predicted, from its `prediction` metadata (the JSON's last key: no full parse)."""
    try:
        if fmt == "npz":
            with np.load(io.BytesIO(payload), allow_pickle=False) as grid:
                meta = json.loads(str(grid["prediction"]))
        else:
            start = payload.rindex(b'"prediction": ') + len(b'"prediction": ')
            meta = json.loads(payload[start:-1])
    except (ValueError, KeyError) as exc:
        return f"no prediction metadata ({type(exc).__name__})"
    if meta.get("method") != "cubic":
        return f"predicted: {meta.get('method')}"
    nx, ny = meta["nodes"]
    return (
        f"predicted on {nx} x {ny} nodes, {meta['spacing_m'][0]:.2f} m apart (scale {meta['scale_m']:.2f} m)"
    )


def _report_big_maps(run: Run) -> list[tuple[bool, str]]:
    """The bigmap case's table and goals."""
    s = run.status
    lag99, lag_max = s.get("loop_lag_p99_ms") or float("nan"), s.get("loop_lag_max_ms") or float("nan")
    print(f"\nres-1000 map queries during the default mission at scaled:20 ({s['mission_time_s']:.0f} s)")
    print(f"{'format':>7}{'ok':>5}{'seconds':>9}{'MB':>8}  reply_err")
    for fmt, ok, seconds, size, text in run.big_maps:
        print(f"{fmt:>7}{'yes' if ok else 'no':>5}{seconds:>9.1f}{size / 1e6:>8.1f}  {text[:90]}")
    print(
        f"loop lag p50 / p99 / max {s.get('loop_lag_p50_ms') or float('nan'):.1f} / {lag99:.1f} /"
        f" {lag_max:.1f} ms, missed replan deadlines {s['missed_replan_deadlines']},"
        f" GP updates {s['gp_updates']}, wall {run.wall_s:.0f} s"
    )
    start, end = run.load_at_start, run.load_avg
    print(
        f"load average (1/5/15 min) at the start {start[0]:.1f}/{start[1]:.1f}/{start[2]:.1f}, at the end"
        f" {end[0]:.1f}/{end[1]:.1f}/{end[2]:.1f}"
    )
    print(f"map_renderer: {json.dumps(s.get('map_renderer'))}")
    # A query in the instant of a handover may get no reply (at most one a renderer start or end), or
    # zenoh's own timeout besides the daemon's answer when the renderer's session ended under it.
    answered = [entry for entry in run.big_maps if entry[4] not in ("no reply", "zenoh timeout")]
    # Each refusal names its zenoh.map_* bound; the last one says the daemon is stopping.
    bounded = all(
        ok or "zenoh.map_" in text or "the daemon is stopping" in text for _, ok, _, _, text in answered
    )
    unanswered = len(run.big_maps) - len(answered)
    formats = {fmt for fmt, *_ in run.big_maps}
    return [
        (run.exit_code == 0 and s["phase"] == "done", "bigmap: mission done, exit 0"),
        (
            bool(answered) and bounded and formats == {"json", "npz"} and unanswered <= 2,
            f"bigmap: every res-1000 query answered once (a grid or a zenoh.map_* reply_err):"
            f" {sum(ok for _, ok, *_ in run.big_maps)} grids of {len(run.big_maps)},"
            f" {unanswered} without a reply or with zenoh's timeout (handovers)",
        ),
        (lag99 < 50.0, f"bigmap: loop lag p99 < 50 ms: {lag99:.1f}"),
        (s["missed_replan_deadlines"] == 0, f"bigmap: no missed deadline: {s['missed_replan_deadlines']}"),
    ]


async def _mission(run: Run, *, probe: bool) -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    state = Path(tempfile.mkdtemp(prefix=f"bench-daemon-{run.name}-"))
    settings = {
        "mission.state_dir": str(state),
        "mission.duration_s": run.duration_s,
        "clock.mode": run.clock,
        "zenoh.listen": [endpoint],
        "gcs.url": f"udpout:127.0.0.1:{free_udp_port()}",
        "logging.level": "WARNING",
        **({"viewer.enabled": True, "viewer.port": 0} if run.viewer else {}),
        **run.settings,
    }
    args = [sys.executable, "-m", "missiond", "run", run.config]
    for key, value in settings.items():
        args += ["--set", f"{key}={json.dumps(value)}"]
    hogs = [
        await asyncio.create_subprocess_exec(sys.executable, "-c", "while True: pass")
        for _ in range(run.cpu_hogs)
    ]
    began = time.monotonic()
    run.load_at_start = os.getloadavg()
    process = await asyncio.create_subprocess_exec(*args, cwd=ROOT, stdout=asyncio.subprocess.DEVNULL)
    statuses: list[dict[str, Any]] = []
    try:
        async with ZenohBus(ZenohOptions(listen=[], connect=[endpoint])) as bus:

            async def watch() -> None:
                async for message in bus.subscribe(KEYS.status, 1024):
                    statuses.append(json.loads(message.payload))

            watcher = asyncio.create_task(watch())
            if run.viewer:
                up = await _wait_status(statuses, lambda s: (s.get("recording") or {}).get("viewer"), 120)
                live = asyncio.create_task(_watch_live(up["recording"]["viewer"], run))
            await _wait_status(statuses, lambda s: s["gp_updates"] >= 1, 300)  # slow imports under load
            stop = asyncio.Event()
            queries = _query_big_maps if run.name == "bigmap" else _query_map
            querying = asyncio.create_task(queries(bus, run, stop))
            if probe:
                await _ingest(bus, statuses, run)
                pid = statuses[-1]["worker_pid"]
                os.kill(pid, signal.SIGKILL)
                restarted = await _wait_status(
                    statuses, lambda s: s["worker_pid"] != pid and s["worker_restart_seconds"], 120
                )
                run.restart_s = float(restarted["worker_restart_seconds"])
            run.exit_code = await asyncio.wait_for(process.wait(), run.duration_s + 600)
            stop.set()
            await querying
            watcher.cancel()
            if run.viewer:
                await asyncio.wait_for(live, 30.0)
    finally:
        run.load_avg = os.getloadavg()
        for child in (process, *hogs):
            if child.returncode is None:
                child.kill()
                await child.wait()
    run.wall_s = time.monotonic() - began
    run.status = json.loads((state / "status.json").read_text())


PLANNER_SEED_KEYS = ("planner.seed", "sitl.seed", "vessel.seed", "sensor.seed", "gp.seed")
"""Every generator of a mission, set to the run's seed: each seed is another boat on the same river."""


async def _planners(seeds: int) -> list[tuple[bool, str]]:
    """The Swan mission at scaled:50 with ours and with the lawnmower, seed by seed: the final RMSE."""
    rmse: dict[tuple[str, int], float] = {}
    missed: dict[tuple[str, int], int] = {}
    for seed in range(seeds):
        for kind in ("rrtstar", "lawnmower"):
            settings = {"planner.kind": kind, **dict.fromkeys(PLANNER_SEED_KEYS, seed)}
            run = Run(f"swan-{kind}-s{seed}", "configs/swan.toml", "scaled:50", 2000.0, settings=settings)
            await _mission(run, probe=False)
            rmse[kind, seed] = float(run.status.get("rmse", float("nan")))
            missed[kind, seed] = int(run.status["missed_replan_deadlines"])
            print(
                f"{run.name}: exit {run.exit_code}, phase {run.status['phase']}, RMSE {rmse[kind, seed]:.3f}"
            )
    print("\nSwan at scaled:50, real daemons: final RMSE (status.json `rmse`)")
    print(f"{'seed':>4} {'ours':>7} {'lawnmower':>10} {'ratio':>6} {'missed (ours, lawnmower)':>26}")
    ratios = []
    for seed in range(seeds):
        ours, mower = rmse["rrtstar", seed], rmse["lawnmower", seed]
        ratios.append(ours / mower)
        counts = f"{missed['rrtstar', seed]}, {missed['lawnmower', seed]}"
        print(f"{seed:>4} {ours:>7.3f} {mower:>10.3f} {ratios[-1]:>6.3f} {counts:>26}")
    mean_ours = float(np.mean([rmse["rrtstar", s] for s in range(seeds)]))
    mean_mower = float(np.mean([rmse["lawnmower", s] for s in range(seeds)]))
    ratio = f"ratio {np.mean(ratios):.3f} ± {np.std(ratios):.3f}"
    goal = (
        mean_ours < mean_mower,
        f"planners: ours maps better than the lawnmower: mean {mean_ours:.3f} against {mean_mower:.3f} m "
        f"({ratio}, {seeds} seeds)",
    )
    print(f"  {'PASS' if goal[0] else 'FAIL'}  {goal[1]}")
    return [goal]


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def _report(runs: list[Run]) -> list[tuple[bool, str]]:
    print(
        f"{'mission':<10}{'clock':>10}{'mission s':>10}{'wall s':>8}{'x real':>7}{'lag p50':>9}{'lag p99':>9}"
        f"{'map p50':>9}{'map p99':>9}{'queries':>8}{'batches':>8}{'updates':>8}{'failed':>7}{'missed':>7}"
        f"{'merged':>10}"
    )
    print("-" * 139)
    goals: list[tuple[bool | None, str]] = []
    for run in runs:
        s = run.status
        lag50, lag99 = s.get("loop_lag_p50_ms") or float("nan"), s.get("loop_lag_p99_ms") or float("nan")
        map50, map99 = _pct(run.map_ms, 50), _pct(run.map_ms, 99)
        print(
            f"{run.name:<10}{run.clock:>10}{s['mission_time_s']:>10.0f}{run.wall_s:>8.1f}"
            f"{s['mission_time_s'] / run.wall_s:>7.1f}{lag50:>9.1f}{lag99:>9.1f}{map50:>9.1f}{map99:>9.1f}"
            f"{len(run.map_ms):>8}{s['gp_batches']:>8}{s['gp_updates']:>8}{s['gp_updates_failed']:>7}"
            f"{s['missed_replan_deadlines']:>7}"
            # updates that learned a backlog at once / the batches they learned (the worker was behind)
            f"{s.get('worker_merged_updates', 0):>5}/{s.get('worker_batches_merged', 0):<4}"
        )
        goals.append((run.exit_code == 0 and s["phase"] == "done", f"{run.name}: mission done, exit 0"))
        quiet = _quiet_goal(run)
        goals.append(quiet(lag99 < 50.0, f"{run.name}: loop lag p99 < 50 ms: {lag99:.1f}"))
        goals.append(quiet(map99 < 50.0, f"{run.name}: map query p99 (res 100) < 50 ms: {map99:.1f}"))
        goals.append(
            (s["samples_used"] == s["samples_accepted"], f"{run.name}: every accepted sample learned")
        )
    for run in runs:
        if run.ingest:
            print(f"\nsensor ingestion on `{KEYS.sensor}` ({run.name}, {BURST_S:g} s a rate)")
            print(f"{'rate Hz':>8}{'sent':>8}{'accepted':>10}{'dropped':>9}{'deepest queue':>15}")
            for rate, sent, accepted, dropped, deepest in run.ingest:
                print(f"{rate:>8}{sent:>8}{accepted:>10}{dropped:>9}{deepest:>15}")
            rate, sent, accepted, dropped, _ = run.ingest[-1]
            goals.append(
                (dropped == 0 and accepted == sent, f"{rate} Hz ingested, none dropped: {accepted}/{sent}")
            )
            print(f"\nGP worker restart after SIGKILL: {run.restart_s:.2f} s (spawn, import, first reply)")
    for run in runs:
        if run.viewer:
            goals += _report_live(run)
    for run in runs:
        s = run.status
        if run.clock == "scaled:20":
            goals.append((s["missed_replan_deadlines"] == 0, f"{run.name}: no missed deadline at scaled:20"))
        if run.name == "swan":
            expected = int(s["mission_time_s"] // 10)
            merged = s.get("worker_merged_updates", 0)  # gp_updates counts a merged update's batches
            own = s["gp_updates"] == s["gp_batches"] and s["gp_updates_failed"] == 0 and merged == 0
            goals.append(
                _quiet_goal(run)(
                    own and s["gp_batches"] >= expected - 1,
                    f"swan: every 10 s batch learned on its own: {s['gp_updates']} of {s['gp_batches']} "
                    f"batches ({s.get('worker_batches_merged', 0)} in {merged} merged updates), "
                    f"{expected} periods",
                ),
            )
            goals.append(
                _quiet_goal(run)(s["missed_replan_deadlines"] == 0, "swan: no missed deadline at scaled:50")
            )
        if "rmse" in s:
            print(f"\n{run.name}: final map RMSE {s['rmse']:.3f} against the field (status.json `rmse`)")
        if run.cpu_hogs:
            one, five, fifteen = run.load_avg
            print(f"\n{run.name}: {run.cpu_hogs} CPU-bound jobs beside it; load average", end=" ")
            print(f"{one:.1f} {five:.1f} {fifteen:.1f} at its end")
    print("\nGoals:")
    for ok, text in goals:
        print(f"  {_verdict(ok)}  {text}")
    return [(ok is not None and ok, text) for ok, text in goals if ok is not None]


def _quiet_goal(run: Run) -> Callable[[bool, str], tuple[bool | None, str]]:
    """A goal of a quiet machine: judged, or only printed (None) when the run had CPU-bound jobs beside it."""

    def goal(ok: bool, text: str) -> tuple[bool | None, str]:
        return (
            (None, f"{text} ({'met' if ok else 'not met'} beside {run.cpu_hogs} CPU-bound jobs)")
            if run.cpu_hogs
            else (ok, text)
        )

    return goal


def _verdict(ok: bool | None) -> str:
    return "INFO" if ok is None else "PASS" if ok else "FAIL"


def _report_live(run: Run) -> list[tuple[bool, str]]:
    """The live view's traffic and the recording's figures of one run."""
    recording = run.status.get("recording") or {}
    print(f"\nlive view ({run.name}): a client subscribed to every channel for the whole mission")
    print(f"{'topic':<16}{'received':>10}{'KB':>10}{'recorded':>10}")
    for topic, (count, size) in sorted(run.live.items()):
        print(f"{topic:<16}{count:>10}{size / 1e3:>10.1f}{recording.get('messages', {}).get(topic, 0):>10}")
    print(
        f"mission.mcap {recording.get('bytes', 0) / 1e6:.2f} MB, dropped {recording.get('dropped')}, "
        f"skipped {recording.get('skipped')}, errors {recording.get('errors')}, "
        f"queue max {recording.get('queue_max')}"
    )
    got = {topic for topic, (count, _) in run.live.items() if count}
    return [
        (
            {"/map", "/pose/fix", "/status"} <= got,
            f"{run.name}: the client received the map, pose and status",
        ),
        (
            recording.get("dropped") == 0,
            f"{run.name}: the recorder dropped nothing: {recording.get('dropped')}",
        ),
    ]


async def main() -> int:
    """Run the missions, print the tables, exit 1 on a missed goal."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=["default", "swan", "bigmap", "planners"], default=None)
    parser.add_argument("--seeds", type=int, default=3, help="planners: seeds 0..N-1 of each planner")
    parser.add_argument("--viewer", action="store_true", help="the live view on, a client on every channel")
    parser.add_argument(
        "--cpu-hogs", type=int, default=0, metavar="N", help="run the Swan mission beside N CPU-bound jobs"
    )
    args = parser.parse_args()
    runs = []
    if args.only in (None, "default"):
        default = Run("default", "configs/default.toml", "scaled:20", 600.0, viewer=args.viewer)
        await _mission(default, probe=True)
        runs.append(default)
    if args.only in (None, "swan"):
        swan = Run(
            "swan", "configs/swan.toml", "scaled:50", 2000.0, viewer=args.viewer, cpu_hogs=args.cpu_hogs
        )
        await _mission(swan, probe=False)
        runs.append(swan)
    goals = _report(runs) if runs else []
    if args.only == "planners":
        goals += await _planners(args.seeds)
    if args.only in (None, "bigmap"):
        big = Run("bigmap", "configs/default.toml", "scaled:20", 2400.0)
        await _mission(big, probe=False)
        big_goals = _report_big_maps(big)
        for ok, text in big_goals:
            print(f"  {'PASS' if ok else 'FAIL'}  {text}")
        goals += big_goals
    return 0 if all(ok for ok, _ in goals) else 1


if __name__ == "__main__":
    threading.current_thread().name = "bench"
    sys.exit(asyncio.run(main()))
