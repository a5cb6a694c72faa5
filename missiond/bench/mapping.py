"""The benchmark's map: a `missiond.gp` regressor fed in batches, timed, and scored against the truth.

`BenchMapper` calls the regressor's `update`, the same call the mission's GP worker makes, but in the
benchmark's own process and in lockstep, so a run is deterministic: learning is capped by steps only
(no wall-clock cap, which would make the result depend on the machine's load).

ExactGP cannot relearn every 10 s at thousands of samples here (O(n^3) per learning step, 143 s per
update at 10,000 samples), so it runs with a stated reduction (`ExactReduction`): its posterior takes
every batch up to `absorb_every_batch_until_n` samples and then only when the count has doubled (the
batches in between wait, and the map planned on is older); its hyperparameters are relearned every
batch up to `learn_every_batch_until_n` samples, then at doubling counts up to `learn_until_n`, then
kept. So that it learns about as much as the models it is compared with, a relearning after k
batches without one may take k times the configured steps (at most `max_steps`, never fewer than
the configured cap; L-BFGS stops earlier at convergence).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from missiond.bench.grid import ExactReduction
from missiond.field.types import ScalarField, grid_points
from missiond.gp.options import LearningOptions
from missiond.gp.protocol import Regressor
from missiond.planning import Workspace

FloatArray = NDArray[np.float64]

EVAL_GRID = 100
"""The paper scores every map on a 100 x 100 grid."""


@dataclass(frozen=True)
class UpdateTiming:
    """One `update`: samples seen after it, inducing points, CPU seconds, learning steps."""

    n_seen: int
    m_inducing: int
    seconds: float
    steps: int


@dataclass
class BenchMapper:
    """A regressor, the samples waiting for it, and what its updates cost."""

    name: str
    regressor: Regressor
    reduction: ExactReduction | None = None
    pending_x: list[tuple[float, float]] = field(default_factory=list)
    pending_y: list[float] = field(default_factory=list)
    n_seen: int = 0
    n_at_last_update: int = 0
    updates: list[UpdateTiming] = field(default_factory=list)
    failures: int = 0
    gp_seconds: float = 0.0
    batches_unlearned: int = 0
    n_at_last_learn: int = 0

    def add(self, x_m: float, y_m: float, value: float) -> None:
        """Queue one sample for the next batch."""
        self.pending_x.append((x_m, y_m))
        self.pending_y.append(value)

    @property
    def ready(self) -> bool:
        """True once the model has learned at least one batch (it can be planned on)."""
        return self.n_seen > 0

    def update(self, final: bool = False) -> bool:
        """Learn the waiting batch if the schedule says so (always when `final`); True if the map changed."""
        if not self.pending_y:
            return False
        total = self.n_seen + len(self.pending_y)
        if not (final or self._absorb_due(total)):
            return False
        x = np.asarray(self.pending_x, dtype=np.float64)
        y = np.asarray(self.pending_y, dtype=np.float64)
        learn = self._learn_due(total)
        t0 = time.process_time()
        try:
            with self._steps_for_waiting_batches(learn):
                report = self.regressor.update(x, y, learn=None if learn else False)
            self.regressor.predict(x[:1])  # ExactGP factorises lazily: that cost belongs to the update
        except ValueError:
            self.failures += 1  # the model is unchanged; the batch is kept for the next try
            return False
        seconds = time.process_time() - t0
        self.batches_unlearned = 0 if learn else self.batches_unlearned + 1
        if learn:
            self.n_at_last_learn = report.n_seen
        self.gp_seconds += seconds
        self.n_seen = report.n_seen
        self.n_at_last_update = report.n_seen
        self.pending_x.clear()
        self.pending_y.clear()
        self.updates.append(UpdateTiming(report.n_seen, report.m_inducing, seconds, report.steps))
        return True

    def _absorb_due(self, total: int) -> bool:
        r = self.reduction
        if r is None or total <= r.absorb_every_batch_until_n:
            return True
        return total >= 2 * max(self.n_at_last_update, 1)

    def _learn_due(self, total: int) -> bool:
        r = self.reduction
        if r is None:
            return True
        if total <= r.learn_every_batch_until_n:
            return True
        return total <= r.learn_until_n and total >= 2 * max(self.n_at_last_learn, 1)

    @contextlib.contextmanager
    def _steps_for_waiting_batches(self, learn: bool) -> Iterator[None]:
        """With the reduction, a relearning after k batches takes k times the steps (capped)."""
        r, model = self.reduction, self.regressor
        options = getattr(model, "options", None)
        if r is None or not learn or self.batches_unlearned == 0 or not isinstance(options, LearningOptions):
            yield
            return
        # never fewer than the configured cap: L-BFGS stops at convergence anyway
        steps = max(
            options.steps_per_update,
            min(r.max_steps, options.steps_per_update * (1 + self.batches_unlearned)),
        )
        model.options = dataclasses.replace(options, steps_per_update=steps)  # type: ignore[attr-defined]
        try:
            yield
        finally:
            model.options = options  # type: ignore[attr-defined]

    @property
    def inducing(self) -> int:
        """Inducing points of the latest update (n for ExactGP)."""
        return self.updates[-1].m_inducing if self.updates else 0

    def timed_predict(self, xs: FloatArray) -> tuple[FloatArray, FloatArray, float]:
        """Mean, variance and the wall seconds the prediction took (ExactGP factorises lazily here)."""
        t0 = time.perf_counter()
        mean, var = self.regressor.predict(xs)
        seconds = time.perf_counter() - t0
        return np.asarray(mean, np.float64), np.asarray(var, np.float64), seconds


@dataclass(frozen=True)
class Score:
    """A map's RMSE and mean entropy over the water cells of the evaluation grid."""

    rmse: float
    mean_entropy: float


