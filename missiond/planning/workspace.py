"""Where the boat may go: a geofence, obstacles and raster land, shrunk by a clearance margin.

The free region F = (fence eroded by c) minus (obstacles dilated by c) is computed once with shapely; a
point is free when F covers it and a segment is collision-free when F covers the whole segment, which is
exact (no sampling along the segment). Polygon buffers approximate arcs by chords, which lie inside the
true circle, so the margin is scaled by 1 / cos(pi / (4 quad_segs)) to never fall short of `clearance_m`.

Three interchangeable segment checks exist, chosen with `collision=`:

- `"prepared"` (default): `shapely.covers` of a prepared F over a vectorised batch of LineStrings.
- `"strtree"`: the blocked region cut into tiles in an STRtree, queried with `intersects`.
- `"raster"`: a conservative `OccupancyGrid` (never misses a collision, may refuse near boundaries).

`benchmarks/bench_planning.py` measures all three; the default is the fastest exact one there.

Example::

    ws = Workspace(bounds_m=(0, 0, 100, 100), obstacles=[[(20, 20), (40, 20), (40, 45)]], clearance_m=1.0)
    ws.segment_free((5, 5), (90, 10))
    ws = Workspace.from_raster("melville-2km-4m.npz", clearance_m=2.0)  # NaN cells are land
"""

from __future__ import annotations

import json
import logging
import math
import numbers
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, Literal, TypeAlias

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import Point, Polygon, box, shape
from shapely.geometry.base import BaseGeometry
from shapely.ops import nearest_points

from missiond.field import RasterField, load_raster
from missiond.planning.errors import PlanningError
from missiond.planning.occupancy import OccupancyGrid

logger = logging.getLogger(__name__)

Bounds: TypeAlias = tuple[float, float, float, float]
"""(x0, y0, width, height) in metres of the mission's local frame."""

Vertices: TypeAlias = Sequence[Sequence[float]]
ObstacleSpec: TypeAlias = "Sequence[Vertices | BaseGeometry] | str | os.PathLike[str]"
CollisionBackend: TypeAlias = Literal["prepared", "strtree", "raster"]

QUAD_SEGS = 8
_CHORD_FACTOR = 1.0 / math.cos(math.pi / (4 * QUAD_SEGS))
_STRTREE_TILES = 16


def _fence_polygon(bounds_m: Bounds | Vertices) -> Polygon:
    """A rectangle from (x0, y0, width, height), or a polygon from a vertex list."""
    values = list(bounds_m)
    if len(values) == 4 and all(isinstance(v, numbers.Real) for v in values):
        x0, y0, width, height = (float(v) for v in values)  # type: ignore[arg-type]
        if not (width > 0 and height > 0) or not all(map(math.isfinite, (x0, y0, width, height))):
            raise PlanningError(f"bounds_m {tuple(values)}: need finite x0, y0 and width, height > 0")
        return box(x0, y0, x0 + width, y0 + height)
    fence = Polygon([(float(p[0]), float(p[1])) for p in values])  # type: ignore[index]
    if not fence.is_valid or fence.area <= 0:
        raise PlanningError("the geofence polygon is invalid or has no area (self-intersecting?)")
    return fence


