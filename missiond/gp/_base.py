"""What the four regressors share: the opening of every update, initial values, the GLS mean, checks."""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from missiond.gp._types import FloatArray, to_tensor
from missiond.gp.attentive import initial_parameters, kernel_for, lengthscale_summary
from missiond.gp.hyperparameters import Hyperparameters, tensors
from missiond.gp.inducing import KernelFn
from missiond.gp.kernel import covariance
from missiond.gp.learning import NOT_LEARNED, LearningResult
from missiond.gp.options import LearningOptions, ModelKernel
from missiond.gp.report import UpdateReport
from missiond.gp.validation import check_batch, check_inducing, check_points


def initial_hyperparameters(y: FloatArray, options: LearningOptions, seed: int = 0) -> Hyperparameters:
    """Hyperparameters from the first batch when none are given.

    Prior mean: the batch mean (then learned, with ``learn_mean``; a zero prior mean is wrong for
    bathymetry at -10 m). Outputscale: the batch variance; noise: ``initial_noise_fraction`` of its
    standard deviation; lengthscale: ``initial_lengthscale_m``. All clipped to the learning bounds.
    With ``detail_lengthscale_m``, the detail kernel starts there with ``detail_fraction`` of the variance.
    With the attentive kernel, its network starts from ``seed`` (:func:`with_network`).
    """
    b = options.bounds()
    var = _clip(float(np.var(y)) if y.size > 1 else 0.0, b.outputscale)
    sd = _clip(options.initial_noise_fraction * math.sqrt(var), b.noise_sd)
    ls = _clip(options.initial_lengthscale_m, b.lengthscale_m)
    if options.detail_lengthscale_m is None:
        return with_network(Hyperparameters((ls, ls), var, sd, float(np.mean(y))), options, seed)
    dls = _clip(options.detail_lengthscale_m, b.lengthscale_m)
    dvar = _clip(options.detail_fraction * var, b.outputscale)
    return Hyperparameters((ls, ls), var, sd, float(np.mean(y)), (dls, dls), dvar)


def with_network(h: Hyperparameters, options: LearningOptions, seed: int) -> Hyperparameters:
    """``h`` with the attentive kernel's seeded initial network, if the options ask for it and it has none."""
    if options.kernel != "attentive" or h.attentive is not None:
        return h
    o = options
    net = initial_parameters(
        o.attentive_lengthscales_m, o.attentive_count, o.attentive_hidden, o.attentive_input_scale_m,
        o.attentive_base, seed,
    )  # fmt: skip
    if o.attentive_ard:  # the base lengthscales are metres at the initial lengthscale
        net = dataclasses.replace(net, stretch_m=_clip(o.initial_lengthscale_m, o.lengthscale_bounds_m))
    return dataclasses.replace(h, attentive=net)


def value_range(y: FloatArray, previous: tuple[float, float] | None = None) -> tuple[float, float]:
    """(min, max) of ``y`` and of a ``previous`` range."""
    low, high = float(np.min(y)), float(np.max(y))
    if previous is None:
        return low, high
    return min(low, previous[0]), max(high, previous[1])


def extent_m(x: FloatArray) -> float:
    """The diagonal of the bounding box of the points ``x`` (n, 2), metres (0 for fewer than two)."""
    if x.shape[0] < 2:
        return 0.0
    return float(np.hypot(*(x.max(axis=0) - x.min(axis=0))))


def _clip(value: float, bounds: tuple[float, float]) -> float:
    return min(max(value, bounds[0]), bounds[1])


def numpy_kernel(h: Hyperparameters, kernel: ModelKernel = "rbf") -> KernelFn:
    """k(a, b) on numpy arrays of centred metres, at fixed hyperparameters."""
    ls, os, _ = tensors(h)
    kern_t = kernel_for(kernel, h)

    def kern(a: FloatArray, b: FloatArray) -> FloatArray:
        with torch.no_grad():
            return np.asarray(
                covariance(kern_t, to_tensor(a), to_tensor(b), ls, os).numpy(), dtype=np.float64
            )

    return kern


def prior_prediction(
    xs: npt.ArrayLike, h: Hyperparameters | None, name: str
) -> tuple[FloatArray, FloatArray]:
    """Prior mean and variance (before any data); RuntimeError if there is no prior yet."""
    pts = check_points(xs, "xs", allow_empty=True)
    if h is None:
        raise RuntimeError(
            f"{name}.predict() before the first update(): pass hyperparameters= to the constructor "
            "to predict from the prior, or call update(x, y) first"
        )
    n = pts.shape[0]
    return np.full(n, h.mean), np.full(n, h.signal_variance)


