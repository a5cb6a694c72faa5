r"""Stationary kernels with one lengthscale per axis: RBF, Matérn 3/2 and Matérn 5/2.

With the scaled distance :math:`r^2 = \sum_d ((x_{1,d} - x_{2,d}) / l_d)^2` and outputscale s:

.. math::
    k_{\mathrm{rbf}} = s\,e^{-r^2/2},\qquad
    k_{3/2} = s\,(1 + \sqrt3 r)\,e^{-\sqrt3 r},\qquad
    k_{5/2} = s\,(1 + \sqrt5 r + \tfrac53 r^2)\,e^{-\sqrt5 r}.

All three have :math:`\partial k/\partial l_d = s\,\varphi(r)\,\Delta_d^2 / l_d^3` with
:math:`\varphi = -k'(r)/(s\,r)`: :math:`e^{-r^2/2}`, :math:`3e^{-\sqrt3 r}` and
:math:`\tfrac53(1 + \sqrt5 r)e^{-\sqrt5 r}`, finite at r = 0, so one fused backward pass serves them all.
The Matérn kernels are rougher than the RBF (once and twice mean-square differentiable), which is what
bathymetry with banks and channels looks like; the benchmark compares their calibration.

A sum of kernels of the same family (a broad one and a detail one) is passed as a (C, 2) lengthscale and
a (C,) outputscale: :func:`covariance` adds the components, each with the fused backward pass. A
single stationary kernel learns one scale for the whole window; the detail component holds structure
of a few tens of metres under a broad slope, which the broad one smooths over.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import torch

from missiond.gp.options import KERNELS, KernelName

if TYPE_CHECKING:
    from missiond.gp.attentive import Kernel

__all__ = [
    "KERNELS",
    "KernelName",
    "components",
    "covariance",
    "kernel_values",
    "phi",
    "prior_variance",
    "rbf",
    "scaled_sq_distance",
]

_SQRT3 = math.sqrt(3.0)
_SQRT5 = math.sqrt(5.0)


def covariance(
    kernel: Kernel,
    x1: torch.Tensor,
    x2: torch.Tensor,
    lengthscale: torch.Tensor,
    outputscale: torch.Tensor,
) -> torch.Tensor:
    """Cross-covariance matrix (n, m) of centred metres ``x1`` (n, 2) and ``x2`` (m, 2).

    ``lengthscale`` is (2,) metres, ``outputscale`` the signal variance; or (C, 2) and (C,) for a sum
    of C kernels. Differentiable in all arguments; in the hyperparameters through a fused backward pass.
    An :class:`~missiond.gp.attentive.AttentiveKernel` ignores ``lengthscale`` (its scales are its own)
    and is differentiated by autograd.

    Example:
        >>> x = torch.zeros(1, 2, dtype=torch.float64)
        >>> one = torch.ones(2, dtype=torch.float64)
        >>> float(covariance("matern52", x, x, one, torch.tensor(2.0, dtype=torch.float64)))
        2.0
    """
    if not isinstance(kernel, str):
        return kernel.matrix(x1, x2, outputscale, lengthscale)
    total: torch.Tensor | None = None
    for ls, os in components(lengthscale, outputscale):
        if x1.requires_grad or x2.requires_grad:  # gradients in the inputs: plain autograd
            K = kernel_values(kernel, scaled_sq_distance(x1, x2, ls), os)
        else:
            K = _InHyperparameters.apply(kernel, x1, x2, ls, os)  # type: ignore[no-untyped-call]
        total = K if total is None else total + K
    assert total is not None
    return total


def components(
    lengthscale: torch.Tensor, outputscale: torch.Tensor
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """The (lengthscale (2,), outputscale) pair of each summed kernel: one for a (2,) lengthscale."""
    if lengthscale.ndim == 1:
        return [(lengthscale, outputscale)]
    return [(lengthscale[c], outputscale[c]) for c in range(lengthscale.shape[0])]


def prior_variance(outputscale: torch.Tensor) -> torch.Tensor:
    """k(x, x): the outputscale, or the sum of the components' outputscales."""
    return outputscale.sum()


