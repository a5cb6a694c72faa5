"""What the informative RRT* maximises along a route: entropy (the paper), variance, or expected error.

Every objective is a value per point, averaged along the route (length-weighted), so a route's score
is its mean value per metre, as the paper's I(v) = h(v) / d(v):

- `"entropy"` (the paper): H(x) = 1/2 log(2 pi e var(x)). The log makes a tenfold drop in variance
  worth the same anywhere: thinning the gap between two tracks from var 0.01 to 0.001 scores as
  much as mapping unseen water from 1 to 0.1, so late in a survey the route may refine what is
  known and leave an unvisited region unvisited.
- `"variance"`: var(x) itself, the expected squared error of the map at x under the model. The
  sum of the variances over the area is the model's expected MSE, so a route through unseen water
  (var near the outputscale) beats refining a gap between tracks (var near the noise).
- `"sd"`: sqrt(var(x)), the expected absolute error up to a constant: between the two above, its
  contrast between unseen water and a gap between tracks is the square root of the variance's.
- `"gradient"`: var(x) * (1 + kappa * g(x)^2), g(x)^2 = sum_i (l_i d mu / d x_i)^2 / s, the mean's
  slope in prior standard deviations per lengthscale (l the learned lengthscales, s the outputscale).
  Where the map says the bed varies, an error in position or in a missed feature costs more, so
  samples there are worth more; where the map falls back to its flat mean, g = 0 and the weight is 1.
  The slope is taken by central differences of the posterior mean (4 more points per point).

With a footprint (`footprint_share`), the variance is first multiplied by the share of a disc around
the point that is free water, or replaced by the disc's mean variance with land and obstacles counted
as zero (`footprint_variance`: roughly the variance a sample there can take away). A sample informs
the map around it, and on the edge of the field or beside an obstacle half of that disc is not mapped
at all. A stationary GP's variance is highest exactly there (its data lie on one side only), so
without a footprint the boat is drawn along the boundary.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from missiond.planning.entropy import (
    PREDICT_CHUNK,
    as_float_array,
    entropy_from_variance,
    guarded_predict,
    validated_variance,
)
from missiond.planning.errors import PlanningError
from missiond.planning.protocol import Belief

ObjectiveName = Literal["entropy", "sd", "variance", "gradient"]
"""The informative planner's value per point (see the module docstring)."""

OBJECTIVES: tuple[ObjectiveName, ...] = ("entropy", "sd", "variance", "gradient")

_FD_OFFSETS = np.array([(0.0, 0.0), (1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)])


