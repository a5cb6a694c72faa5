"""The Regressor interface, determinism and the update report."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from missiond.gp import SGPR, SVGP, ExactGP, Regressor, StreamingSGP, StreamingSGPOptions, UpdateReport

from .conftest import options_for, random_points, synthetic_field

MODELS: list[type[Any]] = [StreamingSGP, ExactGP, SVGP, SGPR]


@pytest.mark.parametrize("cls", MODELS)
def test_models_satisfy_regressor_protocol(cls: type[Any]) -> None:
    """Every model is a Regressor and returns float64 arrays of the query's length."""
    gp = cls(options_for(cls, steps_per_update=2), seed=0)
    assert isinstance(gp, Regressor)
    x = random_points(50, seed=0)
    rep = gp.update(x, synthetic_field(x))
    assert isinstance(rep, UpdateReport)
    assert rep.n_batch == 50
    assert rep.n_seen == 50
    mean, var = gp.predict(random_points(7, seed=1))
    assert mean.dtype == np.float64
    assert var.dtype == np.float64
    assert mean.shape == var.shape == (7,)


@pytest.mark.parametrize("cls", MODELS)
def test_updates_are_deterministic(cls: type[Any]) -> None:
    """Two models with the same seed and data agree bit for bit."""
    xs = random_points(40, seed=2)
    out = []
    for _ in range(2):
        gp = cls(options_for(cls, steps_per_update=3), seed=5)
        for k in range(3):
            x = random_points(30, seed=10 + k)
            gp.update(x, synthetic_field(x))
        out.append(gp.predict(xs))
    assert np.array_equal(out[0][0], out[1][0])
    assert np.array_equal(out[0][1], out[1][1])


def test_report_figures_for_streaming_sgp() -> None:
    """The report carries sizes, steps, the bound and the inducing stop reason."""
    gp = StreamingSGP(StreamingSGPOptions(steps_per_update=4, inducing_ratio=0.2, warmup_samples=0), seed=0)
    x = random_points(100, seed=3)
    rep = gp.update(x, synthetic_field(x))
    assert (rep.n_batch, rep.n_seen, rep.m_inducing, rep.steps) == (100, 100, 20, 4)
    assert rep.bound is not None
    assert np.isfinite(rep.bound)
    assert rep.seconds > 0
    assert rep.inducing_stop_reason == "target"
    assert not rep.inducing_stopped_early
    assert rep.path == "first"
    assert rep.hyperparameters == gp.hyperparameters
    x2 = random_points(100, seed=4)
    rep2 = gp.update(x2, synthetic_field(x2), learn=False)
    assert rep2.steps == 0
    assert rep2.path == "prefix"
    assert rep2.m_inducing == 40
    assert rep2.hyperparameters == rep.hyperparameters


def test_inducing_cap_is_respected() -> None:
    """max_inducing caps m in ratio mode."""
    gp = StreamingSGP(StreamingSGPOptions(steps_per_update=0, max_inducing=25), seed=0)
    for k in range(4):
        x = random_points(100, seed=20 + k)
        rep = gp.update(x, synthetic_field(x))
    assert rep.m_inducing == 25
    assert gp.inducing_points.shape == (25, 2)


def test_given_mean_is_kept_and_first_batch_mean_otherwise() -> None:
    """Without learn_mean a given prior mean is kept, else the first batch's; with it the mean moves."""
    from missiond.gp import Hyperparameters

    x = random_points(60, seed=6)
    y = synthetic_field(x)
    h = Hyperparameters((20.0, 20.0), 1.0, 0.1, mean=-3.0)
    fixed = StreamingSGPOptions(steps_per_update=3, learn_mean=False)
    gp = StreamingSGP(fixed, hyperparameters=h)
    gp.update(x, y)
    assert gp.hyperparameters is not None
    assert gp.hyperparameters.mean == -3.0
    learned = StreamingSGP(StreamingSGPOptions(steps_per_update=3), hyperparameters=h)
    learned.update(x, y)
    assert learned.hyperparameters is not None
    assert abs(learned.hyperparameters.mean - float(np.mean(y))) < 0.5 * abs(-3.0 - float(np.mean(y)))
    auto = StreamingSGP(fixed)
    auto.update(x, y)
    x2 = random_points(60, seed=7)
    auto.update(x2, synthetic_field(x2) + 5.0)
    assert auto.hyperparameters is not None
    assert auto.hyperparameters.mean == float(np.mean(y))


def test_capped_model_still_covers_new_territory() -> None:
    """At max_inducing, a batch in new territory re-pivots the union so that it gets inducing inputs."""
    gp = StreamingSGP(StreamingSGPOptions(steps_per_update=0, max_inducing=30), seed=0)
    for k in range(3):
        x = random_points(100, seed=30 + k)
        gp.update(x, synthetic_field(x))
    far = random_points(100, seed=40) + 300.0
    rep = gp.update(far, synthetic_field(far - 300.0))
    z = gp.inducing_points
    assert rep.m_inducing == 30
    assert (z.min(axis=1) > 250.0).sum() >= 5
    mean, _ = gp.predict(far[:10])
    np.testing.assert_allclose(mean, synthetic_field(far[:10] - 300.0), atol=0.3)  # measured max 0.15


@pytest.mark.parametrize("cls", [StreamingSGP, SGPR, ExactGP, SVGP])
def test_fixed_hyperparameters_still_fit_the_data(cls: type[Any]) -> None:
    # SVGP used to hand its frozen hyperparameters to Adam, read their missing gradient as non-finite,
    # stop at step 0 and stay at the prior
    from missiond.gp import Hyperparameters

    hyper = Hyperparameters(lengthscale_m=(18.0, 25.0), outputscale=0.8, noise_sd=0.1, mean=-8.0)
    x = random_points(200, seed=3)
    y = synthetic_field(x)
    gp = cls(options_for(cls), hyperparameters=hyper, learn_hyperparameters=False)
    report = gp.update(x, y)
    mean, _ = gp.predict(x)
    assert gp.hyperparameters == hyper
    assert report.learning_stop_reason != "non_finite"
    assert np.sqrt(np.mean((mean - y) ** 2)) < 0.5 * np.sqrt(np.mean((hyper.mean - y) ** 2))
