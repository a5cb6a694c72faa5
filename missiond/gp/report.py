"""What one ``update`` did: sizes, effort, how learning ended, the bound and the numerical health."""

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

    ``steps`` learning steps took ``learning_seconds`` and ended with ``learning_stop_reason``:
    ``"converged"``, ``"max_steps"``, ``"max_seconds"`` (cut by ``budget_s``, the options'
    ``max_learning_s``), ``"max_evaluations"`` (cut by a replay's ``evaluation_budget``),
    ``"non_finite"`` or ``"off"`` (no learning in this update), after ``learning_evaluations`` objective
    evaluations (of the run whose result was kept: a warm-up update makes two runs; a caller that needs
    every run's figures records them with ``missiond.gp.learning.evaluation_budget``).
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
    learning_stop_reason: str = "off"
    learning_seconds: float = 0.0
    budget_s: float | None = None
    learning_evaluations: int = 0

    @property
    def over_budget(self) -> bool:
        """True when the update did not fit its budget: learning was cut, or the whole update overran."""
        if self.budget_s is None:
            return False
        return self.learning_stop_reason == "max_seconds" or self.seconds > self.budget_s
