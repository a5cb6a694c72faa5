"""The `map` query: a grid of the newest posterior, shaped by the selector's parameters.

    missiond/usv1/map?res=100;layer=all;bbox=0,0,100,100;format=npz

- `res`: cells a side, 2..1000 (default 100);
- `layer`: `mean`, `var`, `entropy` or `all` (default);
- `bbox`: `x0,y0,x1,y1` in local metres, x0 < x1 and y0 < y1 (default: the workspace);
- `format`: `npz` (default: `x_m`, `y_m` cell centres, one (len(y_m), len(x_m)) array per layer, `free`)
  or `json` (the same arrays as nested lists, NaN as null).

Parameters are separated by `;` (zenoh's form) or `&`. Anything else is a `MapSelectorError` naming the
parameter, which the bus answers with `reply_err`.

Replies are bounded (`zenoh.map_*`, `MapLimits`): a reply over `map_max_bytes` is refused, before
predicting when its least size is already over; grids of more than `map_heavy_cells` cells are predicted
and encoded in a child process (`map_render.MapRenderer`), off the daemon's GIL, one at a time (a query
for another heavy grid meanwhile is refused as busy, up to two for the same grid wait for it), and
stopped past `map_timeout_s`. Each refusal is a `MapLimitError` naming the option.
"""

from __future__ import annotations

import io
import json
import math
import threading
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from missiond.bus.options import ZenohOptions
from missiond.errors import MissiondError
from missiond.field.types import Bounds
from missiond.gp import Regressor
from missiond.planning.entropy import entropy_from_variance
from missiond.planning.workspace import Workspace

if TYPE_CHECKING:
    from missiond.mission.map_render import MapRenderer

Layer = Literal["mean", "var", "entropy"]
LAYERS: tuple[Layer, ...] = ("mean", "var", "entropy")
MAX_SELECTOR = 512
RENDER_WAIT_S = 5.0
RES_RANGE = (2, 1000)
MAX_JOINERS = 2
"""Queries that wait for the same heavy grid at most: the bus's other threads stay free for small ones."""
JOIN_MARGIN_S = 5.0
"""Seconds past `map_timeout_s` a query waits for the same grid's render (the renderer stops it by then)."""


class MapQueryError(MissiondError):
    """A `map` query the daemon refuses; the message says why (the bus answers with `reply_err`)."""


class MapSelectorError(MapQueryError, ValueError):
    """A malformed `map` selector; the message names the parameter."""


class MapLimitError(MapQueryError):
    """A reply past a `zenoh.map_*` bound (bytes, time, one heavy render at a time); names the option."""


@dataclass(frozen=True)
class MapLimits:
    """The `zenoh.map_*` bounds of a reply."""

    max_bytes: int = 128_000_000
    timeout_s: float = 60.0
    heavy_cells: int = 40_000
    """Grids of more cells are rendered in the child process."""

    @classmethod
    def of(cls, options: ZenohOptions) -> MapLimits:
        """The bounds the `[zenoh]` table sets."""
        return cls(options.map_max_bytes, options.map_timeout_s, options.map_heavy_cells)


class Posterior(Protocol):
    """What a map is rendered from (a `mapper.Belief`): the model, its state bytes, its version."""

    @property
    def model(self) -> Regressor:
        """The restored posterior (small grids are predicted on it here)."""

    @property
    def state(self) -> bytes:
        """Its `state_bytes()` (what the renderer's process restores)."""

    @property
    def version(self) -> int:
        """Rises with each posterior (what caches are keyed by)."""


@dataclass(frozen=True)
class MapRequest:
    """A parsed `map` selector."""

    res: int = 100
    layers: tuple[Layer, ...] = LAYERS
    bbox_m: tuple[float, float, float, float] | None = None
    """(x0, y0, x1, y1); None is the workspace."""
    format: Literal["npz", "json"] = "npz"


def parse_selector(parameters: str) -> MapRequest:
    """The request a selector's parameter text asks for; MapSelectorError when malformed."""
    if len(parameters) > MAX_SELECTOR:
        raise MapSelectorError(f"selector of {len(parameters)} characters is over {MAX_SELECTOR}")
    values: dict[str, str] = {}
    for item in parameters.replace("&", ";").split(";"):
        if not item:
            continue
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise MapSelectorError(f"selector: {item[:20]!r} is not name=value")
        if name in values:
            raise MapSelectorError(f"{name}: given twice")
        values[name] = value
    unknown = sorted(set(values) - {"res", "layer", "bbox", "format"})
    if unknown:
        raise MapSelectorError(f"{unknown[0]}: unknown parameter (res, layer, bbox, format)")
    return MapRequest(
        res=_res(values.get("res", "100")),
        layers=_layers(values.get("layer", "all")),
        bbox_m=_bbox(values["bbox"]) if "bbox" in values else None,
        format=_format(values.get("format", "npz")),
    )


