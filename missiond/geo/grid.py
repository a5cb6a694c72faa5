"""The map on a north-up grid of the output CRS, evaluated where the boat may go.

A GIS wants cells aligned with its CRS, so the grid is laid out in the output CRS (UTM by default) and
the model is asked at each cell centre moved into the local frame: nothing is resampled. Cells outside
the workspace (land, outside the fence) hold NaN and are written as nodata.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from affine import Affine
from numpy.typing import NDArray

from missiond.geo.frame import Frame

FloatArray = NDArray[np.float64]
Predict = Callable[[FloatArray], tuple[FloatArray, FloatArray]]
"""Mean and variance of the field at (n, 2) local points, as `missiond.gp.Regressor.predict`."""
Inside = Callable[[FloatArray], NDArray[np.bool_]]
"""True for each (n, 2) local point the map covers, e.g. `missiond.planning.Workspace.points_free`."""

DEFAULT_CELLS_PER_SIDE = 200
PREDICT_CHUNK = 1024
"""Points per predict call: an exact GP on 10,000 samples then needs 80 MB for its cross-covariance."""


@dataclass(frozen=True, eq=False)
class MapGrid:
    """Mean and variance on cells of the output CRS; row 0 is the northern row, as GeoTIFFs store it."""

    frame: Frame
    easting_m: FloatArray
    """Cell-centre eastings, west to east (nx,)."""
    northing_m: FloatArray
    """Cell-centre northings, north to south (ny,)."""
    mean: FloatArray
    variance: FloatArray
    cell_m: float

    @property
    def transform(self) -> Affine:
        """The GeoTIFF transform: cell corners of the output CRS."""
        half = self.cell_m / 2
        return Affine(
            self.cell_m,
            0.0,
            float(self.easting_m[0]) - half,
            0.0,
            -self.cell_m,
            float(self.northing_m[0]) + half,
        )

    @property
    def valid(self) -> NDArray[np.bool_]:
        """Cells the map covers (finite mean and variance)."""
        result: NDArray[np.bool_] = np.isfinite(self.mean) & np.isfinite(self.variance)
        return result

    @property
    def sd(self) -> FloatArray:
        """Posterior standard deviation."""
        sd: FloatArray = np.sqrt(np.maximum(self.variance, 0.0))
        return sd

    @property
    def entropy_nats(self) -> FloatArray:
        """Differential entropy of each cell's Gaussian, 0.5 log(2 pi e var), in nats."""
        with np.errstate(divide="ignore", invalid="ignore"):
            entropy: FloatArray = 0.5 * np.log(2.0 * math.pi * math.e * self.variance)
        return entropy

    def local_xy(self) -> tuple[FloatArray, FloatArray]:
        """Local (x, y) of every cell centre, each (ny, nx)."""
        e, n = np.meshgrid(self.easting_m, self.northing_m)
        return self.frame.from_output(e, n)

    def lat_lon(self) -> tuple[FloatArray, FloatArray]:
        """WGS84 latitude and longitude of every cell centre, each (ny, nx)."""
        x, y = self.local_xy()
        return self.frame.to_geodetic(x, y)


def map_grid(
    frame: Frame,
    bounds_m: tuple[float, float, float, float],
    predict: Predict,
    inside: Inside | None = None,
    cell_m: float | None = None,
) -> MapGrid:
    """The model on an output-CRS grid covering the local rectangle `bounds_m` (x0, y0, width, height).

    `cell_m` defaults to the longer side over 200. Cells whose centre is outside `bounds_m`, or not
    `inside`, are NaN; the model is only asked about the others, a chunk at a time.
    """
    x0, y0, width, height = bounds_m
    corners_x = np.array([x0, x0 + width, x0 + width, x0])
    corners_y = np.array([y0, y0, y0 + height, y0 + height])
    east, north = frame.to_output(corners_x, corners_y)
    cell = (
        cell_m
        if cell_m is not None
        else max(float(np.ptp(east)), float(np.ptp(north))) / DEFAULT_CELLS_PER_SIDE
    )
    if not (math.isfinite(cell) and cell > 0):
        raise ValueError(f"map grid cell {cell!r} must be finite and > 0 (bounds_m {bounds_m})")
    easting = np.arange(math.floor(east.min() / cell), math.ceil(east.max() / cell)) * cell + cell / 2
    northing = (np.arange(math.floor(north.min() / cell), math.ceil(north.max() / cell)) * cell + cell / 2)[
        ::-1
    ]
    e, n = np.meshgrid(easting, northing)
    x, y = frame.from_output(e, n)
    points = np.column_stack([x.ravel(), y.ravel()])
    covered = (
        (points[:, 0] >= x0)
        & (points[:, 0] <= x0 + width)
        & (points[:, 1] >= y0)
        & (points[:, 1] <= y0 + height)
    )
    if inside is not None and covered.any():
        covered[covered] = inside(points[covered])
    mean, variance = np.full(points.shape[0], np.nan), np.full(points.shape[0], np.nan)
    todo = np.flatnonzero(covered)
    for start in range(0, todo.size, PREDICT_CHUNK):
        chunk = todo[start : start + PREDICT_CHUNK]
        mu, var = predict(points[chunk])
        mean[chunk], variance[chunk] = np.asarray(mu, np.float64), np.asarray(var, np.float64)
    shape = e.shape
    return MapGrid(frame, easting, northing, mean.reshape(shape), variance.reshape(shape), cell)


def grid_from_local(
    frame: Frame,
    x_m: npt.ArrayLike,
    y_m: npt.ArrayLike,
    mean: npt.ArrayLike,
    variance: npt.ArrayLike,
    cell_m: float | None = None,
) -> MapGrid:
    """A map on a local grid moved onto an output-CRS grid (bilinear; NaN cells stay NaN).

    `mean[i, j]` is at `(x_m[j], y_m[i])`, as the zenoh `map` key serves it: for `missiond map --out`.
    """
    from scipy.interpolate import RegularGridInterpolator

    x, y = np.asarray(x_m, np.float64), np.asarray(y_m, np.float64)
    axes = (y, x)
    options: dict[str, Any] = {"method": "linear", "bounds_error": False, "fill_value": np.nan}
    mean_at = RegularGridInterpolator(axes, np.asarray(mean, np.float64), **options)
    variance_at = RegularGridInterpolator(axes, np.asarray(variance, np.float64), **options)

    def predict(points: FloatArray) -> tuple[FloatArray, FloatArray]:
        yx = points[:, ::-1]
        return np.asarray(mean_at(yx), np.float64), np.asarray(variance_at(yx), np.float64)

    bounds = (float(x[0]), float(y[0]), float(x[-1] - x[0]), float(y[-1] - y[0]))
    return map_grid(frame, bounds, predict, None, cell_m)
