"""Frozen option sets for the regressors (units in the names)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

from missiond.gp.bound import Jitter
from missiond.gp.hyperparameters import HyperparameterBounds

Optimizer = Literal["adam", "lbfgs"]

T = TypeVar("T", bound="LearningOptions")


@dataclass(frozen=True)
class LearningOptions:
    """What every regressor shares: hyperparameter learning, bounds, initial values and jitter.

    ``initial_lengthscale_m`` is used when no :class:`Hyperparameters` are given; the outputscale then
    starts at the variance of the first batch and the noise at ``initial_noise_fraction`` of its
    standard deviation (both clipped to the bounds), and the prior mean is the first batch's mean.
    ``jitter`` and ``max_jitter`` are relative to the outputscale.
    """

    steps_per_update: int = 10
    learning_rate: float = 0.05
    optimizer: Optimizer = "adam"
    lengthscale_bounds_m: tuple[float, float] = (1.0, 500.0)
    outputscale_bounds: tuple[float, float] = (1e-4, 1e4)
    noise_sd_bounds: tuple[float, float] = (1e-3, 10.0)
    initial_lengthscale_m: float = 30.0
    initial_noise_fraction: float = 0.1
    jitter: float = 1e-8
    max_jitter: float = 1e-2

    def __post_init__(self) -> None:
        if self.steps_per_update < 0:
            raise ValueError(f"steps_per_update must be >= 0; got {self.steps_per_update}")
        if not (math.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"learning_rate must be finite and > 0; got {self.learning_rate}")
        if self.optimizer not in ("adam", "lbfgs"):
            raise ValueError(f"optimizer must be 'adam' or 'lbfgs'; got {self.optimizer!r}")
        if not (self.initial_lengthscale_m > 0 and self.initial_noise_fraction > 0):
            raise ValueError("initial_lengthscale_m and initial_noise_fraction must be > 0")
        if not (0.0 <= self.jitter < self.max_jitter):
            raise ValueError(f"need 0 <= jitter < max_jitter; got {self.jitter}, {self.max_jitter}")
        self.bounds()  # validates the three intervals

    def bounds(self) -> HyperparameterBounds:
        """The learning bounds as one object."""
        return HyperparameterBounds(self.lengthscale_bounds_m, self.outputscale_bounds, self.noise_sd_bounds)

    def jitter_policy(self) -> Jitter:
        """Base and maximum jitter for the factorisations."""
        return Jitter(self.jitter, self.max_jitter)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls: type[T], d: dict[str, Any]) -> T:
        """The inverse of :meth:`to_dict` (lists back to tuples); unknown keys raise ValueError."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown {cls.__name__} fields in state: {sorted(unknown)}")
        kwargs: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return cls(**kwargs)


def _check_inducing(ratio: float, max_inducing: int, tolerance: float | None, floor: float) -> None:
    if not (0.0 < ratio <= 1.0):
        raise ValueError(f"inducing_ratio must be in (0, 1]; got {ratio}")
    if max_inducing < 1:
        raise ValueError(f"max_inducing must be >= 1; got {max_inducing}")
    if tolerance is not None and not (0.0 < tolerance < 1.0):
        raise ValueError(f"inducing_tolerance must be in (0, 1) or None; got {tolerance}")
    if not (0.0 < floor < 1.0):
        raise ValueError(f"inducing_floor must be in (0, 1); got {floor}")


@dataclass(frozen=True)
class InducingOptions(LearningOptions):
    """Learning options plus the inducing-point growth rule shared by the sparse regressors.

    Ratio mode (default): m = ceil(``inducing_ratio`` * n_seen), capped by ``max_inducing``. Tolerance
    mode (``inducing_tolerance`` set): grow until the largest residual variance is below
    ``inducing_tolerance`` * outputscale, capped by ``max_inducing``. In both, pivoting stops early when
    the residual falls below ``inducing_floor`` * outputscale (no independent candidate left).
    """

    inducing_ratio: float = 0.15
    max_inducing: int = 2000
    inducing_tolerance: float | None = None
    inducing_floor: float = 1e-6

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_inducing(self.inducing_ratio, self.max_inducing, self.inducing_tolerance, self.inducing_floor)


@dataclass(frozen=True)
class StreamingSGPOptions(InducingOptions):
    """Options of :class:`~missiond.gp.streaming_sgp.StreamingSGP` (Z_a pivoted first, then the batch)."""


@dataclass(frozen=True)
class SGPROptions(InducingOptions):
    """Options of :class:`~missiond.gp.sgpr.SGPR` (inducing inputs re-pivoted over all data)."""


@dataclass(frozen=True)
class ExactGPOptions(LearningOptions):
    """Options of :class:`~missiond.gp.exact_gp.ExactGP`."""


@dataclass(frozen=True)
class SVGPOptions(LearningOptions):
    """Options of :class:`~missiond.gp.svgp.SVGP`: minibatch size and the inducing growth rule."""

    steps_per_update: int = 20
    learning_rate: float = 0.05
    minibatch_size: int = 256
    inducing_ratio: float = 0.15
    max_inducing: int = 2000
    inducing_floor: float = 1e-6

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.minibatch_size < 1:
            raise ValueError(f"minibatch_size must be >= 1; got {self.minibatch_size}")
        _check_inducing(self.inducing_ratio, self.max_inducing, None, self.inducing_floor)


def with_overrides(options: T, overrides: dict[str, Any]) -> T:
    """``options`` with keyword overrides; an unknown keyword raises TypeError naming it."""
    names = {f.name for f in dataclasses.fields(options)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise TypeError(f"unknown option(s) for {type(options).__name__}: {unknown}; known: {sorted(names)}")
    return dataclasses.replace(options, **overrides)