def micro_scale_variance(noise_var: float, sensor_noise_sd: float | None) -> float:
    """The learned noise variance beyond the sensor's own: the field's variation below the kernel's scales.

    Example:
        >>> round(micro_scale_variance(0.05**2, 0.03), 6), micro_scale_variance(0.05**2, None)
        (0.0016, 0.0)
    """
    if sensor_noise_sd is None:
        return 0.0
    return max(noise_var - sensor_noise_sd**2, 0.0)


def learned_values(model: Any) -> dict[str, Any]:
    """A regressor's hyperparameters as plain values, with the texture sd its variance includes.

    For the status and the map files' attributes; empty before any data. The attentive kernel's network
    weights are summarised, not listed: the range of its effective lengthscale over the inducing points
    (or the data a model without inducing points keeps), min / median / max metres.
    """
    hyper = getattr(model, "hyperparameters", None)
    if not isinstance(hyper, Hyperparameters):
        return {}
    values = {**dataclasses.asdict(hyper), "micro_scale_sd": getattr(model, "micro_scale_sd", None)}
    values.pop("attentive")
    if hyper.attentive is not None:
        if hyper.attentive.stretch_m is None:
            values.pop("lengthscale_m")  # unused by the attentive kernel
        places = _places(model)
        values["effective_lengthscale_m"] = lengthscale_summary(hyper.attentive, places, hyper.lengthscale_m)
    return values


def _places(model: Any) -> torch.Tensor:
    """Where a model's map is anchored, in its centred frame: inducing points, else its data."""
    origin = getattr(model, "_origin", None)
    pts = getattr(model, "inducing_points", None)
    if pts is None or len(pts) == 0:
        pts = getattr(model, "_x", np.zeros((0, 2)))
    if origin is None:
        return torch.zeros(0, 2, dtype=torch.float64)
    return to_tensor(np.asarray(pts, dtype=np.float64) - origin)


def inducing_target(ratio: float, max_inducing: int, n_seen: int, tolerance: float | None) -> int:
    """M for the ratio mode (ceil(ratio * n_seen), capped) or the cap for the tolerance mode."""
    if tolerance is not None:
        return max_inducing
    return min(max_inducing, max(1, math.ceil(ratio * n_seen)))


@dataclass(frozen=True)
class MeanShift:
    r"""The generalised least-squares step of the constant prior mean, from two linear statistics.

    The bound is quadratic in a shift :math:`\delta` of the mean, :math:`F(\delta) = F(0) +
    \delta\,\ell - \tfrac12\delta^2 q` (``linear`` = :math:`1^T\Sigma^{-1}(y - \mu)`, ``quadratic`` =
    :math:`1^T\Sigma^{-1}1` for the model's covariance Σ of the data), so the best shift is
    :math:`\ell / q`, the GLS estimate. ``delta`` is 0 when the quadratic term vanishes (no information).
    """

    linear: float
    quadratic: float

    @property
    def delta(self) -> float:
        """The best shift of the mean (0 when it is not determined)."""
        return self.linear / self.quadratic if self.quadratic > 1e-12 * abs(self.linear) + 1e-300 else 0.0

    @property
    def gain(self) -> float:
        """F(delta) - F(0) in nats."""
        return self.gain_at(self.delta)

    def gain_at(self, d: float) -> float:
        """F(d) - F(0) in nats for any shift d."""
        return d * self.linear - 0.5 * d * d * self.quadratic

    def within(self, mean: float, bounds: tuple[float, float] | None) -> float:
        """The best shift that keeps ``mean`` + shift inside ``bounds`` (F is concave in it); any without.

        A long lengthscale with a large outputscale leaves the constant mean nearly undetermined (the
        kernel's own long-wave part plays the same role), and its GLS estimate can then leave the depths
        seen by metres: 12.8 m RMSE on the shore bench window after 1,000 samples of a straight track,
        where the field's sd is 3.4 m. A map falls back to its mean far from the track, so a mean beyond
        every depth seen is an extrapolated intercept, not a fallback.
        """
        if bounds is None:
            return self.delta
        return min(max(mean + self.delta, bounds[0]), bounds[1]) - mean


