"""StreamingSGP against batch SGPR, SGPR against ExactGP, ExactGP against the closed form."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from missiond.gp import (
    SGPR,
    ExactGP,
    ExactGPOptions,
    Hyperparameters,
    SGPROptions,
    StreamingSGP,
    StreamingSGPOptions,
)
from missiond.gp.options import ModelKernel

from .conftest import FloatArray, options_for, random_points, strong_attentive

VARIANTS = ["one-kernel", "with-detail", "attentive", "attentive-ard"]


def _variant(name: str, hyper: Hyperparameters) -> tuple[Hyperparameters, ModelKernel]:
    """The fixed hyperparameters and kernel option of one covariance variant.

    The attentive kernel's network has strong heads (:func:`strong_attentive`): the equivalence must not
    rest on a near-stationary kernel.
    """
    if name == "with-detail":
        return dataclasses.replace(
            hyper, detail_lengthscale_m=(2.0, 3.0), detail_outputscale=0.08
        ), "matern32"
    if name == "attentive":
        return dataclasses.replace(hyper, attentive=strong_attentive(11)), "attentive"
    if name == "attentive-ard":  # base lengthscales stretched by the per-axis (18, 25) m
        net = dataclasses.replace(strong_attentive(11), stretch_m=20.0)
        return dataclasses.replace(hyper, attentive=net), "attentive"
    return hyper, "matern32"


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("k", [2, 3, 7, 20])
def test_streaming_in_k_batches_equals_batch_sgpr(
    k: int, variant: str, hyper: Hyperparameters, batch_data: tuple[FloatArray, FloatArray]
) -> None:
    """With fixed hyperparameters and fixed Z, k streamed batches give batch SGPR's posterior (with a
    detail kernel too, the sum of a broad and a detail covariance, and with the attentive kernel)."""
    hyper, kernel = _variant(variant, hyper)
    x, y = batch_data
    z = random_points(40, seed=3)
    xs = random_points(500, seed=4)
    ref = SGPR(
        SGPROptions(kernel=kernel), hyperparameters=hyper, learn_hyperparameters=False, inducing_points=z
    )
    ref.update(x, y)
    gp = StreamingSGP(
        StreamingSGPOptions(kernel=kernel),
        hyperparameters=hyper,
        learn_hyperparameters=False,
        inducing_points=z,
    )
    total = 0.0
    for part in np.array_split(np.random.default_rng(k).permutation(400), k):
        rep = gp.update(x[part], y[part])
        assert rep.bound is not None
        total += rep.bound
    m_ref, v_ref = ref.predict(xs)
    m, v = gp.predict(xs)
    # tolerance report: measured max |diff| ~1e-10 (mean) and ~1e-15 (variance)
    np.testing.assert_allclose(m, m_ref, rtol=0, atol=1e-6)
    np.testing.assert_allclose(v, v_ref, rtol=0, atol=1e-6)
    assert np.isfinite(total)


@pytest.mark.parametrize("variant", VARIANTS)
def test_streaming_bounds_sum_to_batch_bound(
    variant: str, hyper: Hyperparameters, batch_data: tuple[FloatArray, FloatArray]
) -> None:
    """The online bounds of k batches sum to the collapsed bound of all the data (fixed hypers, fixed Z)."""
    hyper, kernel = _variant(variant, hyper)
    x, y = batch_data
    z = random_points(40, seed=3)
    ref = SGPR(
        SGPROptions(kernel=kernel), hyperparameters=hyper, learn_hyperparameters=False, inducing_points=z
    )
    batch_bound = ref.update(x, y).bound
    gp = StreamingSGP(
        StreamingSGPOptions(kernel=kernel),
        hyperparameters=hyper,
        learn_hyperparameters=False,
        inducing_points=z,
    )
    bounds = [gp.update(x[i : i + 50], y[i : i + 50]).bound for i in range(0, 400, 50)]
    assert all(b is not None for b in bounds)
    assert batch_bound is not None
    assert sum(b for b in bounds if b is not None) == pytest.approx(batch_bound, rel=1e-9)


@pytest.mark.parametrize("variant", ["one-kernel", "attentive"])
def test_sgpr_with_inducing_at_data_equals_exact_gp(variant: str, hyper: Hyperparameters) -> None:
    """SGPR with Z = X reproduces ExactGP's mean and variance."""
    hyper, kernel = _variant(variant, hyper)
    x = random_points(60, seed=5)
    y = -8.0 + np.sin(x[:, 0] / 9.0)
    xs = random_points(200, seed=6)
    exact = ExactGP(ExactGPOptions(kernel=kernel), hyperparameters=hyper, learn_hyperparameters=False)
    exact.update(x, y)
    sparse = SGPR(
        SGPROptions(jitter=1e-12, kernel=kernel), hyperparameters=hyper, learn_hyperparameters=False,
        inducing_points=x,
    )  # fmt: skip
    sparse.update(x, y)
    m_e, v_e = exact.predict(xs)
    m_s, v_s = sparse.predict(xs)
    # tolerance report: jitter 1e-12 on K_uu; measured max |diff| ~1e-9
    np.testing.assert_allclose(m_s, m_e, atol=1e-6)
    np.testing.assert_allclose(v_s, v_e, atol=1e-6)