def _load_geojson(path: str | os.PathLike[str]) -> list[BaseGeometry]:
    """Geometries of a GeoJSON file (FeatureCollection, Feature or bare geometry), local metres."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise PlanningError(f"cannot read obstacles GeoJSON {path}: {exc}") from exc
    if doc.get("type") == "FeatureCollection":
        items: Iterable[Any] = (f.get("geometry") for f in doc.get("features", []))
    elif doc.get("type") == "Feature":
        items = [doc.get("geometry")]
    else:
        items = [doc]
    try:
        return [shape(g) for g in items if g]
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise PlanningError(f"obstacles GeoJSON {path}: not a valid geometry: {exc}") from exc


def _obstacle_union(obstacles: ObstacleSpec) -> BaseGeometry:
    """The union of obstacle polygons given as vertex lists, shapely geometries or a GeoJSON path."""
    if isinstance(obstacles, str | os.PathLike):
        geoms = _load_geojson(obstacles)
    else:
        geoms = []
        for k, item in enumerate(obstacles):
            geom = (
                item
                if isinstance(item, BaseGeometry)
                else Polygon([(float(p[0]), float(p[1])) for p in item])
            )
            if not geom.is_valid:
                geom = shapely.make_valid(geom)
            if geom.is_empty:
                raise PlanningError(f"obstacle {k} is empty (needs at least 3 distinct vertices)")
            geoms.append(geom)
    return shapely.union_all(geoms) if geoms else Polygon()


def _land_polygons(x: NDArray[np.float64], y: NDArray[np.float64], land: NDArray[np.bool_]) -> BaseGeometry:
    """Union of the land cells, built from one rectangle per run of land cells in each row."""
    xe = np.concatenate([[1.5 * x[0] - 0.5 * x[1]], 0.5 * (x[1:] + x[:-1]), [1.5 * x[-1] - 0.5 * x[-2]]])
    ye = np.concatenate([[1.5 * y[0] - 0.5 * y[1]], 0.5 * (y[1:] + y[:-1]), [1.5 * y[-1] - 0.5 * y[-2]]])
    padded = np.pad(land.astype(np.int8), ((0, 0), (1, 1)))
    edges = np.diff(padded, axis=1)
    rows_on, cols_on = np.nonzero(edges == 1)
    _rows_off, cols_off = np.nonzero(edges == -1)
    if rows_on.size == 0:
        return Polygon()
    boxes = shapely.box(xe[cols_on], ye[rows_on], xe[cols_off], ye[rows_on + 1])
    return shapely.union_all(boxes)


class Workspace:
    """The free region of a mission: geofence minus obstacles, both with a `clearance_m` margin.

    `bounds_m` is a rectangle `(x0, y0, width, height)` or a geofence polygon (vertex list);
    `obstacles` a list of polygons (vertex lists or shapely geometries) or a GeoJSON file in the
    mission's local frame (metres, not degrees). Raises `PlanningError` if no free space remains.
    """

    def __init__(
        self,
        bounds_m: Bounds | Vertices,
        obstacles: ObstacleSpec = (),
        clearance_m: float = 0.0,
        *,
        collision: CollisionBackend = "prepared",
        raster_cell_m: float | None = None,
    ) -> None:
        fence = _fence_polygon(bounds_m)
        self._setup(fence, _obstacle_union(obstacles), clearance_m, 0.0, collision, raster_cell_m)

    @classmethod
    def from_raster(
        cls,
        source: str | os.PathLike[str] | RasterField,
        clearance_m: float = 0.0,
        *,
        window_m: Bounds | None = None,
        obstacles: ObstacleSpec = (),
        simplify_m: float | None = None,
        collision: CollisionBackend = "prepared",
        raster_cell_m: float | None = None,
    ) -> Workspace:
        """A workspace whose bounds are the raster's and whose land (NaN cells) is an obstacle.

        `source` is a path (`.npz` or GeoTIFF) or a `missiond.field.RasterField`. The land outline is
        simplified by `simplify_m` (default half a cell) and dilated by that much more than
        `clearance_m`, so the simplification never brings the hull closer to land.
        """
        field = source if isinstance(source, RasterField) else load_raster(os.fspath(source), window_m)
        if isinstance(source, RasterField) and window_m is not None:
            field = field.cropped(window_m)
        x = np.asarray(field.x_m, dtype=np.float64)
        y = np.asarray(field.y_m, dtype=np.float64)
        cell = float(min(np.min(np.diff(x)), np.min(np.diff(y))))
        tolerance = 0.5 * cell if simplify_m is None else float(simplify_m)
        land = _land_polygons(x, y, np.asarray(field.land_mask, dtype=bool))
        extra = _obstacle_union(obstacles)
        if not extra.is_empty:
            land = shapely.union(land, extra)
        if tolerance > 0 and not land.is_empty:
            land = land.simplify(tolerance, preserve_topology=True)
        ws = cls.__new__(cls)
        ws._setup(_fence_polygon(field.bounds_m), land, clearance_m, tolerance, collision, raster_cell_m)
        return ws

    def _setup(
        self,
        fence: Polygon,
        obstacles: BaseGeometry,
        clearance_m: float,
        extra_margin_m: float,
        collision: CollisionBackend,
        raster_cell_m: float | None,
    ) -> None:
        if not (math.isfinite(clearance_m) and clearance_m >= 0):
            raise PlanningError(f"clearance_m must be finite and >= 0, got {clearance_m}")
        if collision not in ("prepared", "strtree", "raster"):
            raise PlanningError(f"collision must be 'prepared', 'strtree' or 'raster', got {collision!r}")
        self.clearance_m = float(clearance_m)
        self.fence = fence
        self.obstacles = obstacles
        self.collision: CollisionBackend = collision
        margin = (self.clearance_m + extra_margin_m) * _CHORD_FACTOR
        fence_inner = fence.buffer(-margin, quad_segs=QUAD_SEGS) if margin > 0 else fence
        blocked = obstacles.buffer(margin, quad_segs=QUAD_SEGS) if margin > 0 else obstacles
        self.blocked = blocked
        free = fence_inner.difference(blocked) if not blocked.is_empty else fence_inner
        free = free if free.is_valid else shapely.make_valid(free)
        if free.is_empty or free.area <= 0:
            raise PlanningError(
                f"no free space: the obstacles and a clearance of {self.clearance_m} m cover the whole "
                f"geofence {fence.bounds}"
            )
        self._fence_inner = fence_inner
        self._raster_cell_m = raster_cell_m
        self._set_free(free)
        self._components: dict[int, Workspace] = {}

    def _set_free(self, free: BaseGeometry) -> None:
        shapely.prepare(free)
        self.free_region = free
        self._free_box = np.array(free.bounds, dtype=np.float64)
        self._tree: shapely.STRtree | None = None
        self._grid: OccupancyGrid | None = None
        if self.collision == "strtree":
            self._build_strtree()
        elif self.collision == "raster":
            self._grid = self.occupancy_grid(self._raster_cell_m)

    def _build_strtree(self) -> None:
        x0, y0, x1, y1 = self.fence.bounds
        xs, ys = np.linspace(x0, x1, _STRTREE_TILES + 1), np.linspace(y0, y1, _STRTREE_TILES + 1)
        gx0, gy0 = np.meshgrid(xs[:-1], ys[:-1])
        gx1, gy1 = np.meshgrid(xs[1:], ys[1:])
        tiles = shapely.box(gx0.ravel(), gy0.ravel(), gx1.ravel(), gy1.ravel())
        not_free = shapely.difference(tiles, self.free_region)
        pieces = not_free[~shapely.is_empty(not_free)]
        shapely.prepare(pieces)
        self._tree = shapely.STRtree(pieces)

    # --- queries -------------------------------------------------------------------------------------

    @property
    def bounds_m(self) -> Bounds:
        """The geofence's bounding rectangle (x0, y0, width, height)."""
        x0, y0, x1, y1 = self.fence.bounds
        return (x0, y0, x1 - x0, y1 - y0)

    @property
    def free_area_m2(self) -> float:
        """Area of the free region, square metres."""
        return float(self.free_region.area)

    def occupancy_grid(self, cell_m: float | None = None) -> OccupancyGrid:
        """A conservative raster of the free region (default cell: the shorter side / 400)."""
        x0, y0, x1, y1 = self._free_box
        cell = cell_m if cell_m is not None else min(x1 - x0, y1 - y0) / 400.0
        return OccupancyGrid(self.free_region, cell)

    def points_free(self, xy: NDArray[np.float64] | Sequence[Sequence[float]]) -> NDArray[np.bool_]:
        """True for each point (n, 2) inside the free region (its boundary included)."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        ok: NDArray[np.bool_] = np.asarray(np.isfinite(pts).all(axis=1), dtype=bool)
        safe = np.where(ok[:, None], pts, 0.0)
        inside = np.asarray(shapely.intersects_xy(self.free_region, safe[:, 0], safe[:, 1]), dtype=bool)
        result: NDArray[np.bool_] = ok & inside
        return result

    def is_free(self, point: Sequence[float] | NDArray[np.float64]) -> bool:
        """True when `point` lies in the free region."""
        return bool(self.points_free(np.asarray(point, dtype=np.float64).reshape(1, 2))[0])

    def segments_free(
        self,
        a: NDArray[np.float64] | Sequence[Sequence[float]],
        b: NDArray[np.float64] | Sequence[Sequence[float]],
    ) -> NDArray[np.bool_]:
        """True for each segment a[k] -> b[k] lying entirely in the free region."""
        a = np.asarray(a, dtype=np.float64).reshape(-1, 2)
        b = np.asarray(b, dtype=np.float64).reshape(-1, 2)
        if a.shape != b.shape:
            raise ValueError(f"segment ends have shapes {a.shape} and {b.shape}")
        if a.shape[0] == 0:
            return np.zeros(0, dtype=bool)
        if self._grid is not None:
            return self._grid.segments_free(a, b)
        finite = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
        degenerate = np.all(a == b, axis=1)
        if self._tree is not None:  # the tree holds the blocked pieces: ends must be inside too
            result = self.points_free(a) & self.points_free(b)
        else:  # covering a segment covers its ends; a zero-length segment is a point
            result = finite & ~degenerate
            if degenerate.any():
                result[degenerate] = self.points_free(a[degenerate])
        todo = np.flatnonzero(result & ~degenerate)
        if todo.size:
            lines = shapely.linestrings(np.stack([a[todo], b[todo]], axis=1))
            if self._tree is not None:
                hits = self._tree.query(lines, predicate="intersects")
                clear = np.ones(todo.size, dtype=bool)
                clear[hits[0]] = False
            else:
                clear = np.asarray(shapely.covers(self.free_region, lines), dtype=bool)
            result[todo] = clear
        return result

    def segment_free(
        self, a: Sequence[float] | NDArray[np.float64], b: Sequence[float] | NDArray[np.float64]
    ) -> bool:
        """True when the segment a -> b lies entirely in the free region."""
        return bool(self.segments_free(np.asarray(a).reshape(1, 2), np.asarray(b).reshape(1, 2))[0])

    def path_free(self, waypoints: NDArray[np.float64] | Sequence[Sequence[float]]) -> bool:
        """True when every segment of the polyline is collision-free (a single point: when it is free)."""
        pts = np.asarray(waypoints, dtype=np.float64).reshape(-1, 2)
        if pts.shape[0] == 1:
            return self.is_free(pts[0])
        return bool(np.all(self.segments_free(pts[:-1], pts[1:])))

    def nearest_free_point(self, point: Sequence[float] | NDArray[np.float64]) -> NDArray[np.float64]:
        """`point` itself if free, else the closest point of the free region (nudged just inside)."""
        p = np.asarray(point, dtype=np.float64).reshape(2)
        if not np.all(np.isfinite(p)):
            raise PlanningError(f"point {tuple(p)} is not finite")
        if self.is_free(p):
            return p.copy()
        q_geom, _ = nearest_points(self.free_region, Point(p))
        q = np.array([q_geom.x, q_geom.y])
        direction = q - p
        norm = float(np.linalg.norm(direction))
        unit = direction / norm if norm > 0 else np.zeros(2)
        scale = max(1.0, float(np.abs(q).max()))
        for k in range(12):
            candidate = q + unit * scale * 1e-9 * 4.0**k
            if self.is_free(candidate):
                return candidate
        return q

    def check_start(self, start: Sequence[float] | NDArray[np.float64]) -> NDArray[np.float64]:
        """`start` as a (2,) array; raise `PlanningError` (with the nearest free point) if it is not free."""
        p = np.asarray(start, dtype=np.float64).reshape(-1)
        if p.size != 2 or not np.all(np.isfinite(p)):
            raise PlanningError(f"start must be two finite metres (x, y), got {start!r}")
        if self.is_free(p):
            return p
        nearest = self.nearest_free_point(p)
        if not self.fence.covers(Point(p)):
            where = "outside the geofence"
        elif not self.obstacles.is_empty and self.obstacles.covers(Point(p)):
            where = "inside an obstacle"
        else:
            where = f"within the {self.clearance_m:g} m clearance of an obstacle or the geofence"
        raise PlanningError(
            f"start ({p[0]:.2f}, {p[1]:.2f}) is {where}; "
            f"nearest free point ({nearest[0]:.2f}, {nearest[1]:.2f})",
            point_m=p.tolist(),
            nearest_free_m=nearest.tolist(),
        )

    def reachable_from(self, point: Sequence[float] | NDArray[np.float64]) -> Workspace:
        """This workspace restricted to the connected part of the free region holding `point`.

        Free space cut off by land (a pond behind a spit) cannot be reached, so neither sampling nor the
        entropy maximiser should go there. The pieces are cached; `point` must be free.
        """
        parts = list(getattr(self.free_region, "geoms", [self.free_region]))
        if len(parts) == 1:
            return self
        p = self.check_start(point)
        hits = np.flatnonzero(shapely.intersects_xy(np.array(parts), p[0], p[1]))
        index = int(hits[0])
        if index not in self._components:
            piece = Workspace.__new__(Workspace)
            piece.__dict__.update(self.__dict__)
            piece._components = {}
            piece._set_free(parts[index])
            self._components[index] = piece
        return self._components[index]

    def excluding(self, zone: BaseGeometry) -> Workspace:
        """A copy of this workspace whose free region also leaves out `zone` (another boat's wake).

        For one plan (`missiond.planning.fleet`): this workspace is unchanged. Raises `PlanningError`
        when nothing free remains.
        """
        free = self.free_region.difference(zone)
        free = free if free.is_valid else shapely.make_valid(free)
        if free.is_empty or free.area <= 0:
            raise PlanningError("no free space is left outside the excluded zone")
        piece = Workspace.__new__(Workspace)
        piece.__dict__.update(self.__dict__)
        piece._components = {}
        piece._set_free(free)
        return piece

    def sample_free(
        self,
        rng: np.random.Generator,
        n: int,
        center: Sequence[float] | NDArray[np.float64] | None = None,
        radius_m: float | None = None,
    ) -> NDArray[np.float64]:
        """`n` uniform free points (n, 2), optionally within `radius_m` of `center`, by rejection.

        Raises `PlanningError` when the free region (within the disc) is too small to hit.
        """
        if n <= 0:
            return np.zeros((0, 2))
        lo, hi = self._free_box[:2], self._free_box[2:]
        disc = center is not None and radius_m is not None and math.isfinite(radius_m)
        c = np.asarray(center, dtype=np.float64).reshape(2) if disc else np.zeros(2)
        r = float(radius_m) if disc and radius_m is not None else 0.0
        if disc:
            lo, hi = np.maximum(lo, c - r), np.minimum(hi, c + r)
            if np.any(hi <= lo):
                raise PlanningError(f"no free space within {r:g} m of ({c[0]:.1f}, {c[1]:.1f})")
        out: list[NDArray[np.float64]] = []
        have, batch = 0, max(64, 2 * n)
        for _ in range(200):
            pts = rng.uniform(lo, hi, size=(batch, 2))
            keep = self.points_free(pts)
            if disc:
                keep &= np.einsum("ij,ij->i", pts - c, pts - c) <= r * r
            good = pts[keep]
            out.append(good)
            have += good.shape[0]
            if have >= n:
                return np.concatenate(out)[:n]
            batch = min(65536, batch * 2)
        where = f" within {r:g} m of ({c[0]:.1f}, {c[1]:.1f})" if disc else ""
        raise PlanningError(f"could not sample {n} free points{where}: the free region there is too small")
