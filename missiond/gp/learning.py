"""Learning to convergence: L-BFGS (scipy) or Adam with a plateau stop, capped in steps and seconds.

Both minimise ``-objective() / scale`` over the raw parameters (``scale`` = the batch size, so the
tolerances mean the same at 50 or 10,000 samples) and stop at the first of:

- ``"converged"``: the relative change of the bound per step is below ``convergence_rtol`` (Adam: for
  :data:`PLATEAU_STEPS` steps in a row), or the largest gradient component below ``gradient_tol``;
- ``"max_steps"``: ``steps_per_update`` steps (iterations for L-BFGS);
- ``"max_seconds"``: ``max_learning_s`` wall seconds; the best point evaluated so far is kept;
- ``"max_evaluations"``: the evaluation cap of :func:`evaluation_budget` (a replay's stand-in for the
  time stop: at the same evaluation it takes the same path, so it stops at the same point);
- ``"non_finite"``: the bound, its gradient or a factorisation failed; the last finite point is kept and
  a :class:`LearningWarning` is raised.
"""

from __future__ import annotations

import contextlib
import contextvars
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import scipy.optimize
import torch

from missiond.gp.linalg import FactorisationError
from missiond.gp.options import LearningOptions

StopReason = Literal["converged", "max_steps", "max_seconds", "max_evaluations", "non_finite", "off"]

PLATEAU_STEPS = 5
"""Adam's steps in a row with a relative change below the tolerance before it counts as converged."""


class LearningWarning(RuntimeWarning):
    """Hyperparameter learning stopped early because the objective or its gradient was not finite."""


@dataclass(frozen=True)
class LearningResult:
    """How one learning run ended: steps taken, why it stopped, wall seconds, objective evaluations.

    ``evaluations`` counts the objective evaluations that ran (a time stop is taken before the next one
    would start), so a run stopped by time at ``evaluations`` = k is repeated exactly by the same run
    under ``evaluation_budget([k])``.
    """

    steps: int
    stop_reason: StopReason
    seconds: float
    evaluations: int = 0


NOT_LEARNED = LearningResult(0, "off", 0.0)


# The caps travel in a contextvar, not in the options or the Regressor protocol: they are a replay's
# instruction for one update only (one figure per learning run, as the mission recorded it), every
# regressor reaches `maximise` through its own update code (StreamingSGP's warm-up makes two runs in one
# update), and the options are written into the model's state (a cap there would change its bytes).
# The same context records every run's result, so the worker reports exactly the runs a cap applies to.
@dataclass
class _Budget:
    caps: list[int | None]
    runs: list[LearningResult]


_BUDGET: contextvars.ContextVar[_Budget | None] = contextvars.ContextVar(
    "missiond_evaluation_budget", default=None
)


@contextlib.contextmanager
def evaluation_budget(caps: Sequence[int | None] = ()) -> Iterator[list[LearningResult]]:
    """Cap the learning runs started inside, and record them: the i-th stops after ``caps[i]`` evaluations.

    ``None`` (or a run past the end of ``caps``) is not capped by evaluations. The stop takes the time
    stop's path (the best point kept) and is reported as ``"max_evaluations"``. The list yielded gets
    every run's :class:`LearningResult`, in order (``with evaluation_budget() as runs:`` only records).
    """
    budget = _Budget(list(caps), [])
    token = _BUDGET.set(budget)
    try:
        yield budget.runs
    finally:
        _BUDGET.reset(token)


def _next_cap() -> int | None:
    budget = _BUDGET.get()
    return budget.caps.pop(0) if budget is not None and budget.caps else None


def _record(result: LearningResult) -> LearningResult:
    budget = _BUDGET.get()
    if budget is not None:
        budget.runs.append(result)
    return result


class _StopError(Exception):
    def __init__(self, reason: StopReason) -> None:
        super().__init__(reason)
        self.reason = reason


