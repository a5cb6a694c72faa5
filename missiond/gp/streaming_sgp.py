"""Streaming sparse GP regression (Bui, Nguyen and Turner, NeurIPS 2017), collapsed VFE bound."""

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
from missiond.gp.bound import (
    BoundResult,
    OldSummary,
    Posterior,
    extend_posterior,
    online_bound,
    predict,
    prefix_bound_value,
    symmetric_from_lower,
)
from missiond.gp.hyperparameters import Hyperparameters, RawHyperparameters, tensors
from missiond.gp.inducing import InducingSelection, extend_inducing, pivoted_cholesky
from missiond.gp.learning import maximise
from missiond.gp.linalg import FactorisationError
from missiond.gp.options import StreamingSGPOptions, with_overrides
from missiond.gp.report import UpdateReport
from missiond.gp.validation import check_batch, check_inducing, check_points


class StreamingSGP(RegressorBase):
    r"""Streaming sparse GP: each batch is seen once, then forgotten; the map is q(u) at inducing inputs.

    After batch t the model keeps only Z_a, q(u_a) = N(m_a, S_a) and K'_aa (at the hyperparameters
    learned on batch t), in factored form (:class:`~missiond.gp.bound.Posterior`): O(m^2) memory. On
    batch t+1 (x, y) it

    1. picks Z_b by pivoted Cholesky over Z_a ∪ x at the current hyperparameters (Z_a pivoted first;
       m = ceil(ratio * n_seen) capped by ``max_inducing``, or the tolerance mode);
    2. if learning, takes ``steps_per_update`` gradient steps on the online bound

       .. math:: \mathcal F = \mathbb E_q[\log p(y|f)] - \mathrm{KL}[q(u_b)\|p(u_b)]
                 + \mathrm{KL}[q(u_a)\|p(u_a)] - \mathrm{KL}[q(u_a)\|q'(u_a)]

       in its collapsed form (:func:`~missiond.gp.bound.online_bound`), warm started; the old summary is
       the one taken after batch t and stays frozen during these steps, so no batch is counted twice;
    3. takes the new summary (Z_b, q(u_b), K'_bb) at the learned hyperparameters.

    With fixed hyperparameters and fixed Z this is exact: k batches give the batch SGPR posterior.

    Prior mean: constant. Unless ``hyperparameters`` are given (then their ``mean`` is used as is), it
    is the mean of the first batch, then fixed: a zero mean is wrong for bathymetry at -10 m, and
    moving it later would invalidate the summary. ``predict`` returns the latent mean and variance
    (without noise).

    Example:
        >>> rng = np.random.default_rng(0)
        >>> x = rng.uniform(0, 100, (200, 2)); y = np.sin(x[:, 0] / 20) - 8.0
        >>> gp = StreamingSGP(seed=0)
        >>> r = gp.update(x[:100], y[:100]); r = gp.update(x[100:], y[100:])
        >>> mean, var = gp.predict(x[:5]); bool(np.abs(mean - y[:5]).max() < 0.2)
        True
    """

    def __init__(
        self,
        options: StreamingSGPOptions | None = None,
        *,
        hyperparameters: Hyperparameters | None = None,
        learn_hyperparameters: bool = True,
        inducing_points: npt.ArrayLike | None = None,
        seed: int = 0,
        **overrides: Any,
    ) -> None:
        self.options: StreamingSGPOptions = with_overrides(options or StreamingSGPOptions(), overrides)
        self._init_base(
            hyperparameters, learn_hyperparameters, seed
        )  # StreamingSGP draws no random numbers; kept for a uniform interface
        self._fixed_z = None if inducing_points is None else check_inducing(inducing_points)
        self._origin: FloatArray | None = None
        self._post: Posterior | None = None
        self._n_seen = 0
        self._n_updates = 0

    # -- public figures -------------------------------------------------------------------------
    @property
    def n_seen(self) -> int:
        """Number of observations absorbed so far."""
        return self._n_seen

    @property
    def inducing_points(self) -> FloatArray:
        """Current inducing inputs Z, (m, 2) metres (empty before the first update)."""
        if self._post is None or self._origin is None:
            return np.zeros((0, 2))
        return to_numpy(self._post.z) + self._origin

    # -- update ---------------------------------------------------------------------------------
    def update(self, x: npt.ArrayLike, y: npt.ArrayLike, *, learn: bool | None = None) -> UpdateReport:
        """Absorb one batch; ``learn`` overrides ``learn_hyperparameters`` for this call.

        Raises ValueError on malformed input or a factorisation that fails even with the largest jitter;
        the model is then exactly as it was before the call.
        """
        t0 = time.perf_counter()
        xa, ya = check_batch(x, y)
        do_learn = self.learn_hyperparameters if learn is None else bool(learn)
        o = self.options
        h = self._hyper or initial_hyperparameters(ya, o)
        origin = self._origin if self._origin is not None else self._default_origin(xa)
        n_seen = self._n_seen + xa.shape[0]
        X, Y = to_tensor(xa - origin), to_tensor(ya - h.mean)
        sel = self._select(xa - origin, h, n_seen)
        old = None
        if self._post is not None:
            old = OldSummary.of(self._post, with_M=do_learn or not sel.kept_prefix)
        z_b = self._inducing_tensor(sel, X, origin)
        steps = 0
        if do_learn and o.steps_per_update > 0:
            raw = RawHyperparameters(h, o.bounds())

            def objective() -> torch.Tensor:
                ls, os, sd = raw.lengthscale(), raw.outputscale(), raw.noise_sd()
                if old is not None and sel.kept_prefix:  # same value, cheaper hand-written gradient
                    return prefix_bound_value(X, Y, z_b, ls, os, sd, old, o.jitter_policy())
                return online_bound(X, Y, z_b, ls, os, sd, old, o.jitter_policy()).value

            steps = maximise(
                objective, [raw.raw], o.steps_per_update, o.learning_rate, o.optimizer, X.shape[0]
            )
            h = raw.value()
        res, path = self._posterior(X, Y, z_b, h, old, sel)
        if not (torch.isfinite(torch.diagonal(res.post.L_D)).all() and torch.isfinite(res.post.g).all()):
            raise FactorisationError("posterior update produced non-finite factors; model left unchanged")
        # commit: nothing above touched self
        post = res.post  # contiguous copies: a restored model must compute with the same memory layout
        self._post = Posterior(
            post.z.detach().contiguous(), post.L_K.detach().contiguous(), post.L_D.detach().contiguous(),
            post.g.detach().contiguous(), post.k_jitter, symmetric_from_lower(post.precision().detach()),
        )  # fmt: skip
        self._hyper, self._origin = h, origin
        self._n_seen = n_seen
        self._n_updates += 1
        return UpdateReport(
            n_batch=xa.shape[0],
            n_seen=n_seen,
            m_inducing=int(res.post.z.shape[0]),
            steps=steps,
            seconds=time.perf_counter() - t0,
            bound=float(res.value),
            inducing_stopped_early=sel.stopped_early,
            inducing_stop_reason="fixed" if self._fixed_z is not None else sel.stop_reason,
            jitter=res.jitter,
            hyperparameters=h,
            path=path,
        )

    def _default_origin(self, x: FloatArray) -> FloatArray:
        src = self._fixed_z if self._fixed_z is not None else x
        return np.asarray(src.mean(axis=0), dtype=np.float64)

    def _select(self, xc: FloatArray, h: Hyperparameters, n_seen: int) -> InducingSelection:
        o = self.options
        if self._fixed_z is not None:
            m = self._fixed_z.shape[0]
            return InducingSelection(np.arange(m, dtype=np.int64), "target", 0.0, self._post is not None)
        kern = numpy_kernel(h)
        target = inducing_target(o.inducing_ratio, o.max_inducing, n_seen, o.inducing_tolerance)
        if self._post is None:
            return pivoted_cholesky(xc, kern, h.outputscale, target, o.inducing_tolerance, o.inducing_floor)
        return extend_inducing(
            to_numpy(self._post.z), to_numpy(self._post.L_K), xc, kern, h.outputscale, target,
            o.inducing_tolerance, o.inducing_floor,
        )  # fmt: skip

    def _inducing_tensor(self, sel: InducingSelection, X: torch.Tensor, origin: FloatArray) -> torch.Tensor:
        if self._fixed_z is not None:
            return to_tensor(self._fixed_z - origin)
        if self._post is None:
            return X[to_tensor_index(sel.indices)]
        union = torch.cat([self._post.z, X], dim=0)
        return union[to_tensor_index(sel.indices)]

    def _posterior(
        self,
        X: torch.Tensor,
        Y: torch.Tensor,
        z_b: torch.Tensor,
        h: Hyperparameters,
        old: OldSummary | None,
        sel: InducingSelection,
    ) -> tuple[BoundResult, str]:
        ls, os, sd = tensors(h)
        jit = self.options.jitter_policy()
        with torch.no_grad():
            if old is None:
                return online_bound(X, Y, z_b, ls, os, sd, None, jit), "first"
            if sel.kept_prefix and h == self._hyper:
                p = old.post.z.shape[0]
                return extend_posterior(X, Y, z_b[p:], ls, os, sd, old, jit), "prefix"
            if old.M is None:
                old = OldSummary.of(old.post, with_M=True)
            return online_bound(X, Y, z_b, ls, os, sd, old, jit, sel.kept_prefix), "general"

    # -- prediction -----------------------------------------------------------------------------
    def predict(self, xs: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Latent mean and variance (no noise) at ``xs`` (n, 2) metres, as float64 arrays."""
        if self._post is None or self._origin is None or self._hyper is None:
            return prior_prediction(xs, self._hyper, type(self).__name__)
        pts = check_points(xs, "xs", allow_empty=True)
        ls, os, _ = tensors(self._hyper)
        with torch.no_grad():
            mean, var = predict(self._post, to_tensor(pts - self._origin), ls, os)
        return to_numpy(mean) + self._hyper.mean, to_numpy(var)

    # -- state ----------------------------------------------------------------------------------
    def state_bytes(self) -> bytes:
        """Everything needed to continue (options, hyperparameters, prior mean, counters, q(u)): O(m^2)."""
        header: dict[str, Any] = {
            **self._base_header(),
            "n_seen": self._n_seen,
            "n_updates": self._n_updates,
            "k_jitter": None if self._post is None else self._post.k_jitter,
        }
        arrays: dict[str, npt.NDArray[Any]] = {}
        if self._fixed_z is not None:
            arrays["fixed_z"] = self._fixed_z
        if self._post is not None:
            arrays["z"] = to_numpy(self._post.z)
            arrays["L_K"] = state_io.pack_lower(to_numpy(self._post.L_K))
            arrays["L_D"] = state_io.pack_lower(to_numpy(self._post.L_D))
            arrays["D"] = state_io.pack_lower(to_numpy(self._post.precision()))
            arrays["g"] = to_numpy(self._post.g)
        return state_io.pack(type(self).__name__, header, arrays)

    @classmethod
    def from_state_bytes(cls, blob: bytes) -> StreamingSGP:
        """The model that wrote ``blob`` with :meth:`state_bytes`, exactly."""
        head, arrays = state_io.unpack(blob, cls.__name__)
        options = StreamingSGPOptions.from_dict(head["options"])
        gp = cls(options, inducing_points=arrays.get("fixed_z"), **state_io.restore_keywords(head))
        gp._n_seen, gp._n_updates = int(head["n_seen"]), int(head["n_updates"])
        if head["origin"] is not None:
            gp._origin = np.asarray(head["origin"], dtype=np.float64)
        if "z" in arrays:
            m = arrays["z"].shape[0]
            gp._post = Posterior(
                to_tensor(arrays["z"]),
                to_tensor(state_io.unpack_lower(arrays["L_K"], m)),
                to_tensor(state_io.unpack_lower(arrays["L_D"], m)),
                to_tensor(arrays["g"]),
                float(head["k_jitter"]),
                symmetric_from_lower(to_tensor(state_io.unpack_lower(arrays["D"], m))),
            )
        return gp


def to_tensor_index(idx: npt.NDArray[np.int64]) -> torch.Tensor:
    """Indices for tensor fancy indexing."""
    return torch.as_tensor(idx, dtype=torch.long)
