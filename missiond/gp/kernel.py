"""The squared-exponential (RBF) kernel with one lengthscale per axis."""

from __future__ import annotations

from typing import Any

import torch


def rbf(
    x1: torch.Tensor, x2: torch.Tensor, lengthscale: torch.Tensor, outputscale: torch.Tensor
) -> torch.Tensor:
    r"""Cross-covariance matrix :math:`K_{ij} = s\,\exp(-\tfrac12 \sum_d ((x_{1,id} - x_{2,jd}) / l_d)^2)`.

    ``x1`` is (n, 2), ``x2`` is (m, 2), both in metres and already centred on the model's origin (the
    expansion :math:`|a|^2 + |b|^2 - 2 a^T b` loses digits far from the origin); ``lengthscale`` is (2,)
    metres and ``outputscale`` the signal variance s. Differentiable in all arguments.

    Example:
        >>> x = torch.zeros(1, 2, dtype=torch.float64)
        >>> float(rbf(x, x, torch.ones(2, dtype=torch.float64), torch.tensor(2.0, dtype=torch.float64)))
        2.0
    """
    if x1.requires_grad or x2.requires_grad:  # gradients in the inputs: plain autograd
        return _rbf_values(x1, x2, lengthscale, outputscale)
    K: torch.Tensor = _RBFInHyperparameters.apply(x1, x2, lengthscale, outputscale)  # type: ignore[no-untyped-call]
    return K


def _rbf_values(
    x1: torch.Tensor, x2: torch.Tensor, lengthscale: torch.Tensor, outputscale: torch.Tensor
) -> torch.Tensor:
    a = x1 / lengthscale
    b = x2 / lengthscale
    sq = (a * a).sum(-1, keepdim=True) + (b * b).sum(-1).unsqueeze(0) - 2.0 * (a @ b.mT)
    return outputscale * torch.exp(-0.5 * sq.clamp_min(0.0))


class _RBFInHyperparameters(torch.autograd.Function):
    r"""The RBF matrix with a fused backward pass in the lengthscales and the outputscale.

    With :math:`H = G \circ K` (G the incoming gradient): :math:`\partial/\partial s = \sum H / s` and
    :math:`\partial/\partial l_d = l_d^{-3} \sum_{ij} H_{ij} (x_{1,id} - x_{2,jd})^2
    = l_d^{-3} (x_{1,d}^{2\,T} H 1 + 1^T H x_{2,d}^2 - 2 x_{1,d}^T H x_{2,d})`: one m x m product
    and a few matrix-vector products, where autograd through the expression above makes ten passes
    over the m x m matrix. The learning steps spend a large part of their time here.
    """

    @staticmethod
    def forward(
        ctx: Any, x1: torch.Tensor, x2: torch.Tensor, lengthscale: torch.Tensor, outputscale: torch.Tensor
    ) -> torch.Tensor:
        K = _rbf_values(x1, x2, lengthscale, outputscale)
        ctx.save_for_backward(x1, x2, lengthscale, outputscale, K)
        return K

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        x1, x2, lengthscale, outputscale, K = ctx.saved_tensors
        H = grad * K
        rows, cols = H.sum(1), H.sum(0)
        cross = (x1 * (H @ x2)).sum(0)
        squares = (x1 * x1).mT @ rows + (x2 * x2).mT @ cols - 2.0 * cross
        return None, None, squares / lengthscale**3, H.sum() / outputscale
