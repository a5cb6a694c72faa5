"""The survey a surveyor flies: a boustrophedon (lawnmower) over the reachable water, fitted to the budget.

Lanes run parallel to the longer side of the area, so the pattern has as few turns as the area allows:
along the direction in which the reachable free water is narrowest across (the least width of its convex
hull, found on the hull's edge directions as rotating calipers do; a tie, within 5 %, goes to the one
nearest the x axis). `heading_deg` fixes the direction instead (0: lanes along +x). Parallel lines are
centred across the free space and clipped to it, giving one or more lane pieces per line where land or an
obstacle cuts it. They are flown in boustrophedon order, every other line reversed, starting with
whichever end of the pattern is nearest the start. Consecutive pieces are joined straight when that is
collision-free, else by the shortest 8-connected path on a conservative occupancy grid (A*), shortened by
string-pulling with exact segment checks: where land cuts a lane the boat follows the shore to the lane's
next piece. A piece that cannot be reached on the grid (a channel narrower than the grid can resolve) is
skipped.

The spacing is chosen as a survey team chooses it: the most lines (down to `min_line_spacing_m`) whose
whole pattern, approach and turns included, fits the budget of the call, so the survey covers the whole
workspace instead of spending the budget on one corner. What that leaves, up to a lane and a turn, is
spent on a partial lane (`fill_budget`): from the end of the last line the boat steps back half a
spacing and flies the midline between the last two lines (then the next gap, turning each time) until
the budget is spent, sampling the last gap twice as densely instead of ending the mission early. With
one line the partial lanes lie a quarter of a spacing either side of it. `line_spacing_m` fixes the
spacing instead (at most that far apart: lines are spread evenly), and the pattern is then truncated to
the budget.

Each call returns the whole survey from `start`: a lawnmower is not adaptive, so the daemon plans it
once per mission (a replan starts a new pattern, fitted to what is left). The heading, lane pieces and
detour grids are cached per reachable region. `expected_information` is the mean entropy along the path.
"""

from __future__ import annotations

import heapq
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from shapely import affinity
from shapely.geometry import LineString
from shapely.geometry.base import BaseGeometry

from missiond.options import Options, option
from missiond.planning.entropy import scored_route
from missiond.planning.occupancy import OccupancyGrid
from missiond.planning.protocol import Belief, PointLike
from missiond.planning.request import PlanRequest
from missiond.planning.route import Route, polyline_length_m, truncate_polyline
from missiond.planning.timing import Stopwatch
from missiond.planning.workspace import Workspace

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

_LANE_INSETS_M = (0.0, 1e-6, 1e-3, 1e-2, 0.1)
"""How far a lane piece's ends are pulled in, in turn, when its clipped ends test as not free."""

_WIDTH_TIE = 0.05
"""Directions at most this much wider than the narrowest count as a tie (see `narrowest_heading_deg`).

On the shoreline bench window the hull's narrowest direction is 1.4 degrees off the x axis and 1.5 %
narrower: it saves no lane, and the tilted lanes mapped 3 % worse on each of three seeds."""

_NEIGHBOURS = [(di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1) if (di, dj) != (0, 0)]


@dataclass(frozen=True)
class LawnmowerOptions(Options):
    """Settings of `Lawnmower`: by default the lanes follow the longer side and the spacing is fitted."""

    line_spacing_m: float | None = option(
        None, 0.0, 10000.0, open_low=True, doc="lane spacing (unset: the narrowest whose whole survey fits)"
    )
    min_line_spacing_m: float = option(
        2.0, 0.0, None, open_low=True, doc="a fitted spacing never goes below this"
    )
    heading_deg: float | None = option(
        None, -360.0, 360.0, doc="lane direction, 0: along +x (unset: along the area's longer side)"
    )
    fill_budget: bool = option(
        True, doc="with a fitted spacing, spend what the last full line leaves on a partial lane"
    )
    grid_cell_m: float | None = option(
        None, 0.0, None, open_low=True, doc="detour grid cell (None: spacing / 4, at most max_grid_cell_m)"
    )
    max_grid_cell_m: float = option(5.0, 0.0, None, open_low=True, doc="coarsest default detour grid cell")
    min_lane_m: float = option(1.0, 0.0, None, doc="lane pieces shorter than this are dropped")
    seed: int | None = option(0, doc="unused (the pattern is deterministic); every planner takes a seed")