def _res(text: str) -> int:
    low, high = RES_RANGE
    if not text.isdecimal() or not low <= int(text) <= high:
        raise MapSelectorError(f"res: {text!r} is not a whole number in [{low}, {high}]")
    return int(text)


def _layers(text: str) -> tuple[Layer, ...]:
    if text == "all":
        return LAYERS
    for layer in LAYERS:
        if text == layer:
            return (layer,)
    raise MapSelectorError(f"layer: {text!r} is not one of mean, var, entropy, all")


def _bbox(text: str) -> tuple[float, float, float, float]:
    parts = text.split(",")
    try:
        numbers = [float(p) for p in parts]
    except ValueError:
        numbers = []
    if len(numbers) != 4 or not all(math.isfinite(v) and abs(v) < 1e7 for v in numbers):
        raise MapSelectorError(f"bbox: {text!r} is not x0,y0,x1,y1 (four finite numbers, metres)")
    x0, y0, x1, y1 = numbers
    if not (x0 < x1 and y0 < y1):
        raise MapSelectorError(f"bbox: {text!r} needs x0 < x1 and y0 < y1")
    return (x0, y0, x1, y1)


def _format(text: str) -> Literal["npz", "json"]:
    if text == "npz":
        return "npz"
    if text == "json":
        return "json"
    raise MapSelectorError(f"format: {text!r} is not npz or json")


def request_bounds(request: MapRequest, workspace_bounds_m: Bounds) -> Bounds:
    """(x0, y0, width, height) the request covers."""
    if request.bbox_m is None:
        return workspace_bounds_m
    x0, y0, x1, y1 = request.bbox_m
    return (x0, y0, x1 - x0, y1 - y0)


