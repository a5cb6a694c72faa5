"""The `map` query: a grid of the newest posterior, shaped by the selector's parameters.

    missiond/usv1/map?res=100;layer=all;bbox=0,0,100,100;format=npz

- `res`: cells a side, 2..1000 (default 100);
- `layer`: `mean`, `var`, `entropy` or `all` (default);
- `bbox`: `x0,y0,x1,y1` in local metres, x0 < x1 and y0 < y1 (default: the workspace);
- `format`: `npz` (default: `x_m`, `y_m` cell centres, one (len(y_m), len(x_m)) array per layer, `free`,
  `prediction`) or `json` (the same arrays as nested lists, NaN as null).

Parameters are separated by `;` (zenoh's form) or `&`. Anything else is a `MapSelectorError` naming the
parameter, which the bus answers with `reply_err`.

Replies are bounded (`zenoh.map_*`, `MapLimits`): a reply over `map_max_bytes` is refused, before
predicting when its least size is already over. Grids of more than `map_heavy_cells` cells are answered
by the map renderer's process on its own zenoh session (`map_render`): the daemon declines them, so their
bytes never pass through the daemon's process or hold its GIL. There, one renders at a time (a query for
another heavy grid meanwhile is refused as busy, up to two for the same grid wait for it), and a render
past `map_timeout_s` is stopped. Each refusal is a `MapLimitError` naming the option.

A grid of more than `EXACT_CELLS` cells is predicted on nodes at the posterior's own scale and
interpolated to its cells by a bicubic spline (`prediction_grid`): the posterior varies over metres, not
over res-1000's 0.1 m cells, and a million predictions cost 20 s of a core. The scale is the shorter of
the shortest lengthscale and the inducing points' spacing (a sparse posterior's variance rises between
them: with a 200 m lengthscale, the default mission's sd varies over 5 m); the nodes are at most
1 / `NODES_PER_SCALE` of it apart, `PREDICTION_NODES` a side at most. Every reply says where it was
predicted (`prediction`: `exact`, or `cubic` with its nodes, their spacing and the scale).
"""

from __future__ import annotations

import io
import json
import math
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from missiond.bus.options import ZenohOptions
from missiond.errors import MissiondError
from missiond.field.types import Bounds
from missiond.gp import Regressor
from missiond.planning.entropy import entropy_from_variance
from missiond.planning.workspace import Workspace

if TYPE_CHECKING:
    from missiond.gp.hyperparameters import Hyperparameters
    from missiond.mission.map_render import MapRenderer

Layer = Literal["mean", "var", "entropy"]
LAYERS: tuple[Layer, ...] = ("mean", "var", "entropy")
MAX_SELECTOR = 512
RENDER_WAIT_S = 5.0
RES_RANGE = (2, 1000)
EXACT_CELLS = 40_000
"""A grid of at most this many cells (res 200) is predicted at every cell: 1 s of a core at m = 280."""
NODES_PER_SCALE = 8
"""Prediction nodes per posterior scale (`posterior_scale_m`), unless capped by `PREDICTION_NODES`."""
PREDICTION_NODES = (32, 200)
"""Nodes a side of a larger grid, at least and at most: 40,000 predictions at most, as res 200."""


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


@dataclass(frozen=True)
class PredictionGrid:
    """Where a grid's layers are predicted: every cell (`x_m` None), or nodes its cells interpolate.

    The nodes span the first to the last cell centre on each axis, so the spline never extrapolates.
    """

    x_m: NDArray[np.float64] | None = None
    y_m: NDArray[np.float64] | None = None
    scale_m: float | None = None
    """The posterior's scale the spacing follows (`posterior_scale_m`)."""

    @property
    def exact(self) -> bool:
        """Predicted at every cell."""
        return self.x_m is None or self.y_m is None

    def describe(self) -> dict[str, object]:
        """The reply's `prediction` metadata: how and where the layers were predicted."""
        if self.x_m is None or self.y_m is None:
            return {"method": "exact"}
        return {
            "method": "cubic",
            "nodes": [len(self.x_m), len(self.y_m)],
            "spacing_m": [_spacing(self.x_m), _spacing(self.y_m)],
            "scale_m": self.scale_m,
            "x_m": self.x_m.tolist(),
            "y_m": self.y_m.tolist(),
        }