@dataclass(frozen=True)
class _Frame:
    """The reachable free water rotated so that the lanes run along +x, and its extent in that frame."""

    free: BaseGeometry
    heading_deg: float
    x0: float
    y0: float
    x1: float
    y1: float

    @property
    def across_m(self) -> float:
        """Extent of the free space across the lanes."""
        return self.y1 - self.y0

    def line_y(self, lanes: int, k: float) -> float:
        """Where line `k` (fractional for the partial lanes) of `lanes` centred lines lies across."""
        return self.y0 + (k + 0.5) * self.across_m / lanes


class Lawnmower:
    """Boustrophedon coverage survey, collision-free around obstacles (see the module docstring).

    After each `plan`, `last_spacing_m` is the lane spacing it flew (fitted or configured) and
    `last_heading_deg` the lanes' direction (0: along +x).
    """

    def __init__(self, workspace: Workspace, options: LawnmowerOptions | None = None) -> None:
        self.workspace = workspace
        self.options = options or LawnmowerOptions()
        self.last_spacing_m = math.nan
        self.last_heading_deg = math.nan
        self._frames: dict[int, _Frame] = {}
        self._pieces: dict[tuple[int, float], list[FloatArray]] = {}
        self._grids: dict[tuple[int, float], OccupancyGrid] = {}

    def reset(self) -> None:
        """Drop the cached lanes and grids (the pattern itself is deterministic)."""
        self._frames.clear()
        self._pieces.clear()
        self._grids.clear()
        self.last_spacing_m = math.nan
        self.last_heading_deg = math.nan

    def plan(self, start: PointLike, belief: Belief, budget_m: float) -> Route:
        """The survey from `start`, truncated to `budget_m` (which it spends when the spacing is fitted)."""
        request = PlanRequest.open(self, self.workspace, start, budget_m)
        if request.exhausted:
            return request.empty()
        root, watch = request.root, request.watch
        ws = self.workspace.reachable_from(root)
        with watch("lanes"):
            frame = self._frame(ws)
            lanes = self._lane_count(ws, frame, root, request.budget_m)
        self.last_spacing_m = frame.across_m / lanes
        self.last_heading_deg = frame.heading_deg
        pattern = self._pattern(ws, frame, root, lanes, watch)
        if pattern is None:
            return request.empty(
                f"no lane of {self.options.min_lane_m:g} m fits the free space at this line spacing"
            )
        survey_m = polyline_length_m(pattern)
        if self.options.fill_budget and self.options.line_spacing_m is None:
            with watch("partial lane"):
                pattern = self._fill(ws, frame, pattern, lanes, request.budget_m)
        logger.info(
            "lawnmower: %d lanes %.1f m apart at %.1f deg, survey %.0f m, with partial lanes %.0f m, "
            "budget %.0f m",
            lanes,
            self.last_spacing_m,
            frame.heading_deg,
            survey_m,
            polyline_length_m(pattern),
            request.budget_m,
        )
        return scored_route(request, truncate_polyline(pattern, request.budget_m), belief)

    # --- lanes ---------------------------------------------------------------------------------------

    def _frame(self, ws: Workspace) -> _Frame:
        """The lanes' frame of `ws`: the configured heading, or the one along the longer side."""
        key = id(ws)
        if key not in self._frames:
            heading = self.options.heading_deg
            if heading is None:
                heading = narrowest_heading_deg(ws.free_region)
            free = affinity.rotate(ws.free_region, -heading, origin=(0.0, 0.0))
            self._frames[key] = _Frame(free, heading, *free.bounds)
        return self._frames[key]

    def _lane_count(self, ws: Workspace, frame: _Frame, root: FloatArray, budget_m: float) -> int:
        """Lines across the free space: from the configured spacing, or the most whose pattern fits.

        The fitted count is searched twice: first on a cheap lower bound of the pattern's length (the
        lanes, plus one spacing per change of line), then on whole patterns below that count.
        """
        opts = self.options
        across = frame.across_m
        if opts.line_spacing_m is not None:
            return max(1, math.ceil(across / opts.line_spacing_m - 1e-9))
        most = max(1, math.ceil(across / opts.min_line_spacing_m - 1e-9))

        def bound_fits(n: int) -> bool:
            lanes = sum(_piece_m(p) for line in self._lines(ws, frame, n) for p in line)
            return lanes + (n - 1) * across / n <= budget_m

        def pattern_fits(n: int) -> bool:
            pattern = self._pattern(ws, frame, root, n, Stopwatch())
            return pattern is not None and polyline_length_m(pattern) <= budget_m

        return _largest(1, _largest(1, most, bound_fits), pattern_fits)

    def _lines(self, ws: Workspace, frame: _Frame, lanes: int) -> list[list[FloatArray]]:
        """Per non-empty line of `lanes` centred ones, its lane pieces in order along +lane.

        Centred: each line is half a spacing from its neighbours' midlines and the outer ones half a
        spacing from the edge.
        """
        lines = [self._pieces_at(ws, frame, frame.line_y(lanes, k)) for k in range(lanes)]
        return [pieces for pieces in lines if pieces]

    def _pieces_at(self, ws: Workspace, frame: _Frame, y: float) -> list[FloatArray]:
        """The lane pieces (each (2, 2): entry, exit, in the world frame) of the line at `y`, along +lane."""
        key = (id(ws), y)
        if key in self._pieces:
            return self._pieces[key]
        cut = frame.free.intersection(LineString([(frame.x0 - 1.0, y), (frame.x1 + 1.0, y)]))
        parts = [
            g
            for g in getattr(cut, "geoms", [cut])
            if isinstance(g, LineString) and g.length >= self.options.min_lane_m
        ]
        pieces = []
        for part in sorted(parts, key=lambda g: g.bounds[0]):
            xs = np.array(part.coords)[:, 0]
            seg = LineString([(xs.min(), y), (xs.max(), y)])
            back = np.array(affinity.rotate(seg, frame.heading_deg, origin=(0.0, 0.0)).coords)
            piece = _inset_until_free(ws, back)
            if piece is not None:
                pieces.append(piece)
        self._pieces[key] = pieces
        return pieces

    # --- pattern -------------------------------------------------------------------------------------

    def _pattern(
        self, ws: Workspace, frame: _Frame, root: FloatArray, lanes: int, watch: Stopwatch
    ) -> FloatArray | None:
        """The whole survey from `root` over `lanes` lines, or None when no lane fits."""
        lines = self._lines(ws, frame, lanes)
        if not lines:
            return None
        # Four ways to fly the pattern: first or last line first, each along or against +lane.
        ends = [lines[0][0][0], lines[0][-1][-1], lines[-1][0][0], lines[-1][-1][-1]]
        first = int(np.argmin([np.linalg.norm(e - root) for e in ends]))
        order = lines if first < 2 else lines[::-1]
        flip = first in (1, 3)
        cell = self._cell_m(frame.across_m / lanes)
        with watch("detours"):
            return self._fly(ws, root.reshape(1, 2), _boustrophedon(order, flip), cell, math.inf)

    def _fill(
        self, ws: Workspace, frame: _Frame, pattern: FloatArray, lanes: int, budget_m: float
    ) -> FloatArray:
        """`pattern` followed by partial lanes in the gaps next to its last line, until `budget_m` is spent.

        The midlines are flown from the gap beside the last line inwards, each against the direction of
        the line before it, so every partial lane starts half a spacing from where the boat is.
        """
        if polyline_length_m(pattern) >= budget_m:
            return pattern
        along, across = _in_frame(frame, pattern[-1])
        ends_high = across >= 0.5 * (frame.y0 + frame.y1)
        if lanes == 1:
            positions = [-0.25, 0.25]
        else:
            midlines = [k + 0.5 for k in range(lanes - 1)]
            positions = midlines[::-1] if ends_high else midlines
        forward = along < 0.5 * (frame.x0 + frame.x1)  # the last line ended at its low end: fly back up
        pieces: list[FloatArray] = []
        for k in positions:
            line = self._pieces_at(ws, frame, frame.line_y(lanes, k))
            if not line:
                continue
            pieces.extend(line if forward else [p[::-1] for p in line[::-1]])
            forward = not forward
        cell = self._cell_m(frame.across_m / lanes)
        return self._fly(ws, pattern, pieces, cell, budget_m)

    def _fly(
        self, ws: Workspace, route: FloatArray, pieces: Sequence[FloatArray], cell_m: float, budget_m: float
    ) -> FloatArray:
        """`route` extended through `pieces` in order, joined by collision-free links, until `budget_m`."""
        parts: list[FloatArray] = [route]
        length_m = polyline_length_m(route)
        end = route[-1]
        for piece in pieces:
            if length_m >= budget_m:
                break
            link = self._connect(ws, end, piece[0], cell_m)
            if link is None:
                # Logged at debug: the spacing search builds many candidate patterns.
                logger.debug("lawnmower: lane piece at (%.1f, %.1f) unreachable, skipped", *piece[0])
                continue
            parts.extend([link[1:], piece[1:]] if link.shape[0] > 1 else [piece[1:]])
            length_m += polyline_length_m(link) + _piece_m(piece)
            end = piece[-1]
        waypoints = np.vstack(parts)
        keep = np.concatenate([[True], np.any(np.diff(waypoints, axis=0) != 0, axis=1)])
        kept: FloatArray = waypoints[keep]
        return kept

    # --- detours -------------------------------------------------------------------------------------

    def _cell_m(self, spacing_m: float) -> float:
        opts = self.options
        return opts.grid_cell_m or min(spacing_m / 4.0, opts.max_grid_cell_m)

    def _grid(self, ws: Workspace, cell_m: float) -> OccupancyGrid:
        key = (id(ws), cell_m)
        if key not in self._grids:
            self._grids[key] = OccupancyGrid(ws.free_region, cell_m)
        return self._grids[key]

    def _connect(self, ws: Workspace, a: FloatArray, b: FloatArray, cell_m: float) -> FloatArray | None:
        """A collision-free polyline a -> b: straight if possible, else grid A* plus string-pulling."""
        if ws.segment_free(a, b):
            return np.vstack([a, b])
        grid = self._grid(ws, cell_m)
        ca, cb = self._attach(ws, grid, a), self._attach(ws, grid, b)
        if ca is None or cb is None:
            return None
        cells = _astar(grid.free, ca, cb)
        if cells is None:
            return None
        centres = grid.centre_of(np.array([c[0] for c in cells]), np.array([c[1] for c in cells]))
        return _string_pull(ws, np.vstack([a, centres, b]))

    @staticmethod
    def _attach(ws: Workspace, grid: OccupancyGrid, p: NDArray[np.float64]) -> tuple[int, int] | None:
        """The nearest free grid cell whose centre `p` sees along a collision-free segment."""
        i, j, _ = grid.cells_of(p.reshape(1, 2))
        reach = 4
        while reach <= 64:
            gi, gj = np.meshgrid(
                np.arange(i[0] - reach, i[0] + reach + 1), np.arange(j[0] - reach, j[0] + reach + 1)
            )
            ii, jj = gi.ravel(), gj.ravel()
            on = (ii >= 0) & (jj >= 0) & (ii < grid.shape[0]) & (jj < grid.shape[1])
            ii, jj = ii[on], jj[on]
            ii, jj = ii[grid.free[ii, jj]], jj[grid.free[ii, jj]]
            if ii.size:
                centres = grid.centre_of(ii, jj)
                order = np.argsort(np.linalg.norm(centres - p, axis=1))[:32]
                visible = ws.segments_free(np.broadcast_to(p, (order.size, 2)), centres[order])
                if visible.any():
                    k = order[int(np.argmax(visible))]
                    return int(ii[k]), int(jj[k])
            reach *= 2
        return None


