"""The map server: cached renders off the query path, bounded replies, one heavy render at a time."""

from __future__ import annotations

import asyncio
import io
import json
import math
import threading
import time
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import pytest
from numpy.typing import NDArray

from missiond.bus import VehicleKeys, ZenohBus, ZenohOptions
from missiond.gp import ExactGP, Regressor
from missiond.mission.map_render import MapRenderer, MapRenderError
from missiond.mission.mapquery import (
    MapLimitError,
    MapLimits,
    MapRequest,
    MapServer,
    encode,
    map_grid,
    parse_selector,
    predict_layers,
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


class _GatedRenderer(MapRenderer):
    """The real renderer, held at the door of each render until the test opens it."""

    def __init__(self) -> None:
        super().__init__(WORKSPACE)
        self.entered = threading.Event()
        self.gate = threading.Event()

    def render(self, state: bytes, version: int, request: MapRequest, limits: MapLimits) -> bytes:
        self.entered.set()
        assert self.gate.wait(WAIT_S)
        return super().render(state, version, request, limits)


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


def test_a_heavy_grid_is_rendered_in_the_child_as_it_would_be_here() -> None:
    """A grid over map_heavy_cells comes from the renderer's process, the same arrays as a local render."""
    server = MapServer(WORKSPACE, limits=MapLimits(heavy_cells=100, timeout_s=WAIT_S))
    try:
        posterior = _posterior(2.0, 3)
        request = MapRequest(res=30)
        served = _arrays(server.answer(posterior, request))
        assert server.renderer.renders == 1
        local = _arrays(MapServer(WORKSPACE).render(posterior.model, request))
        assert sorted(served) == sorted(local)
        for name, array in local.items():
            np.testing.assert_allclose(served[name], array, rtol=1e-12, atol=1e-12)
        assert server.answer(posterior, request) is server.answer(posterior, request)  # kept
        assert server.renderer.renders == 1
    finally:
        server.close()


def test_one_heavy_render_at_a_time_another_grid_is_busy_the_same_waits() -> None:
    """While a heavy grid renders, another is refused as busy; the same one waits (two at most), shared."""
    renderer = _GatedRenderer()
    server = MapServer(WORKSPACE, limits=MapLimits(heavy_cells=100, timeout_s=WAIT_S), renderer=renderer)
    posterior = _posterior(2.0, 1)
    request = MapRequest(res=30, layers=("mean",))
    replies: list[bytes] = []
    try:
        first = threading.Thread(target=lambda: replies.append(server.answer(posterior, request)))
        first.start()
        assert renderer.entered.wait(WAIT_S)
        with pytest.raises(MapLimitError, match=r"busy: a res=30 layer=mean format=npz map is rendering"):
            server.answer(posterior, MapRequest(res=31))
        same = [
            threading.Thread(target=lambda: replies.append(server.answer(posterior, request)))
            for _ in range(2)
        ]
        for thread in same:
            thread.start()
        deadline = time.monotonic() + WAIT_S
        while server.waiting_for_heavy() < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        with pytest.raises(MapLimitError, match="busy"):  # a third would hold another thread of the bus
            server.answer(posterior, request)
        renderer.gate.set()
        for thread in [first, *same]:
            thread.join(WAIT_S)
        assert len(replies) == 3
        assert replies[0] is replies[1] is replies[2]
        assert renderer.renders == 1
        assert 1.0 < _mean(replies[0]) < 3.5
        assert len(server.answer(posterior, MapRequest(res=31))) > 0  # free again: the other grid renders
    finally:
        renderer.gate.set()
        server.close()


def test_a_render_past_map_timeout_s_is_stopped_and_the_next_one_works() -> None:
    """A million-cell render with a 0.5 s bound is stopped (its process killed, another started at once);
    the next query renders; a closed renderer refuses."""
    renderer = MapRenderer(WORKSPACE)
    posterior = _posterior(2.0, 1)
    try:
        renderer.render(posterior.state, 1, MapRequest(res=10), MapLimits(timeout_s=WAIT_S))  # started
        first = renderer.pid
        with pytest.raises(MapLimitError, match=r"over zenoh.map_timeout_s = 0.5 s: stopped"):
            renderer.render(posterior.state, 1, MapRequest(res=1000), MapLimits(timeout_s=0.5))
        assert renderer.stopped == 1
        assert renderer.pid not in (None, first)
        body = renderer.render(posterior.state, 1, MapRequest(res=12), MapLimits(timeout_s=WAIT_S))
        assert _arrays(body)["mean"].shape == (12, 12)
    finally:
        renderer.close()
    with pytest.raises(MapRenderError, match="closed"):
        renderer.render(posterior.state, 1, MapRequest(res=12), MapLimits(timeout_s=WAIT_S))


@pytest.mark.network
async def test_the_map_key_answers_limits_with_reply_err_and_never_blocks_zenoh() -> None:
    """Over zenoh: past map_max_bytes a reply_err names the option; status is served during a render."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    keys = VehicleKeys("missiond", "usv1")
    renderer = _GatedRenderer()
    server = MapServer(
        WORKSPACE, limits=MapLimits(max_bytes=200_000, heavy_cells=100, timeout_s=WAIT_S), renderer=renderer
    )
    posterior = _posterior(2.0, 1)
    mapper = cast(Any, type("WithBelief", (), {"belief": posterior})())

    async def save_progress(progress: dict[str, Any]) -> None:
        """Nothing to save."""

    try:
        async with (
            ZenohBus(ZenohOptions(listen=[endpoint])) as daemon,
            ZenohBus(ZenohOptions(listen=[], connect=[endpoint])) as client,
        ):
            reporter = Reporter(
                daemon,
                keys,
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
            for _ in range(100):  # the peers connect asynchronously
                if await client.get(keys.status, timeout_s=0.5):
                    break
            refused = await client.query(keys.map + "?res=200;format=json", timeout_s=10.0)
            assert [r.ok for r in refused] == [False]
            assert b"zenoh.map_max_bytes = 200,000" in refused[0].payload
            heavy = asyncio.ensure_future(client.query(keys.map + "?res=30;layer=mean", timeout_s=WAIT_S))
            assert await asyncio.to_thread(renderer.entered.wait, WAIT_S)
            assert await client.get(keys.status, timeout_s=10.0)  # zenoh's thread is not held by the map
            busy = await client.query(keys.map + "?res=31;layer=mean", timeout_s=10.0)
            assert [r.ok for r in busy] == [False]
            assert b"busy" in busy[0].payload
            renderer.gate.set()
            replies = await heavy
            assert [r.ok for r in replies] == [True]
            assert _arrays(replies[0].payload)["mean"].shape == (30, 30)
            assert parse_selector("res=30;layer=mean") == MapRequest(res=30, layers=("mean",))
    finally:
        renderer.gate.set()
        server.close()
