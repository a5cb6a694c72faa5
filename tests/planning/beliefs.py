"""Analytic beliefs for planner tests: the variance is known in closed form everywhere."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray


class BumpBelief:
    """Variance `floor + height * exp(-|x - centre|^2 / (2 width^2))`: high in one known region."""

    def __init__(
        self, centre: Sequence[float], width_m: float = 10.0, height: float = 1.0, floor: float = 0.01
    ) -> None:
        self.centre = np.asarray(centre, dtype=np.float64)
        self.width_m = width_m
        self.height = height
        self.floor = floor
        self.calls = 0

    def predict(self, xs: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        self.calls += 1
        d2 = np.sum((np.asarray(xs) - self.centre) ** 2, axis=1)
        var = self.floor + self.height * np.exp(-0.5 * d2 / self.width_m**2)
        return np.zeros(d2.shape[0]), var


class SumBelief:
    """The variances of several beliefs added: a near and a far region of high variance."""

    def __init__(self, *parts: BumpBelief) -> None:
        self.parts = parts

    def predict(self, xs: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        var = sum(part.predict(xs)[1] for part in self.parts)
        return np.zeros(np.asarray(xs).shape[0]), np.asarray(var)


class ConstantBelief:
    """The same variance everywhere (NaN or negative to test bad beliefs)."""

    def __init__(self, var: float) -> None:
        self.var = var

    def predict(self, xs: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        n = np.asarray(xs).shape[0]
        return np.zeros(n), np.full(n, self.var)


class FailingBelief:
    """A belief whose predict raises, like a GP with a failed Cholesky."""

    def predict(self, xs: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        raise RuntimeError("cholesky_cpu: the factorization could not be completed")
