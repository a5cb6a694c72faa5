r"""The Attentive Kernel (Chen, Khardon and Liu, RSS 2022; IJRR 2024): a lengthscale that depends on place.

A fixed set of L isotropic base kernels of one family, with lengthscales :math:`l_1 < \dots < l_L`
spread log-uniformly between a minimum and a maximum, is mixed by location-dependent weights; a
membership vector decides which places are correlated at all:

.. math::
    k(x, x') = s\;\bar z(x)^T\bar z(x')\;\sum_i \bar w_i(x)\,\bar w_i(x')\,k_i(x, x'),

with :math:`w(x) = \operatorname{softmax}(h_w(x))`, :math:`\bar w = w / |w|`, :math:`\bar z = h_z(x) /
|h_z(x)|`, where :math:`h_w, h_z` are two linear heads on one small tanh network of the input
:math:`x / c` (c = ``input_scale_m``). Both factors are unit vectors, so :math:`k(x, x) = s` everywhere:
the prior variance stays one number, as the bounds' trace terms and the inducing rule's residual
variance take it. The kernel is positive semi-definite (a product of a linear kernel on
:math:`\bar z` and a sum of kernels :math:`\bar w_i(x)k_i\bar w_i(x')`).

The heads start with small weights: :math:`\bar w` is nearly uniform and :math:`\bar z` nearly the
same everywhere, so before learning the kernel is close to the stationary average of the base
kernels; learning (autograd through the network, on the same bound as the other hyperparameters)
makes it bend. The effective lengthscale at x, :math:`\sum_i w_i(x) l_i`, is what the status
summarises.

Example:
    >>> p = initial_parameters((5.0, 200.0), 4, 8, 500.0, "matern32", seed=0)
    >>> k = AttentiveKernel.of(p)
    >>> x = torch.zeros(1, 2, dtype=torch.float64)
    >>> float(k.matrix(x, x, torch.tensor(2.0, dtype=torch.float64)))
    2.0
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from missiond.gp._types import DTYPE
from missiond.gp.options import KernelName, ModelKernel

if TYPE_CHECKING:
    from missiond.gp.hyperparameters import Hyperparameters


@dataclass(frozen=True)
class AttentiveParameters:
    """The kernel's fixed design and its learned network weights as plain floats (hashable, JSON-ready)."""

    base_lengthscales_m: tuple[float, ...]
    hidden: int
    input_scale_m: float
    base_kernel: KernelName
    weights: tuple[float, ...]
    stretch_m: float | None = None  # set: distances in learned per-axis lengthscales of this many metres

    def __post_init__(self) -> None:
        object.__setattr__(self, "base_lengthscales_m", tuple(float(v) for v in self.base_lengthscales_m))
        object.__setattr__(self, "weights", tuple(float(v) for v in self.weights))
        n = parameter_count(len(self.base_lengthscales_m), self.hidden)
        if len(self.weights) != n:
            raise ValueError(f"attentive kernel needs {n} network weights; got {len(self.weights)}")
        if not all(math.isfinite(v) and v > 0 for v in self.base_lengthscales_m):
            raise ValueError(f"base lengthscales must be finite and > 0; got {self.base_lengthscales_m}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields (floats round-trip exactly through ``json``)."""
        d = dataclasses.asdict(self)
        d["base_lengthscales_m"], d["weights"] = list(self.base_lengthscales_m), list(self.weights)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AttentiveParameters:
        """The inverse of :meth:`to_dict`."""
        return cls(
            tuple(d["base_lengthscales_m"]), int(d["hidden"]), float(d["input_scale_m"]), d["base_kernel"],
            tuple(d["weights"]), d.get("stretch_m"),
        )  # fmt: skip


def parameter_count(n_lengthscales: int, hidden: int) -> int:
    """Weights of the 2 -> hidden -> hidden network and its two heads of ``n_lengthscales`` outputs."""
    return 3 * hidden + hidden * (hidden + 1) + 2 * n_lengthscales * (hidden + 1)


def base_lengthscales(bounds_m: tuple[float, float], count: int) -> tuple[float, ...]:
    """``count`` lengthscales spread log-uniformly over ``bounds_m`` (both ends included)."""
    lo, hi = bounds_m
    return tuple(float(v) for v in np.geomspace(lo, hi, count))


def initial_parameters(
    bounds_m: tuple[float, float], count: int, hidden: int, input_scale_m: float, base: KernelName, seed: int
) -> AttentiveParameters:
    """The seeded network: Glorot-normal trunk, zero biases, small heads (close to the stationary average)."""
    rng = np.random.default_rng(seed)
    w1 = rng.normal(0.0, math.sqrt(2.0 / (2 + hidden)), (hidden, 2))
    w2 = rng.normal(0.0, math.sqrt(1.0 / hidden), (hidden, hidden))
    # small head weights (the trunk gets a gradient); the membership head's bias is one common
    # direction, so every place starts in the same group and the kernel near the stationary average
    ww = rng.normal(0.0, 0.1, (count, hidden))
    wz = rng.normal(0.0, 0.1, (count, hidden))
    heads = np.concatenate([ww.ravel(), np.zeros(count), wz.ravel(), np.ones(count)])
    flat = np.concatenate([w1.ravel(), np.zeros(hidden), w2.ravel(), np.zeros(hidden), heads])
    return AttentiveParameters(base_lengthscales(bounds_m, count), hidden, input_scale_m, base, tuple(flat))


class AttentiveKernel:
    """The kernel at one value of its network weights (a tensor, differentiable when learning)."""

    def __init__(self, params: AttentiveParameters, weights: torch.Tensor) -> None:
        self.params = params
        self.weights = weights
        self.lengthscales = torch.tensor(params.base_lengthscales_m, dtype=DTYPE)

    @classmethod
    def of(cls, params: AttentiveParameters) -> AttentiveKernel:
        """The kernel at the stored weights (constant)."""
        return cls(params, torch.tensor(params.weights, dtype=DTYPE))

    def _layers(self) -> tuple[torch.Tensor, ...]:
        h, n = self.params.hidden, len(self.params.base_lengthscales_m)
        sizes = [2 * h, h, h * h, h, n * h, n, n * h, n]
        parts = torch.split(self.weights, sizes)
        w1, b1, w2, b2, ww, bw, wz, bz = parts
        return w1.view(h, 2), b1, w2.view(h, h), b2, ww.view(n, h), bw, wz.view(n, h), bz

    def features(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(softmax weights w (n, L), unit membership z̄ (n, L)) at centred metres ``x`` (n, 2)."""
        w1, b1, w2, b2, ww, bw, wz, bz = self._layers()
        u = torch.tanh(torch.tanh((x / self.params.input_scale_m) @ w1.mT + b1) @ w2.mT + b2)
        w = torch.softmax(u @ ww.mT + bw, dim=-1)
        z = u @ wz.mT + bz
        return w, z / z.norm(dim=-1, keepdim=True).clamp_min(1e-12)

    def matrix(
        self,
        x1: torch.Tensor,
        x2: torch.Tensor,
        outputscale: torch.Tensor,
        lengthscale: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """k(x1, x2) (n, m); differentiable in the network weights, the outputscale and ``lengthscale``.

        With ``stretch_m`` the distance is measured in the per-axis ``lengthscale`` (2,), times
        ``stretch_m``: the base lengthscales are then metres where ``lengthscale`` equals ``stretch_m``
        and stretch with it, axis by axis (a stationary anisotropy under the place-dependent mixture).
        Without, ``lengthscale`` is ignored.
        """
        from missiond.gp.kernel import kernel_values, scaled_sq_distance

        w1, z1 = self.features(x1)
        w2, z2 = self.features(x2)
        a1 = w1 / w1.norm(dim=-1, keepdim=True)
        a2 = w2 / w2.norm(dim=-1, keepdim=True)
        sq_m2 = scaled_sq_distance(x1, x2, self._metric(lengthscale))
        one = torch.ones((), dtype=DTYPE)
        mix = torch.zeros_like(sq_m2)
        for i, ls in enumerate(self.params.base_lengthscales_m):
            mix = mix + torch.outer(a1[:, i], a2[:, i]) * kernel_values(
                self.params.base_kernel, sq_m2 / ls**2, one
            )
        return outputscale * (z1 @ z2.mT) * mix

    def _metric(self, lengthscale: torch.Tensor | None) -> torch.Tensor:
        """The per-axis divisor of the coordinates: 1 (metres), or lengthscale / stretch_m."""
        if self.params.stretch_m is None or lengthscale is None:
            return torch.ones(2, dtype=DTYPE)  # the base kernels are fixed
        return lengthscale / self.params.stretch_m

    def effective_lengthscale_m(
        self, x: torch.Tensor, lengthscale: torch.Tensor | None = None
    ) -> torch.Tensor:
        """The weighted base lengthscale sum_i w_i(x) l_i at each row of ``x`` (metres).

        Stretched (``stretch_m``): the geometric mean over the two axes.
        """
        w, _ = self.features(x)
        return w @ self.lengthscales * self._metric(lengthscale).prod().sqrt()


Kernel = KernelName | AttentiveKernel
"""What :func:`missiond.gp.kernel.covariance` takes: a stationary family's name or an attentive kernel."""


def kernel_for(name: ModelKernel, h: Hyperparameters) -> Kernel:
    """The covariance function of option ``name`` at ``h`` (the attentive one reads ``h.attentive``)."""
    if name != "attentive":
        return name
    if h.attentive is None:
        raise ValueError("kernel 'attentive' needs hyperparameters with attentive network weights")
    return AttentiveKernel.of(h.attentive)


def lengthscale_summary(
    params: AttentiveParameters, x: torch.Tensor, lengthscale_m: tuple[float, float]
) -> list[float]:
    """[min, median, max] of the effective lengthscale over the rows of ``x`` (metres; empty: none)."""
    with torch.no_grad():
        ls = AttentiveKernel.of(params).effective_lengthscale_m(x, torch.tensor(lengthscale_m, dtype=DTYPE))
    if ls.numel() == 0:
        return []
    return [float(ls.min()), float(ls.median()), float(ls.max())]
