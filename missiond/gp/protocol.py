"""The interface the daemon programs against."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy.typing as npt

from missiond.gp._types import FloatArray
from missiond.gp.hyperparameters import Hyperparameters
from missiond.gp.report import UpdateReport


@runtime_checkable
class Regressor(Protocol):
    """A 2D scalar-field regressor: numpy float64 in and out, synchronous, deterministic.

    ``update`` absorbs a batch (x (n, 2) metres, y (n,)) and is atomic: on ValueError the model is
    unchanged. ``predict`` gives the field's mean and variance at points (without the sensor's
    noise: the latent's, plus the micro-scale variance when ``sensor_noise_sd`` is set).
    ``state_bytes`` is a pickle-free snapshot that the class's ``from_state_bytes`` (or
    :func:`missiond.gp.load_state`) restores exactly, e.g. to run ``update`` in a worker process.
    """

    def update(self, x: npt.ArrayLike, y: npt.ArrayLike, *, learn: bool | None = None) -> UpdateReport:
        """Absorb one batch."""
        ...

    def predict(self, xs: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Mean and variance of the field at ``xs`` (no sensor noise)."""
        ...

    def state_bytes(self) -> bytes:
        """A snapshot of the whole model."""
        ...

    @property
    def hyperparameters(self) -> Hyperparameters | None:
        """Current hyperparameters in physical units."""
        ...
