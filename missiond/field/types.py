"""The interface every field offers."""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

Bounds = tuple[float, float, float, float]
"""(x0, y0, width, height) in metres of the mission's local frame."""


class ScalarField(Protocol):
    """A 2D scalar field: `sample` returns NaN where there is no water (land, or outside the bounds)."""

    @property
    def bounds_m(self) -> Bounds: ...

    def sample(self, xy: NDArray[np.float64]) -> NDArray[np.float64]: ...
