"""The belief before any data: the prior the initial survey is planned on."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


class FlatBelief:
    """A belief of equal variance everywhere: before any data, every place is as informative.

    A `missiond.planning.protocol.Belief`: `FlatBelief().predict(xs)` is zero mean, unit variance.
    """

    def predict(self, xs: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Zero mean, unit variance at every point."""
        n = np.asarray(xs).reshape(-1, 2).shape[0]
        return np.zeros(n), np.ones(n)
