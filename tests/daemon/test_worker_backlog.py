"""The GP worker's backlog: learned in updates of at most `MAX_UPDATE_SAMPLES` samples, one reply each."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from missiond.gp import ExactGP
from missiond.mission.worker import MAX_UPDATE_SAMPLES, backlog, learn_backlog


def _part(seed: int, n: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, 100.0, (n, 2))
    return x, np.sin(x[:, 0] / 15.0)


def test_a_long_backlog_is_learned_in_updates_of_bounded_size() -> None:
    """40 + 25 + 60 samples with a cap of 70: 1-2 in one update, 3 in the next; a batch over the cap
    is learned alone, never split; the default cap is what the worker uses."""
    waiting = {1: _part(1, 40), 2: _part(2, 25), 3: _part(3, 60), 4: _part(4, 90), 6: _part(6, 5)}
    assert backlog(waiting, 1, 70) == [1, 2]
    assert backlog(waiting, 1) == [1, 2, 3, 4]  # 215 samples: under the default cap
    model = ExactGP(learn_hyperparameters=False)
    first = learn_backlog(model, waiting, 1, 70)
    assert first is not None
    assert (first.ok, first.merged_ids, first.n_batch) == (True, [1, 2], 65)
    second = learn_backlog(model, waiting, 3, 70)
    assert second is not None
    assert (second.merged_ids, second.n_batch) == ([3], 60)
    third = learn_backlog(model, waiting, 4, 70)
    assert third is not None
    assert (third.merged_ids, third.n_batch) == ([4], 90)  # over the cap alone: learned whole
    assert learn_backlog(model, waiting, 5, 70) is None  # 6 came early: it waits for 5
    assert list(waiting) == [6]
    assert MAX_UPDATE_SAMPLES >= 1000