def rbf(
    x1: torch.Tensor, x2: torch.Tensor, lengthscale: torch.Tensor, outputscale: torch.Tensor
) -> torch.Tensor:
    r"""The RBF matrix :math:`K_{ij} = s\,\exp(-\tfrac12 \sum_d ((x_{1,id} - x_{2,jd}) / l_d)^2)`.

    Example:
        >>> x = torch.zeros(1, 2, dtype=torch.float64)
        >>> float(rbf(x, x, torch.ones(2, dtype=torch.float64), torch.tensor(2.0, dtype=torch.float64)))
        2.0
    """
    return covariance("rbf", x1, x2, lengthscale, outputscale)


def scaled_sq_distance(x1: torch.Tensor, x2: torch.Tensor, lengthscale: torch.Tensor) -> torch.Tensor:
    """r^2 between rows, by the expansion |a|^2 + |b|^2 - 2 a.b (inputs centred, so few digits are lost)."""
    a = x1 / lengthscale
    b = x2 / lengthscale
    sq = (a * a).sum(-1, keepdim=True) + (b * b).sum(-1).unsqueeze(0) - 2.0 * (a @ b.mT)
    return sq.clamp_min(0.0)


def kernel_values(kernel: KernelName, sq: torch.Tensor, outputscale: torch.Tensor) -> torch.Tensor:
    """K from the scaled squared distance r^2 (any shape)."""
    if kernel == "rbf":
        return outputscale * torch.exp(-0.5 * sq)
    if kernel == "matern32":
        t = _SQRT3 * torch.sqrt(sq + 1e-300)
        return outputscale * (1.0 + t) * torch.exp(-t)
    if kernel == "matern52":
        t = _SQRT5 * torch.sqrt(sq + 1e-300)
        return outputscale * (1.0 + t + t * t / 3.0) * torch.exp(-t)
    raise ValueError(f"unknown kernel {kernel!r}; known: {', '.join(KERNELS)}")


def phi(kernel: KernelName, sq: torch.Tensor) -> torch.Tensor:
    """-k'(r) / (s r): the factor of the lengthscale derivative (finite at r = 0)."""
    if kernel == "rbf":
        return torch.exp(-0.5 * sq)
    if kernel == "matern32":
        return 3.0 * torch.exp(-_SQRT3 * torch.sqrt(sq))
    t = _SQRT5 * torch.sqrt(sq)
    return (5.0 / 3.0) * (1.0 + t) * torch.exp(-t)


def lengthscale_gradient(
    H: torch.Tensor, x1: torch.Tensor, x2: torch.Tensor, lengthscale: torch.Tensor
) -> torch.Tensor:
    r""":math:`l_d^{-3}\sum_{ij} H_{ij}(x_{1,id} - x_{2,jd})^2`, with one m x m product and a few mat-vecs."""
    rows, cols = H.sum(1), H.sum(0)
    cross = (x1 * (H @ x2)).sum(0)
    squares = (x1 * x1).mT @ rows + (x2 * x2).mT @ cols - 2.0 * cross
    return squares / lengthscale**3


class _InHyperparameters(torch.autograd.Function):
    r"""The kernel matrix with a fused backward pass in the lengthscales and the outputscale.

    With G the incoming gradient: :math:`\partial/\partial s = \sum G\circ K / s` and
    :math:`\partial/\partial l_d = l_d^{-3}\sum_{ij} H_{ij}\Delta_{ijd}^2` with
    :math:`H = G \circ s\varphi(r)` (:func:`lengthscale_gradient`), where autograd through the
    expression makes about ten passes over the matrix. The learning steps spend much of their time here.
    """

    @staticmethod
    def forward(
        ctx: Any,
        kernel: KernelName,
        x1: torch.Tensor,
        x2: torch.Tensor,
        lengthscale: torch.Tensor,
        outputscale: torch.Tensor,
    ) -> torch.Tensor:
        sq = scaled_sq_distance(x1, x2, lengthscale)
        K = kernel_values(kernel, sq, outputscale)
        ctx.kernel = kernel
        ctx.save_for_backward(x1, x2, lengthscale, outputscale, K, None if kernel == "rbf" else sq)
        return K

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        x1, x2, lengthscale, outputscale, K, sq = ctx.saved_tensors
        GK = grad * K
        H = GK if sq is None else grad * (outputscale * phi(ctx.kernel, sq))
        return None, None, None, lengthscale_gradient(H, x1, x2, lengthscale), GK.sum() / outputscale
