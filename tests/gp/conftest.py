"""Fields, tracks and data paths shared by the mapping-engine tests."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
import torch
from scipy.interpolate import RegularGridInterpolator

from missiond.gp import (
    SGPR,
    SVGP,
    ExactGP,
    ExactGPOptions,
    Hyperparameters,
    SGPROptions,
    StreamingSGP,
    StreamingSGPOptions,
    SVGPOptions,
)
from missiond.gp.attentive import AttentiveParameters, initial_parameters

FloatArray = npt.NDArray[np.float64]

DATA_DIR = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
MELVILLE_NPZ = DATA_DIR / "swan-sc2010" / "melville-1km-2m.npz"


def synthetic_field(x: FloatArray) -> FloatArray:
    """A smooth 100 m x 100 m test field around -8 m (two bumps on a tilted plane)."""
    bumps = np.exp(-((x[:, 0] - 30) ** 2 + (x[:, 1] - 60) ** 2) / 400.0)
    bumps -= 0.7 * np.exp(-((x[:, 0] - 70) ** 2 + (x[:, 1] - 30) ** 2) / 300.0)
    return -8.0 + 0.01 * x[:, 0] + bumps + 0.3 * np.sin(x[:, 1] / 12.0)


def lawnmower(x0: float, y0: float, size_m: float, lane_m: float, spacing_m: float) -> FloatArray:
    """A boat-like survey track: lanes along x, ``lane_m`` apart, sampled every ``spacing_m``."""
    legs: list[FloatArray] = []
    for k, yl in enumerate(np.arange(y0, y0 + size_m + 1e-9, lane_m)):
        xs = np.arange(x0, x0 + size_m, spacing_m)
        xs = xs if k % 2 == 0 else xs[::-1]
        legs.append(np.stack([xs, np.full_like(xs, yl)], axis=1))
        if yl + lane_m <= y0 + size_m + 1e-9:  # the turn to the next lane
            ys = np.arange(yl + spacing_m, yl + lane_m, spacing_m)
            legs.append(np.stack([np.full_like(ys, xs[-1]), ys], axis=1))
    return np.concatenate(legs)


def random_points(n: int, seed: int, size_m: float = 100.0) -> FloatArray:
    """``n`` uniform points in a square of ``size_m``."""
    return np.random.default_rng(seed).uniform(0.0, size_m, (n, 2))


@pytest.fixture(scope="session")
def melville() -> RegularGridInterpolator:
    """Bilinear interpolator z(y, x) of the 1 km Melville Water window (metres, read-only data)."""
    assert MELVILLE_NPZ.is_file(), f"{MELVILLE_NPZ} is missing: the Swan data must sit in ../shared/data"
    with np.load(MELVILLE_NPZ, allow_pickle=False) as d:
        return RegularGridInterpolator((d["y"], d["x"]), d["z"].astype(np.float64))


@pytest.fixture
def hyper() -> Hyperparameters:
    """Fixed hyperparameters for the exactness tests."""
    return Hyperparameters(lengthscale_m=(18.0, 25.0), outputscale=0.8, noise_sd=0.1, mean=-8.0)


@pytest.fixture
def batch_data() -> tuple[FloatArray, FloatArray]:
    """400 noisy samples of the synthetic field at random points."""
    x = random_points(400, seed=1)
    y = synthetic_field(x) + 0.05 * np.random.default_rng(2).standard_normal(400)
    return x, y


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread() -> None:
    """One intra-op thread: the machine is shared, and oversubscribed BLAS threads only spin."""
    torch.set_num_threads(1)


def options_for(cls: type[Any], **fields: Any) -> Any:
    """The options object of regressor class ``cls`` with ``fields`` set."""
    return {
        StreamingSGP: StreamingSGPOptions,
        SGPR: SGPROptions,
        ExactGP: ExactGPOptions,
        SVGP: SVGPOptions,
    }[cls](**fields)


def strong_attentive(seed: int) -> AttentiveParameters:
    """A seeded attentive network (5 scales in 3-60 m) with heads scaled up: it really varies with place."""
    net = initial_parameters((3.0, 60.0), 5, 8, 50.0, "matern32", seed=seed)
    w = np.array(net.weights)
    w[-2 * 5 * 9 :] *= 20.0  # the two heads: strong, place-dependent weights and membership
    return AttentiveParameters(
        net.base_lengthscales_m, net.hidden, net.input_scale_m, net.base_kernel, tuple(w)
    )
