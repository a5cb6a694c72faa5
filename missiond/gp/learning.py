"""Gradient steps on a bound: Adam or L-BFGS, warm started, stopping at the first non-finite value."""

from __future__ import annotations

import warnings
from collections.abc import Callable

import torch

from missiond.gp.linalg import FactorisationError
from missiond.gp.options import Optimizer


class LearningWarning(RuntimeWarning):
    """Hyperparameter learning stopped early because the objective or its gradient was not finite."""


def maximise(
    objective: Callable[[], torch.Tensor],
    params: list[torch.Tensor],
    steps: int,
    learning_rate: float,
    optimizer: Optimizer,
    scale: float = 1.0,
) -> int:
    """Take up to ``steps`` ascent steps on ``objective() / scale`` over ``params`` (in place).

    On a non-finite value or gradient, or a failed factorisation, the parameters go back to their last
    finite point, a :class:`LearningWarning` is raised and the number of completed steps is returned.
    """
    if steps == 0:
        return 0
    last = [p.detach().clone() for p in params]

    def restore(reason: str) -> None:
        with torch.no_grad():
            for p, v in zip(params, last, strict=True):
                p.copy_(v)
        warnings.warn(f"hyperparameter learning stopped early: {reason}", LearningWarning, stacklevel=3)

    if optimizer == "lbfgs":
        return _lbfgs(objective, params, steps, learning_rate, scale, last, restore)
    opt = torch.optim.Adam(params, lr=learning_rate)
    for step in range(steps):
        opt.zero_grad(set_to_none=True)
        try:
            loss = -objective() / scale
        except FactorisationError as exc:
            restore(str(exc))
            return step
        if not bool(torch.isfinite(loss)):
            restore("non-finite bound")
            return step
        loss.backward()  # type: ignore[no-untyped-call]
        if not all(p.grad is not None and bool(torch.isfinite(p.grad).all()) for p in params):
            restore("non-finite gradient")
            return step
        for p, v in zip(params, last, strict=True):
            v.copy_(p.detach())
        opt.step()
    return steps


class _NonFiniteError(Exception):
    pass


def _lbfgs(
    objective: Callable[[], torch.Tensor],
    params: list[torch.Tensor],
    steps: int,
    learning_rate: float,
    scale: float,
    last: list[torch.Tensor],
    restore: Callable[[str], None],
) -> int:
    opt = torch.optim.LBFGS(params, lr=1.0, max_iter=steps, line_search_fn="strong_wolfe")
    del learning_rate  # L-BFGS with a line search takes unit steps

    def closure() -> torch.Tensor:
        opt.zero_grad(set_to_none=True)
        try:
            loss = -objective() / scale
        except FactorisationError as exc:
            raise _NonFiniteError(str(exc)) from exc
        if not bool(torch.isfinite(loss)):
            raise _NonFiniteError("non-finite bound")
        loss.backward()  # type: ignore[no-untyped-call]
        return loss

    try:
        opt.step(closure)  # type: ignore[no-untyped-call]
    except _NonFiniteError as exc:
        restore(str(exc))
        return 0
    state = opt.state[opt._params[0]]
    return int(state.get("n_iter", steps))
