"""Batch sparse GP regression (Titsias 2009): the reference StreamingSGP is checked against."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from missiond.gp import state as state_io
from missiond.gp._base import (
    RegressorBase,
    inducing_target,
    initial_hyperparameters,
    numpy_kernel,
    prior_prediction,
)
from missiond.gp._types import FloatArray, to_numpy, to_tensor
from missiond.gp.bound import BoundResult, online_bound, predict
from missiond.gp.hyperparameters import Hyperparameters, RawHyperparameters, tensors
from missiond.gp.inducing import pivoted_cholesky
from missiond.gp.learning import maximise
from missiond.gp.linalg import FactorisationError
from missiond.gp.options import SGPROptions, with_overrides
from missiond.gp.report import UpdateReport
from missiond.gp.validation import check_batch, check_inducing, check_points


class SGPR(RegressorBase):
    r"""Sparse GP regression with the collapsed variational bound, refitted on all data at each update.

    .. math::
        \mathcal F = \log\mathcal N(y \mid \mu, Q_{ff} + \sigma^2 I)
                     - \tfrac{1}{2\sigma^2}\operatorname{tr}(K_{ff} - Q_{ff}),\qquad
        Q_{ff} = K_{fu}K_{uu}^{-1}K_{uf}

    with the optimal :math:`q(u) \propto p(u)\,\mathcal N(y \mid K_{fu}K_{uu}^{-1}u, \sigma^2 I)`. The
    inducing inputs are fixed if given, else re-chosen by pivoted Cholesky over all data (m =
    ceil(ratio * n), capped). Keeps all data: O(n m^2) per update. Prior mean as in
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
        **overrides: Any,
    ) -> None:
        self.options: SGPROptions = with_overrides(options or SGPROptions(), overrides)
        self._init_base(hyperparameters, learn_hyperparameters, seed)
        self._fixed_z = None if inducing_points is None else check_inducing(inducing_points)
        self._origin: FloatArray | None = None
        self._x = np.zeros((0, 2))
        self._y = np.zeros(0)
        self._fit: BoundResult | None = None

    def update(self, x: npt.ArrayLike, y: npt.ArrayLike, *, learn: bool | None = None) -> UpdateReport:
        """Append the batch and refit on all data; a failed update leaves the model unchanged."""
        t0 = time.perf_counter()
        xa, ya = check_batch(x, y)
        o = self.options
        do_learn = self.learn_hyperparameters if learn is None else bool(learn)
        h = self._hyper or initial_hyperparameters(ya, o)
        src = self._fixed_z if self._fixed_z is not None else xa
        origin = self._origin if self._origin is not None else np.asarray(src.mean(axis=0), dtype=np.float64)
        x_all = np.concatenate([self._x, xa])
        y_all = np.concatenate([self._y, ya])
        X, Y = to_tensor(x_all - origin), to_tensor(y_all - h.mean)
        if self._fixed_z is not None:
            z_b, reason, early = to_tensor(self._fixed_z - origin), "fixed", False
        else:
            target = inducing_target(o.inducing_ratio, o.max_inducing, x_all.shape[0], o.inducing_tolerance)
            sel = pivoted_cholesky(
                x_all - origin, numpy_kernel(h), h.outputscale, target, o.inducing_tolerance, o.inducing_floor
            )
            z_b, reason, early = X[torch.as_tensor(sel.indices)], sel.stop_reason, sel.stopped_early
        steps = 0
        if do_learn and o.steps_per_update > 0:
            raw = RawHyperparameters(h, o.bounds())

            def objective() -> torch.Tensor:
                ls, os, sd = raw.lengthscale(), raw.outputscale(), raw.noise_sd()
                return online_bound(X, Y, z_b, ls, os, sd, None, o.jitter_policy()).value

            steps = maximise(
                objective, [raw.raw], o.steps_per_update, o.learning_rate, o.optimizer, X.shape[0]
            )
            h = raw.value()
        ls, os, sd = tensors(h)
        with torch.no_grad():
            fit = online_bound(X, Y, z_b, ls, os, sd, None, o.jitter_policy())
        if not (torch.isfinite(fit.post.L_D).all() and torch.isfinite(fit.post.g).all()):
            raise FactorisationError("SGPR fit produced non-finite factors; model left unchanged")
        self._hyper, self._origin, self._x, self._y, self._fit = h, origin, x_all, y_all, fit
        return UpdateReport(
            n_batch=xa.shape[0],
            n_seen=x_all.shape[0],
            m_inducing=int(z_b.shape[0]),
            steps=steps,
            seconds=time.perf_counter() - t0,
            bound=float(fit.value),
            inducing_stopped_early=early,
            inducing_stop_reason=reason,
            jitter=fit.jitter,
            hyperparameters=h,
            path="batch",
        )

    def predict(self, xs: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Latent mean and variance (no noise) at ``xs`` (n, 2) metres."""
        if self._fit is None or self._hyper is None or self._origin is None:
            return prior_prediction(xs, self._hyper, type(self).__name__)
        pts = check_points(xs, "xs", allow_empty=True)
        ls, os, _ = tensors(self._hyper)
        with torch.no_grad():
            mean, var = predict(self._fit.post, to_tensor(pts - self._origin), ls, os)
        return to_numpy(mean) + self._hyper.mean, to_numpy(var)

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
                    X, Y, to_tensor(arrays["z"]), ls, os, sd, None, gp.options.jitter_policy()
                )
        return gp
