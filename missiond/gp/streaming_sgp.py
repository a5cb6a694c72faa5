"""Streaming sparse GP regression (Bui, Nguyen and Turner, NeurIPS 2017), collapsed VFE bound."""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from missiond.gp import state as state_io
from missiond.gp._base import (
    BatchStart,
    MeanShift,
    RegressorBase,
    extent_m,
    inducing_target,
    initial_hyperparameters,
    numpy_kernel,
    prior_prediction,
    value_range,
)
from missiond.gp._types import FloatArray, to_numpy, to_tensor
from missiond.gp.attentive import kernel_for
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
from missiond.gp.hyperparameters import Hyperparameters, RawHyperparameters, lengthscale_log_prior, tensors
from missiond.gp.inducing import InducingSelection, extend_inducing, pivoted_cholesky
from missiond.gp.learning import NOT_LEARNED, maximise
from missiond.gp.linalg import FactorisationError, tri_solve_t
from missiond.gp.options import StreamingSGPOptions
from missiond.gp.report import UpdateReport
from missiond.gp.validation import check_points


class StreamingSGP(RegressorBase):
    r"""Streaming sparse GP: each batch is seen once, then forgotten; the map is q(u) at inducing inputs.

    After batch t the model keeps only Z_a, q(u_a) = N(m_a, S_a) and K'_aa (at the hyperparameters
    learned on batch t), in factored form (:class:`~missiond.gp.bound.Posterior`): O(m^2) memory. On
    batch t+1 (x, y) it

    1. picks Z_b by pivoted Cholesky over Z_a ∪ x at the current hyperparameters (Z_a pivoted first;
       m = ceil(ratio * n_seen) capped by ``max_inducing``, or the tolerance mode);
    2. if learning, runs the optimiser on the online bound to convergence (capped in steps and seconds)

       .. math:: \mathcal F = \mathbb E_q[\log p(y|f)] - \mathrm{KL}[q(u_b)\|p(u_b)]
                 + \mathrm{KL}[q(u_a)\|p(u_a)] - \mathrm{KL}[q(u_a)\|q'(u_a)]

       in its collapsed form (:func:`~missiond.gp.bound.online_bound`), warm started; the old summary is
       the one taken after batch t and stays frozen during these steps, so no batch is counted twice;
    3. takes the new summary (Z_b, q(u_b), K'_bb) at the learned hyperparameters, and the constant prior
       mean's generalised least-squares step (below).

    With fixed hyperparameters and fixed Z this is exact: k batches give the batch SGPR posterior.

    Prior mean: constant, starting at the first batch's mean (or the given ``hyperparameters.mean``).
    With ``learn_mean`` the model also carries the summary's derivative in the mean (``b``, with
    :math:`\eta(\delta) = \eta - \delta b`, and the sums :math:`\sum (y - \mu)/s^2`, :math:`\sum 1/s^2`
    over every sample seen), which keeps the old summary exact under a shift δ of the mean: the bound is
    then quadratic in δ and each learning update takes its maximiser, the GLS estimate over all the
    data (:class:`~missiond.gp._base.MeanShift`). With fixed kernel hyperparameters and fixed Z this is
    batch SGPR's mean exactly; with ``mean_within_data`` both keep it within the values seen
    (:meth:`~missiond.gp._base.MeanShift.within`). ``predict`` returns the latent mean and variance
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
    ) -> None:
        self.options: StreamingSGPOptions = options or StreamingSGPOptions()
        # StreamingSGP draws no random numbers; the seed is kept for a uniform interface
        self._init_base(self.options, hyperparameters, learn_hyperparameters, seed, inducing_points)
        self._post: Posterior | None = None
        self._mean_dir: torch.Tensor | None = None  # b: the old summary's eta moves by -delta * b
        self._mean_r = 0.0  # sum over every sample seen of (y - mean) / s2 (s2 of its batch)
        self._mean_q = 0.0  # sum of 1 / s2
        self._n_seen = 0
        self._n_updates = 0
        # sum over every sample seen of the noise variance its batch learned (see _noise_variance)
        self._noise_var_sum = 0.0
        # the samples kept raw while warming up (see StreamingSGPOptions.warmup_samples)
        self._warm_x: FloatArray | None = None
        self._warm_y: FloatArray | None = None
        # the bounding box (min row, max row) of every sample seen: the extent the lengthscale cap reads
        self._box: FloatArray | None = None
        self._y_range: tuple[float, float] | None = None  # (min, max) of every value seen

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
        start = self._start(x, y, learn)
        if self._warming_up():
            return self._warmup_update(start)
        return self._stream_update(start)

    def _warming_up(self) -> bool:
        """True while every update so far refitted the raw samples and there are fewer than the warm-up."""
        o = self.options
        if not self.learn_hyperparameters or o.warmup_samples == 0 or o.steps_per_update == 0:
            return False
        return self._n_seen < o.warmup_samples and (self._n_seen == 0 or self._warm_x is not None)

    def _warmup_update(self, start: BatchStart) -> UpdateReport:
        """Refit on every sample so far from the last and from fresh hyperparameters; keep the best bound."""
        xs, ys = start.x, start.y
        if self._warm_x is not None and self._warm_y is not None:
            xs, ys = np.concatenate([self._warm_x, xs]), np.concatenate([self._warm_y, ys])
        starts = [] if self._hyper is None else [self._hyper]
        if start.learn or not starts:
            fresh = initial_hyperparameters(ys, self.options, self.seed)
            if self._hyper is not None and not self.options.learn_mean:  # a fixed mean stays fixed
                fresh = dataclasses.replace(fresh, mean=self._hyper.mean)
            starts.append(fresh)
        o = self.options
        if o.max_learning_s is not None:  # the two fits share one update's learning budget
            o = dataclasses.replace(o, max_learning_s=o.max_learning_s / len(starts))
        best: tuple[StreamingSGP, UpdateReport] | None = None
        for h0 in starts:
            fit = StreamingSGP(o, hyperparameters=h0, inducing_points=self._fixed_z, seed=self.seed)
            rep = fit._stream_update(fit._start(xs, ys, start.learn))
            if best is None or self._map_value(rep) > self._map_value(best[1]):
                best = (fit, rep)
        assert best is not None
        fit, rep = best
        self._post, self._hyper, self._origin = fit._post, fit._hyper, fit._origin
        self._mean_dir, self._mean_r, self._mean_q = fit._mean_dir, fit._mean_r, fit._mean_q
        self._n_seen, self._noise_var_sum, self._box = fit._n_seen, fit._noise_var_sum, fit._box
        self._y_range = fit._y_range
        self._n_updates += 1
        keep = self._n_seen < self.options.warmup_samples
        self._warm_x, self._warm_y = (xs, ys) if keep else (None, None)
        return dataclasses.replace(
            rep, n_batch=start.x.shape[0], seconds=time.perf_counter() - start.t0, path="warmup"
        )

    def _map_value(self, rep: UpdateReport) -> float:
        """What learning maximises, at the update's result: the bound plus the lengthscale prior."""
        if rep.bound is None:
            return -math.inf
        o = self.options
        ls = torch.tensor(rep.hyperparameters.lengthscale_m, dtype=torch.float64)
        return rep.bound + float(lengthscale_log_prior(ls, o.initial_lengthscale_m, o.lengthscale_prior_sd))

    def _stream_update(self, start: BatchStart) -> UpdateReport:
        """One streaming step of the batch in ``start`` (the class docstring's three steps)."""
        o = self.options
        h, origin = start.hyper, start.origin
        n_seen = self._n_seen + start.x.shape[0]
        X, Y = to_tensor(start.x - origin), to_tensor(start.y - h.mean)
        sel = self._select(start.x - origin, h, n_seen)
        old = None
        if self._post is not None:
            with_M = start.learn or not sel.kept_prefix
            old = OldSummary.of(self._post, with_M=with_M, mean_direction=self._mean_dir)
        z_b = self._inducing_tensor(sel, X, origin)
        box = np.stack([start.x.min(axis=0), start.x.max(axis=0)])
        if self._box is not None:
            box = np.stack([np.minimum(box[0], self._box[0]), np.maximum(box[1], self._box[1])])
        learned = NOT_LEARNED
        if start.learn and o.steps_per_update > 0:
            raw = RawHyperparameters(h, o.bounds(extent_m(box)))

            def objective() -> torch.Tensor:
                ls, os, sd, kern = raw.lengthscale(), raw.outputscale(), raw.noise_sd(), raw.kernel(o.kernel)
                prior = raw.log_prior(o.initial_lengthscale_m, o.lengthscale_prior_sd)
                if (
                    old is not None and sel.kept_prefix and o.fast_gradient
                ):  # same value, hand-written gradient
                    return prefix_bound_value(X, Y, z_b, ls, os, sd, old, o.jitter_policy(), kern) + prior
                prefix = old is not None and sel.kept_prefix
                bound = online_bound(X, Y, z_b, ls, os, sd, old, o.jitter_policy(), prefix, kern).value
                return bound + prior

            learned = maximise(objective, raw.parameters(), o, X.shape[0])
            h = raw.value()
        res, path = self._posterior(X, Y, z_b, h, old, sel)
        post, value = res.post, float(res.value)
        if not (torch.isfinite(torch.diagonal(post.L_D)).all() and torch.isfinite(post.g).all()):
            raise FactorisationError("posterior update produced non-finite factors; model left unchanged")
        mean_state = None
        y_range = value_range(start.y, self._y_range)
        if res.g_mean is not None:
            s2 = h.noise_sd**2
            r, q = self._mean_r + float(Y.sum()) / s2, self._mean_q + Y.shape[0] / s2
            g1 = res.g_mean
            shift = MeanShift(r - float(post.g @ g1), q - float(g1 @ g1))
            delta = shift.within(h.mean, y_range if o.mean_within_data else None) if start.learn else 0.0
            post = dataclasses.replace(post, g=post.g - delta * g1)
            value += shift.gain_at(delta)
            h = dataclasses.replace(h, mean=h.mean + delta)
            mean_state = (tri_solve_t(post.L_K, post.L_D @ g1), r - delta * q, q)
        # commit: nothing above touched self
        self._post = Posterior(  # contiguous copies: a restored model must compute with the same layout
            post.z.detach().contiguous(), post.L_K.detach().contiguous(), post.L_D.detach().contiguous(),
            post.g.detach().contiguous(), post.k_jitter, symmetric_from_lower(post.precision().detach()),
        )  # fmt: skip
        if mean_state is not None:
            self._mean_dir = mean_state[0].detach().contiguous()
            self._mean_r, self._mean_q = mean_state[1], mean_state[2]
        self._hyper, self._origin, self._box, self._y_range = h, origin, box, y_range
        self._n_seen = n_seen
        self._noise_var_sum += start.x.shape[0] * h.noise_sd**2
        self._n_updates += 1
        return self._report(
            start, n_seen=n_seen, m_inducing=int(post.z.shape[0]), bound=value, jitter=res.jitter,
            path=path, learned=learned, inducing_stopped_early=sel.stopped_early,
            inducing_stop_reason="fixed" if self._fixed_z is not None else sel.stop_reason,
        )  # fmt: skip

    def _select(self, xc: FloatArray, h: Hyperparameters, n_seen: int) -> InducingSelection:
        o = self.options
        if self._fixed_z is not None:
            m = self._fixed_z.shape[0]
            return InducingSelection(np.arange(m, dtype=np.int64), "target", 0.0, self._post is not None)
        kern = numpy_kernel(h, o.kernel)
        target = inducing_target(o.inducing_ratio, o.max_inducing, n_seen, o.inducing_tolerance)
        if self._post is None:
            variance = h.signal_variance
            return pivoted_cholesky(xc, kern, variance, target, o.inducing_tolerance, o.inducing_floor)
        return extend_inducing(
            to_numpy(self._post.z), to_numpy(self._post.L_K), xc, kern, h.signal_variance, target,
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
        o = self.options
        jit, kern, mean = o.jitter_policy(), kernel_for(o.kernel, h), o.learn_mean
        with torch.no_grad():
            if old is None:
                return online_bound(X, Y, z_b, ls, os, sd, None, jit, kernel=kern, with_mean=mean), "first"
            if sel.kept_prefix and h == self._hyper:
                p = old.post.z.shape[0]
                return extend_posterior(X, Y, z_b[p:], ls, os, sd, old, jit, kern, mean), "prefix"
            if old.M is None:
                old = OldSummary.of(old.post, with_M=True, mean_direction=old.mean_direction)
            return online_bound(X, Y, z_b, ls, os, sd, old, jit, sel.kept_prefix, kern, mean), "general"

    def _noise_variance(self) -> float:
        """The noise variance over every batch, weighted by its samples.

        The online bound learns the noise from the newest batch alone (the old data enter only through
        the summary): 50 samples, so its sd swings by 10-20 % from one batch to the next (0.036-0.061 m
        under a 0.05 m sounder on a Swan track), and the micro-scale variance, a small difference of
        two variances, would swing with it. The average over all batches is the exact GP's to 1-2 %.
        """
        assert self._hyper is not None
        if self._n_seen == 0:
            return self._hyper.noise_sd**2
        return self._noise_var_sum / self._n_seen

    # -- prediction -----------------------------------------------------------------------------
    def predict(self, xs: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Mean and variance of the field (no sensor noise) at ``xs`` (n, 2) metres, as float64 arrays."""
        if self._post is None or self._origin is None or self._hyper is None:
            return self._at_points(*prior_prediction(xs, self._hyper, type(self).__name__))
        pts = check_points(xs, "xs", allow_empty=True)
        ls, os, _ = tensors(self._hyper)
        with torch.no_grad():
            kern = kernel_for(self.options.kernel, self._hyper)
            mean, var = predict(self._post, to_tensor(pts - self._origin), ls, os, kernel=kern)
        return self._at_points(to_numpy(mean) + self._hyper.mean, to_numpy(var))

    # -- state ----------------------------------------------------------------------------------
    def state_bytes(self) -> bytes:
        """Everything needed to continue (options, hyperparameters, prior mean, counters, q(u)): O(m^2)."""
        header: dict[str, Any] = {
            **self._base_header(),
            "n_seen": self._n_seen,
            "n_updates": self._n_updates,
            "k_jitter": None if self._post is None else self._post.k_jitter,
            "mean_r": self._mean_r,
            "mean_q": self._mean_q,
            "noise_var_sum": self._noise_var_sum,
            "y_range": None if self._y_range is None else list(self._y_range),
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
        if self._mean_dir is not None:
            arrays["mean_dir"] = to_numpy(self._mean_dir)
        if self._warm_x is not None and self._warm_y is not None:
            arrays["warm_x"], arrays["warm_y"] = self._warm_x, self._warm_y
        if self._box is not None:
            arrays["box"] = self._box
        return state_io.pack(type(self).__name__, header, arrays)

    @classmethod
    def from_state_bytes(cls, blob: bytes) -> StreamingSGP:
        """The model that wrote ``blob`` with :meth:`state_bytes`, exactly."""
        head, arrays = state_io.unpack(blob, cls.__name__)
        options = StreamingSGPOptions.from_dict(head["options"])
        gp = cls(options, inducing_points=arrays.get("fixed_z"), **state_io.restore_keywords(head))
        gp._n_seen, gp._n_updates = int(head["n_seen"]), int(head["n_updates"])
        gp._mean_r, gp._mean_q = float(head["mean_r"]), float(head["mean_q"])
        if "noise_var_sum" in head:
            gp._noise_var_sum = float(head["noise_var_sum"])
        elif gp._hyper is not None:  # a state from before the estimate: the newest batch's for all
            gp._noise_var_sum = gp._n_seen * gp._hyper.noise_sd**2
        if head.get("y_range") is not None:
            gp._y_range = (float(head["y_range"][0]), float(head["y_range"][1]))
        if "mean_dir" in arrays:
            gp._mean_dir = to_tensor(arrays["mean_dir"])
        if "warm_x" in arrays:
            gp._warm_x, gp._warm_y = arrays["warm_x"], arrays["warm_y"]
        if "box" in arrays:
            gp._box = arrays["box"]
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
