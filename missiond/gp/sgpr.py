"""Batch sparse GP regression (Titsias 2009): the reference StreamingSGP is checked against."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from missiond.gp import state as state_io
from missiond.gp._base import (
    MeanShift,
    RegressorBase,
    extent_m,
    inducing_target,
    numpy_kernel,
    prior_prediction,
    value_range,
)
from missiond.gp._types import FloatArray, to_numpy, to_tensor
from missiond.gp.attentive import kernel_for
from missiond.gp.bound import BoundResult, online_bound, predict
from missiond.gp.hyperparameters import Hyperparameters, RawHyperparameters, tensors
from missiond.gp.inducing import pivoted_cholesky
from missiond.gp.learning import NOT_LEARNED, maximise
from missiond.gp.linalg import FactorisationError
from missiond.gp.options import SGPROptions
from missiond.gp.report import UpdateReport
from missiond.gp.validation import check_points


class SGPR(RegressorBase):
    r"""Sparse GP regression with the collapsed variational bound, refitted on all data at each update.

    .. math::
        \mathcal F = \log\mathcal N(y \mid \mu, Q_{ff} + \sigma^2 I)
                     - \tfrac{1}{2\sigma^2}\operatorname{tr}(K_{ff} - Q_{ff}),\qquad
        Q_{ff} = K_{fu}K_{uu}^{-1}K_{uf}

    with the optimal :math:`q(u) \propto p(u)\,\mathcal N(y \mid K_{fu}K_{uu}^{-1}u, \sigma^2 I)`. The
    inducing inputs are fixed if given, else re-chosen by pivoted Cholesky over all data (m =
    ceil(ratio * n), capped). Keeps all data: O(n m^2) per update. Prior mean (learned: GLS) as in
    :class:`~missiond.gp.streaming_sgp.StreamingSGP`.

    Example:
        >>> rng = np.random.default_rng(0)
        >>> x = rng.uniform(0, 100, (100, 2)); y = np.sin(x[:, 0] / 20)
        >>> gp = SGPR(inducing_points=x[:30], seed=0); r = gp.update(x, y); r.m_inducing
        30
    """

    def __init__(
        self,
        options: SGPROptions | None = None,
        *,
        hyperparameters: Hyperparameters | None = None,
        learn_hyperparameters: bool = True,
        inducing_points: npt.ArrayLike | None = None,
        seed: int = 0,
    ) -> None:
        self.options: SGPROptions = options or SGPROptions()
        self._init_base(self.options, hyperparameters, learn_hyperparameters, seed, inducing_points)
        self._x = np.zeros((0, 2))
        self._y = np.zeros(0)
        self._fit: BoundResult | None = None

    def update(self, x: npt.ArrayLike, y: npt.ArrayLike, *, learn: bool | None = None) -> UpdateReport:
        """Append the batch and refit on all data; a failed update leaves the model unchanged."""
        start = self._start(x, y, learn)
        o = self.options
        h, origin = start.hyper, start.origin
        x_all = np.concatenate([self._x, start.x])
        y_all = np.concatenate([self._y, start.y])
        X, Y = to_tensor(x_all - origin), to_tensor(y_all - h.mean)
        if self._fixed_z is not None:
            z_b, reason, early = to_tensor(self._fixed_z - origin), "fixed", False
        else:
            target = inducing_target(o.inducing_ratio, o.max_inducing, x_all.shape[0], o.inducing_tolerance)
            sel = pivoted_cholesky(
                x_all - origin, numpy_kernel(h, o.kernel), h.signal_variance, target, o.inducing_tolerance,
                o.inducing_floor,
            )  # fmt: skip
            z_b, reason, early = X[torch.as_tensor(sel.indices)], sel.stop_reason, sel.stopped_early
        learned = NOT_LEARNED
        if start.learn and o.steps_per_update > 0:
            raw = RawHyperparameters(h, o.bounds(extent_m(x_all)))

            def objective() -> torch.Tensor:
                ls, os, sd, kern = raw.lengthscale(), raw.outputscale(), raw.noise_sd(), raw.kernel(o.kernel)
                bound = online_bound(X, Y, z_b, ls, os, sd, None, o.jitter_policy(), kernel=kern).value
                return bound + raw.log_prior(o.initial_lengthscale_m, o.lengthscale_prior_sd)

            learned = maximise(objective, raw.parameters(), o, X.shape[0])
            h = raw.value()
        ls, os, sd = tensors(h)
        kern_h = kernel_for(o.kernel, h)
        with_mean = o.learn_mean and start.learn
        with torch.no_grad():
            fit = online_bound(
                X, Y, z_b, ls, os, sd, None, o.jitter_policy(), kernel=kern_h, with_mean=with_mean
            )
        if not (torch.isfinite(fit.post.L_D).all() and torch.isfinite(fit.post.g).all()):
            raise FactorisationError("SGPR fit produced non-finite factors; model left unchanged")
        if fit.g_mean is not None:  # the GLS mean over all data: see StreamingSGP
            s2, g1 = h.noise_sd**2, fit.g_mean
            shift = MeanShift(float(Y.sum()) / s2 - float(fit.post.g @ g1), Y.shape[0] / s2 - float(g1 @ g1))
            bounds = value_range(y_all) if o.mean_within_data else None
            h = dataclasses.replace(h, mean=h.mean + shift.within(h.mean, bounds))
            Y = to_tensor(y_all - h.mean)  # refitted at the new mean exactly as a restored model does
            with torch.no_grad():
                fit = online_bound(X, Y, z_b, ls, os, sd, None, o.jitter_policy(), kernel=kern_h)
        self._hyper, self._origin, self._x, self._y, self._fit = h, origin, x_all, y_all, fit
        return self._report(
            start, n_seen=x_all.shape[0], m_inducing=int(z_b.shape[0]), bound=float(fit.value),
            jitter=fit.jitter, path="batch", learned=learned, inducing_stop_reason=reason,
            inducing_stopped_early=early,
        )  # fmt: skip

    def predict(self, xs: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Mean and variance of the field (no sensor noise) at ``xs`` (n, 2) metres."""
        if self._fit is None or self._hyper is None or self._origin is None:
            return self._at_points(*prior_prediction(xs, self._hyper, type(self).__name__))
        pts = check_points(xs, "xs", allow_empty=True)
        ls, os, _ = tensors(self._hyper)
        with torch.no_grad():
            mean, var = predict(
                self._fit.post,
                to_tensor(pts - self._origin),
                ls,
                os,
                kernel=kernel_for(self.options.kernel, self._hyper),
            )
        return self._at_points(to_numpy(mean) + self._hyper.mean, to_numpy(var))

    def state_bytes(self) -> bytes:
        """Options, hyperparameters, origin and all data (the fit is recomputed on load)."""
        header: dict[str, Any] = {
            **self._base_header(),
        }
        arrays: dict[str, npt.NDArray[Any]] = {"x": self._x, "y": self._y}
        if self._fit is not None:
            arrays["z"] = to_numpy(self._fit.post.z)
        if self._fixed_z is not None:
            arrays["fixed_z"] = self._fixed_z
        return state_io.pack(type(self).__name__, header, arrays)

    @classmethod
    def from_state_bytes(cls, blob: bytes) -> SGPR:
        """The model that wrote ``blob`` (its posterior recomputed from the stored data and Z)."""
        head, arrays = state_io.unpack(blob, cls.__name__)
        options = SGPROptions.from_dict(head["options"])
        gp = cls(options, inducing_points=arrays.get("fixed_z"), **state_io.restore_keywords(head))
        gp._x, gp._y = arrays["x"], arrays["y"]
        if head["origin"] is not None and "z" in arrays and gp._hyper is not None:
            gp._origin = np.asarray(head["origin"], dtype=np.float64)
            ls, os, sd = tensors(gp._hyper)
            X, Y = to_tensor(gp._x - gp._origin), to_tensor(gp._y - gp._hyper.mean)
            with torch.no_grad():
                gp._fit = online_bound(
                    X, Y, to_tensor(arrays["z"]), ls, os, sd, None, gp.options.jitter_policy(),
                    kernel=kernel_for(gp.options.kernel, gp._hyper),
                )  # fmt: skip
        return gp
