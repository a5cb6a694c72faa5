"""The mapping engine's options, declared once: type, default, range and doc on each field.

``LearningOptions`` is what every regressor shares; ``InducingOptions`` adds the inducing-point growth
rule of the sparse models; one class per regressor derives from them. ``MapperOptions`` is the mission's
``[gp]`` table: which regressor, how often it learns, and the fields of the regressor's own options
(:meth:`MapperOptions.regressor_options`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, TypeVar, get_args

from missiond.options import InvalidOptionError, Options, check_choice, option

if TYPE_CHECKING:  # torch-free at import: loading a config must not load torch
    from missiond.gp.bound import Jitter
    from missiond.gp.hyperparameters import HyperparameterBounds

KernelName = Literal["rbf", "matern32", "matern52"]
KERNELS: tuple[KernelName, ...] = get_args(KernelName)
ModelKernel = Literal["rbf", "matern32", "matern52", "attentive"]
"""The covariance option: a stationary family, or the non-stationary Attentive Kernel over one of them."""
MODEL_KERNELS: tuple[ModelKernel, ...] = get_args(ModelKernel)
Optimizer = Literal["adam", "lbfgs"]
ModelName = Literal["streaming", "exact", "svgp"]

T = TypeVar("T", bound="LearningOptions")


@dataclass(frozen=True)
class LearningOptions(Options):
    """What every regressor shares: kernel, hyperparameter learning, bounds, initial values and jitter.

    Each learning update runs ``optimizer`` until the bound's relative change per step falls below
    ``convergence_rtol`` and the gradient norm (per sample, in the raw parameters) below ``gradient_tol``,
    or until ``steps_per_update`` steps, or ``max_learning_s`` wall seconds. ``initial_lengthscale_m`` is
    used when no :class:`Hyperparameters` are given; the outputscale then starts at the variance of the
    first batch and the noise at ``initial_noise_fraction`` of its standard deviation (both clipped to
    the bounds). The constant prior mean starts at the first batch's mean and, with ``learn_mean``, is
    the generalised least-squares estimate over every sample seen. ``jitter`` and ``max_jitter`` are
    relative to the outputscale. With ``detail_lengthscale_m`` the covariance is the sum of two kernels
    of the family, a broad one and a detail one (its share of the variance starts at ``detail_fraction``),
    both learned.
    ``kernel = "attentive"`` is the non-stationary Attentive Kernel (:mod:`missiond.gp.attentive`):
    ``attentive_count`` base kernels of the family ``attentive_base``, lengthscales log-uniform over
    ``attentive_lengthscales_m``, mixed by the weights of a small network seeded by the regressor's seed
    and learned with the other hyperparameters (``lengthscale_m`` is then unused; with ``attentive_ard``
    the base lengthscales stretch with it, axis by axis, from ``initial_lengthscale_m``).

    ``sensor_noise_sd`` splits the learned noise (the nugget) in two: the sensor's own noise, known from
    its datasheet, and the rest, which is the field's own variation below the kernel's scales (the
    texture of a river bed between two soundings). ``predict`` then gives the variance of the field at a
    point, the latent's plus that micro-scale variance: a map's interval is a claim about the depth at
    the point, not about a smoothed surface. Unset, all the noise is the sensor's (the latent variance).
    """

    kernel: ModelKernel = option(
        "matern32",
        doc="covariance: rbf, matern32, matern52 (stationary), or attentive (a learned map of scales)",
    )
    optimizer: Optimizer = option("lbfgs", doc="the hyperparameters' optimiser: lbfgs, or adam")
    steps_per_update: int = option(50, 0, 10000, doc="cap on learning steps per update")
    max_learning_s: float | None = option(
        None, 0.0, 86400.0, open_low=True, doc="cap on wall seconds of learning per update (none: no cap)"
    )
    convergence_rtol: float = option(
        1e-6, 0.0, 1.0, doc="stop when the bound changes less than this, relatively"
    )
    gradient_tol: float = option(1e-4, 0.0, 1e6, doc="... or the largest gradient per sample is below this")
    learning_rate: float = option(
        0.05, 0.0, 10.0, open_low=True, doc="Adam's step size (L-BFGS: line search)"
    )
    learn_mean: bool = option(True, doc="learn the constant prior mean (else: the first batch's mean)")
    mean_within_data: bool = option(
        True, doc="keep the learned constant mean within the range of the values seen (StreamingSGP, SGPR)"
    )
    lengthscale_bounds_m: tuple[float, float] = option(
        (1.0, 500.0), 0.0, 1.0e6, open_low=True, doc="interval the lengthscales are learned in"
    )
    outputscale_bounds: tuple[float, float] = option(
        (1e-4, 1e4), 0.0, 1.0e12, open_low=True, doc="interval the signal variance is learned in"
    )
    noise_sd_bounds: tuple[float, float] = option(
        (1e-3, 10.0), 0.0, 1.0e3, open_low=True, doc="interval the noise standard deviation is learned in"
    )
    lengthscale_extent_factor: float | None = option(
        None,
        0.0,
        1.0e3,
        open_low=True,
        doc="set: cap each lengthscale at this multiple of the samples' extent (bounding-box diagonal)",
    )
    initial_lengthscale_m: float = option(30.0, 0.0, 1.0e5, open_low=True, doc="lengthscale before learning")
    lengthscale_prior_sd: float | None = option(
        None,
        0.0,
        10.0,
        open_low=True,
        doc="set: log-normal prior sd on each lengthscale, centred on the initial",
    )
    initial_noise_fraction: float = option(
        0.1, 0.0, 1.0, open_low=True, doc="initial noise sd as a fraction of the first batch's sd"
    )
    detail_lengthscale_m: float | None = option(
        None,
        0.0,
        1.0e5,
        open_low=True,
        doc="set: add a detail kernel of the same family starting at this lengthscale (the sum is learned)",
    )
    detail_fraction: float = option(
        0.05, 0.0, 1.0, open_low=True, doc="the detail kernel's initial share of the first batch's variance"
    )
    sensor_noise_sd: float | None = option(
        None,
        0.0,
        1.0e6,
        doc="set: the sensor's own noise sd (datasheet); learned noise beyond it is the field's, in the map",
    )
    attentive_lengthscales_m: tuple[float, float] = option(
        (5.0, 300.0), 0.0, 1.0e5, open_low=True, doc="attentive kernel: smallest and largest base lengthscale"
    )
    attentive_count: int = option(
        8, 2, 32, doc="attentive kernel: base lengthscales, log-uniform over the range"
    )
    attentive_hidden: int = option(
        16, 2, 128, doc="attentive kernel: units in each of the network's two layers"
    )
    attentive_input_scale_m: float = option(
        500.0, 0.0, 1.0e6, open_low=True, doc="attentive kernel: metres the network's input is divided by"
    )
    attentive_base: KernelName = option("matern32", doc="attentive kernel: the family of its base kernels")
    attentive_ard: bool = option(
        False, doc="attentive kernel: its base lengthscales stretch with a learned lengthscale per axis"
    )
    jitter: float = option(1e-8, 0.0, 1.0, doc="base diagonal jitter, relative to the outputscale")
    max_jitter: float = option(
        1e-2, 0.0, 1.0, open_low=True, doc="largest jitter before a factorisation fails"
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        check_choice("kernel", self.kernel, MODEL_KERNELS)
        check_choice("attentive_base", self.attentive_base, KERNELS)
        low_m, high_m = self.attentive_lengthscales_m
        if low_m >= high_m:
            raise InvalidOptionError("attentive_lengthscales_m", f"{[low_m, high_m]} must have low < high")
        if self.kernel == "attentive" and self.detail_lengthscale_m is not None:
            raise InvalidOptionError(
                "detail_lengthscale_m", "the attentive kernel has its own scales: unset it"
            )
        check_choice("optimizer", self.optimizer, get_args(Optimizer))
        for name in ("lengthscale_bounds_m", "outputscale_bounds", "noise_sd_bounds"):
            low, high = getattr(self, name)
            if low >= high:
                raise InvalidOptionError(name, f"{[low, high]} must have low < high")
        if self.jitter >= self.max_jitter:
            raise InvalidOptionError("jitter", f"{self.jitter} must be below max_jitter ({self.max_jitter})")

    def bounds(self, extent_m: float | None = None) -> HyperparameterBounds:
        """The learning bounds as one object; with ``lengthscale_extent_factor``, capped by ``extent_m``.

        The cap keeps the upper lengthscale bound above twice the lower one, so the interval stays open.
        """
        from missiond.gp.hyperparameters import HyperparameterBounds

        low, high = self.lengthscale_bounds_m
        if self.lengthscale_extent_factor is not None and extent_m is not None:
            high = min(high, max(self.lengthscale_extent_factor * extent_m, 2.0 * low))
        return HyperparameterBounds((low, high), self.outputscale_bounds, self.noise_sd_bounds)

    def jitter_policy(self) -> Jitter:
        """Base and maximum jitter for the factorisations."""
        from missiond.gp.bound import Jitter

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


@dataclass(frozen=True)
class InducingOptions(LearningOptions):
    """Learning options plus the inducing-point growth rule shared by the sparse regressors.

    Ratio mode (default): m = ceil(``inducing_ratio`` * n_seen), capped by ``max_inducing``. Tolerance
    mode (``inducing_tolerance`` set): grow until the largest residual variance is below
    ``inducing_tolerance`` * outputscale, capped by ``max_inducing``. In both, pivoting stops early when
    the residual falls below ``inducing_floor`` * outputscale (no independent candidate left).
    """

    inducing_ratio: float = option(0.15, 0.0, 1.0, open_low=True, doc="m = ceil(ratio * samples seen)")
    max_inducing: int = option(2000, 1, 20000, doc="cap on inducing points")
    inducing_tolerance: float | None = option(
        None, 0.0, 1.0, open_low=True, doc="set: grow by residual variance (fraction of outputscale)"
    )
    inducing_floor: float = option(1e-6, 0.0, 1.0, open_low=True, doc="residual at which pivoting stops")


@dataclass(frozen=True)
class StreamingSGPOptions(InducingOptions):
    """Options of :class:`~missiond.gp.streaming_sgp.StreamingSGP` (Z_a pivoted first, then the batch).

    ``fast_gradient`` evaluates the learning steps through the hand-written gradient of the bound
    (:func:`~missiond.gp.bound.prefix_bound_value`): about half the time per step at m = 1500, but it
    forms K + B/s^2 + K M K, whose conditioning is the product of K's and D's, so near convergence
    (long lengthscales, dense tracks) its factorisation needs jitter that perturbs the bound.

    ``warmup_samples``: while learning, the first samples are kept raw and every update refits the
    model on all of them from two starts (the last hyperparameters, and fresh ones from all the samples'
    statistics), keeping the higher bound. A first batch is a few metres of straight track: learned on
    alone it can say "all noise" (outputscale at its floor), and a streamed summary taken there has
    forgotten the data for good. Refitting until the track has some extent lets the data pull the
    hyperparameters back; the raw samples are then dropped and streaming starts.
    """

    fast_gradient: bool = option(False, doc="learning steps through the hand-written gradient")
    warmup_samples: int = option(
        1000, 0, 20000, doc="learning: refit on all samples kept raw until this many, then stream"
    )


@dataclass(frozen=True)
class SGPROptions(InducingOptions):
    """Options of :class:`~missiond.gp.sgpr.SGPR` (inducing inputs re-pivoted over all data)."""


@dataclass(frozen=True)
class ExactGPOptions(LearningOptions):
    """Options of :class:`~missiond.gp.exact_gp.ExactGP`."""


@dataclass(frozen=True)
class SVGPOptions(InducingOptions):
    """Options of :class:`~missiond.gp.svgp.SVGP`: Adam on minibatches (no convergence stop: noisy)."""

    optimizer: Optimizer = "adam"  # SVGP always takes Adam steps
    steps_per_update: int = option(20, 0, 10000, doc="Adam steps per update")
    convergence_rtol: float = option(1e-6, 0.0, 1.0, doc="0: the minibatch bound is too noisy to stop on")
    gradient_tol: float = option(0.0, 0.0, 1e6, doc="0: the minibatch gradient is too noisy to stop on")
    learn_mean: bool = option(False, doc="SVGP keeps the first batch's mean")
    minibatch_size: int = option(256, 1, 100000, doc="samples per SVGP step")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.inducing_tolerance is not None:
            raise InvalidOptionError("inducing_tolerance", "SVGP grows by the ratio only")


@dataclass(frozen=True)
class MapperOptions(InducingOptions):
    """The map: which regressor, how it grows its inducing set, and how it learns hyperparameters.

    The prior mean starts at the first batch's mean and is learned over every sample (`learn_mean`);
    the outputscale starts at that batch's variance and the noise at `initial_noise_fraction` of its
    standard deviation. Learning stops at convergence, at `steps_per_update` steps or after
    `learning_share` of the update period in wall seconds at the clock's rate.
    """

    model: ModelName = option(
        "streaming", doc="streaming (the paper's SSGP), or the baselines exact (ExactGP) and svgp (SVGP)"
    )
    update_period_s: float = option(10.0, 0.0, 3600.0, open_low=True, doc="one batch every update period")
    learning_share: float = option(
        0.5, 0.0, 1.0, open_low=True, doc="share of the update period (wall time) that learning may take"
    )
    learn_hyperparameters: bool = option(True, doc="learn kernel and noise on every batch")
    minibatch_size: int = option(256, 1, 100000, doc="SVGP only: samples per step")
    svgp_steps_per_update: int = option(
        20, 0, 10000, doc="SVGP only: Adam steps per update (it has no convergence stop)"
    )
    warmup_samples: int = option(
        1000, 0, 20000, doc="StreamingSGP only: samples refitted together before streaming starts"
    )
    seed: int = option(0, doc="seed of the regressor's generator (SVGP minibatches)")

    def __post_init__(self) -> None:
        super().__post_init__()
        check_choice("model", self.model, get_args(ModelName))

    def learning_budget_s(self, time_scale: float = 1.0) -> float:
        """Wall seconds one update may learn for: the share of the period at ``time_scale`` x real time."""
        return self.learning_share * self.update_period_s / time_scale

    def at_clock(self, time_scale: float) -> MapperOptions:
        """These options with ``max_learning_s`` set to the wall budget at ``time_scale`` x real time.

        For a process that builds the regressor without knowing the clock (a worker): the cap then
        travels with the options.
        """
        return dataclasses.replace(self, max_learning_s=self._capped_s(time_scale))

    def _capped_s(self, time_scale: float) -> float:
        budget_s = self.learning_budget_s(time_scale)
        return budget_s if self.max_learning_s is None else min(budget_s, self.max_learning_s)

    def regressor_options(
        self, time_scale: float = 1.0
    ) -> StreamingSGPOptions | ExactGPOptions | SVGPOptions:
        """The options of the configured regressor, learning capped by :meth:`learning_budget_s`."""
        cls: type[RegressorOptions] = {
            "streaming": StreamingSGPOptions,
            "exact": ExactGPOptions,
            "svgp": SVGPOptions,
        }[self.model]
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(cls) if hasattr(self, f.name)}
        values["max_learning_s"] = self._capped_s(time_scale)
        if cls is SVGPOptions:  # a fixed number of noisy minibatch steps, not a cap on converging ones
            values["steps_per_update"] = self.svgp_steps_per_update
            values.update(optimizer="adam", inducing_tolerance=None, convergence_rtol=0.0, gradient_tol=0.0)
            values["learn_mean"] = False
        return cls(**values)


RegressorOptions = StreamingSGPOptions | ExactGPOptions | SVGPOptions