def _predict(belief: Belief, points: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Mean and validated variance at `points` (n, 2), in chunks; a failing belief raises PlanningError."""
    means, variances = [], []
    for lo in range(0, points.shape[0], PREDICT_CHUNK):
        batch = points[lo : lo + PREDICT_CHUNK]
        mean, var = guarded_predict(belief, batch)
        mean_arr = as_float_array(mean).reshape(-1)
        if mean_arr.size != batch.shape[0] or not np.all(np.isfinite(mean_arr)):
            raise PlanningError(f"belief returned a broken mean for {batch.shape[0]} query points")
        means.append(mean_arr)
        variances.append(validated_variance(var, batch.shape[0]))
    return np.concatenate(means), np.concatenate(variances)


def _slope_scale(belief: Belief) -> tuple[NDArray[np.float64], float] | None:
    """(lengthscales (2,), outputscale) of a GP belief, read by name; None for any other belief."""
    hyper = getattr(belief, "hyperparameters", None)
    lengthscale = getattr(hyper, "lengthscale_m", None)
    outputscale = getattr(hyper, "outputscale", None)
    if lengthscale is None or not isinstance(outputscale, int | float):
        return None
    ell = np.asarray(lengthscale, dtype=np.float64).reshape(-1)
    if ell.size != 2 or not np.all(np.isfinite(ell)) or not math.isfinite(outputscale) or outputscale <= 0:
        return None
    return ell, float(outputscale)


def objective_at(
    belief: Belief,
    xs: NDArray[np.float64],
    name: ObjectiveName = "entropy",
    gradient_weight: float = 1.0,
    step_m: float = 1.0,
    share: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(entropy in nats, objective value) at every row of `xs` (n, 2), from one batched predict.

    `share` (n,) > 0, when given, scales the variance the value is computed from (the footprint's
    free share, or its mean variance over the point's own); the entropy returned is always that of
    the variance itself.
    """
    points = np.ascontiguousarray(np.asarray(xs, dtype=np.float64).reshape(-1, 2))
    n = points.shape[0]
    if n == 0:
        return np.zeros(0), np.zeros(0)
    if name != "gradient":
        _, var = _predict(belief, points)
        entropy = entropy_from_variance(var)
        scaled = var if share is None else var * share
        if name == "entropy":
            return entropy, (entropy if share is None else entropy_from_variance(scaled))
        return entropy, (np.sqrt(scaled) if name == "sd" else scaled)
    stencil = (points[:, None, :] + step_m * _FD_OFFSETS[None, :, :]).reshape(-1, 2)
    mean, var_all = _predict(belief, stencil)
    mean = mean.reshape(n, 5)
    var = var_all.reshape(n, 5)[:, 0]
    entropy = entropy_from_variance(var)
    if share is not None:
        var = var * share
    scale = _slope_scale(belief)
    if scale is None:
        return entropy, var
    ell, outputscale = scale
    dx = (mean[:, 1] - mean[:, 2]) / (2.0 * step_m)
    dy = (mean[:, 3] - mean[:, 4]) / (2.0 * step_m)
    slope2 = ((ell[0] * dx) ** 2 + (ell[1] * dy) ** 2) / outputscale
    return entropy, var * (1.0 + gradient_weight * slope2)


def footprint_share(
    points_free: Callable[[NDArray[np.float64]], NDArray[np.bool_]],
    xs: NDArray[np.float64],
    radius_m: float,
) -> NDArray[np.float64]:
    """Share of a disc of `radius_m` around each row of `xs` that `points_free` calls free.

    25 probes: the centre and rings at 1/3, 2/3 and 1 of the radius, 8 directions each (staggered).
    """
    points = np.asarray(xs, dtype=np.float64).reshape(-1, 2)
    stencil = _disc_stencil(radius_m)
    probe = (points[:, None, :] + stencil[None, :, :]).reshape(-1, 2)
    free = points_free(probe).reshape(points.shape[0], stencil.shape[0])
    share: NDArray[np.float64] = np.maximum(free.mean(axis=1), 1.0 / stencil.shape[0])
    return share


def _disc_stencil(radius_m: float) -> NDArray[np.float64]:
    """(25, 2) offsets: the centre and three rings of eight."""
    offsets = [np.zeros((1, 2))]
    for ring in (1, 2, 3):
        angle = np.arange(8) * (np.pi / 4) + ring * (np.pi / 8)
        offsets.append((ring / 3) * radius_m * np.column_stack([np.cos(angle), np.sin(angle)]))
    return np.concatenate(offsets)


def footprint_variance(
    belief: Belief,
    points_free: Callable[[NDArray[np.float64]], NDArray[np.bool_]],
    xs: NDArray[np.float64],
    radius_m: float,
) -> NDArray[np.float64]:
    """Mean posterior variance over a disc of `radius_m` around each row of `xs`, land counted as zero.

    The same 25 probes as `footprint_share`, in one batched predict.
    """
    points = np.asarray(xs, dtype=np.float64).reshape(-1, 2)
    stencil = _disc_stencil(radius_m)
    probe = (points[:, None, :] + stencil[None, :, :]).reshape(-1, 2)
    free = points_free(probe)
    _, var = _predict(belief, probe)
    disc: NDArray[np.float64] = np.where(free, var, 0.0).reshape(points.shape[0], -1).mean(axis=1)
    return disc
