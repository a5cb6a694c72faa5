"""Exact GP regression: all data kept, hyperparameters re-learned on all data at each update."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from missiond.gp import state as state_io
from missiond.gp._base import MeanShift, RegressorBase, extent_m, prior_prediction
from missiond.gp._types import FloatArray, to_numpy, to_tensor
from missiond.gp.attentive import AttentiveKernel, Kernel, kernel_for
from missiond.gp.hyperparameters import Hyperparameters, RawHyperparameters, tensors
from missiond.gp.kernel import (
    KernelName,
    components,
    covariance,
    kernel_values,
    lengthscale_gradient,
    phi,
    prior_variance,
    scaled_sq_distance,
)
from missiond.gp.learning import NOT_LEARNED, maximise
from missiond.gp.linalg import robust_cholesky, tri_solve
from missiond.gp.options import ExactGPOptions
from missiond.gp.report import UpdateReport
from missiond.gp.validation import check_points

_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True)
class _Fit:
    L: torch.Tensor  # chol(K + s2 I + jitter)
    alpha: torch.Tensor  # (K + s2 I)^-1 (y - mu)
    value: float
    jitter: float


def log_marginal_likelihood(
    X: torch.Tensor,
    Y: torch.Tensor,
    lengthscale: torch.Tensor,
    outputscale: torch.Tensor,
    noise_sd: torch.Tensor,
    jitter: float,
    max_jitter: float,
    kernel: KernelName = "rbf",
    profile_mean: bool = False,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, float]:
    r""":math:`\log\mathcal N(y \mid 0, K + \sigma^2 I)`, its Cholesky factor, alpha and the jitter used.

    Differentiable in the three hyperparameters through the analytic gradient
    :math:`\partial F/\partial\theta = \tfrac12\operatorname{tr}[(\alpha\alpha^T - K_y^{-1})\,
    \partial K_y/\partial\theta]` (:class:`_ExactLML`): one Cholesky and one Cholesky inverse per
    step and a few n x n matrices of memory, a fraction of the work and memory of autograd through the
    Cholesky factorisation.

    ``profile_mean`` maximises over a shift δ of the constant mean as well (the GLS estimate
    :math:`\delta = 1^TK_y^{-1}y / 1^TK_y^{-1}1`, one more solve): the value and alpha are those at δ,
    and by the envelope theorem the gradient at δ is the profiled bound's gradient. The shift is
    ``box["delta"]`` (see :func:`profiled_mean_shift`).
    """
    value, L, alpha, j, _ = profiled_lml(
        X, Y, lengthscale, outputscale, noise_sd, jitter, max_jitter, kernel, profile_mean
    )
    return value, L, alpha, j


def profiled_lml(
    X: torch.Tensor,
    Y: torch.Tensor,
    lengthscale: torch.Tensor,
    outputscale: torch.Tensor,
    noise_sd: torch.Tensor,
    jitter: float,
    max_jitter: float,
    kernel: Kernel = "rbf",
    profile_mean: bool = False,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, float, float]:
    """:func:`log_marginal_likelihood` and the mean shift δ it took (0 without ``profile_mean``)."""
    if isinstance(kernel, AttentiveKernel):
        return _attentive_lml(
            X, Y, kernel, lengthscale, outputscale, noise_sd, jitter, max_jitter, profile_mean
        )
    box: dict[str, Any] = {}
    value: torch.Tensor = _ExactLML.apply(  # type: ignore[no-untyped-call]
        lengthscale, outputscale, noise_sd, X, Y, jitter, max_jitter, kernel, profile_mean, box
    )
    return value, box["L"], box["alpha"], float(box["jitter"]), float(box["delta"])


def _attentive_lml(
    X: torch.Tensor,
    Y: torch.Tensor,
    kernel: AttentiveKernel,
    lengthscale: torch.Tensor,
    outputscale: torch.Tensor,
    noise_sd: torch.Tensor,
    jitter: float,
    max_jitter: float,
    profile_mean: bool,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, float, float]:
    """The same value, alpha and shift for the attentive kernel, differentiated by autograd."""
    Ky = kernel.matrix(X, X, outputscale, lengthscale)
    Ky = Ky + (noise_sd * noise_sd) * torch.eye(X.shape[0], dtype=X.dtype)
    L, j = robust_cholesky(Ky, float(outputscale.detach()), jitter, max_jitter, "K + noise (exact GP)")
    delta = 0.0
    if profile_mean:  # at the GLS shift the profiled value's gradient is the plain one's (envelope)
        with torch.no_grad():
            a0 = torch.cholesky_solve(Y.unsqueeze(-1), L).squeeze(-1)
            w = torch.cholesky_solve(torch.ones_like(Y).unsqueeze(-1), L).squeeze(-1)
            delta = MeanShift(float(a0.sum()), float(w.sum())).delta
    r = Y - delta
    alpha = torch.cholesky_solve(r.unsqueeze(-1), L).squeeze(-1)
    value = -0.5 * (r @ alpha) - torch.log(torch.diagonal(L)).sum() - 0.5 * X.shape[0] * _LOG_2PI
    return value, L.detach(), alpha.detach(), j, delta


class _ExactLML(torch.autograd.Function):
    """Exact log marginal likelihood with a hand-written backward pass (any of the stationary kernels)."""

    @staticmethod
    def forward(
        ctx: Any,
        lengthscale: torch.Tensor,
        outputscale: torch.Tensor,
        noise_sd: torch.Tensor,
        X: torch.Tensor,
        Y: torch.Tensor,
        jitter: float,
        max_jitter: float,
        kernel: KernelName,
        profile_mean: bool,
        box: dict[str, Any],
    ) -> torch.Tensor:
        parts = components(lengthscale, outputscale)
        sqs = [scaled_sq_distance(X, X, ls) for ls, _ in parts]
        Ks = [kernel_values(kernel, sq, os) for sq, (_, os) in zip(sqs, parts, strict=True)]
        Ky = Ks[0].clone()
        for K in Ks[1:]:
            Ky.add_(K)
        Ky.diagonal().add_(noise_sd * noise_sd)
        scale = float(prior_variance(outputscale))
        L, j = robust_cholesky(Ky, scale, jitter, max_jitter, "K + noise (exact GP)")
        del Ky
        alpha = torch.cholesky_solve(Y.unsqueeze(-1), L).squeeze(-1)
        value = -0.5 * (Y @ alpha) - torch.log(torch.diagonal(L)).sum() - 0.5 * X.shape[0] * _LOG_2PI
        delta = 0.0
        if profile_mean:
            w = torch.cholesky_solve(torch.ones_like(Y).unsqueeze(-1), L).squeeze(-1)
            shift = MeanShift(float(alpha.sum()), float(w.sum()))
            delta = shift.delta
            alpha = alpha - delta * w
            value = value + shift.gain
        ctx.kernel = kernel
        ctx.n_parts = len(parts)
        saved_sq = [None if kernel == "rbf" else sq for sq in sqs]
        ctx.save_for_backward(lengthscale, outputscale, noise_sd, X, L, alpha, *Ks, *saved_sq)
        box.update(L=L, alpha=alpha, jitter=j, delta=delta)
        return value

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        lengthscale, outputscale, noise_sd, X, L, alpha, *rest = ctx.saved_tensors
        c = ctx.n_parts
        Ks, sqs = rest[:c], rest[c:]
        W = torch.cholesky_inverse(L)  # K_y^{-1}
        W.neg_().add_(torch.outer(alpha, alpha))  # alpha alpha^T - K_y^{-1} = 2 dF/dK_y
        g_sd = 0.5 * torch.diagonal(W).sum() * 2.0 * noise_sd
        g_ls, g_os = [], []
        parts = components(lengthscale, outputscale)
        for i, ((ls, os), K, sq) in enumerate(zip(parts, Ks, sqs, strict=True)):
            g_os.append(0.5 * torch.dot(W.reshape(-1), K.reshape(-1)) / os)  # dK/ds = K / s
            # RBF: s phi(r) = K; dK/dl_d = s phi(r) Delta_d^2 / l_d^3, summed against W (symmetric).
            # The last component scales W in place: n x n memory matters at 10,000 samples.
            H = W if i == c - 1 else W.clone()
            H.mul_(K if sq is None else phi(ctx.kernel, sq).mul_(os))
            g_ls.append(0.5 * lengthscale_gradient(H, X, X, ls))
        if c == 1:
            gl, go = g_ls[0], g_os[0]
        else:
            gl, go = torch.stack(g_ls), torch.stack(g_os)
        none = (None,) * 7
        return (grad * gl, grad * go, grad * g_sd, *none)


class ExactGP(RegressorBase):
    r"""Exact GP regression (the paper's "GP" baseline).

    .. math::
        \bar f_* = \mu + K_{*f}(K_{ff} + \sigma^2 I)^{-1}(y - \mu),\qquad
        \mathbb V f_* = k_{**} - K_{*f}(K_{ff} + \sigma^2 I)^{-1}K_{f*}

    with the hyperparameters maximising :math:`\log\mathcal N(y \mid \mu, K_{ff} + \sigma^2 I)` by
    the optimiser run to convergence over all data at every learning update (O(n^3) per step), warm
    started, the constant mean profiled out (GLS, with ``learn_mean``).
    Without learning, ``update`` only stores the batch; the O(n^3) factorisation then happens at the
    next ``predict`` (or learning update). Prior mean as in
    :class:`~missiond.gp.streaming_sgp.StreamingSGP`.

    Example:
        >>> x = np.array([[0.0, 0.0], [10.0, 0.0]]); y = np.array([1.0, 2.0])
        >>> h = Hyperparameters((10.0, 10.0), 1.0, 0.01, 0.0)
        >>> gp = ExactGP(hyperparameters=h, learn_hyperparameters=False); r = gp.update(x, y)
        >>> bool(abs(gp.predict(x)[0][0] - 1.0) < 1e-3)
        True
    """

    def __init__(
        self,
        options: ExactGPOptions | None = None,
        *,
        hyperparameters: Hyperparameters | None = None,
        learn_hyperparameters: bool = True,
        seed: int = 0,
    ) -> None:
        self.options: ExactGPOptions = options or ExactGPOptions()
        self._init_base(self.options, hyperparameters, learn_hyperparameters, seed)
        self._x = np.zeros((0, 2))
        self._y = np.zeros(0)
        self._fit: _Fit | None = None

    def update(self, x: npt.ArrayLike, y: npt.ArrayLike, *, learn: bool | None = None) -> UpdateReport:
        """Append the batch; when learning, re-learn on all data and refactorise. Atomic on failure."""
        start = self._start(x, y, learn)
        o = self.options
        h, origin = start.hyper, start.origin
        x_all = np.concatenate([self._x, start.x])
        y_all = np.concatenate([self._y, start.y])
        learned, fit, bound = NOT_LEARNED, None, None
        if start.learn and (o.steps_per_update > 0 or o.learn_mean):
            X, Y = to_tensor(x_all - origin), to_tensor(y_all - h.mean)
            raw = RawHyperparameters(h, o.bounds(extent_m(x_all)))

            def objective() -> torch.Tensor:
                ls, os, sd = raw.lengthscale(), raw.outputscale(), raw.noise_sd()
                kern = raw.kernel(o.kernel)
                lml = profiled_lml(X, Y, ls, os, sd, o.jitter, o.max_jitter, kern, o.learn_mean)[0]
                return lml + raw.log_prior(o.initial_lengthscale_m, o.lengthscale_prior_sd)

            learned = maximise(objective, raw.parameters(), o, X.shape[0])
            h = raw.value()
            fit, delta = self._factorise(x_all, y_all, origin, h, o.learn_mean)
            bound = fit.value
            if delta != 0.0:  # refactorised lazily at the new mean, as a restored model would
                h, fit = dataclasses.replace(h, mean=h.mean + delta), None
        self._hyper, self._origin, self._x, self._y, self._fit = h, origin, x_all, y_all, fit
        return self._report(
            start, n_seen=x_all.shape[0], m_inducing=x_all.shape[0], bound=bound,
            jitter=0.0 if fit is None else fit.jitter, path="exact", learned=learned,
        )  # fmt: skip

    def _factorise(
        self, x: FloatArray, y: FloatArray, origin: FloatArray, h: Hyperparameters, profile_mean: bool = False
    ) -> tuple[_Fit, float]:
        ls, os, sd = tensors(h)
        o = self.options
        with torch.no_grad():
            value, L, alpha, j, delta = profiled_lml(
                to_tensor(x - origin), to_tensor(y - h.mean), ls, os, sd, o.jitter, o.max_jitter,
                kernel_for(o.kernel, h),
                profile_mean,
            )  # fmt: skip
        return _Fit(L, alpha, float(value), j), delta

    def predict(self, xs: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Mean and variance of the field (no sensor noise) at ``xs`` (n, 2) metres."""
        if self._x.shape[0] == 0 or self._hyper is None or self._origin is None:
            return self._at_points(*prior_prediction(xs, self._hyper, type(self).__name__))
        pts = check_points(xs, "xs", allow_empty=True)
        if self._fit is None:
            self._fit = self._factorise(self._x, self._y, self._origin, self._hyper)[0]
        ls, os, _ = tensors(self._hyper)
        X = to_tensor(self._x - self._origin)
        kern = kernel_for(self.options.kernel, self._hyper)
        means, variances = [], []
        with torch.no_grad():
            for i in range(0, pts.shape[0], 2048):
                K_sf = covariance(kern, to_tensor(pts[i : i + 2048] - self._origin), X, ls, os)
                V = tri_solve(self._fit.L, K_sf.mT)
                means.append(K_sf @ self._fit.alpha)
                variances.append((prior_variance(os) - (V * V).sum(0)).clamp_min(0.0))
        if not means:
            return np.zeros(0), np.zeros(0)
        return self._at_points(to_numpy(torch.cat(means)) + self._hyper.mean, to_numpy(torch.cat(variances)))

    def state_bytes(self) -> bytes:
        """Options, hyperparameters, origin and all data (the factorisation is recomputed on load)."""
        header: dict[str, Any] = {
            **self._base_header(),
        }
        return state_io.pack(type(self).__name__, header, {"x": self._x, "y": self._y})

    @classmethod
    def from_state_bytes(cls, blob: bytes) -> ExactGP:
        """The model that wrote ``blob``."""
        head, arrays = state_io.unpack(blob, cls.__name__)
        options = ExactGPOptions.from_dict(head["options"])
        gp = cls(options, **state_io.restore_keywords(head))
        gp._x, gp._y = arrays["x"], arrays["y"]
        if head["origin"] is not None:
            gp._origin = np.asarray(head["origin"], dtype=np.float64)
        return gp