class _Tracker:
    """Evaluates loss and gradient at a point, keeps the best finite point, enforces the caps."""

    def __init__(
        self,
        objective: Callable[[], torch.Tensor],
        params: list[torch.Tensor],
        scale: float,
        deadline: float,
        max_evaluations: int | None = None,
    ) -> None:
        self.objective, self.params, self.scale, self.deadline = objective, params, scale, deadline
        self.max_evaluations = max_evaluations
        self.evaluations = 0
        self.best_loss = float("inf")
        self.best = [p.detach().clone() for p in params]

    def evaluate(self) -> float:
        """-objective / scale at the current parameters, with the gradients filled in."""
        if self.max_evaluations is not None and self.evaluations >= self.max_evaluations:
            raise _StopError("max_evaluations")
        if time.perf_counter() > self.deadline:
            raise _StopError("max_seconds")
        self.evaluations += 1  # counted once it runs: a stop inside it (non-finite) is not a time stop
        for p in self.params:
            p.grad = None
        try:
            loss = -self.objective() / self.scale
        except FactorisationError as exc:
            raise _StopError("non_finite") from exc
        if not bool(torch.isfinite(loss)):
            raise _StopError("non_finite")
        loss.backward()  # type: ignore[no-untyped-call]
        if not all(p.grad is not None and bool(torch.isfinite(p.grad).all()) for p in self.params):
            raise _StopError("non_finite")
        value = float(loss.detach())
        if value < self.best_loss:
            self.best_loss = value
            self.best = [p.detach().clone() for p in self.params]
        return value

    def restore_best(self) -> None:
        """Put the best finite point back into the parameters."""
        with torch.no_grad():
            for p, v in zip(self.params, self.best, strict=True):
                p.copy_(v)


def maximise(
    objective: Callable[[], torch.Tensor],
    params: list[torch.Tensor],
    options: LearningOptions,
    scale: float = 1.0,
    optimizer: str | None = None,
) -> LearningResult:
    """Maximise ``objective()`` over ``params`` (in place) under the stopping rule of ``options``."""
    t0 = time.perf_counter()
    cap = _next_cap()  # every call takes its place in the budget, learning or not
    if options.steps_per_update == 0:
        return _record(NOT_LEARNED)
    limit = options.max_learning_s
    deadline = float("inf") if limit is None else t0 + limit
    tracker = _Tracker(objective, params, scale, deadline, cap)
    run = _lbfgs if (optimizer or options.optimizer) == "lbfgs" else _adam
    steps, reason = run(tracker, options)
    tracker.restore_best()
    if reason == "non_finite":
        warnings.warn(
            "hyperparameter learning stopped early: non-finite bound or gradient", LearningWarning, 2
        )
    return _record(LearningResult(steps, reason, time.perf_counter() - t0, tracker.evaluations))


def _adam(tracker: _Tracker, o: LearningOptions) -> tuple[int, StopReason]:
    opt = torch.optim.Adam(tracker.params, lr=o.learning_rate)
    previous, flat = float("nan"), 0
    for step in range(o.steps_per_update):
        try:
            value = tracker.evaluate()
        except _StopError as stop:
            return step, stop.reason
        grad = max(float(p.grad.abs().max()) for p in tracker.params if p.grad is not None)
        flat = flat + 1 if abs(previous - value) <= o.convergence_rtol * max(abs(value), 1.0) else 0
        if flat >= PLATEAU_STEPS or grad <= o.gradient_tol:
            return step, "converged"
        previous = value
        opt.step()
    return o.steps_per_update, "max_steps"


def _lbfgs(tracker: _Tracker, o: LearningOptions) -> tuple[int, StopReason]:
    shapes = [p.shape for p in tracker.params]
    sizes = [p.numel() for p in tracker.params]

    def assign(theta: np.ndarray[Any, Any]) -> None:
        with torch.no_grad():
            for p, chunk, shape in zip(
                tracker.params, np.split(theta, np.cumsum(sizes)[:-1]), shapes, strict=True
            ):
                p.copy_(torch.as_tensor(chunk, dtype=p.dtype).reshape(shape))

    def fun(theta: np.ndarray[Any, Any]) -> tuple[float, np.ndarray[Any, Any]]:
        assign(theta)
        value = tracker.evaluate()
        grad = torch.cat([p.grad.reshape(-1) for p in tracker.params if p.grad is not None])
        return value, grad.detach().numpy().astype(np.float64)

    iterations = [0]

    def count(_: np.ndarray[Any, Any]) -> None:
        iterations[0] += 1

    theta0 = torch.cat([p.detach().reshape(-1) for p in tracker.params]).numpy().astype(np.float64)
    try:
        result = scipy.optimize.minimize(
            fun, theta0, jac=True, method="L-BFGS-B", callback=count,
            options={"maxiter": o.steps_per_update, "ftol": o.convergence_rtol, "gtol": o.gradient_tol},
        )  # fmt: skip
    except _StopError as stop:
        return iterations[0], stop.reason
    reason: StopReason = "max_steps" if result.nit >= o.steps_per_update else "converged"
    if not result.success and result.nit < o.steps_per_update:
        reason = "converged"  # ABNORMAL line search: no further progress possible from here
    return int(result.nit), reason