@dataclass(frozen=True)
class BatchStart:
    """The checked batch and the state an update starts from (nothing on the model changed yet)."""

    t0: float
    x: FloatArray
    y: FloatArray
    learn: bool
    hyper: Hyperparameters
    origin: FloatArray


class RegressorBase:
    """What every regressor holds: options, the learning switch, the seed and the current hyperparameters."""

    options: LearningOptions
    learn_hyperparameters: bool
    seed: int
    _hyper: Hyperparameters | None
    _origin: FloatArray | None
    _fixed_z: FloatArray | None = None

    def _init_base(
        self,
        options: LearningOptions,
        hyperparameters: Hyperparameters | None,
        learn_hyperparameters: bool,
        seed: int,
        inducing_points: npt.ArrayLike | None = None,
    ) -> None:
        self.options = options
        self.learn_hyperparameters = bool(learn_hyperparameters)
        self.seed = int(seed)
        self._hyper = hyperparameters
        self._origin = None
        self._fixed_z = None if inducing_points is None else check_inducing(inducing_points)

    @property
    def hyperparameters(self) -> Hyperparameters | None:
        """Current values in physical units (None before the first batch if none were given)."""
        return self._hyper

    @property
    def kernel(self) -> ModelKernel:
        """The covariance function's name."""
        return self.options.kernel

    @property
    def micro_scale_sd(self) -> float | None:
        """The sd of the field's own variation below the kernel's scales, which ``predict`` includes.

        None without ``sensor_noise_sd`` (unknown) or before any data.
        """
        if self.options.sensor_noise_sd is None or self._hyper is None:
            return None
        return math.sqrt(micro_scale_variance(self._noise_variance(), self.options.sensor_noise_sd))

    def _at_points(self, mean: FloatArray, latent_var: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``predict``'s result: the latent variance plus the micro-scale variance (see the options)."""
        return mean, latent_var + micro_scale_variance(self._noise_variance(), self.options.sensor_noise_sd)

    def _noise_variance(self) -> float:
        """The learned noise variance the micro-scale part is read from.

        A model that learns the noise from the newest batch alone overrides this with an estimate over
        every batch.
        """
        assert self._hyper is not None
        return self._hyper.noise_sd**2

    def _start(self, x: npt.ArrayLike, y: npt.ArrayLike, learn: bool | None) -> BatchStart:
        """Stopwatch, batch checks, learning switch, starting hyperparameters and the frame's origin."""
        t0 = time.perf_counter()
        xa, ya = check_batch(x, y)
        do_learn = self.learn_hyperparameters if learn is None else bool(learn)
        h = self._hyper or initial_hyperparameters(ya, self.options, self.seed)
        h = with_network(h, self.options, self.seed)  # given hyperparameters without a network
        if self._origin is not None:
            origin = self._origin
        else:  # centred coordinates: the kernel's expansion loses digits far from the origin
            src = self._fixed_z if self._fixed_z is not None else xa
            origin = np.asarray(src.mean(axis=0), dtype=np.float64)
        return BatchStart(t0, xa, ya, do_learn, h, origin)

    def _report(
        self,
        start: BatchStart,
        *,
        n_seen: int,
        m_inducing: int,
        bound: float | None,
        jitter: float,
        path: str,
        learned: LearningResult = NOT_LEARNED,
        inducing_stop_reason: str = "none",
        inducing_stopped_early: bool = False,
    ) -> UpdateReport:
        """The report of a committed update."""
        assert self._hyper is not None
        return UpdateReport(
            n_batch=start.x.shape[0],
            n_seen=n_seen,
            m_inducing=m_inducing,
            steps=learned.steps,
            seconds=time.perf_counter() - start.t0,
            bound=bound,
            inducing_stopped_early=inducing_stopped_early,
            inducing_stop_reason=inducing_stop_reason,
            jitter=jitter,
            hyperparameters=self._hyper,
            path=path,
            learning_stop_reason=learned.stop_reason,
            learning_seconds=learned.seconds,
            budget_s=self.options.max_learning_s,
            learning_evaluations=learned.evaluations,
        )

    def _base_header(self) -> dict[str, Any]:
        """The state-header fields every regressor writes (read back by `state.restore_keywords`)."""
        return {
            "options": self.options.to_dict(),
            "hyperparameters": None if self._hyper is None else self._hyper.to_dict(),
            "learn_hyperparameters": self.learn_hyperparameters,
            "seed": self.seed,
            "origin": None if self._origin is None else self._origin.tolist(),
        }
