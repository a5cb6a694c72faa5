"""Cholesky factorisation that survives ill-conditioned but valid covariance matrices."""

from __future__ import annotations

import warnings

import torch

from missiond.errors import MissiondError


class IllConditionedWarning(RuntimeWarning):
    """A covariance matrix needed more diagonal jitter than the configured base to factorise."""


class FactorisationError(MissiondError, ValueError):
    """A matrix could not be factorised even with the largest allowed jitter (or was not finite)."""


def robust_cholesky(
    a: torch.Tensor, scale: float, base_jitter: float, max_jitter: float, what: str = "matrix"
) -> tuple[torch.Tensor, float]:
    r"""Lower Cholesky factor of :math:`A + jI` and the absolute jitter j that was used.

    j starts at ``base_jitter * scale`` (always added, so factorisations are reproducible) and grows
    tenfold while the factorisation fails, up to ``max_jitter * scale``; any escalation beyond the base
    raises an :class:`IllConditionedWarning` naming ``what`` and j. Differentiable (via
    ``torch.linalg.cholesky_ex``). Raises :class:`FactorisationError` if ``a`` holds NaN/inf or no jitter
    works, so that callers can leave their state untouched.

    Example:
        >>> L, j = robust_cholesky(torch.ones(2, 2, dtype=torch.float64), 1.0, 1e-10, 1e-2)
        >>> bool(torch.isfinite(L).all())
        True
    """
    jitter = base_jitter * scale
    while True:
        if jitter > 0.0:
            shifted = a.clone()
            shifted.diagonal().add_(jitter)  # no n x n identity: ExactGP factorises 10^4 x 10^4
        else:
            shifted = a
        L, info = torch.linalg.cholesky_ex(shifted)
        del shifted
        # NaN/inf in the lower triangle reaches the diagonal of L: checking m entries is enough
        finite = bool(torch.isfinite(torch.diagonal(L.detach())).all())
        if not finite and not bool(torch.isfinite(torch.tril(a.detach())).all()):
            raise FactorisationError(f"{what} contains NaN or inf; cannot factorise")
        if int(info) == 0 and finite:
            if jitter > base_jitter * scale * 1.5:
                warnings.warn(
                    f"{what} is ill-conditioned: factorised with jitter {jitter:.3g} "
                    f"({jitter / scale:.3g} of its scale)",
                    IllConditionedWarning,
                    stacklevel=3,
                )
            return L, jitter
        if jitter >= max_jitter * scale:
            raise FactorisationError(f"{what} is not positive definite even with jitter {jitter:.3g}")
        jitter = min(jitter * 10.0, max_jitter * scale) if jitter > 0 else 1e-12 * scale


def tri_solve(L: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """:math:`L^{-1} b` for lower-triangular L (b a matrix or a vector)."""
    out: torch.Tensor
    if b.dim() == 1:
        out = torch.linalg.solve_triangular(L, b.unsqueeze(-1), upper=False).squeeze(-1)
    else:
        out = torch.linalg.solve_triangular(L, b, upper=False)
    return out


def tri_solve_t(L: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """:math:`L^{-T} b` for lower-triangular L (b a matrix or a vector)."""
    out: torch.Tensor
    if b.dim() == 1:
        out = torch.linalg.solve_triangular(L.mT, b.unsqueeze(-1), upper=True).squeeze(-1)
    else:
        out = torch.linalg.solve_triangular(L.mT, b, upper=True)
    return out
