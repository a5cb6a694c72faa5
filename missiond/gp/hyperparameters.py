"""Kernel and likelihood hyperparameters in physical units, and their learning bounds."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import torch

from missiond.gp._types import DTYPE
from missiond.gp.attentive import AttentiveKernel, AttentiveParameters, Kernel
from missiond.gp.constraints import LogSoftplusInterval
from missiond.gp.options import ModelKernel


def _positive(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be finite and > 0; got {value!r}")
    return v


def _positive_pair(name: str, pair: tuple[float, float]) -> tuple[float, float]:
    """An (x, y) pair of positive finite floats."""
    values = tuple(pair)
    if len(values) != 2:
        raise ValueError(f"{name} must have two entries (x, y); got {pair!r}")
    return _positive(f"{name}[0]", values[0]), _positive(f"{name}[1]", values[1])


def _interval(name: str, pair: tuple[float, float]) -> tuple[float, float]:
    if len(pair) != 2:
        raise ValueError(f"{name} must be a (lower, upper) pair; got {pair!r}")
    lo, hi = float(pair[0]), float(pair[1])
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
        raise ValueError(f"{name} must satisfy 0 < lower < upper < inf; got {pair!r}")
    return lo, hi


@dataclass(frozen=True)
class Hyperparameters:
    r"""RBF kernel, Gaussian noise and constant prior mean, in physical units.

    :math:`f \sim \mathcal{GP}(\mu, k)`, :math:`k(x, x') = s \exp(-\tfrac12 \sum_i ((x_i - x'_i)/l_i)^2)`,
    :math:`y = f(x) + \varepsilon`, :math:`\varepsilon \sim \mathcal N(0, \sigma^2)`, with
    ``lengthscale_m`` = (l_x, l_y) metres, ``outputscale`` = s (units of y squared), ``noise_sd`` = σ
    (units of y) and ``mean`` = μ (units of y). With a detail component the covariance is the sum
    k + k_d of two kernels of the same family, k_d with ``detail_lengthscale_m`` and
    ``detail_outputscale`` (both set or both None). With ``attentive`` set (the Attentive Kernel's
    design and network weights, :mod:`missiond.gp.attentive`) a model whose kernel option is
    ``"attentive"`` uses it instead of ``lengthscale_m``.

    Example:
        >>> Hyperparameters(lengthscale_m=(25.0, 25.0), outputscale=1.0, noise_sd=0.1, mean=-8.0).noise_sd
        0.1
    """

    lengthscale_m: tuple[float, float]
    outputscale: float
    noise_sd: float
    mean: float = 0.0
    detail_lengthscale_m: tuple[float, float] | None = None
    detail_outputscale: float | None = None
    attentive: AttentiveParameters | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "lengthscale_m", _positive_pair("lengthscale_m", self.lengthscale_m))
        object.__setattr__(self, "outputscale", _positive("outputscale", self.outputscale))
        object.__setattr__(self, "noise_sd", _positive("noise_sd", self.noise_sd))
        mean = float(self.mean)
        if not math.isfinite(mean):
            raise ValueError(f"mean must be finite; got {self.mean!r}")
        object.__setattr__(self, "mean", mean)
        self._check_detail()

    def _check_detail(self) -> None:
        if (self.detail_lengthscale_m is None) != (self.detail_outputscale is None):
            raise ValueError(
                "detail_lengthscale_m and detail_outputscale must be set together; got "
                f"{self.detail_lengthscale_m!r} and {self.detail_outputscale!r}"
            )
        if self.detail_lengthscale_m is None:
            return
        dls = _positive_pair("detail_lengthscale_m", self.detail_lengthscale_m)
        object.__setattr__(self, "detail_lengthscale_m", dls)
        object.__setattr__(
            self, "detail_outputscale", _positive("detail_outputscale", float(self.detail_outputscale or 0))
        )

    @property
    def signal_variance(self) -> float:
        """k(x, x): the prior variance of the field (both components' outputscales)."""
        return self.outputscale + (self.detail_outputscale or 0.0)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dictionary (floats keep their exact value through ``json``)."""
        d: dict[str, Any] = {
            "lengthscale_m": list(self.lengthscale_m),
            "outputscale": self.outputscale,
            "noise_sd": self.noise_sd,
            "mean": self.mean,
        }
        if self.detail_lengthscale_m is not None:
            d["detail_lengthscale_m"] = list(self.detail_lengthscale_m)
            d["detail_outputscale"] = self.detail_outputscale
        if self.attentive is not None:
            d["attentive"] = self.attentive.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Hyperparameters:
        """The inverse of :meth:`to_dict`."""
        ls = d["lengthscale_m"]
        dls = d.get("detail_lengthscale_m")
        dos = d.get("detail_outputscale")
        ak = d.get("attentive")
        return cls(
            (float(ls[0]), float(ls[1])), float(d["outputscale"]), float(d["noise_sd"]), float(d["mean"]),
            None if dls is None else (float(dls[0]), float(dls[1])),
            None if dos is None else float(dos),
            None if ak is None else AttentiveParameters.from_dict(ak),
        )  # fmt: skip


@dataclass(frozen=True)
class HyperparameterBounds:
    """Closed intervals that learning keeps each positive hyperparameter in."""

    lengthscale_m: tuple[float, float] = (1.0, 500.0)
    outputscale: tuple[float, float] = (1e-4, 1e4)
    noise_sd: tuple[float, float] = (1e-3, 10.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "lengthscale_m", _interval("lengthscale bounds", self.lengthscale_m))
        object.__setattr__(self, "outputscale", _interval("outputscale bounds", self.outputscale))
        object.__setattr__(self, "noise_sd", _interval("noise_sd bounds", self.noise_sd))


class RawHyperparameters:
    """Unconstrained learnable tensor ``raw``: (raw_l_x, raw_l_y, raw_outputscale, raw_noise_sd).

    With a detail component, (raw_detail_l_x, raw_detail_l_y, raw_detail_outputscale) follow.

    The Attentive Kernel's network weights, when ``h`` has them, are a second tensor ``network``
    (:meth:`parameters` lists both for the optimiser).

    The prior mean is not learned here: the models profile it out (or fix it after the first batch).
    """

    def __init__(self, h: Hyperparameters, bounds: HyperparameterBounds) -> None:
        self.mean = h.mean
        self.attentive = h.attentive
        self.network = (
            None
            if h.attentive is None
            else torch.tensor(h.attentive.weights, dtype=DTYPE, requires_grad=True)
        )
        self._ls = LogSoftplusInterval(*bounds.lengthscale_m)
        self._os = LogSoftplusInterval(*bounds.outputscale)
        self._sd = LogSoftplusInterval(*bounds.noise_sd)
        values = [
            self._ls.inverse(h.lengthscale_m[0]),
            self._ls.inverse(h.lengthscale_m[1]),
            self._os.inverse(h.outputscale),
            self._sd.inverse(h.noise_sd),
        ]
        self.detail = h.detail_lengthscale_m is not None and h.detail_outputscale is not None
        if h.detail_lengthscale_m is not None and h.detail_outputscale is not None:
            values += [
                self._ls.inverse(h.detail_lengthscale_m[0]),
                self._ls.inverse(h.detail_lengthscale_m[1]),
                self._os.inverse(h.detail_outputscale),
            ]
        self.raw = torch.tensor(values, dtype=DTYPE, requires_grad=True)

    def lengthscale(self) -> torch.Tensor:
        """(2,) metres, or (2, 2) (broad, detail) with a detail component; differentiable."""
        broad = self._ls.transform(self.raw[:2])
        return torch.stack([broad, self._ls.transform(self.raw[4:6])]) if self.detail else broad

    def outputscale(self) -> torch.Tensor:
        """Signal variance, or (2,) (broad, detail) with a detail component; differentiable."""
        broad = self._os.transform(self.raw[2])
        return torch.stack([broad, self._os.transform(self.raw[6])]) if self.detail else broad

    def noise_sd(self) -> torch.Tensor:
        """Noise standard deviation, differentiable."""
        return self._sd.transform(self.raw[3])

    def parameters(self) -> list[torch.Tensor]:
        """The tensors the optimiser moves: ``raw``, and the attentive network's weights if any."""
        return [self.raw] if self.network is None else [self.raw, self.network]

    def kernel(self, name: ModelKernel) -> Kernel:
        """The covariance function of option ``name``, differentiable in the network's weights."""
        if name != "attentive":
            return name
        if self.attentive is None or self.network is None:
            raise ValueError("kernel 'attentive' needs hyperparameters with attentive network weights")
        return AttentiveKernel(self.attentive, self.network)

    def log_prior(self, centre_m: float, sd: float | None) -> torch.Tensor:
        """Log-normal prior density of the lengthscales around ``centre_m`` (0 without a prior).

        Up to a constant. The bound is flat along the ridge where a long lengthscale and a large
        outputscale trade off (a local slope read as a long-wave trend): with a handful of straight
        batches, maximum likelihood wanders out along it and extrapolates that slope across the unseen
        field. The prior picks a point on the ridge; with more data the bound outweighs it.
        """
        return lengthscale_log_prior(self._ls.transform(self.raw[:2]), centre_m, sd)

    def value(self) -> Hyperparameters:
        """Current values in physical units."""
        with torch.no_grad():
            ls = self._ls.transform(self.raw[:2])
            h = Hyperparameters(
                (float(ls[0]), float(ls[1])), float(self._os.transform(self.raw[2])), float(self.noise_sd()),
                self.mean,
            )  # fmt: skip
            if self.attentive is not None and self.network is not None:
                weights = tuple(self.network.detach().tolist())
                h = dataclasses.replace(h, attentive=dataclasses.replace(self.attentive, weights=weights))
            if not self.detail:
                return h
            dls = self._ls.transform(self.raw[4:6])
            return dataclasses.replace(
                h,
                detail_lengthscale_m=(float(dls[0]), float(dls[1])),
                detail_outputscale=float(self._os.transform(self.raw[6])),
            )


def lengthscale_log_prior(lengthscale: torch.Tensor, centre_m: float, sd: float | None) -> torch.Tensor:
    """Sum over the axes of the log-normal log density (up to a constant); 0 without a prior."""
    if sd is None:
        return torch.zeros((), dtype=DTYPE)
    z = (torch.log(lengthscale) - math.log(centre_m)) / sd
    return -0.5 * (z * z).sum()


def tensors(h: Hyperparameters) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(lengthscale, outputscale, noise_sd) as constant float64 tensors.

    With a detail component the first two are (2, 2) and (2,), as :func:`missiond.gp.kernel.covariance`
    takes them.
    """
    sd = torch.tensor(h.noise_sd, dtype=DTYPE)
    if h.detail_lengthscale_m is None or h.detail_outputscale is None:
        return torch.tensor(h.lengthscale_m, dtype=DTYPE), torch.tensor(h.outputscale, dtype=DTYPE), sd
    ls = torch.tensor([h.lengthscale_m, h.detail_lengthscale_m], dtype=DTYPE)
    return ls, torch.tensor([h.outputscale, h.detail_outputscale], dtype=DTYPE), sd
