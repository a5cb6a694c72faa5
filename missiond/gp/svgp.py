"""Stochastic variational GP (Hensman, Fusi and Lawrence 2013): minibatch ELBO over all data seen."""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from missiond.gp import state as state_io
from missiond.gp._base import (
    RegressorBase,
    extent_m,
    inducing_target,
    numpy_kernel,
    prior_prediction,
)
from missiond.gp._types import DTYPE, FloatArray, to_numpy, to_tensor
from missiond.gp.attentive import Kernel, kernel_for
from missiond.gp.hyperparameters import Hyperparameters, RawHyperparameters, tensors
from missiond.gp.inducing import InducingSelection, extend_inducing, pivoted_cholesky
from missiond.gp.kernel import covariance, prior_variance
from missiond.gp.learning import maximise
from missiond.gp.linalg import FactorisationError, robust_cholesky, tri_solve
from missiond.gp.options import SVGPOptions
from missiond.gp.report import UpdateReport
from missiond.gp.validation import check_points

_LOG_2PI = math.log(2.0 * math.pi)


class SVGP(RegressorBase):
    r"""Uncollapsed sparse variational GP trained by minibatch Adam (the paper's "SGP" baseline).

    Whitened: :math:`u = L v`, :math:`K_{uu} = LL^T`, :math:`q(v) = \mathcal N(m, S)`, :math:`S = L_S L_S^T`.

    .. math::
        \mathcal L = \frac{n}{|B|}\sum_{i\in B}\Big[\log\mathcal N(y_i \mid \mu_i, \sigma^2)
                     - \frac{\sigma_i^2}{2\sigma^2}\Big] - \mathrm{KL}[q(v)\,\|\,\mathcal N(0, I)],

    :math:`\mu_i = a_i^T m`, :math:`\sigma_i^2 = k_{ii} - |a_i|^2 + |L_S^T a_i|^2`,
    :math:`a_i = L^{-1}k_u(x_i)`. Each update stores the batch, grows Z by pivoted Cholesky over
    Z ∪ batch (Z pivoted first, ratio rule as StreamingSGP; new components start at the prior, m = 0,
    S = I, which leaves q(f) unchanged), then takes ``steps_per_update`` Adam steps on minibatches
    drawn (seeded) from all data seen, on the hyperparameters, m and L_S together. The prior mean
    stays at the first batch's mean (this baseline does not learn it).

    Example:
        >>> rng = np.random.default_rng(0)
        >>> x = rng.uniform(0, 50, (100, 2)); y = np.sin(x[:, 0] / 10)
        >>> gp = SVGP(SVGPOptions(steps_per_update=5), seed=0); r = gp.update(x, y); r.steps
        5
    """

    def __init__(
        self,
        options: SVGPOptions | None = None,
        *,
        hyperparameters: Hyperparameters | None = None,
        learn_hyperparameters: bool = True,
        inducing_points: npt.ArrayLike | None = None,
        seed: int = 0,
    ) -> None:
        self.options: SVGPOptions = options or SVGPOptions()
        self._init_base(self.options, hyperparameters, learn_hyperparameters, seed, inducing_points)
        self._rng = np.random.default_rng(seed)
        self._x = np.zeros((0, 2))
        self._y = np.zeros(0)
        self._z = np.zeros((0, 2))  # centred
        self._m = np.zeros(0)
        self._LS = np.zeros((0, 0))

    def _select(self, xc: FloatArray, h: Hyperparameters, n_seen: int) -> InducingSelection:
        o = self.options
        if self._fixed_z is not None:
            return InducingSelection(np.arange(self._fixed_z.shape[0], dtype=np.int64), "target", 0.0, True)
        kern = numpy_kernel(h, o.kernel)
        target = max(inducing_target(o.inducing_ratio, o.max_inducing, n_seen, None), self._z.shape[0])
        if self._z.shape[0] == 0:
            return pivoted_cholesky(xc, kern, h.signal_variance, target, None, o.inducing_floor)
        L, _ = robust_cholesky(
            to_tensor(kern(self._z, self._z)), h.signal_variance, o.jitter, o.max_jitter, "K_uu"
        )
        # q(v) lives on Z: never drop an old inducing input (target >= |Z| above)
        return extend_inducing(
            self._z, to_numpy(L), xc, kern, h.signal_variance, target, None, o.inducing_floor,
            force_prefix=True,
        )  # fmt: skip

    def update(self, x: npt.ArrayLike, y: npt.ArrayLike, *, learn: bool | None = None) -> UpdateReport:
        """Store the batch, grow Z, take minibatch steps; atomic on failure."""
        start = self._start(x, y, learn)
        o = self.options
        xa, ya, do_learn, h, origin = start.x, start.y, start.learn, start.hyper, start.origin
        x_all = np.concatenate([self._x, xa])
        y_all = np.concatenate([self._y, ya])
        xc = xa - origin
        sel = self._select(xc, h, x_all.shape[0])
        if self._fixed_z is not None:
            z = self._fixed_z - origin
        else:
            z = np.concatenate([self._z, xc])[sel.indices]
        p, m = self._z.shape[0], z.shape[0]
        mean = np.concatenate([self._m, np.zeros(m - p)])
        LS = np.eye(m)
        LS[:p, :p] = self._LS
        rng = copy.deepcopy(self._rng)  # committed only on success
        Z, X, Y = to_tensor(z), to_tensor(x_all - origin), to_tensor(y_all - h.mean)
        raw = RawHyperparameters(h, o.bounds(extent_m(x_all)))
        vm = to_tensor(mean).clone().requires_grad_(True)
        vL = to_tensor(LS).clone().requires_grad_(True)
        n = X.shape[0]
        nb = min(o.minibatch_size, n)
        last = torch.zeros((), dtype=DTYPE)

        def objective() -> torch.Tensor:
            nonlocal last
            idx = torch.as_tensor(rng.choice(n, size=nb, replace=False), dtype=torch.long)
            ls, os, sd, kern = raw.lengthscale(), raw.outputscale(), raw.noise_sd(), raw.kernel(o.kernel)
            if not do_learn:
                ls, os, sd, kern = ls.detach(), os.detach(), sd.detach(), kernel_for(o.kernel, h)
            value = self._elbo(X[idx], Y[idx], n, Z, vm, vL, ls, os, sd, kern)
            if do_learn:
                value = value + raw.log_prior(o.initial_lengthscale_m, o.lengthscale_prior_sd)
            last = value.detach()
            return value

        # fixed hyperparameters get no gradient: pass only q(v), or the step reads a missing gradient
        params = [*raw.parameters(), vm, vL] if do_learn else [vm, vL]
        learned = maximise(objective, params, o, n, optimizer="adam")
        h_new = raw.value() if do_learn else h
        L_new = torch.tril(vL.detach())
        if not (torch.isfinite(vm).all() and torch.isfinite(L_new).all()):
            raise FactorisationError("SVGP step produced non-finite parameters; model left unchanged")
        self._hyper, self._origin, self._x, self._y = h_new, origin, x_all, y_all
        self._z, self._m, self._LS = z, to_numpy(vm), to_numpy(L_new)
        self._rng = rng
        return self._report(
            start, n_seen=n, m_inducing=m, bound=float(last) if learned.steps else None,
            jitter=o.jitter * h_new.signal_variance, path="minibatch", learned=learned,
            inducing_stopped_early=sel.stopped_early,
            inducing_stop_reason="fixed" if self._fixed_z is not None else sel.stop_reason,
        )  # fmt: skip

    def _elbo(
        self,
        xb: torch.Tensor,
        yb: torch.Tensor,
        n: int,
        Z: torch.Tensor,
        vm: torch.Tensor,
        vL: torch.Tensor,
        ls: torch.Tensor,
        os: torch.Tensor,
        sd: torch.Tensor,
        kern: Kernel,
    ) -> torch.Tensor:
        o = self.options
        K_uu = covariance(kern, Z, Z, ls, os)
        scale = float(prior_variance(os).detach())
        L, _ = robust_cholesky(K_uu, scale, o.jitter, o.max_jitter, "K_uu (SVGP)")
        LS = torch.tril(vL)
        A = tri_solve(L, covariance(kern, Z, xb, ls, os))
        mu = A.mT @ vm
        B = LS.mT @ A
        var = prior_variance(os) - (A * A).sum(0) + (B * B).sum(0)
        s2 = sd * sd
        ell = -0.5 * _LOG_2PI - torch.log(sd) - 0.5 * ((yb - mu) ** 2 + var) / s2
        diag = torch.diagonal(LS)
        kl = 0.5 * ((LS * LS).sum() + vm @ vm - vm.shape[0] - 2.0 * torch.log(diag.abs()).sum())
        return ell.sum() * (n / xb.shape[0]) - kl

    def predict(self, xs: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Mean and variance of the field (no sensor noise) at ``xs`` (n, 2) metres."""
        if self._z.shape[0] == 0 or self._hyper is None or self._origin is None:
            return self._at_points(*prior_prediction(xs, self._hyper, type(self).__name__))
        pts = check_points(xs, "xs", allow_empty=True)
        ls, os, _ = tensors(self._hyper)
        o = self.options
        kern = kernel_for(o.kernel, self._hyper)
        with torch.no_grad():
            Z = to_tensor(self._z)
            K_uu = covariance(kern, Z, Z, ls, os)
            L, _ = robust_cholesky(K_uu, float(prior_variance(os)), o.jitter, o.max_jitter, "K_uu (SVGP)")
            LS, vm = to_tensor(self._LS), to_tensor(self._m)
            means, variances = [], []
            for i in range(0, pts.shape[0], 4096):
                A = tri_solve(L, covariance(kern, Z, to_tensor(pts[i : i + 4096] - self._origin), ls, os))
                B = LS.mT @ A
                means.append(A.mT @ vm)
                variances.append((prior_variance(os) - (A * A).sum(0) + (B * B).sum(0)).clamp_min(0.0))
        if not means:
            return np.zeros(0), np.zeros(0)
        return self._at_points(to_numpy(torch.cat(means)) + self._hyper.mean, to_numpy(torch.cat(variances)))

    def state_bytes(self) -> bytes:
        """Options, hyperparameters, generator state, all data and q(v)."""
        header: dict[str, Any] = {
            **self._base_header(),
            "rng": self._rng.bit_generator.state,
        }
        arrays: dict[str, npt.NDArray[Any]] = {
            "x": self._x,
            "y": self._y,
            "z": self._z,
            "m": self._m,
            "LS": self._LS,
        }
        if self._fixed_z is not None:
            arrays["fixed_z"] = self._fixed_z
        return state_io.pack(type(self).__name__, header, arrays)

    @classmethod
    def from_state_bytes(cls, blob: bytes) -> SVGP:
        """The model that wrote ``blob``, exactly (including the minibatch generator)."""
        head, arrays = state_io.unpack(blob, cls.__name__)
        options = SVGPOptions.from_dict(head["options"])
        gp = cls(options, inducing_points=arrays.get("fixed_z"), **state_io.restore_keywords(head))
        gp._rng.bit_generator.state = head["rng"]
        gp._x, gp._y, gp._z, gp._m, gp._LS = arrays["x"], arrays["y"], arrays["z"], arrays["m"], arrays["LS"]
        if head["origin"] is not None:
            gp._origin = np.asarray(head["origin"], dtype=np.float64)
        return gp
