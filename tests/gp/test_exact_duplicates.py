"""ExactGP on near-duplicate inputs, as a stop-and-go survey feeds it: the boat holds still for seconds
while the sounder keeps reading, so clusters of samples sit within centimetres of each other. The
factorisation must stay as accurate as an independent dense solve, even at the smallest noise the
learning bounds allow, and adding such a cluster must change the map only near it."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from missiond.gp import ExactGP, ExactGPOptions, Hyperparameters
from missiond.gp.options import KernelName

from .conftest import FloatArray, synthetic_field

NOISE_SD = 0.05


def stop_and_go(seed: int, stops: int = 8, per_stop: int = 50) -> FloatArray:
    """Lanes across a 100 m square sampled every metre, with `stops` holds of `per_stop` readings each
    within 2 cm of the hold's position (what a boat settling below 0.1 m/s gives a 5 Hz sounder)."""
    rng = np.random.default_rng(seed)
    lanes = [np.column_stack([np.arange(0.0, 100.0, 1.0), np.full(100, y)]) for y in (10.0, 40.0, 70.0)]
    track = np.concatenate(lanes)
    holds = track[rng.choice(track.shape[0], stops, replace=False)]
    clusters = holds[:, None, :] + rng.normal(0.0, 0.02, (stops, per_stop, 2))
    return np.concatenate([track, clusters.reshape(-1, 2)])


def dense_reference(
    x: FloatArray, y: FloatArray, xs: FloatArray, gp: ExactGP, h: Hyperparameters
) -> tuple[FloatArray, FloatArray]:
    """The posterior by an eigendecomposition in numpy of the same matrix, jitter included."""
    kernel = gp.kernel
    assert kernel != "attentive"  # the reference is for the stationary shapes
    d_ff = np.sqrt((((x[:, None, :] - x[None, :, :]) / h.lengthscale_m) ** 2).sum(-1))
    d_sf = np.sqrt((((xs[:, None, :] - x[None, :, :]) / h.lengthscale_m) ** 2).sum(-1))
    k_ff, k_sf = (h.outputscale * _shape(kernel, d) for d in (d_ff, d_sf))
    assert gp._fit is not None  # predicted once already: the factorisation is there
    w, v = sla.eigh(k_ff + (h.noise_sd**2 + gp._fit.jitter) * np.eye(x.shape[0]))
    inv = (v / w) @ v.T
    mean = h.mean + k_sf @ inv @ (y - h.mean)
    var = h.outputscale - np.einsum("ij,jk,ik->i", k_sf, inv, k_sf)
    return mean, var


def _shape(kernel: KernelName, d: FloatArray) -> FloatArray:
    shape: FloatArray
    if kernel == "rbf":
        shape = np.exp(-0.5 * d**2)
    elif kernel == "matern32":
        shape = (1.0 + np.sqrt(3.0) * d) * np.exp(-np.sqrt(3.0) * d)
    else:
        shape = (1.0 + np.sqrt(5.0) * d + 5.0 / 3.0 * d**2) * np.exp(-np.sqrt(5.0) * d)
    return shape


@pytest.mark.parametrize("kernel", ["rbf", "matern32"])
@pytest.mark.parametrize("noise_sd", [NOISE_SD, 1e-3])
def test_near_duplicates_factorise_as_accurately_as_a_dense_solve(
    kernel: KernelName, noise_sd: float
) -> None:
    """Eight holds of 50 readings within 2 cm: the mean and variance agree with numpy's eigh solve."""
    x = stop_and_go(seed=1)
    y = synthetic_field(x) + np.random.default_rng(2).normal(0.0, NOISE_SD, x.shape[0])
    h = Hyperparameters((25.0, 20.0), 1.0, noise_sd, float(y.mean()))
    gp = ExactGP(ExactGPOptions(kernel=kernel), hyperparameters=h, learn_hyperparameters=False)
    gp.update(x, y, learn=False)
    xs = np.random.default_rng(3).uniform(0.0, 100.0, (400, 2))
    mean, var = gp.predict(xs)
    ref_mean, ref_var = dense_reference(x, y, xs, gp, h)
    assert np.all(np.isfinite(mean))
    assert np.all(np.isfinite(var))
    assert np.max(np.abs(mean - ref_mean)) < 1e-5 * max(1.0, np.max(np.abs(ref_mean)))
    assert np.max(np.abs(var - ref_var)) < 1e-6
    assert np.all(var >= 0.0)
    assert np.all(var <= h.outputscale + 1e-9)


def test_a_held_still_cluster_changes_the_map_only_near_it() -> None:
    """120 more readings at one hold: beyond three lengthscales of it the map moves by < 0.4 noise sd."""
    x = stop_and_go(seed=4)
    rng = np.random.default_rng(5)
    y = synthetic_field(x) + rng.normal(0.0, NOISE_SD, x.shape[0])
    h = Hyperparameters((15.0, 15.0), 1.0, NOISE_SD, float(y.mean()))
    gp = ExactGP(hyperparameters=h, learn_hyperparameters=False)
    gp.update(x, y, learn=False)
    xs = rng.uniform(0.0, 100.0, (2000, 2))
    before, _ = gp.predict(xs)
    hold = np.array([50.0, 40.0])
    more = hold + rng.normal(0.0, 0.02, (120, 2))
    gp.update(more, synthetic_field(more) + rng.normal(0.0, NOISE_SD, 120), learn=False)
    after, _ = gp.predict(xs)
    far = np.linalg.norm(xs - hold, axis=1) > 3.0 * 15.0
    assert far.sum() > 500
    assert np.max(np.abs(after[far] - before[far])) < 0.4 * NOISE_SD


def test_learning_on_near_duplicates_stays_finite_and_keeps_noise_above_its_floor() -> None:
    """Learning on stop-and-go data: finite hyperparameters, the noise learned near the sensor's."""
    x = stop_and_go(seed=6)
    y = synthetic_field(x) + np.random.default_rng(7).normal(0.0, NOISE_SD, x.shape[0])
    gp = ExactGP(ExactGPOptions(steps_per_update=30), seed=0)
    gp.update(x, y)
    h = gp.hyperparameters
    assert h is not None
    assert np.all(np.isfinite(h.lengthscale_m))
    assert np.isfinite(h.outputscale)
    assert 0.5 * NOISE_SD < h.noise_sd < 2.0 * NOISE_SD
    mean, var = gp.predict(x[:50])
    assert np.all(np.isfinite(mean))
    assert np.all(var >= 0.0)