def narrowest_heading_deg(region: BaseGeometry) -> float:
    """The lane direction in [0, 180) degrees along which `region` is narrowest across.

    The least width of a convex polygon is found with one side flush to one of its edges (rotating
    calipers), so the hull's edge directions (and the axes) are the only candidates. Of directions
    within `_WIDTH_TIE` of the narrowest (a square, a raster window's jagged edge), the one nearest the
    x axis is taken: a turn or two saved is not worth lanes askew to the window.
    """
    hull = region.convex_hull
    ring = np.asarray(getattr(hull, "exterior", hull).coords, dtype=np.float64).reshape(-1, 2)
    if ring.shape[0] < 2:
        return 0.0
    edges = np.diff(ring, axis=0)
    edges = edges[np.linalg.norm(edges, axis=1) > 0.0]
    angles = np.unique(
        np.concatenate([[0.0, 90.0], np.degrees(np.arctan2(edges[:, 1], edges[:, 0])) % 180.0])
    )
    rad = np.radians(angles)
    normals = np.column_stack([-np.sin(rad), np.cos(rad)])
    projected = ring @ normals.T
    widths = projected.max(axis=0) - projected.min(axis=0)
    narrowest = widths <= widths.min() * (1.0 + _WIDTH_TIE) + 1e-9
    off_axis = np.minimum(angles, 180.0 - angles)
    best = min(np.flatnonzero(narrowest), key=lambda i: (off_axis[i], angles[i]))
    return float(angles[best]) % 180.0


