"""A conservative occupancy grid: a rasterised alternative to the exact shapely segment check.

A cell is free only if its centre lies at least `sample_spacing_m / 2 + cell_m * sqrt(2) / 2` inside the
free region. A segment is then checked at points at most `sample_spacing_m` apart: every point of the
segment is within `sample_spacing_m / 2` of a sample, every sample within `cell_m * sqrt(2) / 2` of a free
cell's centre, so a segment reported free is free (never a missed collision). The price is false
positives within about one cell of the boundary. The same margin makes every step between 8-neighbour
free cells collision-free, which is what the lawnmower's grid search relies on.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry.base import BaseGeometry


class OccupancyGrid:
    """Free cells of `free_region` on a regular grid of `cell_m`, conservatively rasterised."""

    def __init__(
        self, free_region: BaseGeometry, cell_m: float, sample_spacing_m: float | None = None
    ) -> None:
        if not cell_m > 0:
            raise ValueError(f"cell_m must be > 0, got {cell_m}")
        self.cell_m = float(cell_m)
        self.sample_spacing_m = float(sample_spacing_m if sample_spacing_m is not None else cell_m)
        x0, y0, x1, y1 = free_region.bounds
        self.origin_m = np.array([x0, y0], dtype=np.float64)
        self.shape = (max(1, math.ceil((y1 - y0) / cell_m)), max(1, math.ceil((x1 - x0) / cell_m)))
        margin = 0.5 * self.sample_spacing_m + self.cell_m * math.sqrt(2.0) / 2.0
        shrunk = free_region.buffer(-margin)
        ny, nx = self.shape
        cx = x0 + (np.arange(nx) + 0.5) * cell_m
        cy = y0 + (np.arange(ny) + 0.5) * cell_m
        gx, gy = np.meshgrid(cx, cy)
        if shrunk.is_empty:
            self.free = np.zeros(self.shape, dtype=bool)
        else:
            shapely.prepare(shrunk)
            self.free = np.asarray(shapely.intersects_xy(shrunk, gx, gy), dtype=bool)

    def cells_of(
        self, xy: NDArray[np.float64]
    ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.bool_]]:
        """Row, column of the cell holding each point, and whether the point is on the grid at all."""
        f = (np.asarray(xy, dtype=np.float64).reshape(-1, 2) - self.origin_m) / self.cell_m
        j = np.floor(f[:, 0]).astype(np.intp)
        i = np.floor(f[:, 1]).astype(np.intp)
        inside = (i >= 0) & (j >= 0) & (i < self.shape[0]) & (j < self.shape[1])
        return np.where(inside, i, 0), np.where(inside, j, 0), inside

    def centre_of(self, i: NDArray[np.intp], j: NDArray[np.intp]) -> NDArray[np.float64]:
        """The centres (n, 2) of cells (i, j)."""
        return self.origin_m + (np.column_stack([j, i]).astype(np.float64) + 0.5) * self.cell_m

    def points_free(self, xy: NDArray[np.float64]) -> NDArray[np.bool_]:
        """True where a point falls in a free cell."""
        i, j, inside = self.cells_of(xy)
        return inside & self.free[i, j]

    def segments_free(self, a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.bool_]:
        """True for each segment a[k] -> b[k] whose samples all fall in free cells."""
        a = np.asarray(a, dtype=np.float64).reshape(-1, 2)
        b = np.asarray(b, dtype=np.float64).reshape(-1, 2)
        if a.shape[0] == 0:
            return np.zeros(0, dtype=bool)
        length = np.linalg.norm(b - a, axis=1)
        counts = np.ceil(length / self.sample_spacing_m).astype(np.intp) + 1
        owner = np.repeat(np.arange(a.shape[0]), counts)
        starts = np.cumsum(counts) - counts
        t = (np.arange(owner.size) - starts[owner]) / np.maximum(counts[owner] - 1, 1)
        pts = a[owner] + t[:, None] * (b - a)[owner]
        ok = self.points_free(pts)
        misses = np.bincount(owner, weights=(~ok).astype(np.float64), minlength=a.shape[0])
        return np.asarray(misses == 0, dtype=bool)
