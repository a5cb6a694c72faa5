"""The squared-exponential (RBF) kernel with one lengthscale per axis."""

from __future__ import annotations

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
    a = x1 / lengthscale
    b = x2 / lengthscale
    sq = (a * a).sum(-1, keepdim=True) + (b * b).sum(-1).unsqueeze(0) - 2.0 * (a @ b.mT)
    return outputscale * torch.exp(-0.5 * sq.clamp_min(0.0))
