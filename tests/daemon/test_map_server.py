"""The map server: cached renders off the query path, bounded replies, one heavy render at a time."""

from __future__ import annotations

import asyncio
import io
import json
import math
import os
import threading
import time
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import pytest
from numpy.typing import NDArray

from missiond.bus import VehicleKeys, ZenohBus, ZenohOptions
from missiond.config.schema import MissionConfig
from missiond.field import SyntheticField
from missiond.gp import ExactGP, Regressor
from missiond.mission.builders import build_regressor
from missiond.mission.map_render import HeavyRenders, MapRenderer, RendererSpec, renderer_endpoints
from missiond.mission.mapquery import (
    MapLimitError,
    MapLimits,
    MapRequest,
    MapServer,
    encode,
    map_grid,
    parse_selector,
    posterior_scale_m,
    predict_layers,
    prediction_grid,
    render,
    renders_in_child,
)
from missiond.mission.reporter import Reporter
from missiond.mission.status import MissionStatus
from missiond.planning import Workspace
from missiond.ports import free_tcp_port

WORKSPACE = Workspace((0.0, 0.0, 100.0, 100.0), [], 1.0)
WAIT_S = 120.0
"""Ends only a failing test: a spawned renderer imports torch first, slowly on a loaded machine."""


def _model(offset: float) -> ExactGP:
    """A small real GP whose mean sits near `offset` (fixed hyperparameters: quick and deterministic)."""
    rng = np.random.default_rng(0)
    x = rng.uniform(0.0, 100.0, (60, 2))
    model = ExactGP(learn_hyperparameters=False)
    model.update(x, offset + np.sin(x[:, 0] / 15.0))
    return model


@dataclass(frozen=True)
class _Posterior:
    """What the mapper's belief carries: the model, its state bytes, its version."""

    model: Regressor
    state: bytes
    version: int


def _posterior(offset: float, version: int) -> _Posterior:
    model = _model(offset)
    return _Posterior(model, model.state_bytes(), version)


def _arrays(payload: bytes) -> dict[str, NDArray[Any]]:
    with np.load(io.BytesIO(payload), allow_pickle=False) as grid:
        return {name: grid[name] for name in grid.files}


def _mean(payload: bytes) -> float:
    return float(np.nanmean(_arrays(payload)["mean"]))


def test_new_posterior_is_rendered_off_the_query_path() -> None:
    """After an update, the first query gets the previous render at once; later ones the new render."""
    server = MapServer(WORKSPACE)
    request = MapRequest(res=40)
    first = server.render(_model(0.0), request, version=1)
    assert abs(_mean(first)) < 1.5
    assert server.render(_model(0.0), request, version=1) is first  # cached within a version

    stale = server.render(_model(50.0), request, version=2)
    assert stale is first  # answered without predicting: the new render runs in the background
    deadline = time.monotonic() + 30.0
    fresh = stale
    while fresh is stale and time.monotonic() < deadline:
        time.sleep(0.05)
        fresh = server.render(_model(50.0), request, version=2)
    assert fresh is not stale
    assert _mean(fresh) > 40.0  # the new posterior's map


