"""The warm-up: the first samples are refitted together, so a flat first batch cannot freeze the model."""

from __future__ import annotations

import itertools

import numpy as np
import numpy.typing as npt
from scipy.interpolate import RegularGridInterpolator

from missiond.gp import StreamingSGP, StreamingSGPOptions

FloatArray = npt.NDArray[np.float64]
NOISE_SD_M = 0.05


def boat_track(waypoints: list[tuple[float, float]], step_m: float = 0.2) -> FloatArray:
    """Positions ``step_m`` apart along straight legs (a boat at 1 m/s sampling at 5 Hz)."""
    legs = []
    for a, b in itertools.pairwise(waypoints):
        a_, b_ = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
        s = np.arange(0.0, float(np.hypot(*(b_ - a_))), step_m)
        legs.append(a_ + s[:, None] * (b_ - a_) / np.hypot(*(b_ - a_)))
    return np.concatenate(legs)


def depth_samples(melville: RegularGridInterpolator, n: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``n`` positions from (270, 270) m, where the river bed is flat for the first tens of metres."""
    rng = np.random.default_rng(0)
    x = boat_track([(270.0, 270.0), *(tuple(rng.uniform(270.0, 730.0, 2)) for _ in range(2))])[:n]
    truth = melville(x[:, ::-1])
    return x, truth + NOISE_SD_M * np.random.default_rng(1).standard_normal(n), truth


def stream(gp: StreamingSGP, x: FloatArray, y: FloatArray, batch: int = 50) -> list[str]:
    """Feed the batches; the update paths taken."""
    return [gp.update(x[i : i + batch], y[i : i + batch]).path for i in range(0, x.shape[0], batch)]


def test_flat_first_batch_does_not_freeze_the_model(melville: RegularGridInterpolator) -> None:
    """Without a warm-up the first 10 s (noise only) pin the signal at its floor for good; with it, not."""
    x, y, truth = depth_samples(melville, 600)
    assert np.std(y[:50]) < 2 * NOISE_SD_M  # the first batch is indeed nothing but noise
    frozen = StreamingSGP(StreamingSGPOptions(warmup_samples=0), seed=0)
    warmed = StreamingSGP(StreamingSGPOptions(), seed=0)
    stream(frozen, x, y)
    paths = stream(warmed, x, y)
    assert paths == ["warmup"] * 12
    hf, hw = frozen.hyperparameters, warmed.hyperparameters
    assert hf is not None
    assert hw is not None
    assert hf.outputscale < 1e-3
    assert hf.noise_sd > 4 * NOISE_SD_M
    assert 0.5 * NOISE_SD_M < hw.noise_sd < 2 * NOISE_SD_M
    assert hw.outputscale > 100 * hf.outputscale
    rmse = [float(np.sqrt(np.mean((gp.predict(x)[0] - truth) ** 2))) for gp in (frozen, warmed)]
    assert rmse[1] < 0.5 * rmse[0]


def test_streaming_starts_after_the_warmup_and_drops_the_raw_samples(
    melville: RegularGridInterpolator,
) -> None:
    """Updates refit until ``warmup_samples``, then stream; the raw samples are not kept after that."""
    x, y, _ = depth_samples(melville, 300)
    gp = StreamingSGP(StreamingSGPOptions(warmup_samples=150), seed=0)
    paths = stream(gp, x, y)
    assert paths[:3] == ["warmup"] * 3
    assert all(p in ("prefix", "general") for p in paths[3:])
    assert gp.n_seen == 300
    assert gp._warm_x is None


def test_state_taken_during_the_warmup_continues_exactly(melville: RegularGridInterpolator) -> None:
    """A checkpoint mid warm-up carries the raw samples: the restored model's next update is identical."""
    x, y, _ = depth_samples(melville, 200)
    gp = StreamingSGP(StreamingSGPOptions(warmup_samples=1000), seed=0)
    stream(gp, x[:150], y[:150])
    restored = StreamingSGP.from_state_bytes(gp.state_bytes())
    a, b = gp.update(x[150:], y[150:]), restored.update(x[150:], y[150:])
    assert a.path == b.path == "warmup"
    assert a.hyperparameters == b.hyperparameters
    assert a.n_seen == b.n_seen == 200
    grid = np.stack(np.meshgrid(np.linspace(260, 420, 9), np.linspace(260, 420, 9)), -1).reshape(-1, 2)
    np.testing.assert_array_equal(gp.predict(grid)[0], restored.predict(grid)[0])
    np.testing.assert_array_equal(gp.predict(grid)[1], restored.predict(grid)[1])


def test_fixed_hyperparameters_never_warm_up(melville: RegularGridInterpolator) -> None:
    """Without learning there is nothing to warm up: every update streams (exactness tests rely on it)."""
    x, y, _ = depth_samples(melville, 150)
    gp = StreamingSGP(StreamingSGPOptions(), seed=0, learn_hyperparameters=False)
    assert stream(gp, x, y) == ["first", "prefix", "prefix"]
