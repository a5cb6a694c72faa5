"""Inducing-input selection by greedy pivoted Cholesky."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.linalg

from missiond.gp._types import FloatArray, IntArray

StopReason = Literal["target", "tolerance", "floor"]

KernelFn = Callable[[FloatArray, FloatArray], FloatArray]
"""k(a, b) for (n, 2) and (m, 2) centred metres -> (n, m), at fixed hyperparameters."""


@dataclass(frozen=True)
class InducingSelection:
    """The chosen candidates (indices, in pivot order) and why the pivoting stopped.

    ``max_residual`` is the largest residual variance left among the candidates, as a fraction of the
    outputscale; ``kept_prefix`` says whether the old inducing inputs were kept whole, in order.
    """

    indices: IntArray
    stop_reason: StopReason
    max_residual: float
    kept_prefix: bool

    @property
    def stopped_early(self) -> bool:
        """True when pivoting ran out of independent candidates before reaching its target."""
        return self.stop_reason == "floor"


def _greedy(
    candidates: FloatArray,
    kern: KernelFn,
    residual: FloatArray,
    V: FloatArray | None,
    max_new: int,
    stop_variance: float | None,
    floor_variance: float,
) -> tuple[list[int], StopReason, float]:
    """Pivoted Cholesky of the Schur complement K_cc - V^T V, greedy on the residual diagonal."""
    n = candidates.shape[0]
    resid = residual.copy()
    F = np.empty((max(max_new, 0), n))
    chosen: list[int] = []
    reason: StopReason = "target"
    for k in range(max_new):
        j = int(np.argmax(resid))
        r = float(resid[j])
        if stop_variance is not None and r <= stop_variance:
            reason = "tolerance"
            break
        if r <= floor_variance:
            reason = "floor"
            break
        col = kern(candidates, candidates[j : j + 1])[:, 0]
        if V is not None:
            col -= V.T @ V[:, j]
        if k:
            col -= F[:k].T @ F[:k, j]
        col /= math.sqrt(r)
        F[k] = col
        resid -= col * col
        resid[j] = -np.inf
        chosen.append(j)
    live = resid[np.isfinite(resid)]
    return chosen, reason, float(live.max()) if live.size else 0.0


def pivoted_cholesky(
    candidates: FloatArray,
    kern: KernelFn,
    variance: float,
    max_rank: int,
    tolerance: float | None,
    floor: float,
) -> InducingSelection:
    r"""Greedy pivoted Cholesky: pick up to ``max_rank`` rows of the candidates.

    At each step the candidate with the largest residual variance
    :math:`d_i = k(x_i, x_i) - \sum_{j<k} L_{ij}^2` is pivoted; the factor gains one column. It stops at
    ``max_rank`` ("target"), when the largest residual is below ``tolerance * variance`` ("tolerance",
    the tolerance mode) or below ``floor * variance`` ("floor": no numerically independent candidate is
    left, as with dense along-track data; the points found so far are kept). Cost O(n k^2).

    Example:
        >>> x = np.array([[0.0, 0.0], [0.0, 0.0], [50.0, 0.0]])
        >>> k = lambda a, b: np.exp(-0.5 * ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1) / 25.0)
        >>> pivoted_cholesky(x, k, 1.0, 3, None, 1e-9).stop_reason
        'floor'
    """
    resid = np.full(candidates.shape[0], float(variance))
    stop = None if tolerance is None else tolerance * variance
    chosen, reason, left = _greedy(
        candidates, kern, resid, None, min(max_rank, candidates.shape[0]), stop, floor * variance
    )
    if reason == "target" and len(chosen) < max_rank:
        reason = "floor"  # candidates exhausted before the target
    return InducingSelection(np.asarray(chosen, dtype=np.int64), reason, left / variance, False)


def extend_inducing(
    z_old: FloatArray,
    chol_old: FloatArray,
    batch: FloatArray,
    kern: KernelFn,
    variance: float,
    target: int,
    tolerance: float | None,
    floor: float,
    force_prefix: bool = False,
) -> InducingSelection:
    r"""Pivoted Cholesky over (old Z_a ∪ batch) that pivots the old inducing inputs first.

    When the hyperparameters are those at which ``chol_old`` (the factor of :math:`K'_{aa}`) was
    computed, the first |Z_a| pivots are free: the residual variance of each batch point is
    :math:`k(x,x) - |L_a^{-1} k_a(x)|^2` and pivoting continues greedily over the batch. Keeping Z_a
    whole means q(u_a) is carried over without a projection loss and the fixed-hyperparameter update
    can extend the old factors instead of refactorising. If Z_a no longer fits (``target`` < |Z_a|, a
    pivot of ``chol_old`` below the floor, or the cap reached while the batch holds unexplained points,
    i.e. new territory at ``max_inducing``), it falls back to a plain greedy pivoted Cholesky over the
    union, which drops the least informative old points. With ``force_prefix`` Z_a is always kept
    (SVGP, whose q(v) lives on Z_a, uses this). Indices refer to the stacked array ``[z_old; batch]``.
    """
    p = z_old.shape[0]
    diag = np.diag(chol_old)
    weak = float(np.min(diag * diag)) < floor * variance and not force_prefix
    union = np.concatenate([z_old, batch], axis=0)
    if (target < p and not force_prefix) or weak:
        return pivoted_cholesky(union, kern, variance, target, tolerance, floor)
    V = scipy.linalg.solve_triangular(chol_old, kern(z_old, batch), lower=True, check_finite=False)
    resid = variance - np.einsum("ij,ij->j", V, V)
    stop = None if tolerance is None else tolerance * variance
    if target <= p and not force_prefix and float(resid.max()) > max(stop or 0.0, floor * variance):
        return pivoted_cholesky(union, kern, variance, target, tolerance, floor)
    chosen, reason, left = _greedy(
        batch, kern, resid, V, min(target - p, batch.shape[0]), stop, floor * variance
    )
    if reason == "target" and p + len(chosen) < target:
        reason = "floor"
    idx = np.concatenate([np.arange(p), p + np.asarray(chosen, dtype=np.int64)]).astype(np.int64)
    return InducingSelection(idx, reason, left / variance, True)
