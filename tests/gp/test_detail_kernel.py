"""The detail component: a sum of two kernels of the same family, broad and detail, learned together."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from missiond.gp import (
    ExactGP,
    ExactGPOptions,
    Hyperparameters,
    StreamingSGP,
    StreamingSGPOptions,
)
from missiond.gp.exact_gp import profiled_lml
from missiond.gp.hyperparameters import tensors
from missiond.gp.kernel import covariance

from .conftest import FloatArray, random_points

D = torch.float64


@pytest.fixture
def two_scale() -> Hyperparameters:
    """A broad kernel and a detail one a tenth of its lengthscale and variance."""
    return Hyperparameters(
        (18.0, 25.0), 0.8, 0.1, -8.0, detail_lengthscale_m=(2.0, 3.0), detail_outputscale=0.08
    )


def ripple_field(x: FloatArray) -> FloatArray:
    """A long wave along x and a 3 m ripple along y (the detail a single broad kernel smooths over)."""
    out: FloatArray = -8.0 + np.sin(x[:, 0] / 40.0) + 0.1 * np.sin(x[:, 1] / 3.0)
    return out


@pytest.mark.parametrize("kernel", ["rbf", "matern32", "matern52"])
def test_covariance_of_a_sum_is_the_sum_of_the_covariances(kernel: str) -> None:
    a = torch.tensor(random_points(30, seed=1) - 50.0, dtype=D)
    b = torch.tensor(random_points(20, seed=2) - 50.0, dtype=D)
    ls = torch.tensor([[18.0, 25.0], [2.0, 3.0]], dtype=D)
    os = torch.tensor([0.8, 0.08], dtype=D)
    each = covariance(kernel, a, b, ls[0], os[0]) + covariance(kernel, a, b, ls[1], os[1])  # type: ignore[arg-type]
    both = covariance(kernel, a, b, ls, os)  # type: ignore[arg-type]
    torch.testing.assert_close(both, each, rtol=0, atol=1e-15)


@pytest.mark.parametrize("kernel", ["rbf", "matern32"])
def test_fused_gradients_of_the_sum_match_finite_differences(kernel: str) -> None:
    a = torch.tensor(random_points(12, seed=3) - 50.0, dtype=D)
    b = torch.tensor(random_points(9, seed=4) - 50.0, dtype=D)
    ls = torch.tensor([[18.0, 25.0], [2.0, 3.0]], dtype=D, requires_grad=True)
    os = torch.tensor([0.8, 0.08], dtype=D, requires_grad=True)
    assert torch.autograd.gradcheck(lambda p, q: covariance(kernel, a, b, p, q), (ls, os))  # type: ignore[arg-type]


def test_exact_log_likelihood_gradient_with_a_detail_kernel() -> None:
    """The hand-written backward pass of the exact GP's bound, per component and with the mean profiled."""
    x = random_points(60, seed=5)
    X = torch.tensor(x - 50.0, dtype=D)
    Y = torch.tensor(ripple_field(x) + 8.0, dtype=D)
    ls = torch.tensor([[30.0, 40.0], [4.0, 5.0]], dtype=D, requires_grad=True)
    os = torch.tensor([1.0, 0.01], dtype=D, requires_grad=True)
    sd = torch.tensor(0.05, dtype=D, requires_grad=True)

    def lml(p: torch.Tensor, q: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        return profiled_lml(X, Y, p, q, s, 1e-10, 1e-2, "matern32", True)[0]

    assert torch.autograd.gradcheck(lml, (ls, os, sd))


def test_exact_gp_with_a_detail_kernel_is_the_closed_form_with_the_summed_covariance(
    two_scale: Hyperparameters,
) -> None:
    x = random_points(50, seed=7)
    y = ripple_field(x)
    xs = random_points(40, seed=8)
    gp = ExactGP(ExactGPOptions(jitter=0.0), hyperparameters=two_scale, learn_hyperparameters=False)
    gp.update(x, y)
    origin = x.mean(0)
    ls, os, sd = tensors(two_scale)
    X, S = torch.tensor(x - origin, dtype=D), torch.tensor(xs - origin, dtype=D)
    K = covariance("matern32", X, X, ls, os).numpy() + float(sd) ** 2 * np.eye(50)
    K_s = covariance("matern32", S, X, ls, os).numpy()
    mean = two_scale.mean + K_s @ np.linalg.solve(K, y - two_scale.mean)
    var = 0.88 - np.einsum("ij,ji->i", K_s, np.linalg.solve(K, K_s.T))
    m, v = gp.predict(xs)
    np.testing.assert_allclose(m, mean, atol=1e-8)
    np.testing.assert_allclose(v, var, atol=1e-8)
    assert gp.predict(np.array([[1e5, 1e5]]))[1][0] == pytest.approx(two_scale.signal_variance)


def test_learning_splits_the_wave_and_the_ripple_between_the_kernels() -> None:
    """On a long wave along x plus a ripple along y, the broad kernel learns the wave and the detail
    kernel the ripple, each along its own axis, at a likelihood a single kernel does not reach."""
    x = random_points(500, seed=9, size_m=120.0)
    y = ripple_field(x) + 0.02 * np.random.default_rng(10).standard_normal(500)
    single = ExactGP(seed=0)
    both = ExactGP(ExactGPOptions(detail_lengthscale_m=5.0), seed=0)
    r1, r2 = single.update(x, y), both.update(x, y)
    h = r2.hyperparameters
    assert h.detail_lengthscale_m is not None
    assert 1.0 < h.detail_lengthscale_m[1] < 15.0 < h.detail_lengthscale_m[0]  # the ripple: along y
    assert h.lengthscale_m[0] < 150.0 < h.lengthscale_m[1]  # the wave: along x
    assert r1.bound is not None
    assert r2.bound is not None
    assert r2.bound > r1.bound + 100.0


def test_detail_hyperparameters_round_trip_and_restore(two_scale: Hyperparameters) -> None:
    assert Hyperparameters.from_dict(two_scale.to_dict()) == two_scale
    plain = dataclasses.replace(two_scale, detail_lengthscale_m=None, detail_outputscale=None)
    assert "detail_outputscale" not in plain.to_dict()
    with pytest.raises(ValueError, match="set together"):
        dataclasses.replace(two_scale, detail_outputscale=None)
    x = random_points(200, seed=11)
    gp = StreamingSGP(StreamingSGPOptions(detail_lengthscale_m=5.0), seed=0)
    for i in range(0, 200, 50):
        gp.update(x[i : i + 50], ripple_field(x[i : i + 50]))
    back = StreamingSGP.from_state_bytes(gp.state_bytes())
    assert back.hyperparameters == gp.hyperparameters
    assert back.hyperparameters is not None
    assert back.hyperparameters.detail_outputscale is not None
    xs = random_points(30, seed=12)
    np.testing.assert_allclose(back.predict(xs)[1], gp.predict(xs)[1], atol=1e-9)