class Evaluator:
    """The true field on a 100 x 100 grid over the field's bounds; only free water cells count."""

    def __init__(self, field_: ScalarField, workspace: Workspace, cells: int = EVAL_GRID) -> None:
        self.gx, self.gy, points = grid_points(field_.bounds_m, cells, cells)
        truth = np.asarray(field_.sample(points), dtype=np.float64)
        self.water = np.isfinite(truth) & workspace.points_free(points)
        self.points = points[self.water]
        self.truth = truth[self.water]
        self.shape = (cells, cells)

    def score(self, mean: FloatArray, var: FloatArray) -> Score:
        """RMSE against the truth and mean differential entropy 1/2 log(2 pi e var), in nats."""
        rmse = float(np.sqrt(np.mean((mean - self.truth) ** 2)))
        entropy = 0.5 * np.log(2.0 * math.pi * math.e * np.maximum(var, 1e-300))
        return Score(rmse, float(np.mean(entropy)))

    def constant_rmse(self, value: float) -> float:
        """The RMSE of a map that says `value` everywhere: sqrt(sd^2 + (field's mean - value)^2)."""
        return float(np.sqrt(np.mean((self.truth - value) ** 2)))

    def constants_along_track(self, field_: ScalarField, track: FloatArray, t_s: list[float]) -> list[float]:
        """At each checkpoint t, the RMSE of the constant at the field's mean along the track flown by t.

        One fix a second, fix i at i s: the samples' mean without their noise. A map that knows nothing
        but what the boat measured says that constant everywhere. NaN before the first fix.
        """
        values = np.asarray(field_.sample(track), dtype=np.float64) if track.size else np.empty(0)
        finite = np.isfinite(values)
        out = []
        for t in t_s:
            flown = math.floor(t) + 1
            seen = values[:flown][finite[:flown]]
            out.append(self.constant_rmse(float(seen.mean())) if seen.size else math.nan)
        return out

    def as_grid(self, values: FloatArray) -> NDArray[np.float32]:
        """Values on the water cells as a full grid (NaN elsewhere), rows south to north."""
        grid = np.full(self.water.shape, np.nan, dtype=np.float32)
        grid[self.water] = values
        return grid.reshape(self.shape)

    def truth_grid(self) -> NDArray[np.float32]:
        """The true field on the grid (NaN off water)."""
        return self.as_grid(self.truth)
