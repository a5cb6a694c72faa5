"""Inducing-input selection by pivoted Cholesky: ratio, early stop, tolerance, prefix."""

from __future__ import annotations

import numpy as np

from missiond.gp._base import numpy_kernel
from missiond.gp.hyperparameters import Hyperparameters
from missiond.gp.inducing import extend_inducing, pivoted_cholesky

from .conftest import lawnmower, random_points

H = Hyperparameters((20.0, 20.0), 1.0, 0.1, 0.0)


def test_pivoted_cholesky_reaches_target_on_spread_points() -> None:
    """On spread-out points the ratio target is reached and the pivots are distinct."""
    x = random_points(300, seed=0)
    sel = pivoted_cholesky(x, numpy_kernel(H), 1.0, 45, None, 1e-6)
    assert sel.stop_reason == "target"
    assert not sel.stopped_early
    assert len(set(sel.indices.tolist())) == 45


def test_pivoted_cholesky_stops_early_on_dense_track() -> None:
    """Dense along-track samples (0.2 m apart) stop the pivoting at the floor, before the target."""
    x = lawnmower(0.0, 0.0, 100.0, 50.0, 0.2)
    sel = pivoted_cholesky(x, numpy_kernel(H), 1.0, int(0.15 * x.shape[0]), None, 1e-6)
    assert sel.stopped_early
    assert 0 < sel.indices.size < int(0.15 * x.shape[0])
    assert sel.max_residual <= 1e-6


def test_pivoted_cholesky_tolerance_mode_bounds_residual() -> None:
    """The tolerance mode stops once every residual variance is below tolerance * outputscale."""
    x = random_points(400, seed=1)
    loose = pivoted_cholesky(x, numpy_kernel(H), 1.0, 400, 1e-2, 1e-9)
    tight = pivoted_cholesky(x, numpy_kernel(H), 1.0, 400, 1e-4, 1e-9)
    assert loose.stop_reason == "tolerance"
    assert loose.max_residual <= 1e-2
    assert tight.max_residual <= 1e-4
    assert loose.indices.size < tight.indices.size < 400


def test_pivoted_cholesky_skips_duplicates() -> None:
    """Copies of one point yield a single pivot and an early stop."""
    x = np.zeros((1000, 2))
    sel = pivoted_cholesky(x, numpy_kernel(H), 1.0, 150, None, 1e-6)
    assert sel.indices.tolist() == [0]
    assert sel.stopped_early


def test_extend_inducing_keeps_old_points_first() -> None:
    """Extending keeps Z_a whole, in order, and adds batch points not already explained."""
    kern = numpy_kernel(H)
    z_old = random_points(20, seed=2)
    L = np.asarray(np.linalg.cholesky(kern(z_old, z_old) + 1e-8 * np.eye(20)), dtype=np.float64)
    batch = random_points(50, seed=3) + 100.0  # new territory
    sel = extend_inducing(z_old, L, batch, kern, 1.0, 30, None, 1e-6)
    assert sel.kept_prefix
    assert sel.indices[:20].tolist() == list(range(20))
    assert sel.indices.size == 30
    assert (sel.indices[20:] >= 20).all()


def test_extend_inducing_falls_back_when_target_shrinks() -> None:
    """A target below |Z_a| re-pivots the union instead of keeping the prefix."""
    kern = numpy_kernel(H)
    z_old = random_points(20, seed=4)
    L = np.asarray(np.linalg.cholesky(kern(z_old, z_old) + 1e-8 * np.eye(20)), dtype=np.float64)
    sel = extend_inducing(z_old, L, random_points(10, seed=5), kern, 1.0, 12, None, 1e-6)
    assert not sel.kept_prefix
    assert sel.indices.size == 12
