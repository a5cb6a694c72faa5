"""Differential entropy of the GP posterior, H(x) = 1/2 log(2 pi e var(x)), evaluated in batches.

A planner asks the belief once per batch of points, never point by point: a GP predict costs a fixed
overhead plus a small per-point cost, so one call of n points is far cheaper than n calls of one.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from missiond.planning.errors import PlanningError
from missiond.planning.protocol import Belief
from missiond.planning.request import PlanRequest
from missiond.planning.route import Route

logger = logging.getLogger(__name__)

VAR_FLOOR = 1e-12
"""Variances below this (a GP's round-off at its own data) are raised to it, so H stays finite."""

NEGATIVE_VAR_TOLERANCE = 1e-6
"""A variance below -tolerance * max(1, max |var|) is a broken belief, not round-off: it raises."""

PREDICT_CHUNK = 4096
"""Points per predict call; bounds the (chunk x m) kernel matrix a sparse GP builds."""

_BELIEF_ERRORS = (RuntimeError, ValueError, TypeError, IndexError, ArithmeticError)
"""What a failing `predict` raises (torch raises RuntimeError); re-raised as PlanningError, chained."""

_HALF_LOG_2PI_E = 0.5 * math.log(2.0 * math.pi * math.e)


def as_float_array(value: Any) -> NDArray[np.float64]:
    """A numpy float64 array from a numpy array, a torch tensor (detached) or a sequence."""
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    return np.asarray(value, dtype=np.float64)


def validated_variance(var: Any, n: int) -> NDArray[np.float64]:
    """`var` as a (n,) array with round-off negatives floored; NaN, inf or clearly negative raise."""
    values = as_float_array(var).reshape(-1)
    if values.size != n:
        raise PlanningError(f"belief returned {values.size} variances for {n} query points")
    if not np.all(np.isfinite(values)):
        bad = int(np.count_nonzero(~np.isfinite(values)))
        raise PlanningError(
            f"belief returned {bad} NaN or infinite variances of {n}; the GP is broken "
            "(diverged hyperparameters or a failed Cholesky?), refusing to plan on it"
        )
    scale = max(1.0, float(np.max(np.abs(values)))) if n else 1.0
    lowest = float(values.min()) if n else 0.0
    if lowest < -NEGATIVE_VAR_TOLERANCE * scale:
        raise PlanningError(f"belief returned a negative variance {lowest:.3g}; refusing to plan on it")
    return np.maximum(values, VAR_FLOOR)


def variance_at(belief: Belief, xs: NDArray[np.float64], chunk: int = PREDICT_CHUNK) -> NDArray[np.float64]:
    """Posterior variance at `xs` (n, 2), in as few `predict` calls as `chunk` allows."""
    points = np.ascontiguousarray(np.asarray(xs, dtype=np.float64).reshape(-1, 2))
    if points.shape[0] == 0:
        return np.zeros(0)
    parts = []
    for lo in range(0, points.shape[0], chunk):
        batch = points[lo : lo + chunk]
        _, var = guarded_predict(belief, batch)
        parts.append(validated_variance(var, batch.shape[0]))
    return np.concatenate(parts)


def guarded_predict(belief: Belief, batch: NDArray[np.float64]) -> tuple[Any, Any]:
    """`belief.predict(batch)` as it returns it; what a failing predict raises becomes a PlanningError."""
    try:
        return belief.predict(batch)
    except _BELIEF_ERRORS as exc:
        raise PlanningError(f"belief.predict failed on {batch.shape[0]} points: {exc}") from exc


def learned_noise_var(belief: Belief) -> float | None:
    """The belief's observation-noise variance sigma^2, when it exposes one; else None.

    A `missiond.gp` regressor (or its restored snapshot) has `hyperparameters.noise_sd`, learned on each
    batch; planning reads it by name so that it does not depend on the GP package.
    """
    hyper = getattr(belief, "hyperparameters", None)
    noise_sd = getattr(hyper, "noise_sd", None)
    if isinstance(noise_sd, int | float) and math.isfinite(noise_sd) and noise_sd > 0:
        return float(noise_sd) ** 2
    return None


def entropy_from_variance(var: NDArray[np.float64]) -> NDArray[np.float64]:
    """H = 1/2 log(2 pi e var), element-wise, in nats; `var` must already be validated (> 0)."""
    return _HALF_LOG_2PI_E + 0.5 * np.log(var)


def entropy_at(belief: Belief, xs: NDArray[np.float64], chunk: int = PREDICT_CHUNK) -> NDArray[np.float64]:
    """H(x) at every row of `xs` (n, 2), batched."""
    return entropy_from_variance(variance_at(belief, xs, chunk))


def resample_polyline(
    points: NDArray[np.float64], spacing_m: float, max_points: int = 2048
) -> NDArray[np.float64]:
    """Points every `spacing_m` (or fewer, at most `max_points`) along a (k, 2) polyline, ends included."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    total = float(seg.sum())
    if pts.shape[0] < 2 or total <= 0.0:
        return pts[:1].copy()
    n = int(min(max_points, max(2, math.ceil(total / spacing_m) + 1)))
    s = np.linspace(0.0, total, n)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    return np.column_stack([np.interp(s, arc, pts[:, 0]), np.interp(s, arc, pts[:, 1])])


def length_weighted_mean(points: NDArray[np.float64], values: NDArray[np.float64]) -> float:
    """Trapezoidal mean of `values` along the polyline `points` (the value itself for a single point)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    total = float(seg.sum())
    if total <= 0.0:
        return float(values[0]) if values.size else float("nan")
    return float((0.5 * (values[1:] + values[:-1]) * seg).sum() / total)


def mean_entropy_along(
    points: NDArray[np.float64], belief: Belief, spacing_m: float = 2.0, max_points: int = 2048
) -> float:
    """The length-weighted mean entropy (nats) along a polyline, from one batched predict."""
    samples = resample_polyline(points, spacing_m, max_points)
    return length_weighted_mean(samples, entropy_at(belief, samples))


def scored_route(request: PlanRequest, waypoints: NDArray[np.float64], belief: Belief) -> Route:
    """A route whose objective is its length-weighted mean entropy (the baselines' own measure)."""
    with request.watch("gp_predict"):
        mean_h = mean_entropy_along(waypoints, belief)
    info = request.info(nodes=waypoints.shape[0], expected_information=mean_h, mean_entropy_nats=mean_h)
    return Route(waypoints, info)
