"""The Attentive Kernel: its covariance, its learning in StreamingSGP, its state and its status summary."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
import torch

from missiond.gp import SGPR, SVGP, ExactGP, StreamingSGP, StreamingSGPOptions
from missiond.gp._base import learned_values
from missiond.gp.attentive import AttentiveKernel, initial_parameters
from missiond.gp.hyperparameters import Hyperparameters
from missiond.gp.kernel import covariance, kernel_values, scaled_sq_distance
from missiond.options import InvalidOptionError

from .conftest import FloatArray, options_for, random_points, strong_attentive

AK: dict[str, Any] = {"kernel": "attentive", "attentive_hidden": 8, "attentive_count": 5, "warmup_samples": 0}


def _two_regimes(x: FloatArray) -> FloatArray:
    """A field that is rough on the left half (8 m ripples) and a gentle slope on the right."""
    rough = 0.8 * np.sin(x[:, 0] / 4.0) * np.cos(x[:, 1] / 5.0)
    return np.asarray(-8.0 + np.where(x[:, 0] < 50.0, rough, 0.01 * x[:, 1]), dtype=np.float64)


def _data(n: int, seed: int) -> tuple[FloatArray, FloatArray]:
    x = random_points(n, seed=seed)
    return x, _two_regimes(x) + 0.05 * np.random.default_rng(seed + 100).standard_normal(n)


def _streamed(seed: int = 0, batches: int = 4, ard: bool = False) -> StreamingSGP:
    gp = StreamingSGP(StreamingSGPOptions(**AK, steps_per_update=15, attentive_ard=ard), seed=seed)
    x, y = _data(60 * batches, seed=1)
    for i in range(batches):
        gp.update(x[60 * i : 60 * (i + 1)], y[60 * i : 60 * (i + 1)])
    return gp


def test_attentive_covariance_is_a_correlation_times_the_outputscale() -> None:
    """k(x, x) = s at every place, and the matrix is symmetric positive semi-definite."""
    x = torch.as_tensor(random_points(80, seed=2))
    K = AttentiveKernel.of(strong_attentive(3)).matrix(x, x, torch.tensor(1.7, dtype=torch.float64))
    torch.testing.assert_close(torch.diagonal(K), torch.full((80,), 1.7, dtype=torch.float64))
    torch.testing.assert_close(K, K.mT)
    assert float(torch.linalg.eigvalsh(K).min()) > -1e-10


def test_attentive_kernel_is_not_stationary() -> None:
    """Two pairs of points the same distance apart have different covariances in different places."""
    kern = AttentiveKernel.of(strong_attentive(3))
    a = torch.tensor([[10.0, 10.0], [14.0, 10.0]], dtype=torch.float64)
    b = a + torch.tensor([70.0, 70.0], dtype=torch.float64)
    s = torch.tensor(1.0, dtype=torch.float64)
    assert abs(float(kern.matrix(a, a, s)[0, 1]) - float(kern.matrix(b, b, s)[0, 1])) > 1e-3


def test_attentive_kernel_without_heads_is_the_average_of_its_base_kernels() -> None:
    """With zero head weights (uniform weights, one membership) it is the base kernels' mean, exactly."""
    net = initial_parameters((5.0, 300.0), 8, 16, 500.0, "matern32", seed=0)
    w = np.array(net.weights)
    w[-2 * 8 * 17 :] = 0.0
    w[-8:] = 1.0  # membership bias: one common direction
    net = dataclasses.replace(net, weights=tuple(w))
    x = torch.as_tensor(random_points(50, seed=4, size_m=400.0))
    K = covariance(AttentiveKernel.of(net), x, x, torch.ones(2, dtype=torch.float64), torch.tensor(1.0))
    sq = scaled_sq_distance(x, x, torch.ones(2, dtype=torch.float64))
    one = torch.ones((), dtype=torch.float64)
    avg = sum(kernel_values("matern32", sq / ls**2, one) for ls in net.base_lengthscales_m) / 8
    torch.testing.assert_close(K, avg, rtol=0, atol=1e-12)


def test_initial_network_follows_the_seed() -> None:
    """The same seed draws the same network; another seed another one."""
    a = StreamingSGP(StreamingSGPOptions(**AK), seed=4)
    b = StreamingSGP(StreamingSGPOptions(**AK), seed=4)
    c = StreamingSGP(StreamingSGPOptions(**AK), seed=5)
    x, y = _data(40, seed=1)
    for gp in (a, b, c):
        gp.update(x, y, learn=False)
    ha, hb, hc = a.hyperparameters, b.hyperparameters, c.hyperparameters
    assert ha is not None
    assert hb is not None
    assert hc is not None
    assert ha.attentive == hb.attentive
    assert ha.attentive != hc.attentive


