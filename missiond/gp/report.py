"""What one ``update`` did: sizes, effort, the bound and the numerical health."""

from __future__ import annotations

from dataclasses import dataclass

from missiond.gp.hyperparameters import Hyperparameters


@dataclass(frozen=True)
class UpdateReport:
    """Figures from one ``update(x, y)``.

    ``bound`` is the objective at the final hyperparameters (the online bound for StreamingSGP, the
    collapsed bound for SGPR, the log marginal likelihood for ExactGP, the minibatch ELBO estimate for
    SVGP), in nats; ``None`` when it was not computed. ``jitter`` is the largest absolute diagonal jitter
    any factorisation of this update needed. ``inducing_stop_reason`` is one of ``"target"`` (m reached),
    ``"tolerance"`` (residual variance fell below the tolerance), ``"floor"`` (pivoted Cholesky found no
    further independent point: stopped early), ``"fixed"`` (inducing inputs given) or ``"none"``.
    """

    n_batch: int
    n_seen: int
    m_inducing: int
    steps: int
    seconds: float
    bound: float | None
    inducing_stopped_early: bool
    inducing_stop_reason: str
    jitter: float
    hyperparameters: Hyperparameters
    path: str = "general"