def test_exact_gp_equals_closed_form_posterior(hyper: Hyperparameters) -> None:
    """ExactGP's mean and latent variance equal the textbook formulas computed with numpy."""
    x = random_points(80, seed=7)
    y = -8.0 + np.cos(x[:, 1] / 11.0) + 0.1 * np.random.default_rng(0).standard_normal(80)
    xs = random_points(100, seed=8)
    gp = ExactGP(ExactGPOptions(jitter=0.0, kernel="rbf"), hyperparameters=hyper, learn_hyperparameters=False)
    gp.update(x, y)
    ls = np.array(hyper.lengthscale_m)

    def k(a: FloatArray, b: FloatArray) -> FloatArray:
        out: FloatArray = hyper.outputscale * np.exp(-0.5 * (((a[:, None] - b[None]) / ls) ** 2).sum(-1))
        return out

    Ky = k(x, x) + hyper.noise_sd**2 * np.eye(80)
    mean = hyper.mean + k(xs, x) @ np.linalg.solve(Ky, y - hyper.mean)
    var = hyper.outputscale - np.einsum("ij,ji->i", k(xs, x), np.linalg.solve(Ky, k(x, xs)))
    m, v = gp.predict(xs)
    np.testing.assert_allclose(m, mean, atol=1e-9)
    np.testing.assert_allclose(v, var, atol=1e-9)


def _mean_learning(cls: type[Any], z: FloatArray, hyper: Hyperparameters) -> Any:
    """Kernel hyperparameters fixed (no steps), the constant mean learned, fixed Z."""
    options = options_for(cls, steps_per_update=0, learn_mean=True, kernel="rbf")
    return cls(options, hyperparameters=hyper, inducing_points=z)


@pytest.mark.parametrize("k", [2, 5, 20])
def test_streaming_learned_mean_equals_batch_sgpr(
    k: int, hyper: Hyperparameters, batch_data: tuple[FloatArray, FloatArray]
) -> None:
    """With the mean learned, k streamed batches give batch SGPR's learned mean and posterior."""
    x, y = batch_data
    start = dataclasses.replace(hyper, mean=-2.0)  # 6 m off: the mean must move
    z = random_points(40, seed=3)
    xs = random_points(500, seed=4)
    ref = _mean_learning(SGPR, z, start)
    ref.update(x, y)
    gp = _mean_learning(StreamingSGP, z, start)
    for part in np.array_split(np.random.default_rng(k).permutation(400), k):
        gp.update(x[part], y[part])
    assert gp.hyperparameters is not None
    assert ref.hyperparameters is not None
    # tolerance report: measured |diff| ~1e-12 (mean parameter) and ~1e-11 (posterior mean)
    assert gp.hyperparameters.mean == pytest.approx(ref.hyperparameters.mean, abs=1e-6)
    assert abs(gp.hyperparameters.mean - start.mean) > 3.0
    m_ref, v_ref = ref.predict(xs)
    m, v = gp.predict(xs)
    np.testing.assert_allclose(m, m_ref, rtol=0, atol=1e-6)
    np.testing.assert_allclose(v, v_ref, rtol=0, atol=1e-6)


def test_learned_mean_is_the_gls_estimate(
    hyper: Hyperparameters, batch_data: tuple[FloatArray, FloatArray]
) -> None:
    """SGPR's and ExactGP's learned means are 1'S^-1 y / 1'S^-1 1 for their data covariance S (numpy)."""
    x, y = batch_data
    z = random_points(40, seed=3)
    ls = np.array(hyper.lengthscale_m)

    def k(a: FloatArray, b: FloatArray) -> FloatArray:
        out: FloatArray = hyper.outputscale * np.exp(-0.5 * (((a[:, None] - b[None]) / ls) ** 2).sum(-1))
        return out

    def gls(S: FloatArray) -> float:
        one = np.ones(len(y))
        return float(one @ np.linalg.solve(S, y) / (one @ np.linalg.solve(S, one)))

    noise = hyper.noise_sd**2 * np.eye(len(y))
    K_fz = k(x, z)
    Q = K_fz @ np.linalg.solve(k(z, z) + 1e-8 * hyper.outputscale * np.eye(40), K_fz.T)
    sparse = _mean_learning(SGPR, z, hyper)
    sparse.update(x, y)
    exact = ExactGP(ExactGPOptions(steps_per_update=0, learn_mean=True, kernel="rbf"), hyperparameters=hyper)
    exact.update(x, y, learn=True)
    assert sparse.hyperparameters is not None
    assert exact.hyperparameters is not None
    assert sparse.hyperparameters.mean == pytest.approx(gls(Q + noise), abs=1e-6)
    assert exact.hyperparameters.mean == pytest.approx(gls(k(x, x) + noise), abs=1e-6)