class _HeldModel:
    """A real GP whose predictions wait for the test's gate (and are counted)."""

    def __init__(self, offset: float) -> None:
        self.model = _model(offset)
        self.gate = threading.Event()
        self.calls = 0

    def predict(self, xs: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        self.calls += 1
        assert self.gate.wait(WAIT_S)
        mean, var = self.model.predict(xs)
        return np.asarray(mean), np.asarray(var)


def test_one_background_render_at_a_time_in_a_burst_of_posteriors() -> None:
    """While version 2 renders behind the queries, version 3's query gets the old render and starts no
    other prediction (a drain's burst ran one each at once); once 2 is done, a query renders 3."""
    server = MapServer(WORKSPACE)
    request = MapRequest(res=20)
    first = server.render(_model(0.0), request, version=1)
    second, third = _HeldModel(20.0), _HeldModel(50.0)
    assert server.render(cast(Regressor, second), request, version=2) is first
    assert server.render(cast(Regressor, third), request, version=3) is first
    assert third.calls == 0
    second.gate.set()
    third.gate.set()
    _wait_until(lambda: second.calls == 1 and server.render(cast(Regressor, third), request, 3) is not first)
    _wait_until(lambda: _mean(server.render(cast(Regressor, third), request, 3)) > 40.0)
    assert third.calls == 1


def test_a_selector_never_seen_is_rendered_in_the_query() -> None:
    """With nothing to fall back on, the query predicts; concurrent callers share one render."""
    server = MapServer(WORKSPACE)
    model = _model(3.0)
    request = MapRequest(res=30, layers=("mean",))
    results: list[bytes] = []
    threads = [
        threading.Thread(target=lambda: results.append(server.render(model, request, 7))) for _ in range(4)
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert len(results) == 4
    assert all(payload == results[0] for payload in results)
    assert 1.5 < _mean(results[0]) < 4.5


def _old_json(cells: Any, layers: dict[str, NDArray[np.float64]]) -> bytes:
    """The encoding the server had before: a Python loop a value, NaN as None."""

    def nan_to_none(array: NDArray[np.float64]) -> list[list[float | None]]:
        return [[float(v) if math.isfinite(v) else None for v in row] for row in array]

    body: dict[str, object] = {
        "x_m": cells.x_m.tolist(),
        "y_m": cells.y_m.tolist(),
        "free": cells.free.tolist(),
    }
    body.update({name: nan_to_none(array) for name, array in layers.items()})
    return json.dumps(body).encode()


def test_json_encoding_equals_the_old_encoding() -> None:
    """The vectorised JSON is the old loop's, byte for byte, NaN and infinities as null."""
    request = MapRequest(res=25, format="json")
    cells = map_grid(Workspace((0.0, 0.0, 100.0, 100.0), [[(20, 20), (60, 20), (40, 70)]], 1.0), request)
    layers = predict_layers(_model(-8.0), cells, request)
    layers["mean"][0, :3] = [np.nan, np.inf, -np.inf]
    layers["var"][5, 5] = 1e-300
    new = encode(cells, layers, "json")
    assert new == _old_json(cells, layers)
    decoded = json.loads(new)
    assert decoded["mean"][0][:3] == [None, None, None]
    assert decoded["var"][5][5] == 1e-300
    assert not all(all(row) for row in decoded["free"])  # the obstacle's cells are not free


def _learned_posterior() -> Regressor:
    """The daemon's regressor (the default `[gp]`) from a lawnmower survey of the default field.

    One survey line a batch; the hyperparameters are learned from the first two (quicker, the same kind).
    """
    field = SyntheticField()
    regressor = build_regressor(MissionConfig().gp, capped_by_steps=True)
    rng = np.random.default_rng(0)
    for line_index, row_m in enumerate(np.arange(4.0, 100.0, 12.0)):
        x_m = np.arange(2.0, 98.0, 1.5)
        line = np.column_stack([x_m if line_index % 2 == 0 else x_m[::-1], np.full(len(x_m), row_m)])
        values = field.sample(line) + rng.normal(0.0, 0.05, len(line))
        regressor.update(line, values, learn=None if line_index < 2 else False)
    return regressor


def test_a_heavy_grid_is_predicted_at_the_posteriors_scale_within_a_fraction_of_its_sd() -> None:
    """A res-300 grid of a learned posterior is predicted on nodes an eighth of its scale apart (at most
    200 a side) and interpolated: against the prediction at every cell, mean and sd are within 5 % of
    the posterior sd (measured: 1.0 % and 1.4 %); the reply names the nodes. A res-200 grid is
    predicted at every cell."""
    model = _learned_posterior()
    request = MapRequest(res=300)
    cells = map_grid(WORKSPACE, request)
    scale_m = posterior_scale_m(model)
    assert scale_m is not None
    where = prediction_grid(cells, scale_m)
    assert where.x_m is not None
    assert where.y_m is not None
    assert len(where.x_m) * len(where.y_m) <= 40_000 < 300 * 300
    assert len(where.x_m) == 200 or where.x_m[1] - where.x_m[0] <= scale_m / 8
    fast = predict_layers(model, cells, request, where)
    exact = predict_layers(model, cells, request)
    sd = np.sqrt(exact["var"])
    mean_error = np.abs(fast["mean"] - exact["mean"]) / sd
    sd_error = np.abs(np.sqrt(fast["var"]) - sd) / sd
    assert mean_error.max() < 0.05, f"mean off by {mean_error.max():.3g} sd"
    assert sd_error.max() < 0.05, f"sd off by {sd_error.max():.3g} of itself"
    meta = json.loads(str(_arrays(render(model, cells, request))["prediction"]))
    assert meta["method"] == "cubic"
    assert meta["nodes"] == [len(where.x_m), len(where.y_m)]
    assert meta["x_m"][0] == cells.x_m[0]
    assert meta["x_m"][-1] == cells.x_m[-1]
    small = MapRequest(res=200, layers=("mean",), format="json")
    reply = json.loads(render(model, map_grid(WORKSPACE, small), small))
    assert reply["prediction"] == {"method": "exact"}
    mean, _ = model.predict(map_grid(WORKSPACE, small).points)
    assert np.array_equal(np.array(reply["mean"]).ravel(), mean)


def test_a_reply_over_map_max_bytes_is_refused_naming_the_option() -> None:
    """Refused before predicting when its least size is over, else once encoded; smaller ones pass."""
    server = MapServer(WORKSPACE, limits=MapLimits(max_bytes=10_000))
    posterior = _posterior(1.0, 1)
    with pytest.raises(MapLimitError, match=r"at least [\d,]+ bytes is over zenoh.map_max_bytes = 10,000"):
        server.answer(posterior, MapRequest(res=100))
    with pytest.raises(MapLimitError, match=r"reply of [\d,]+ bytes is over zenoh.map_max_bytes = 10,000"):
        server.answer(posterior, MapRequest(res=20, format="json"))  # least 8,400 bytes, encoded more
    assert server.refused == 2
    small = server.answer(posterior, MapRequest(res=10, layers=("mean",)))
    assert len(small) <= 10_000
    assert 0.0 < _mean(small) < 2.5


class _Gate:
    """A render function held at its door until the test opens it (HeavyRenders' real logic around it)."""

    def __init__(self, body: bytes = b"grid") -> None:
        self.body = body
        self.entered = threading.Event()
        self.gate = threading.Event()
        self.calls = 0

    def __call__(self, request: MapRequest, model: Any) -> bytes:
        self.calls += 1
        self.entered.set()
        self.gate.wait(WAIT_S)
        return self.body


class _Replies:
    """What `HeavyRenders.serve` answered, per thread."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.got: list[tuple[bytes | None, str]] = []

    def reply(self, body: bytes | None, error: Exception | None) -> None:
        with self.lock:
            self.got.append((body, "" if error is None else str(error)))

    def serve_in_thread(self, renders: HeavyRenders, request: MapRequest) -> threading.Thread:
        thread = threading.Thread(target=renders.serve, args=(request, self.reply))
        thread.start()
        return thread


def _wait_until(predicate: Any) -> None:
    deadline = time.monotonic() + WAIT_S
    while not predicate():
        assert time.monotonic() < deadline, "the condition never held"
        time.sleep(0.01)


def test_one_heavy_render_at_a_time_another_grid_is_busy_the_same_waits() -> None:
    """While a heavy grid renders, another is refused as busy; the same one waits (two at most), shared."""
    gate = _Gate()
    renders = HeavyRenders(MapLimits(heavy_cells=100, timeout_s=WAIT_S), lambda: (1, None), gate)
    replies = _Replies()
    request = MapRequest(res=30, layers=("mean",))
    first = replies.serve_in_thread(renders, request)
    assert gate.entered.wait(WAIT_S)
    renders.serve(MapRequest(res=31), replies.reply)
    assert replies.got == [(None, replies.got[0][1])]
    assert replies.got[0][1].startswith("busy: a res=30 layer=mean format=npz map is rendering")
    same = [replies.serve_in_thread(renders, request) for _ in range(2)]
    _wait_until(lambda: renders.waiting() == 3)
    renders.serve(request, replies.reply)  # a third would hold another thread
    assert replies.got[-1][0] is None
    assert replies.got[-1][1].startswith("busy")
    gate.gate.set()
    for thread in [first, *same]:
        thread.join(WAIT_S)
    assert [body for body, _ in replies.got[2:]] == [b"grid"] * 3
    assert gate.calls == 1
    renders.serve(request, replies.reply)  # the same grid on the same posterior: kept
    assert replies.got[-1] == (b"grid", "")
    assert gate.calls == 1
    renders.serve(MapRequest(res=31), replies.reply)  # free again: the other grid renders
    assert replies.got[-1] == (b"grid", "")
    assert gate.calls == 2


def test_a_render_past_map_timeout_s_is_refused_to_every_waiter_then_the_child_ends() -> None:
    """Past the bound each waiter gets the refusal naming it; `on_stopped` runs once, after the last
    reply; later queries are refused until the child is replaced."""
    gate = _Gate()
    stopped: list[int] = []
    replies = _Replies()
    renders = HeavyRenders(
        MapLimits(heavy_cells=100, timeout_s=0.2),
        lambda: (1, None),
        gate,
        on_stopped=lambda: stopped.append(len(replies.got)),
    )
    request = MapRequest(res=30)
    threads = [replies.serve_in_thread(renders, request)]
    assert gate.entered.wait(WAIT_S)
    threads.append(replies.serve_in_thread(renders, request))
    for thread in threads:
        thread.join(WAIT_S)
    assert [body for body, _ in replies.got] == [None, None]
    assert all("over zenoh.map_timeout_s = 0.2 s: stopped" in why for _, why in replies.got)
    assert stopped == [2]
    renders.serve(MapRequest(res=12), replies.reply)
    assert "restarting after a render past zenoh.map_timeout_s" in replies.got[-1][1]
    gate.gate.set()
    assert gate.calls == 1


def test_the_daemon_declines_heavy_grids_only_while_the_renderer_serves() -> None:
    """Without a renderer a heavy grid is refused naming the option; the least size is the daemon's."""
    posterior = _posterior(2.0, 1)
    alone = MapServer(WORKSPACE, limits=MapLimits(heavy_cells=100))
    assert not alone.declines(MapRequest(res=30))
    with pytest.raises(
        MapLimitError, match=r"over zenoh\.map_heavy_cells = 100 cells are answered by the map"
    ):
        alone.answer(posterior, MapRequest(res=30))
    assert not alone.declines(MapRequest(res=10))  # 100 cells: not over
    limits = MapLimits(max_bytes=10_000, heavy_cells=100)
    assert not renders_in_child(MapRequest(res=100), limits)  # least size over: the daemon refuses it
    assert renders_in_child(MapRequest(res=11, layers=("mean",), format="json"), limits)


def _renderer_server(endpoint: str, limits: MapLimits, belief: Any) -> tuple[MapServer, MapRenderer]:
    # `low` (nice 10): at the daemon's idle priority the child would not start while other sessions'
    # jobs keep both cores busy (the idle priority has its own test).
    zenoh = renderer_endpoints(ZenohOptions(listen=[endpoint]))
    spec = RendererSpec(WORKSPACE, limits, zenoh, KEYS.map, priority="low")
    renderer = MapRenderer(spec, newest=lambda: belief.belief)
    return MapServer(WORKSPACE, limits=limits, renderer=renderer), renderer


KEYS = VehicleKeys("missiond", "usv1")
NO_MAP = b"no map yet: the first GP update has not been learned"


def _reporter(bus: ZenohBus, server: MapServer, mapper: Any) -> Reporter:
    async def save_progress(progress: dict[str, Any]) -> None:
        """Nothing to save."""

    reporter = Reporter(
        bus,
        KEYS,
        MissionStatus("usv1"),
        mapper,
        server,
        refresh=lambda: None,
        healthy=lambda: True,
        save_progress=save_progress,
        figures=lambda: None,
    )
    reporter.snapshot = b'{"phase": "mapping"}'
    reporter.serve(None)
    return reporter


def _ask(client: ZenohBus, selector: str, timeout_s: float = WAIT_S) -> list[tuple[bool, bytes, str]]:
    """(ok, payload, replier's zenoh id) of every reply to a `get` (zenoh's own `Timeout` has none)."""
    got = []
    for reply in client.session.get(selector, timeout=timeout_s):
        result: Any = reply.ok if reply.ok is not None else reply.err
        replier: Any = reply.replier_id  # the replying entity: its session's zid and its own id
        got.append((reply.ok is not None, result.payload.to_bytes(), str(getattr(replier, "zid", None))))
    return got


async def _once_served(
    client: ZenohBus, renderer: MapRenderer, selector: str
) -> list[tuple[bool, bytes, str]]:
    """Ask `selector` until the renderer's session answers it (it starts, then the client reaches it).

    A query in the instant of a handover may get no reply; never zenoh's own `Timeout` (a stale route to
    a renderer gone, which a peer renderer left in zenoh 1.10.2).
    """
    deadline = time.monotonic() + WAIT_S
    while True:
        got = await asyncio.to_thread(_ask, client, selector, 30.0)
        assert all(who != "None" for _, _, who in got), f"zenoh's own timeout: {got}"
        if got and got[0][2] == renderer.zid:
            return got
        assert time.monotonic() < deadline, f"the renderer never answered {selector}: {got}"
        await asyncio.sleep(0.2)


@pytest.mark.network
async def test_a_heavy_grid_comes_from_the_renderers_session_byte_for_byte_the_light_path() -> None:
    """Over zenoh: one reply, from the renderer's session (not the daemon's), equal to the daemon's own
    render of the same grid; small grids and refusals stay the daemon's; both bounds refused by name;
    the renderer runs at the spec's priority and its counters add up."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    limits = MapLimits(max_bytes=10_000, heavy_cells=100, timeout_s=WAIT_S)
    posterior = _posterior(2.0, 1)
    mapper = cast(Any, type("WithBelief", (), {"belief": None})())
    server, renderer = _renderer_server(endpoint, limits, mapper)
    try:
        async with (
            ZenohBus(ZenohOptions(listen=[endpoint])) as daemon,
            ZenohBus(ZenohOptions(listen=[], connect=[endpoint])) as client,
        ):
            _reporter(daemon, server, mapper)
            daemon_id = str(daemon.session.info.zid())
            for _ in range(100):  # the peers connect asynchronously
                if await client.get(KEYS.status, timeout_s=0.5):
                    break
            heavy = KEYS.map + "?res=11;layer=mean;format=json"
            first = await asyncio.to_thread(_ask, client, heavy)  # starts the renderer
            assert first == [(False, NO_MAP, daemon_id)]
            none_yet = await _once_served(client, renderer, heavy)
            assert [(ok, body) for ok, body, _ in none_yet] == [
                (False, b"no map yet: the first GP update has not been learned")
            ]
            mapper.belief = posterior
            [(ok, body, who)] = await asyncio.to_thread(_ask, client, heavy)
            assert ok
            assert who == renderer.zid != daemon_id
            assert body == MapServer(WORKSPACE).render(
                posterior.model, parse_selector("res=11;layer=mean;format=json")
            )
            assert len(json.loads(body)["mean"]) == 11
            [(ok, _light, who)] = await asyncio.to_thread(
                _ask, client, KEYS.map + "?res=10;layer=mean;format=json"
            )
            assert ok
            assert who == daemon_id
            [(ok, why, who)] = await asyncio.to_thread(_ask, client, KEYS.map + "?res=200;format=json")
            assert not ok
            assert who == daemon_id
            assert b"at least 840,000 bytes is over zenoh.map_max_bytes" in why
            [(ok, why, who)] = await asyncio.to_thread(_ask, client, KEYS.map + "?res=20;format=json")
            assert not ok
            assert who == renderer.zid
            assert b"bytes is over zenoh.map_max_bytes = 10,000" in why
            [(ok, why, who)] = await asyncio.to_thread(_ask, client, KEYS.map + "?res=abc")
            assert not ok
            assert who == daemon_id
            assert b"res: 'abc'" in why
            assert renderer.renders == 1
            pid = renderer.pid
            assert pid is not None
            assert os.getpriority(os.PRIO_PROCESS, pid) == 10
            _wait_until(lambda: renderer.refused == 2)  # no map yet, over map_max_bytes: told over its pipe
            figures = server.figures()
            assert figures["priority"] == "nice 10"
            assert figures["grids"] == 1
            assert figures["bytes"] == len(body)
            assert figures["renders"] >= 2  # the grid and the refused one; a render_seconds each
            assert figures["render_seconds"] >= figures["last_render_seconds"] > 0
            assert figures["refused_by_daemon"] >= 1  # the least size over map_max_bytes
    finally:
        server.close()
    assert renderer.pid is None


def test_the_daemons_renderer_starts_at_the_idle_priority() -> None:
    """The child runs under SCHED_IDLE from its start (its imports included), not only once it serves:
    set by the daemon right after the process starts. Starting for longer than map_timeout_s, the
    daemon's refusal says why (no idle CPU time), naming the bound."""
    nowhere = ZenohOptions(listen=[f"tcp/127.0.0.1:{free_tcp_port()}"])  # no daemon there to serve
    limits = MapLimits(timeout_s=0.001)
    spec = RendererSpec(WORKSPACE, limits, renderer_endpoints(nowhere), KEYS.map)
    renderer = MapRenderer(spec, newest=lambda: None)
    server = MapServer(WORKSPACE, limits=limits, renderer=renderer)
    try:
        assert not server.declines(MapRequest(res=300))  # starts it
        _wait_until(lambda: renderer.pid is not None and renderer.priority != "")
        pid = renderer.pid
        assert pid is not None
        assert renderer.priority == "SCHED_IDLE"
        assert os.sched_getscheduler(pid) == os.SCHED_IDLE
        assert renderer.figures()["starts"] == 1
        _wait_until(lambda: (renderer.starting_s or 0.0) > 0.001)
        with pytest.raises(
            MapLimitError, match=r"has been starting for \d+ s, longer than zenoh.map_timeout_s"
        ):
            server.answer(_posterior(1.0, 1), MapRequest(res=300))
        assert server.figures()["refused_by_daemon"] == 1
    finally:
        server.close()
    assert renderer.pid is None


@pytest.mark.network
async def test_a_heavy_render_past_map_timeout_s_is_refused_and_the_next_renderer_answers() -> None:
    """A million-cell JSON grid with a 1 s bound: the renderer's session refuses it naming the bound,
    the child ends and another takes over, which answers the next query."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    # Its JSON encoding alone is 1.5-2.5 s of a core; a res-12 grid a few ms, but a fresh child at nice 10
    # on a loaded machine once took over 0.5 s for it.
    limits = MapLimits(heavy_cells=100, timeout_s=1.0)
    mapper = cast(Any, type("WithBelief", (), {"belief": _posterior(2.0, 1)})())
    server, renderer = _renderer_server(endpoint, limits, mapper)
    try:
        async with (
            ZenohBus(ZenohOptions(listen=[endpoint])) as daemon,
            ZenohBus(ZenohOptions(listen=[], connect=[endpoint])) as client,
        ):
            _reporter(daemon, server, mapper)
            for _ in range(100):  # the peers connect asynchronously
                if await client.get(KEYS.status, timeout_s=0.5):
                    break
            starting = await asyncio.to_thread(_ask, client, KEYS.map + "?res=12;layer=mean")
            assert [ok for ok, _, _ in starting] == [False]
            assert b"the map renderer (it answers grids over zenoh.map_heavy_cells = 100" in starting[0][1]
            small = await _once_served(client, renderer, KEYS.map + "?res=12;layer=mean")
            assert [ok for ok, _, _ in small] == [True]
            first = renderer.zid
            [(ok, why, who)] = await asyncio.to_thread(_ask, client, KEYS.map + "?res=1000;format=json")
            assert not ok
            assert who == first
            assert b"over zenoh.map_timeout_s = 1 s: stopped" in why
            again = await _once_served(client, renderer, KEYS.map + "?res=12;layer=mean")
            assert [ok for ok, _, _ in again] == [True], again
            assert renderer.zid != first
            assert renderer.stopped == 1
    finally:
        server.close()
