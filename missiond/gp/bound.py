r"""The collapsed online (VFE) bound of Bui, Nguyen and Turner (2017) and the posterior it implies.

Notation: a = old inducing inputs, b = new inducing inputs, f = the batch (N points), s2 = noise
variance, y centred on the prior mean. The old posterior q(u_a) = N(m_a, S_a) and K'_aa (at the old
hyperparameters) enter only through the frozen :class:`OldSummary`. With no old summary the bound is
Titsias' (2009) collapsed bound, which is what :class:`~missiond.gp.sgpr.SGPR` uses.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import torch

from missiond.gp.attentive import Kernel
from missiond.gp.kernel import covariance, prior_variance
from missiond.gp.linalg import robust_cholesky, tri_solve, tri_solve_t

LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True)
class Jitter:
    """Base and maximum diagonal jitter, relative to the outputscale (or to 1 for D)."""

    base: float = 1e-8
    maximum: float = 1e-2


@dataclass(frozen=True)
class Posterior:
    r"""q(u_b) in factored form: :math:`K'_{bb} = L_K L_K^T`, :math:`D = L_D L_D^T`, g.

    With :math:`A_s = L_K^{-1} K_{bs}` and :math:`B_s = L_D^{-1} A_s`: mean = :math:`B_s^T g`,
    latent variance = :math:`k_{ss} - |A_s|^2 + |B_s|^2`; in particular
    :math:`m_b = L_K L_D^{-T} g` and :math:`S_b = L_K D^{-1} L_K^T`.
    """

    z: torch.Tensor
    L_K: torch.Tensor
    L_D: torch.Tensor
    g: torch.Tensor
    k_jitter: float
    D: torch.Tensor | None = None  # the matrix L_D factorises (kept so an update need not form L_D L_D^T)

    def precision(self) -> torch.Tensor:
        """D, the whitened posterior precision (L_D L_D^T if it was not kept)."""
        return self.L_D @ self.L_D.mT if self.D is None else self.D


@dataclass(frozen=True)
class OldSummary:
    r"""The frozen old posterior, in the forms the bound needs.

    From a :class:`Posterior` (z = Z_a, L_K = chol K'_aa, L_D, g):
    :math:`\eta = S_a^{-1} m_a = L_K^{-T} L_D g`,
    :math:`M = S_a^{-1} - K'^{-1}_{aa} = L_K^{-T}(L_D L_D^T - I) L_K^{-1}`,
    ``const`` = :math:`-\tfrac12 m_a^T S_a^{-1} m_a + \tfrac12\log|K'_{aa}| - \tfrac12\log|S_a|
    = -\tfrac12|g|^2 + \sum\log\operatorname{diag} L_D`.
    """

    post: Posterior
    eta: torch.Tensor
    M: torch.Tensor | None
    const: torch.Tensor
    mean_direction: torch.Tensor | None = None  # d eta / d(prior mean), negated: see MeanShift

    @classmethod
    def of(
        cls, post: Posterior, with_M: bool = True, mean_direction: torch.Tensor | None = None
    ) -> OldSummary:
        """Summarise ``post`` (detached: the summary is a constant while the next batch is learned)."""
        L_K, L_D, g = post.L_K.detach(), post.L_D.detach(), post.g.detach()
        eta = tri_solve_t(L_K, L_D @ g)
        const = -0.5 * (g @ g) + torch.log(torch.diagonal(L_D)).sum()
        M = None
        if with_M:
            E = post.precision().detach() - torch.eye(L_D.shape[0], dtype=L_D.dtype)
            X = tri_solve_t(L_K, E)  # L_K^{-T} E
            M = tri_solve_t(L_K, X.mT)
            M = 0.5 * (M + M.mT)
        return cls(post, eta, M, const, mean_direction)


@dataclass(frozen=True)
class BoundResult:
    """The bound value (differentiable) and the posterior at these hyperparameters."""

    value: torch.Tensor
    post: Posterior
    jitter: float
    g_mean: torch.Tensor | None = (
        None  # L_D^-1 L_b^-1 c_1, c_1 = K_bf 1 / s2 + K_ba b: how g moves with the mean
    )


def online_bound(
    x: torch.Tensor,
    y: torch.Tensor,
    z_b: torch.Tensor,
    lengthscale: torch.Tensor,
    outputscale: torch.Tensor,
    noise_sd: torch.Tensor,
    old: OldSummary | None,
    jitter: Jitter,
    prefix: bool = False,
    kernel: Kernel = "rbf",
    with_mean: bool = False,
) -> BoundResult:
    r"""The collapsed online bound F and the new posterior, as the reference implementation computes it.

    .. math::
        c = K_{bf} y / s^2 + K_{ba} S_a^{-1} m_a,\quad L_b = \operatorname{chol} K_{bb},\quad
        A_f = L_b^{-1} K_{bf} / s,\quad A_a = L_b^{-1} K_{ba}

        D = I + A_f A_f^T + A_a (S_a^{-1} - K'^{-1}_{aa}) A_a^T,\quad g = L_D^{-1} L_b^{-1} c

        F = -\tfrac N2\log 2\pi - \tfrac N2 \log s^2 - \tfrac{|y|^2}{2s^2} - \tfrac12 m_a^T S_a^{-1} m_a
            + \tfrac12|g|^2 - \sum\log\operatorname{diag}L_D - \tfrac{\sum k_{ff}}{2s^2}
            + \tfrac12\operatorname{tr}(A_f A_f^T) + \tfrac12\log|K'_{aa}| - \tfrac12\log|S_a|
            - \tfrac12\operatorname{tr}[(S_a^{-1} - K'^{-1}_{aa})(K_{aa} - A_a^T A_a)]

    Cost O(N m_b^2 + m_b^2 m_a + m_b m_a^2 + m_b^3). Differentiable in the three hyperparameters.

    ``prefix=True`` promises Z_b[:m_a] == Z_a (the old inducing inputs kept, in order). Then, with the
    cross-covariance taken from the same jittered prior as K_bb (:math:`K'_{ba} = (K_{bb} + jI)_{:,a}`),
    :math:`A_a = L_b^{-1}K'_{ba} = [L_{aa}^T; 0]` exactly, where :math:`L_{aa}` is the leading block of
    :math:`L_b`; so :math:`A_a M A_a^T = \operatorname{blockdiag}(L_{aa}^T M L_{aa}, 0)` and the trace term
    is zero (:math:`K'_{aa} = A_a^T A_a`): the same bound without the m_b x m_a solve, K_aa or the trace.

    ``with_mean`` also returns ``g_mean``, g's derivative in a shift of the constant prior mean (negated):
    the same solves with y replaced by ones and η by the old summary's ``mean_direction``.
    """
    s2 = noise_sd * noise_sd
    n = x.shape[0]
    m = z_b.shape[0]
    K_bb = covariance(kernel, z_b, z_b, lengthscale, outputscale)
    scale = float(prior_variance(outputscale).detach())
    L_b, j_b = robust_cholesky(K_bb, scale, jitter.base, jitter.maximum, "K_bb (inducing covariance)")
    K_bf = covariance(kernel, z_b, x, lengthscale, outputscale)
    A_f = tri_solve(L_b, K_bf) / noise_sd
    c = K_bf @ y / s2
    c1 = K_bf.sum(1) / s2 if with_mean else None
    b_a = None if old is None else _mean_direction(old, with_mean)
    D = torch.eye(m, dtype=x.dtype) + A_f @ A_f.mT
    value = -0.5 * n * LOG_2PI - 0.5 * n * torch.log(s2) - 0.5 * (y @ y) / s2
    value = value - 0.5 * n * prior_variance(outputscale) / s2 + 0.5 * (A_f * A_f).sum()
    if old is not None:
        if old.M is None:
            raise ValueError("old summary lacks M; build it with OldSummary.of(post, with_M=True)")
        z_a = old.post.z
        p = z_a.shape[0]
        if prefix:
            c = c + K_bb[:, :p] @ old.eta + torch.nn.functional.pad(j_b * old.eta, (0, m - p))
            if c1 is not None and b_a is not None:
                c1 = c1 + K_bb[:, :p] @ b_a + torch.nn.functional.pad(j_b * b_a, (0, m - p))
            Q: torch.Tensor = _Congruence.apply(L_b[:p, :p], old.M)  # type: ignore[no-untyped-call]
            D = D + (Q if p == m else torch.nn.functional.pad(Q, (0, m - p, 0, m - p)))
            value = value + old.const
        else:
            # jittered prior throughout: u at a point shared by Z_a and Z_b is one variable
            same = (z_b.unsqueeze(1) == z_a.unsqueeze(0)).all(-1).to(x.dtype)
            K_ba = covariance(kernel, z_b, z_a, lengthscale, outputscale) + j_b * same
            c = c + K_ba @ old.eta
            if c1 is not None and b_a is not None:
                c1 = c1 + K_ba @ b_a
            A_a = tri_solve(L_b, K_ba)
            AM = A_a @ old.M
            D = D + AM @ A_a.mT
            K_aa = covariance(kernel, z_a, z_a, lengthscale, outputscale) + j_b * torch.eye(p, dtype=x.dtype)
            trace = (old.M * K_aa).sum() - (AM * A_a).sum()
            value = value + old.const - 0.5 * trace
    L_D, j_D = _chol_precision(D, jitter)  # reads the lower triangle only: no need to symmetrise
    g = tri_solve(L_D, tri_solve(L_b, c))
    value = value + 0.5 * (g @ g) - torch.log(torch.diagonal(L_D)).sum()
    g_mean = None if c1 is None else tri_solve(L_D, tri_solve(L_b, c1))
    return BoundResult(value, Posterior(z_b, L_b, L_D, g, j_b, D), max(j_b, j_D), g_mean)


def _mean_direction(old: OldSummary, with_mean: bool) -> torch.Tensor | None:
    if not with_mean:
        return None
    if old.mean_direction is None:
        raise ValueError(
            "old summary lacks the mean direction; build it with OldSummary.of(..., mean_direction=)"
        )
    return old.mean_direction


def prefix_bound_value(
    x: torch.Tensor,
    y: torch.Tensor,
    z_b: torch.Tensor,
    lengthscale: torch.Tensor,
    outputscale: torch.Tensor,
    noise_sd: torch.Tensor,
    old: OldSummary,
    jitter: Jitter,
    kernel: Kernel = "rbf",
) -> torch.Tensor:
    r"""The online bound for Z_b = [Z_a; Z_new], in a form built for its gradient (learning steps).

    With :math:`K = K'_{bb}`, :math:`\tilde M, \tilde\eta` = M, η padded with zeros to m_b, and
    :math:`B = K_{bf}K_{fb}`: :math:`\Phi = L_b D L_b^T = K + B/s^2 + K\tilde M K`,
    :math:`c = K_{bf}y/s^2 + K\tilde\eta`, so :math:`|g|^2 = c^T\Phi^{-1}c`,
    :math:`2\sum\log\operatorname{diag}L_D = \log|\Phi| - \log|K|` and
    :math:`\operatorname{tr}(A_fA_f^T) = \operatorname{tr}(K^{-1}B)/s^2`. The value equals
    :func:`online_bound` with ``prefix=True``; the backward pass is written by hand
    (:class:`_PrefixCore`): two Cholesky factorisations, two Cholesky inverses and three m x m
    products per step instead of autograd through two factorisations and a congruence. Forming
    :math:`\Phi` multiplies the conditioning of K and D, so this form serves the learning steps only:
    the posterior is always taken from the factored form of :func:`online_bound`.
    """
    s2 = noise_sd * noise_sd
    n = x.shape[0]
    K = covariance(kernel, z_b, z_b, lengthscale, outputscale)
    K_bf = covariance(kernel, z_b, x, lengthscale, outputscale)
    core: torch.Tensor = _PrefixCore.apply(  # type: ignore[no-untyped-call]
        K, K_bf, s2, y, old.M, old.eta, float(prior_variance(outputscale).detach()), jitter
    )
    value = -0.5 * n * LOG_2PI - 0.5 * n * torch.log(s2) - 0.5 * (y @ y) / s2
    value = value - 0.5 * n * prior_variance(outputscale) / s2
    return value + old.const + core


class _PrefixCore(torch.autograd.Function):
    """½ cᵀΦ⁻¹c - ½ log|Φ| + ½ log|K| + ½ tr(K⁻¹B)/s² and its gradient in (K, K_bf, s²)."""

    @staticmethod
    def forward(
        ctx: Any,
        K: torch.Tensor,
        K_bf: torch.Tensor,
        s2: torch.Tensor,
        y: torch.Tensor,
        M: torch.Tensor | None,
        eta: torch.Tensor,
        scale: float,
        jitter: Jitter,
    ) -> torch.Tensor:
        if M is None:
            raise ValueError("old summary lacks M; build it with OldSummary.of(post, with_M=True)")
        m, p = K.shape[0], M.shape[0]
        L_K, j = robust_cholesky(K, scale, jitter.base, jitter.maximum, "K_bb (inducing covariance)")
        Kj = K.clone()
        Kj.diagonal().add_(j)
        KM = Kj[:, :p] @ M  # K M~ (m x p): M~ is M padded with zeros
        Phi = torch.addmm(Kj, K_bf, K_bf.mT, alpha=1.0 / float(s2))
        add_lower_product(Phi, KM, Kj[:p, :])  # the Cholesky below reads only the lower triangle
        c = K_bf @ y / s2 + Kj[:, :p] @ eta
        L_P, _ = _chol_precision(Phi, jitter)
        v = torch.cholesky_solve(c.unsqueeze(-1), L_P).squeeze(-1)
        W = torch.cholesky_solve(K_bf, L_K)  # K^-1 K_bf
        value = 0.5 * (c @ v) - torch.log(torch.diagonal(L_P)).sum() + torch.log(torch.diagonal(L_K)).sum()
        value = value + 0.5 * (W * K_bf).sum() / s2
        ctx.save_for_backward(K_bf, s2, y, eta, L_K, L_P, KM, v, W)
        ctx.p, ctx.m = p, m
        return value

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        K_bf, s2, y, eta, L_K, L_P, KM, v, W = ctx.saved_tensors
        p = ctx.p
        G_P = torch.cholesky_inverse(L_P)
        G_P.add_(torch.outer(v, v)).mul_(-0.5)  # dF/dPhi = -(vv^T + Phi^-1)/2
        G_K = torch.cholesky_inverse(L_K).mul_(0.5)  # + K^-1 / 2
        G_K.add_(G_P).addmm_(W, W.mT, alpha=-0.5 / float(s2))
        # K is symmetric for every hyperparameter value, so <G, dK> = <sym(G), dK>: the gradient need not
        # be symmetrised, and the two transposed terms G_Phi K M~ + M~ K G_Phi collapse into one, doubled.
        G_K[:, :p].add_(G_P @ KM, alpha=2.0)
        G_K[:, :p] += torch.outer(v, eta)
        GPK = G_P @ K_bf
        G_bf = (torch.outer(v, y) + 2.0 * GPK + W) / s2
        G_s2 = -(v @ (K_bf @ y)) / s2**2 - (GPK * K_bf).sum() / s2**2 - 0.5 * (W * K_bf).sum() / s2**2
        return grad * G_K, grad * G_bf, grad * G_s2, None, None, None, None, None


def extend_posterior(
    x: torch.Tensor,
    y: torch.Tensor,
    z_new: torch.Tensor,
    lengthscale: torch.Tensor,
    outputscale: torch.Tensor,
    noise_sd: torch.Tensor,
    old: OldSummary,
    jitter: Jitter,
    kernel: Kernel = "rbf",
    with_mean: bool = False,
) -> BoundResult:
    r"""The same bound and posterior when Z_b = [Z_a; Z_new] and the hyperparameters are unchanged.

    Then :math:`L_b` is the block extension of :math:`L_a` and :math:`A_a = L_b^{-1}K'_{ba} = [L_a^T; 0]`
    exactly, so :math:`D = \operatorname{blockdiag}(L_{D,a}L_{D,a}^T, I) + A_f A_f^T`,
    :math:`L_b^{-1} c = A_f y / s + [L_{D,a} g_a; 0]` and the trace term vanishes
    (:math:`K_{aa} = A_a^T A_a`). One m x m Cholesky of D and O(N m^2) work: no K_bb refactorisation,
    no congruence with :math:`S_a^{-1} - K'^{-1}_{aa}`. Not differentiable (not needed).
    """
    pa = old.post
    p = pa.z.shape[0]
    k = z_new.shape[0]
    s2 = noise_sd * noise_sd
    scale = float(prior_variance(outputscale))
    L_b = pa.L_K
    j_b = pa.k_jitter
    if k:
        K_an = covariance(kernel, pa.z, z_new, lengthscale, outputscale)
        L_na = tri_solve(pa.L_K, K_an).mT
        S = covariance(kernel, z_new, z_new, lengthscale, outputscale) - L_na @ L_na.mT
        S = 0.5 * (S + S.mT)
        # same base jitter as K'_aa, so that K'_bb restricted to a is K'_aa
        L_nn, j_n = robust_cholesky(
            S + (pa.k_jitter - jitter.base * scale) * torch.eye(k, dtype=S.dtype),
            scale,
            jitter.base,
            jitter.maximum,
            "K_bb (new inducing block)",
        )
        L_b = torch.zeros(p + k, p + k, dtype=S.dtype)
        L_b[:p, :p] = pa.L_K
        L_b[p:, :p] = L_na
        L_b[p:, p:] = L_nn
        j_b = max(pa.k_jitter, j_n)
    z_b = torch.cat([pa.z, z_new], dim=0)
    m = p + k
    n = x.shape[0]
    A_f = tri_solve(L_b, covariance(kernel, z_b, x, lengthscale, outputscale)) / noise_sd
    D = torch.zeros(m, m, dtype=x.dtype)
    D[:p, :p] = pa.precision()
    D[p:, p:].diagonal().fill_(1.0)
    D.addmm_(A_f, A_f.mT)  # in place; Cholesky reads the lower triangle only
    L_D, j_D = _chol_precision(D, jitter)
    rhs = A_f @ y / noise_sd
    rhs[:p] += pa.L_D @ pa.g
    g = tri_solve(L_D, rhs)
    value = -0.5 * n * LOG_2PI - 0.5 * n * torch.log(s2) - 0.5 * (y @ y) / s2
    value = value - 0.5 * n * prior_variance(outputscale) / s2 + 0.5 * (A_f * A_f).sum() + old.const
    value = value + 0.5 * (g @ g) - torch.log(torch.diagonal(L_D)).sum()
    g_mean = None
    b_a = _mean_direction(old, with_mean)
    if b_a is not None:  # L_b^-1 K'_ba b = [L_K,a^T b; 0], as for eta above
        rhs1 = A_f.sum(1) / noise_sd
        rhs1[:p] += pa.L_K.mT @ b_a
        g_mean = tri_solve(L_D, rhs1)
    return BoundResult(value, Posterior(z_b, L_b, L_D, g, j_b, D), max(j_b, j_D), g_mean)


class _Congruence(torch.autograd.Function):
    r""":math:`Q = L^T M L` for a constant symmetric M, with a one-product backward.

    :math:`\bar L = (ML)(\bar Q + \bar Q^T)` (autograd through two products would take three).
    """

    @staticmethod
    def forward(ctx: Any, L: torch.Tensor, M: torch.Tensor) -> torch.Tensor:
        ML = M @ L
        ctx.save_for_backward(ML)
        return L.mT @ ML

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        (ML,) = ctx.saved_tensors
        return ML @ (grad + grad.mT), None


def add_lower_product(out: torch.Tensor, a: torch.Tensor, b: torch.Tensor, blocks: int = 4) -> None:
    """``out += a @ b`` on and below the diagonal, one row block at a time; above it ``out`` is stale.

    For a product that only feeds a Cholesky factorisation (which reads the lower triangle), this does
    (blocks + 1) / (2 blocks) of the work of the full product: 62.5 % with four blocks.
    """
    m = out.shape[0]
    edges = [round(i * m / blocks) for i in range(blocks + 1)]
    for r0, r1 in itertools.pairwise(edges):
        out[r0:r1, :r1].addmm_(a[r0:r1], b[:, :r1])


def _chol_precision(D: torch.Tensor, jitter: Jitter) -> tuple[torch.Tensor, float]:
    """Cholesky of D (>= I): no base jitter; escalation relative to its largest diagonal entry."""
    scale = float(D.detach().diagonal().max())
    return robust_cholesky(D, scale, 0.0, jitter.maximum, "D (posterior precision, whitened)")


def symmetric_from_lower(A: torch.Tensor) -> torch.Tensor:
    """The symmetric matrix whose lower triangle is that of ``A`` (a canonical form that round-trips)."""
    return torch.tril(A) + torch.tril(A, -1).mT


PREDICT_BLOCK_BYTES = 1 << 20
"""Bytes of one m x chunk float64 block of a prediction (the kernel block, A, B, their squares).

A chunk holds about four such blocks at once; each is mapped and returned on its own
(`launcher.MMAP_THRESHOLD_BYTES`), so the chunk bounds a prediction's transient memory. With a fixed
4,096 points a chunk, a 10,000-point map at m = 280 peaked at +65 MB (the daemon's RSS swung 480 ->
550 MB with every render); with 1 MB blocks (468 points) +9 MB, for the same CPU time (0.43 s).
"""
MIN_PREDICT_CHUNK = 64


def predict_chunk(m: int) -> int:
    """Points predicted at once with ``m`` inducing points: a block of `PREDICT_BLOCK_BYTES`."""
    return max(MIN_PREDICT_CHUNK, PREDICT_BLOCK_BYTES // (8 * max(1, m)))


def predict(
    post: Posterior,
    xs: torch.Tensor,
    lengthscale: torch.Tensor,
    outputscale: torch.Tensor,
    chunk: int | None = None,
    kernel: Kernel = "rbf",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Latent mean (centred) and variance at ``xs``, in chunks to bound memory; variance clamped >= 0.

    ``chunk`` points at a time (by default `predict_chunk` of the inducing points' count).
    """
    chunk = chunk or predict_chunk(post.z.shape[0])
    means, variances = [], []
    for i in range(0, xs.shape[0], chunk):
        xc = xs[i : i + chunk]
        A = tri_solve(post.L_K, covariance(kernel, post.z, xc, lengthscale, outputscale))
        B = tri_solve(post.L_D, A)
        means.append(B.mT @ post.g)
        variances.append((prior_variance(outputscale) - (A * A).sum(0) + (B * B).sum(0)).clamp_min(0.0))
    if not means:
        empty = torch.zeros(0, dtype=xs.dtype)
        return empty, empty
    return torch.cat(means), torch.cat(variances)
