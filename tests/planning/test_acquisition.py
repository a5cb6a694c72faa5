"""x* = argmax H: found near the true maximiser, and always collision-free."""

from __future__ import annotations

import math

import numpy as np
import pytest

from missiond.planning import Workspace
from missiond.planning.acquisition import AcquisitionOptions, maximise_entropy
from tests.planning.beliefs import BumpBelief


@pytest.mark.parametrize("method", ["grid", "lbfgsb"])
def test_x_star_finds_the_variance_peak(synthetic_ws: Workspace, method: str) -> None:
    """Candidate search plus local refinement lands within 0.5 m of the peak of a 6 m bump."""
    belief = BumpBelief((72.3, 28.9), width_m=6.0)
    result = maximise_entropy(
        synthetic_ws,
        belief,
        np.random.default_rng(0),
        AcquisitionOptions(method=method),  # type: ignore[arg-type]
    )
    assert np.linalg.norm(result.x_star - belief.centre) < 0.5
    assert result.entropy_nats == pytest.approx(0.5 * np.log(2 * np.pi * math.e * 1.01), abs=1e-2)


def test_x_star_is_free_when_the_peak_is_under_an_obstacle(synthetic_ws: Workspace) -> None:
    """A peak inside an obstacle gives an x* on the free side of its margin, near the peak."""
    belief = BumpBelief((70.0, 56.0), width_m=8.0)  # centre of the rectangular obstacle
    result = maximise_entropy(synthetic_ws, belief, np.random.default_rng(1), AcquisitionOptions())
    assert synthetic_ws.is_free(result.x_star)
    assert np.linalg.norm(result.x_star - belief.centre) < 12.0


def test_acquisition_batches_its_predicts(synthetic_ws: Workspace) -> None:
    """The grid method costs 1 + refine_iterations predict calls, whatever the number of starts."""
    belief = BumpBelief((50.0, 50.0))
    maximise_entropy(synthetic_ws, belief, np.random.default_rng(2), AcquisitionOptions(n_starts=16))
    assert belief.calls == 1 + AcquisitionOptions().refine_iterations
