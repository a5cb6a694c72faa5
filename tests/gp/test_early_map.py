"""Early in a mission: far from a short straight track the map falls back to its mean (the extent cap), and
the mean stays within the values seen."""

from __future__ import annotations

import numpy as np
import pytest

from missiond.field.synthetic import SyntheticField, SyntheticFieldOptions
from missiond.gp import SGPR, Hyperparameters, StreamingSGP, StreamingSGPOptions
from missiond.gp._base import extent_m

from .conftest import FloatArray, options_for

HEADING = np.radians(20.0)


def _straight_track(n: int) -> tuple[FloatArray, FloatArray]:
    """The bench's synthetic field (seed 7) sounded at 5 Hz from (5, 5) at 1 m/s on one heading."""
    field = SyntheticField(SyntheticFieldOptions(seed=7))
    s = np.arange(n) / 5.0
    x = np.stack([5.0 + s * np.cos(HEADING), 5.0 + s * np.sin(HEADING)], axis=1)
    y = field.sample(x) + 0.1 * np.random.default_rng(0).standard_normal(n)
    return x, np.asarray(y, dtype=np.float64)


def _learned(options: StreamingSGPOptions, x: FloatArray, y: FloatArray) -> StreamingSGP:
    gp = StreamingSGP(options, seed=0)
    for i in range(0, x.shape[0], 50):  # the daemon's 10 s batches
        gp.update(x[i : i + 50], y[i : i + 50])
    return gp


def _ahead(x: FloatArray, distance_m: float) -> FloatArray:
    """A point on the track's line, ``distance_m`` beyond its end: where a learned slope would go."""
    return x[-1:] + distance_m * np.array([[np.cos(HEADING), np.sin(HEADING)]])


def test_short_track_without_the_cap_learns_a_lengthscale_beyond_its_extent() -> None:
    """The failure the cap is for: 40 s of a straight track teach a lengthscale longer than the track."""
    x, y = _straight_track(200)
    gp = _learned(StreamingSGPOptions(sensor_noise_sd=0.1, lengthscale_extent_factor=None), x, y)
    assert gp.hyperparameters is not None
    assert max(gp.hyperparameters.lengthscale_m) > extent_m(x)


def test_far_ahead_of_a_short_track_the_map_is_its_mean_with_the_prior_interval() -> None:
    """With the cap, three extents beyond the track's end the map is the learned mean and prior variance."""
    x, y = _straight_track(200)
    options = StreamingSGPOptions(sensor_noise_sd=0.1, lengthscale_extent_factor=1.0)
    gp = _learned(options, x, y)
    h = gp.hyperparameters
    assert h is not None
    assert max(h.lengthscale_m) <= extent_m(x) * (1 + 1e-9)
    mean, var = gp.predict(_ahead(x, 3.0 * extent_m(x)))
    prior_var = h.signal_variance + (gp.micro_scale_sd or 0.0) ** 2
    assert abs(mean[0] - h.mean) <= 0.1 * np.sqrt(prior_var)
    assert var[0] >= 0.9 * prior_var


def test_extent_cap_keeps_the_bounds_open_for_a_point_like_batch() -> None:
    """A batch with no extent still leaves the lengthscale an interval to learn in (twice the lower bound)."""
    bounds = StreamingSGPOptions(lengthscale_extent_factor=1.0).bounds(0.0)
    low, high = bounds.lengthscale_m
    assert high == 2.0 * low


def _long_wave_mean(cls: type, within: bool) -> float:
    """The learned mean of a model whose kernel is a long wave (5 km, variance 10^4) on a 50 m ramp."""
    x = np.stack([np.linspace(0.0, 50.0, 100), np.zeros(100)], axis=1)
    y = -8.0 + 0.1 * x[:, 0] + 0.3 * np.sin(x[:, 0] / 3.0)
    h = Hyperparameters((5000.0, 5000.0), 1.0e4, 0.05, float(np.mean(y)))
    options = options_for(cls, steps_per_update=0, learn_mean=True, mean_within_data=within)
    gp = cls(options, hyperparameters=h, inducing_points=x[::4])
    gp.update(x, y, learn=True)
    assert gp.hyperparameters is not None
    return float(gp.hyperparameters.mean)


@pytest.mark.parametrize("cls", [StreamingSGP, SGPR])
def test_learned_mean_stays_within_the_values_seen(cls: type) -> None:
    """Under a long-wave kernel the GLS mean leaves the depths seen; mean_within_data keeps it inside."""
    free = _long_wave_mean(cls, within=False)
    kept = _long_wave_mean(cls, within=True)
    low, high = -8.0 - 0.3, -3.0 + 0.3
    assert not low <= free <= high
    assert low <= kept <= high
