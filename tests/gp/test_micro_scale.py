"""The nugget split: with the sensor's own noise known, the rest of the learned noise is the field's own
variation below the kernel's scales, and the predicted variance of the field at a point includes it."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from missiond.gp import SGPR, SVGP, ExactGP, Hyperparameters, StreamingSGP
from missiond.gp._base import micro_scale_variance

from .conftest import FloatArray, options_for, random_points, synthetic_field

MODELS = (StreamingSGP, SGPR, ExactGP, SVGP)


@pytest.mark.parametrize("cls", list(MODELS))
def test_variance_adds_the_noise_beyond_the_sensor(cls: type[Any], hyper: Hyperparameters) -> None:
    x = random_points(200, seed=3)
    y = synthetic_field(x)
    grid = random_points(50, seed=4)
    variances = {}
    for sensor in (None, 0.06, 0.2):
        gp = cls(options_for(cls, sensor_noise_sd=sensor), hyperparameters=hyper, learn_hyperparameters=False)
        _, prior_var = gp.predict(grid)  # before any data: the prior, split the same way
        gp.update(x, y)
        _, variances[sensor] = gp.predict(grid)
        expected_micro = max(hyper.noise_sd**2 - (sensor or hyper.noise_sd) ** 2, 0.0)
        np.testing.assert_allclose(prior_var, hyper.signal_variance + expected_micro, rtol=1e-12)
    # noise sd 0.1 with a 0.06 sensor: 0.01 - 0.0036 of it is the field's; a 0.2 sensor leaves none
    np.testing.assert_allclose(variances[0.06] - variances[None], 0.0064, rtol=1e-9)
    np.testing.assert_allclose(variances[0.2], variances[None], rtol=1e-12)


def test_micro_scale_variance_is_what_the_sensor_does_not_explain() -> None:
    noise_var = 0.05**2
    assert micro_scale_variance(noise_var, None) == 0.0
    assert micro_scale_variance(noise_var, 0.05) == 0.0
    assert micro_scale_variance(noise_var, 0.06) == 0.0
    assert micro_scale_variance(noise_var, 0.0) == pytest.approx(0.0025)
    assert micro_scale_variance(noise_var, 0.04) == pytest.approx(0.0009)


def _textured(x: FloatArray, rng: np.random.Generator, texture_sd: float) -> FloatArray:
    """A smooth bed plus texture a kernel of metres cannot follow (independent at each point)."""
    return synthetic_field(x) + texture_sd * rng.standard_normal(x.shape[0])


@pytest.mark.parametrize("cls", [StreamingSGP, ExactGP])
def test_known_sensor_noise_makes_the_interval_honest_on_a_textured_bed(cls: type[Any]) -> None:
    # a dense track over a bed with 4 cm texture, sounded with 4 cm sensor noise: the learned noise is
    # both (5.7 cm); the latent interval ignores the texture of the depth it is asked about
    rng = np.random.default_rng(11)
    x = random_points(1500, seed=12)
    y = _textured(x, rng, 0.04) + 0.04 * rng.standard_normal(x.shape[0])
    cells = random_points(2000, seed=13)
    truth = _textured(cells, rng, 0.04)
    coverage = {}
    for sensor in (None, 0.04):
        gp = cls(options_for(cls, sensor_noise_sd=sensor), seed=0)
        for i in range(0, x.shape[0], 300):
            gp.update(x[i : i + 300], y[i : i + 300])
        mean, var = gp.predict(cells)
        coverage[sensor] = float(np.mean(np.abs(truth - mean) <= 1.96 * np.sqrt(var)))
    assert coverage[None] < 0.85, coverage
    assert 0.92 <= coverage[0.04] <= 0.99, coverage


def test_streaming_reads_the_micro_scale_from_the_noise_of_every_batch() -> None:
    # the online bound learns the noise from the newest batch alone; the split uses the average over
    # all batches, weighted by their samples, and a restored model keeps it
    rng = np.random.default_rng(21)
    x = random_points(1200, seed=22)
    y = _textured(x, rng, 0.04) + 0.04 * rng.standard_normal(x.shape[0])
    options = options_for(StreamingSGP, sensor_noise_sd=0.04, warmup_samples=0)
    gp, weighted = StreamingSGP(options), 0.0
    for i in range(0, x.shape[0], 100):
        report = gp.update(x[i : i + 100], y[i : i + 100])
        weighted += report.n_batch * report.hyperparameters.noise_sd**2
    latent = StreamingSGP.from_state_bytes(gp.state_bytes())
    latent.options = options_for(StreamingSGP, warmup_samples=0)  # the same model, the split off
    cells = random_points(30, seed=23)
    _, var = gp.predict(cells)
    _, latent_var = latent.predict(cells)
    assert weighted / x.shape[0] - 0.04**2 > 1e-3  # the texture's 0.0016, roughly
    np.testing.assert_allclose(var - latent_var, weighted / x.shape[0] - 0.04**2, rtol=1e-9)
    restored = StreamingSGP.from_state_bytes(gp.state_bytes())
    np.testing.assert_array_equal(restored.predict(cells)[1], var)


def test_micro_scale_sd_says_what_the_variance_includes(hyper: Hyperparameters) -> None:
    x = random_points(100, seed=5)
    fixed: dict[str, Any] = {"hyperparameters": hyper, "learn_hyperparameters": False}
    known = ExactGP(options_for(ExactGP, sensor_noise_sd=0.06), **fixed)
    unknown = ExactGP(options_for(ExactGP), **fixed)
    assert known.micro_scale_sd == pytest.approx(0.08)  # sqrt(0.1^2 - 0.06^2)
    assert unknown.micro_scale_sd is None
    known.update(x, synthetic_field(x))
    assert known.micro_scale_sd == pytest.approx(0.08)