def test_learning_moves_the_network_and_raises_the_bound() -> None:
    """A learning update changes the network's weights and ends at a higher bound than it started."""
    x, y = _data(120, seed=1)
    fixed = StreamingSGP(StreamingSGPOptions(**AK), seed=0)
    start = fixed.update(x, y, learn=False)
    learned = StreamingSGP(StreamingSGPOptions(**AK, steps_per_update=20), seed=0)
    rep = learned.update(x, y)
    assert start.bound is not None
    assert rep.bound is not None
    assert rep.bound > start.bound
    assert rep.steps > 0
    h0, h1 = fixed.hyperparameters, learned.hyperparameters
    assert h0 is not None
    assert h1 is not None
    assert h0.attentive is not None
    assert h1.attentive is not None
    assert np.abs(np.subtract(h0.attentive.weights, h1.attentive.weights)).max() > 1e-3


@pytest.mark.parametrize("ard", [False, True], ids=["metres", "stretched"])
def test_state_round_trip_predicts_the_same_and_continues_the_same(ard: bool) -> None:
    """A restored model predicts as the original to 1e-12, and the next learning update agrees too."""
    gp = _streamed(ard=ard)
    copy = StreamingSGP.from_state_bytes(gp.state_bytes())
    xs = random_points(300, seed=9)
    for a, b in zip(gp.predict(xs), copy.predict(xs), strict=True):
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)
    x, y = _data(60, seed=7)
    gp.update(x, y)
    copy.update(x, y)
    assert copy.hyperparameters == gp.hyperparameters
    for a, b in zip(gp.predict(xs), copy.predict(xs), strict=True):
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)


def test_status_summarises_the_lengthscale_map() -> None:
    """The status holds min <= median <= max of the effective lengthscale (in the base range), no weights."""
    values = learned_values(_streamed(batches=2))
    assert "attentive" not in values
    assert "lengthscale_m" not in values
    low, mid, high = values["effective_lengthscale_m"]
    assert 5.0 <= low <= mid <= high <= 300.0
    assert all(isinstance(v, float | type(None)) for k, v in values.items() if k != "effective_lengthscale_m")


def test_stretched_kernel_learns_its_axes_and_keeps_them_in_the_status() -> None:
    """With attentive_ard the per-axis lengthscale is learned (it moves from the start) and shown."""
    gp = _streamed(batches=2, ard=True)
    h = gp.hyperparameters
    assert h is not None
    assert h.attentive is not None
    assert h.attentive.stretch_m == StreamingSGPOptions().initial_lengthscale_m
    assert h.lengthscale_m != (h.attentive.stretch_m, h.attentive.stretch_m)
    values = learned_values(gp)
    assert values["lengthscale_m"] == h.lengthscale_m
    assert len(values["effective_lengthscale_m"]) == 3


def test_hyperparameters_with_a_network_round_trip_through_a_dict() -> None:
    """to_dict / from_dict keep the network weights exactly."""
    h = Hyperparameters((30.0, 30.0), 1.0, 0.1, -8.0, attentive=strong_attentive(2))
    assert Hyperparameters.from_dict(h.to_dict()) == h


def test_attentive_kernel_with_a_detail_kernel_is_refused() -> None:
    """The attentive kernel brings its own scales: a detail kernel beside it is an option error."""
    with pytest.raises(InvalidOptionError, match="detail_lengthscale_m"):
        StreamingSGPOptions(kernel="attentive", detail_lengthscale_m=5.0)


@pytest.mark.parametrize("cls", [SGPR, SVGP, ExactGP])
def test_other_regressors_learn_the_attentive_kernel(cls: type) -> None:
    """SGPR, SVGP and ExactGP take the attentive kernel through the shared covariance and learn it."""
    fields = {k: v for k, v in AK.items() if k != "warmup_samples"}
    gp = cls(options_for(cls, **fields, steps_per_update=5), seed=0)
    x, y = _data(80, seed=1)
    gp.update(x, y, learn=False)
    h0 = gp.hyperparameters
    gp.update(*_data(40, seed=2))
    h1 = gp.hyperparameters
    assert h0 is not None
    assert h1 is not None
    assert h0.attentive is not None
    assert h1.attentive is not None
    assert h0.attentive.weights != h1.attentive.weights
    mean, var = gp.predict(random_points(50, seed=3))
    assert np.isfinite(mean).all()
    assert (var >= 0).all()
