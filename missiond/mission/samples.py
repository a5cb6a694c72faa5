"""Sensor readings become training data: checked, converted to the field's quantity, batched.

A reading that cannot be trusted (NaN or infinite value or position, outside the workspace) is
rejected with a reason, counted, and never reaches the GP; nothing valid is ever dropped: the buffer
only empties into a GP batch.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from missiond.field.types import Bounds

BUFFER_LIMIT = 200_000
"""Samples held between two GP updates at most (11 hours at 5 Hz): past it, the oldest are batched."""


@dataclass
class SampleBuffer:
    """Valid samples since the last batch, plus counters of everything seen and rejected."""

    bounds_m: Bounds
    received: int = 0
    accepted: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    ignored: Counter[str] = field(default_factory=Counter)
    _xy: list[tuple[float, float]] = field(default_factory=list)
    _values: list[float] = field(default_factory=list)

    def add(self, name: str, value: float, x_m: float, y_m: float) -> str | None:
        """Take one reading; returns the rejection reason, or None when it was accepted."""
        self.received += 1
        reason = self._check(value, x_m, y_m)
        if reason is not None:
            self.rejected[reason] += 1
            return reason
        # DISTANCE_SENSOR reports depth (positive down); the map holds elevation, as the field does.
        quantity = -value if name == "depth" else value
        self._xy.append((x_m, y_m))
        self._values.append(quantity)
        self.accepted += 1
        return None

    def ignore(self, what: str) -> None:
        """Count a reading that is not the mapped quantity (another sensor on the same link)."""
        self.ignored[what] += 1

    def _check(self, value: float, x_m: float, y_m: float) -> str | None:
        if not math.isfinite(value):
            return "non-finite value"
        if not (math.isfinite(x_m) and math.isfinite(y_m)):
            return "non-finite position"
        x0, y0, width, height = self.bounds_m
        if not (x0 <= x_m <= x0 + width and y0 <= y_m <= y0 + height):
            return "outside workspace"
        return None

    def __len__(self) -> int:
        return len(self._values)

    @property
    def full(self) -> bool:
        return len(self._values) >= BUFFER_LIMIT

    def drain(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The batch: (n, 2) positions and (n,) values; the buffer is then empty."""
        xy = np.asarray(self._xy, dtype=np.float64).reshape(-1, 2)
        values = np.asarray(self._values, dtype=np.float64)
        self._xy, self._values = [], []
        return xy, values

    def restore(self, xy: NDArray[np.float64], values: NDArray[np.float64]) -> None:
        """Put a batch back in front (its GP update failed): the data is kept for the next try."""
        self._xy = [(float(x), float(y)) for x, y in xy] + self._xy
        self._values = [float(v) for v in values] + self._values
