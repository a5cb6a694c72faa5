"""The recorder under a mission's load, in one process: what it costs the event loop, and what it keeps.

An asyncio loop plays the default mission at `scaled:20` for its hooks (100 samples, 5 poses, 1 status
and 2 posteriors a wall second, each posterior a 64 x 64 map predicted by a StreamingSGP of 250
inducing points), with the live view on and a Foxglove WebSocket client (another process) subscribed to
every channel.
A ticker measures the loop's lag every 10 ms, first for `--seconds` without the recorder, then for as
long with it. Printed: each `offer()` call's time on the loop, the loop lag p50/p99 without and with,
the thread's time per job, what was written, dropped and received, the file's size.

Goals: offer p99 < 100 us, the loop lag p99 with the recorder < 50 ms (the daemon's own goal; the
increase over the loop without it is printed), nothing dropped, every map received by the client.
Exit 1 when a goal fails.

    .venv/bin/python benchmarks/bench_recording.py [--seconds 20]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import websockets
from websockets.typing import Subprotocol

from missiond.config import MissionConfig
from missiond.field import build_field
from missiond.geo import Frame
from missiond.gp import StreamingSGP, StreamingSGPOptions
from missiond.mission.recorder_task import PREDICT_CHUNK
from missiond.recording import Header, Recorder, RecordingOptions, ViewerOptions, geometry_over, iter_recorded
from missiond.recording import channels as ch

SAMPLES_HZ, POSES_HZ, STATUS_HZ, MAPS_HZ = 100, 5, 1, 2
CELLS = 64
TICK_S = 0.01


def _model() -> Any:
    """A StreamingSGP of 250 inducing points over 1,500 samples of the default field."""
    config = MissionConfig()
    field = build_field(config.field, Frame(-32.02, 115.83))
    rng = np.random.default_rng(0)
    x = rng.uniform(0.0, 100.0, (1500, 2))
    model = StreamingSGP(StreamingSGPOptions(max_inducing=250), learn_hyperparameters=False, seed=0)
    for batch in np.array_split(np.arange(1500), 15):
        model.update(x[batch], np.nan_to_num(field.sample(x[batch])))
    return model


async def _lag(seconds: float) -> list[float]:
    lags, end = [], time.monotonic() + seconds
    while (now := time.monotonic()) < end:
        await asyncio.sleep(TICK_S)
        lags.append((time.monotonic() - now - TICK_S) * 1e3)
    return lags


def _client_main(address: str, results: Any, ready: Any) -> None:
    """The viewer: another process, as Foxglove is; what it received goes back on `results`."""
    received: dict[str, int] = {}
    asyncio.run(_client(address, received, ready))
    results.put(received)


async def _client(address: str, received: dict[str, int], ready: Any) -> None:
    offered = [Subprotocol("foxglove.sdk.v1")]
    topics: dict[int, str] = {}
    try:
        async with websockets.connect(f"ws://{address}", subprotocols=offered, max_size=None) as ws:
            async for frame in ws:
                if isinstance(frame, str):
                    message = json.loads(frame)
                    if message.get("op") == "advertise" and not topics:
                        topics = {i + 1: c["topic"] for i, c in enumerate(message["channels"])}
                        subscriptions = [
                            {"id": i + 1, "channelId": c["id"]} for i, c in enumerate(message["channels"])
                        ]
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
                        ready.set()
                elif frame[0] == 1:
                    topic = topics.get(int.from_bytes(frame[1:5], "little"), "?")
                    received[topic] = received.get(topic, 0) + 1
    except websockets.ConnectionClosed:
        pass


def _timed(job_s: dict[str, list[float]], topic: str, job: Any) -> Any:
    def run() -> Any:
        began = time.perf_counter()
        messages = job()
        job_s.setdefault(topic, []).append(time.perf_counter() - began)
        return messages

    return run


async def _mission(
    recorder: Recorder, model: Any, seconds: float
) -> tuple[list[float], dict[str, list[float]]]:
    """The hooks at the mission's rates for `seconds`; each offer's time on the loop (us) and the jobs'."""
    geometry = geometry_over((0.0, 0.0, 100.0, 100.0), CELLS)
    centres = geometry.centres(CELLS, CELLS)
    offer_us: list[float] = []
    job_s: dict[str, list[float]] = {}
    status = {"phase": "mapping", "samples_used": 0, "figures": {str(i): float(i) for i in range(60)}}

    def offer(topic: str, job: Any) -> None:
        began = time.perf_counter()
        recorder.offer(topic, _timed(job_s, topic, job))
        offer_us.append((time.perf_counter() - began) * 1e6)

    def map_job(t_ns: int) -> Any:
        def run() -> list[tuple[str, bytes, int]]:
            mean, var = np.empty(len(centres)), np.empty(len(centres))
            for start in range(0, len(centres), PREDICT_CHUNK):  # as the mission's recorder does
                cells = slice(start, start + PREDICT_CHUNK)
                mean[cells], var[cells] = model.predict(centres[cells])
                time.sleep(0)
            shape = (CELLS, CELLS)
            grid = ch.map_grid(
                t_ns, geometry, np.asarray(mean).reshape(shape), np.sqrt(np.asarray(var)).reshape(shape)
            )
            return [(ch.MAP.name, grid, t_ns), (ch.POSTERIOR.name, ch.json_message({"batch_id": 1}), t_ns)]

        return run

    step_s, tick, end = 1.0 / SAMPLES_HZ, 0, time.monotonic() + seconds
    while time.monotonic() < end:
        t_ns = time.time_ns()
        sample = {
            "sample_id": tick,
            "t_s": tick * 0.2,
            "x_m": 50.0,
            "y_m": 50.0,
            "value": 1.0,
            "source": "mavlink",
        }
        offer(ch.SAMPLES.name, lambda s=sample, t=t_ns: [(ch.SAMPLES.name, ch.json_message(s), t)])
        if tick % (SAMPLES_HZ // POSES_HZ) == 0:
            offer(
                ch.POSE_FIX.name,
                lambda t=t_ns: [
                    (ch.POSE_FIX.name, ch.location_fix(t, -32.02, 115.83, 45.0), t),
                    (ch.POSE_LOCAL.name, ch.local_pose(t, 50.0, 50.0, 45.0), t),
                    (ch.TF.name, ch.boat_transform(t, 50.0, 50.0, 45.0), t),
                ],
            )
        if tick % (SAMPLES_HZ // STATUS_HZ) == 0:
            offer(ch.STATUS.name, lambda t=t_ns, s=dict(status): [(ch.STATUS.name, ch.json_message(s), t)])
        if tick % (SAMPLES_HZ // MAPS_HZ) == 0:
            offer(ch.MAP.name, map_job(t_ns))
        tick += 1
        await asyncio.sleep(step_s)
    return offer_us, job_s


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


async def main() -> int:
    """Measure, print, exit 1 on a missed goal."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--no-predict", action="store_true", help="maps from a grid computed once (no GP)")
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)  # as the daemon does: it shares the cores with the GP worker and the SITL
    model = _model()
    if args.no_predict:
        fixed = model.predict(geometry_over((0.0, 0.0, 100.0, 100.0), CELLS).centres(CELLS, CELLS))
        model = type(
            "Fixed", (), {"predict": staticmethod(lambda xs: (fixed[0][: len(xs)], fixed[1][: len(xs)]))}
        )()
    baseline = await _lag(args.seconds)
    path = Path(tempfile.mkdtemp(prefix="bench-recording-")) / "mission.mcap"
    header = Header({"missiond": {"version": "bench"}}, {}, {}, time.time_ns())
    recorder = Recorder(RecordingOptions(), ViewerOptions(enabled=True, port=0), path, header)
    spawn = mp.get_context("spawn")
    results, ready = spawn.Queue(), spawn.Event()
    client = spawn.Process(target=_client_main, args=(recorder.figures()["viewer"], results, ready))
    client.start()
    assert await asyncio.to_thread(ready.wait, 60.0), "the client did not subscribe"
    lagging = asyncio.create_task(_lag(args.seconds))
    offer_us, job_s = await _mission(recorder, model, args.seconds)
    with_recorder = await lagging
    await asyncio.to_thread(recorder.close, 30.0)
    received: dict[str, int] = await asyncio.to_thread(results.get, True, 60.0)
    client.join(30.0)
    figures = recorder.figures()
    written = figures["messages"]
    print(f"recorder at the default mission's rates (scaled:20), {args.seconds:g} s, viewer on, one client")
    print(
        f"offer() on the loop: p50 {_pct(offer_us, 50):.1f} us, p99 {_pct(offer_us, 99):.1f} us, "
        f"max {max(offer_us):.0f} us, {len(offer_us)} calls"
    )
    print(
        f"loop lag p50 / p99: without {_pct(baseline, 50):.2f} / {_pct(baseline, 99):.2f} ms, "
        f"with {_pct(with_recorder, 50):.2f} / {_pct(with_recorder, 99):.2f} ms"
    )
    print(f"{'topic':<16}{'job p50 ms':>11}{'job p99 ms':>11}{'written':>9}{'received':>10}")
    for topic in ch.TOPICS:
        times = [t * 1e3 for t in job_s.get(topic, [])]
        if written.get(topic) or times:
            print(
                f"{topic:<16}{_pct(times, 50):>11.2f}{_pct(times, 99):>11.2f}{written.get(topic, 0):>9}"
                f"{received.get(topic, 0):>10}"
            )
    size = path.stat().st_size
    print(
        f"mission.mcap {size / 1e6:.2f} MB ({size / args.seconds / 1e3:.0f} KB per wall second at 20x), "
        f"dropped {figures['dropped']}, queue max {figures['queue_max']}, errors {figures['errors']}"
    )
    assert sum(1 for _ in iter_recorded(path)) == sum(written.values())
    extra_ms = _pct(with_recorder, 99) - _pct(baseline, 99)
    goals = [
        (_pct(offer_us, 99) < 100.0, f"offer p99 < 100 us: {_pct(offer_us, 99):.1f}"),
        (
            _pct(with_recorder, 99) < 50.0,
            f"loop lag p99 with the recorder < 50 ms: {_pct(with_recorder, 99):.1f} "
            f"({extra_ms:+.1f} over the loop without it)",
        ),
        (figures["dropped"] == 0, f"nothing dropped: {figures['dropped']}"),
        (received.get(ch.MAP.name, 0) >= written[ch.MAP.name] > 0, "every map received by the client"),
    ]
    print("\nGoals:")
    for ok, text in goals:
        print(f"  {'PASS' if ok else 'FAIL'}  {text}")
    return 0 if all(ok for ok, _ in goals) else 1


if __name__ == "__main__":
    sys.exit(asyncio.run(main()))