def grid(bounds_m: Bounds, res: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Cell centres of a res x res grid: x_m, y_m and the (res * res, 2) points, row-major in y."""
    x0, y0, width, height = bounds_m
    x_m = x0 + (np.arange(res) + 0.5) * (width / res)
    y_m = y0 + (np.arange(res) + 0.5) * (height / res)
    gx, gy = np.meshgrid(x_m, y_m)
    points = np.column_stack([gx.ravel(), gy.ravel()]).astype(np.float64)
    return x_m.astype(np.float64), y_m.astype(np.float64), points


@dataclass(frozen=True)
class MapGrid:
    """The cells of one request's grid and which of them are free water (cached per selector)."""

    x_m: NDArray[np.float64]
    y_m: NDArray[np.float64]
    points: NDArray[np.float64]
    free: NDArray[np.bool_]


def map_grid(workspace: Workspace, request: MapRequest) -> MapGrid:
    """The grid a request covers, with its free-water mask."""
    x_m, y_m, points = grid(request_bounds(request, workspace.bounds_m), request.res)
    free = np.asarray(workspace.points_free(points), dtype=bool).reshape(len(y_m), len(x_m))
    return MapGrid(x_m, y_m, points, free)


def least_bytes(request: MapRequest) -> int:
    """A lower bound of the reply's size, known before predicting.

    `.npz` holds 8 bytes a value and 1 a free cell; JSON at least 5 characters a value (`0.0, `) and 6
    a free cell (`true, `).
    """
    cells = request.res * request.res
    if request.format == "npz":
        return cells * (8 * len(request.layers) + 1) + 16 * request.res
    return cells * (5 * len(request.layers) + 6)


def check_size(size_bytes: int, limits: MapLimits, *, least: bool = False) -> None:
    """MapLimitError when a reply of `size_bytes` (`least`: at least that) is over `map_max_bytes`."""
    if size_bytes > limits.max_bytes:
        size = f"at least {size_bytes:,}" if least else f"{size_bytes:,}"
        raise MapLimitError(
            f"map reply of {size} bytes is over zenoh.map_max_bytes = {limits.max_bytes:,}:"
            " ask for a smaller res, one layer or a bbox"
        )


def describe(request: MapRequest) -> str:
    """A short name of a request, for messages."""
    layers = "all" if request.layers == LAYERS else ",".join(request.layers)
    return f"res={request.res} layer={layers} format={request.format}"


@dataclass
class _HeavyRender:
    """One heavy render in flight: the queries for the same grid wait on `done`."""

    request: MapRequest
    version: int
    done: threading.Event = field(default_factory=threading.Event)
    body: bytes | None = None
    error: MapQueryError | None = None
    joiners: int = 0


class MapServer:
    """Answers map requests from a model; the grids (and their free masks) are cached per selector.

    `answer` is the query's entry point: it applies the `MapLimits`, renders small grids here (`render`,
    cached per posterior) and heavy ones in the child process, one at a time.
    """

    def __init__(
        self,
        workspace: Workspace,
        cache_size: int = 16,
        *,
        limits: MapLimits | None = None,
        renderer: MapRenderer | None = None,
    ) -> None:
        self.workspace = workspace
        self.limits = limits or MapLimits()
        self._renderer = renderer
        self._grids: dict[tuple[int, tuple[float, float, float, float] | None], MapGrid] = {}
        self._cache_size = cache_size
        self._lock = threading.Lock()  # queries are answered on several threads at once
        self._version: int | None = None
        self._rendered: dict[MapRequest, bytes] = {}
        self._rendering: dict[MapRequest, threading.Event] = {}
        """Renders in progress: one prediction per selector and posterior, however many ask at once."""
        self._previous: dict[MapRequest, bytes] = {}
        """The last render of each selector from an older posterior: the answer while the new one renders."""
        self._heavy: _HeavyRender | None = None
        self._heavy_kept: tuple[MapRequest, int, bytes] | None = None
        """The last heavy reply, for the same query again on the same posterior (dropped on the next)."""
        self.refused = 0

    @property
    def renderer(self) -> MapRenderer:
        """The child process of heavy renders (started at the first heavy query)."""
        if self._renderer is None:
            from missiond.mission.map_render import MapRenderer

            self._renderer = MapRenderer(self.workspace)
        return self._renderer

    def close(self) -> None:
        """Stop the renderer's process, if it was started."""
        if self._renderer is not None:
            self._renderer.close()

    def answer(self, posterior: Posterior, request: MapRequest) -> bytes:
        """The reply to a `map` query on `posterior`; MapLimitError past one of the `MapLimits`."""
        try:
            check_size(least_bytes(request), self.limits, least=True)
            if request.res * request.res > self.limits.heavy_cells:
                body = self._render_heavy(posterior, request)
            else:
                body = self.render(posterior.model, request, posterior.version)
            check_size(len(body), self.limits)
        except MapLimitError:
            self.refused += 1
            raise
        return body

    def waiting_for_heavy(self) -> int:
        """Queries waiting for the heavy render in flight (0 when none renders)."""
        with self._lock:
            return 0 if self._heavy is None else self._heavy.joiners

    def _render_heavy(self, posterior: Posterior, request: MapRequest) -> bytes:
        """One heavy render at a time: the same grid joins it (MAX_JOINERS at most), others are busy."""
        with self._lock:
            kept = self._heavy_kept
            if kept is not None and kept[1] != posterior.version:
                kept = self._heavy_kept = None  # a newer posterior: the old reply's memory goes
            if kept is not None and kept[0] == request:
                return kept[2]
            job, mine = self._heavy, self._heavy is None
            if job is None:
                job = self._heavy = _HeavyRender(request, posterior.version)
            elif job.request == request and job.joiners < MAX_JOINERS:
                job.joiners += 1
            else:
                raise MapLimitError(
                    f"busy: a {describe(job.request)} map is rendering (one grid over"
                    f" zenoh.map_heavy_cells = {self.limits.heavy_cells:,} cells at a time): ask again"
                )
        if mine:
            self._run_heavy(job, posterior)
        elif not job.done.wait(self.limits.timeout_s + JOIN_MARGIN_S):
            raise MapLimitError(f"map render took over zenoh.map_timeout_s = {self.limits.timeout_s:g} s")
        if job.error is not None:
            raise job.error
        assert job.body is not None
        return job.body

    def _run_heavy(self, job: _HeavyRender, posterior: Posterior) -> None:
        try:
            job.body = self.renderer.render(posterior.state, posterior.version, job.request, self.limits)
        except MapQueryError as exc:
            job.error = exc
        finally:
            with self._lock:
                self._heavy = None
                if job.body is not None:
                    self._heavy_kept = (job.request, job.version, job.body)
            job.done.set()

    def grid_for(self, request: MapRequest) -> MapGrid:
        """The (cached) grid of a request."""
        key = (request.res, request.bbox_m)
        with self._lock:
            found = self._grids.get(key)
        if found is None:
            found = map_grid(self.workspace, request)
            with self._lock:
                if len(self._grids) >= self._cache_size:
                    self._grids.pop(next(iter(self._grids)))
                self._grids[key] = found
        return found

    def render(self, model: Regressor, request: MapRequest, version: int | None = None) -> bytes:
        """The grid the request asks for, as `.npz` or JSON bytes.

        With the belief's `version`, the bytes are kept until the next posterior: between two updates
        every query with the same selector is answered without predicting again. When a new posterior
        arrives, a selector asked before is answered at once from its last render while the new one is
        predicted in the background, so a query never waits for a prediction it has an answer for
        (stale by at most one update); only a selector never asked before is predicted in the query.
        """
        if version is None:
            return render(model, self.grid_for(request), request)
        with self._lock:
            if version != self._version:
                self._previous.update(self._rendered)
                while len(self._previous) > self._cache_size:
                    self._previous.pop(next(iter(self._previous)))
                self._version, self._rendered, self._rendering = version, {}, {}
            found = self._rendered.get(request)
            busy = self._rendering.get(request)
            previous = self._previous.get(request)
            mine = found is None and busy is None
            if mine:  # this caller starts the render; the others wait for it or take the previous one
                busy = self._rendering[request] = threading.Event()
        if found is not None:
            return found
        assert busy is not None
        if mine and previous is not None:
            worker = threading.Thread(
                target=self._render_into, args=(model, request, version, busy), name="map render", daemon=True
            )
            worker.start()
            return previous
        if mine:
            return self._render_into(model, request, version, busy)
        if previous is not None:
            return previous
        busy.wait(RENDER_WAIT_S)
        with self._lock:
            found = self._rendered.get(request)
        return found if found is not None else render(model, self.grid_for(request), request)

    def _render_into(
        self, model: Regressor, request: MapRequest, version: int, done: threading.Event
    ) -> bytes:
        """Predict, keep the bytes for this version's later queries, and wake whoever waits for them."""
        try:
            found = render(model, self.grid_for(request), request)
            with self._lock:
                if version == self._version and len(self._rendered) < self._cache_size:
                    self._rendered[request] = found
        finally:
            done.set()
        return found


def render(model: Regressor, cells: MapGrid, request: MapRequest) -> bytes:
    """Predict on `cells` and pack the requested layers."""
    return encode(cells, predict_layers(model, cells, request), request.format)


def predict_layers(model: Regressor, cells: MapGrid, request: MapRequest) -> dict[str, NDArray[np.float64]]:
    """The requested layers on `cells`, each (len(y_m), len(x_m))."""
    mean, var = model.predict(cells.points)
    shape = cells.free.shape
    layers: dict[str, NDArray[np.float64]] = {}
    if "mean" in request.layers:
        layers["mean"] = np.asarray(mean).reshape(shape)
    if "var" in request.layers:
        layers["var"] = np.asarray(var).reshape(shape)
    if "entropy" in request.layers:
        layers["entropy"] = entropy_from_variance(np.maximum(np.asarray(var), 1e-12)).reshape(shape)
    return layers


def encode(cells: MapGrid, layers: dict[str, NDArray[np.float64]], fmt: Literal["npz", "json"]) -> bytes:
    """The `.npz` archive or the JSON object of a grid's cells and layers."""
    if fmt == "json":
        return _json(cells, layers)
    buffer = io.BytesIO()
    np.savez(buffer, x_m=cells.x_m, y_m=cells.y_m, free=cells.free, **layers)  # type: ignore[arg-type]
    return buffer.getvalue()


def _json(cells: MapGrid, layers: dict[str, NDArray[np.float64]]) -> bytes:
    """JSON with NaN as null, built by numpy's `tolist` and json's C encoder (no Python loop a value).

    The encoder writes a non-finite float as `NaN`, `Infinity` or `-Infinity`; in a body of numbers,
    booleans and these keys those words occur nowhere else, so replacing them gives what encoding None
    for each would, byte for byte.
    """
    body: dict[str, object] = {
        "x_m": cells.x_m.tolist(),
        "y_m": cells.y_m.tolist(),
        "free": cells.free.tolist(),
    }
    body.update({name: array.tolist() for name, array in layers.items()})
    text = json.dumps(body)
    if "NaN" in text or "Infinity" in text:
        text = text.replace("-Infinity", "null").replace("Infinity", "null").replace("NaN", "null")
    return text.encode()