def _spacing(nodes: NDArray[np.float64]) -> float:
    return float(nodes[1] - nodes[0]) if len(nodes) > 1 else 0.0


def shortest_lengthscale_m(hyper: Hyperparameters | None) -> float | None:
    """The shortest scale the posterior varies over, metres (None: no posterior yet, or not known).

    The least of both axes' and the detail kernel's lengthscales; an attentive kernel's smallest base
    lengthscale (stretched, with `attentive_ard`, by its learned per-axis lengthscale).
    """
    if hyper is None:
        return None
    if hyper.attentive is not None:
        base = min(hyper.attentive.base_lengthscales_m)
        stretch = hyper.attentive.stretch_m
        return base if stretch is None else base * min(hyper.lengthscale_m) / stretch
    return float(min(*hyper.lengthscale_m, *(hyper.detail_lengthscale_m or ())))


def inducing_spacing_m(model: object) -> float | None:
    """The median distance from each inducing point to its nearest (None: a model without them)."""
    points = getattr(model, "inducing_points", None)
    if points is None or len(points) < 2:
        return None
    from scipy.spatial import cKDTree

    distances, _ = cKDTree(np.asarray(points, dtype=np.float64)).query(points, k=2)
    return float(np.median(distances[:, 1]))


def posterior_scale_m(model: Regressor) -> float | None:
    """The shortest distance the posterior varies over: a lengthscale, or the inducing points' spacing."""
    scales = [v for v in (shortest_lengthscale_m(model.hyperparameters), inducing_spacing_m(model)) if v]
    return min(scales) if scales else None


def prediction_grid(cells: MapGrid, scale_m: float | None) -> PredictionGrid:
    """Every cell for a grid of at most `EXACT_CELLS`, else nodes at the posterior's scale.

    Each axis gets `extent * NODES_PER_SCALE / scale` nodes (within `PREDICTION_NODES`); an axis that
    would need as many nodes as it has cells is predicted at every cell of the grid.
    """
    nx, ny = len(cells.x_m), len(cells.y_m)
    if nx * ny <= EXACT_CELLS or scale_m is None or not math.isfinite(scale_m) or scale_m <= 0:
        return PredictionGrid()
    least, most = PREDICTION_NODES
    counts = []
    for axis in (cells.x_m, cells.y_m):
        wanted = math.ceil((axis[-1] - axis[0]) * NODES_PER_SCALE / scale_m) + 1
        counts.append(min(max(wanted, least), most))
    if counts[0] >= nx or counts[1] >= ny:
        return PredictionGrid()
    x_m = np.linspace(cells.x_m[0], cells.x_m[-1], counts[0])
    y_m = np.linspace(cells.y_m[0], cells.y_m[-1], counts[1])
    if not (np.all(np.diff(x_m) > 0) and np.all(np.diff(y_m) > 0)):
        return PredictionGrid()  # a bbox narrower than float64 resolves: the spline needs distinct nodes
    return PredictionGrid(x_m, y_m, float(scale_m))


def prediction_for(model: Regressor, cells: MapGrid) -> PredictionGrid:
    """Where `render` predicts `cells` (the posterior's scale is only looked at for a large grid)."""
    if len(cells.x_m) * len(cells.y_m) <= EXACT_CELLS:
        return PredictionGrid()
    return prediction_grid(cells, posterior_scale_m(model))