def _in_frame(frame: _Frame, point: FloatArray) -> tuple[float, float]:
    """`point`'s coordinates along and across the lanes (the lanes' frame)."""
    rad = math.radians(frame.heading_deg)
    c, s = math.cos(rad), math.sin(rad)
    return float(c * point[0] + s * point[1]), float(-s * point[0] + c * point[1])


def _piece_m(piece: FloatArray) -> float:
    return float(np.linalg.norm(piece[1] - piece[0]))


def _inset_until_free(ws: Workspace, piece: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """The lane piece, pulled in at both ends until its exact check passes (None if it never does).

    Its ends lie on the free region's boundary, where round-off can put them a hair outside.
    """
    direction = piece[1] - piece[0]
    length = float(np.linalg.norm(direction))
    for inset_m in _LANE_INSETS_M:
        if 2.0 * inset_m >= length:
            break
        shift = direction * (inset_m / length)
        a, b = piece[0] + shift, piece[1] - shift
        if ws.segment_free(a, b):
            return np.vstack([a, b])
    return None


def _largest(lo: int, hi: int, fits: Callable[[int], bool]) -> int:
    """The largest n in [lo, hi] with fits(n), by bisection (fits is taken as monotone); lo if none."""
    if fits(hi):
        return hi
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if fits(mid):
            lo = mid
        else:
            hi = mid
    return lo


def _boustrophedon(lines: list[list[NDArray[np.float64]]], flip: bool) -> list[NDArray[np.float64]]:
    """The lane pieces in flying order: every other line reversed, pieces in the direction of travel."""
    out: list[NDArray[np.float64]] = []
    for k, pieces in enumerate(lines):
        if (k % 2 == 1) != flip:
            out.extend(piece[::-1] for piece in pieces[::-1])
        else:
            out.extend(pieces)
    return out


def _astar(free: NDArray[np.bool_], a: tuple[int, int], b: tuple[int, int]) -> list[tuple[int, int]] | None:
    """Shortest 8-connected path of free cells a -> b (octile heuristic), or None."""
    rows, cols = free.shape
    sqrt2 = math.sqrt(2.0)

    def heuristic(c: tuple[int, int]) -> float:
        di, dj = abs(c[0] - b[0]), abs(c[1] - b[1])
        return max(di, dj) + (sqrt2 - 1.0) * min(di, dj)

    g = {a: 0.0}
    came: dict[tuple[int, int], tuple[int, int]] = {}
    heap = [(heuristic(a), a)]
    while heap:
        _, c = heapq.heappop(heap)
        if c == b:
            out = [c]
            while out[-1] in came:
                out.append(came[out[-1]])
            return out[::-1]
        gc = g[c]
        for di, dj in _NEIGHBOURS:
            n = (c[0] + di, c[1] + dj)
            if not (0 <= n[0] < rows and 0 <= n[1] < cols) or not free[n]:
                continue
            cost = gc + (sqrt2 if di and dj else 1.0)
            if cost < g.get(n, math.inf):
                g[n] = cost
                came[n] = c
                heapq.heappush(heap, (cost + heuristic(n), n))
    return None


def _string_pull(ws: Workspace, points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Drop waypoints while the shortcut stays collision-free (greedy, farthest visible first)."""
    out = [points[0]]
    i = 0
    last = points.shape[0] - 1
    while i < last:
        candidates = np.arange(last, i, -1)
        visible = ws.segments_free(np.broadcast_to(points[i], (candidates.size, 2)), points[candidates])
        j = int(candidates[int(np.argmax(visible))]) if visible.any() else i + 1
        out.append(points[j])
        i = j
    return np.vstack(out)