def spline_matrix(nodes: NDArray[np.float64], at: NDArray[np.float64]) -> NDArray[np.float64]:
    """(len(at), len(nodes)) weights: the cubic spline through values at `nodes`, evaluated at `at`.

    The spline is linear in its values, so interpolating the identity gives its weights once per axis,
    and a grid of values v (ny, nx) is `Wy @ v @ Wx.T`: two matrix products, no Python loop.
    """
    from scipy.interpolate import make_interp_spline

    spline = make_interp_spline(nodes, np.eye(len(nodes)), k=min(3, len(nodes) - 1))
    return np.asarray(spline(at), dtype=np.float64)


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


def renders_in_child(request: MapRequest, limits: MapLimits) -> bool:
    """A heavy grid within `map_max_bytes` at least: the map renderer's session answers it.

    The daemon and the renderer both decide by this (the same selector, the same limits), so exactly
    one of them replies to each query.
    """
    heavy = request.res * request.res > limits.heavy_cells
    return heavy and least_bytes(request) <= limits.max_bytes


def describe(request: MapRequest) -> str:
    """A short name of a request, for messages."""
    layers = "all" if request.layers == LAYERS else ",".join(request.layers)
    return f"res={request.res} layer={layers} format={request.format}"


class MapServer:
    """Answers map requests from a model; the grids (and their free masks) are cached per selector.

    `declines` says which queries the map renderer's session answers (heavy grids); `answer` applies the
    `MapLimits` to the rest and renders them here (`render`, cached per posterior).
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
        self._in_background = 0
        """Renders running behind a query's back (one at most)."""
        self.refused = 0

    @property
    def renderer(self) -> MapRenderer | None:
        """The child process that answers heavy grids (None: they are refused here)."""
        return self._renderer

    def figures(self) -> dict[str, Any]:
        """What `status` reports as `map_renderer`: the renderer's counters and the daemon's refusals."""
        renderer = {} if self._renderer is None else self._renderer.figures()
        return {**renderer, "refused_by_daemon": self.refused}

    def close(self) -> None:
        """Stop the renderer's process, if it was started."""
        if self._renderer is not None:
            self._renderer.close()

    def declines(self, request: MapRequest) -> bool:
        """True when the renderer's own session answers this query (the daemon then sends no reply).

        A heavy grid whose least size is within `map_max_bytes`, while the renderer serves. A heavy grid
        before that starts the renderer (the query is then refused as starting, by `answer`).
        """
        if not renders_in_child(request, self.limits) or self._renderer is None:
            return False
        if self._renderer.serving:
            return True
        self._renderer.start()
        return False

    def answer(self, posterior: Posterior, request: MapRequest) -> bytes:
        """The reply to a `map` query on `posterior`; MapLimitError past one of the `MapLimits`."""
        try:
            check_size(least_bytes(request), self.limits, least=True)
            if request.res * request.res > self.limits.heavy_cells:
                raise self._not_serving()
            body = self.render(posterior.model, request, posterior.version)
            check_size(len(body), self.limits)
        except MapLimitError:
            self.refused += 1
            raise
        return body

    def _not_serving(self) -> MapLimitError:
        """Why a heavy grid is refused here (the renderer's session answers them once it serves)."""
        over = f"grids over zenoh.map_heavy_cells = {self.limits.heavy_cells:,} cells"
        if self._renderer is None:
            return MapLimitError(f"{over} are answered by the map renderer, and none runs here")
        if self._renderer.closed:
            return MapLimitError("the map renderer is closed: the daemon is stopping")
        starting_s = self._renderer.starting_s
        if starting_s is not None and starting_s > self.limits.timeout_s:
            return MapLimitError(  # its priority: the machine has had no CPU time to spare for it
                f"the map renderer (it answers {over}) has been starting for {starting_s:.0f} s, longer"
                f" than zenoh.map_timeout_s = {self.limits.timeout_s:g} s: it runs at"
                f" {self._renderer.priority or 'a low priority'}, on CPU time the mission leaves over,"
                " and has had none; ask again later"
            )
        return MapLimitError(f"the map renderer (it answers {over}) is starting: ask again in a few seconds")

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
        (stale by the updates that come while one background render runs: one at a time); only a
        selector never asked before is predicted in the query.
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
            if found is None and busy is None and previous is not None and self._in_background:
                # One background render at a time: in a burst of posteriors (the drain) each started
                # its own, and their predictions' memory added up. A later query renders the newest.
                return previous
            mine = found is None and busy is None
            if mine:  # this caller starts the render; the others wait for it or take the previous one
                busy = self._rendering[request] = threading.Event()
            if mine and previous is not None:
                self._in_background += 1
        if found is not None:
            return found
        assert busy is not None
        if mine and previous is not None:
            worker = threading.Thread(
                target=self._render_behind,
                args=(model, request, version, busy),
                name="map render",
                daemon=True,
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

    def _render_behind(
        self, model: Regressor, request: MapRequest, version: int, done: threading.Event
    ) -> None:
        try:
            self._render_into(model, request, version, done)
        finally:
            with self._lock:
                self._in_background -= 1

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
    """Predict on `cells` (at the posterior's scale when the grid is large) and pack the requested layers."""
    where = prediction_for(model, cells)
    return encode(cells, predict_layers(model, cells, request, where), request.format, where.describe())


def predict_layers(
    model: Regressor, cells: MapGrid, request: MapRequest, where: PredictionGrid | None = None
) -> dict[str, NDArray[np.float64]]:
    """The requested layers on `cells`, each (len(y_m), len(x_m)).

    Predicted at each cell, or on the nodes of `where` and interpolated (the variance clamped at 0:
    a spline may undershoot).
    """
    shape = cells.free.shape
    if where is None or where.x_m is None or where.y_m is None:
        mean, var = model.predict(cells.points)
        mean, var = np.asarray(mean).reshape(shape), np.asarray(var).reshape(shape)
    else:
        gx, gy = np.meshgrid(where.x_m, where.y_m)
        node_mean, node_var = model.predict(np.column_stack([gx.ravel(), gy.ravel()]))
        wx, wy = spline_matrix(where.x_m, cells.x_m), spline_matrix(where.y_m, cells.y_m)
        nodes_shape = (len(where.y_m), len(where.x_m))
        mean = wy @ np.asarray(node_mean).reshape(nodes_shape) @ wx.T
        var = np.maximum(wy @ np.asarray(node_var).reshape(nodes_shape) @ wx.T, 0.0)
    layers: dict[str, NDArray[np.float64]] = {}
    if "mean" in request.layers:
        layers["mean"] = mean
    if "var" in request.layers:
        layers["var"] = var
    if "entropy" in request.layers:
        layers["entropy"] = entropy_from_variance(np.maximum(var, 1e-12)).reshape(shape)
    return layers


def encode(
    cells: MapGrid,
    layers: dict[str, NDArray[np.float64]],
    fmt: Literal["npz", "json"],
    prediction: dict[str, object] | None = None,
) -> bytes:
    """The `.npz` archive or the JSON object of a grid's cells and layers.

    With `prediction`, the reply's metadata under that name (in the npz a 0-d string array of its JSON).
    """
    if fmt == "json":
        return _json(cells, layers, prediction)
    extra = {} if prediction is None else {"prediction": np.array(json.dumps(prediction))}
    buffer = io.BytesIO()
    np.savez(buffer, x_m=cells.x_m, y_m=cells.y_m, free=cells.free, **layers, **extra)  # type: ignore[arg-type]
    return buffer.getvalue()


def _json(
    cells: MapGrid, layers: dict[str, NDArray[np.float64]], prediction: dict[str, object] | None = None
) -> bytes:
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
    if prediction is not None:
        body["prediction"] = prediction
    text = json.dumps(body)
    if "NaN" in text or "Infinity" in text:
        text = text.replace("-Infinity", "null").replace("Infinity", "null").replace("NaN", "null")
    return text.encode()
