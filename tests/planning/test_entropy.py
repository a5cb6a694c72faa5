"""Entropy of the posterior: closed form, batching, and refusal of broken beliefs."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from missiond.planning import PlanningError
from missiond.planning.entropy import (
    VAR_FLOOR,
    entropy_at,
    entropy_from_variance,
    length_weighted_mean,
    mean_entropy_along,
    resample_polyline,
    validated_variance,
)
from tests.planning.beliefs import BumpBelief, ConstantBelief, FailingBelief


def test_entropy_matches_closed_form() -> None:
    """H = 1/2 log(2 pi e var) element-wise, to round-off."""
    var = np.array([1e-4, 0.01, 1.0, 7.5])
    expected = [0.5 * math.log(2 * math.pi * math.e * v) for v in var]
    assert np.allclose(entropy_from_variance(var), expected, rtol=0, atol=1e-12)


def test_entropy_at_is_one_predict_per_chunk() -> None:
    """A batch of 10 000 points costs ceil(10 000 / chunk) predict calls, not 10 000."""
    belief = BumpBelief((0, 0))
    xs = np.random.default_rng(0).uniform(-50, 50, (10_000, 2))
    h = entropy_at(belief, xs, chunk=4096)
    assert h.shape == (10_000,)
    assert belief.calls == 3


def test_nan_variance_raises_planning_error() -> None:
    """A NaN in the belief's variance raises PlanningError saying the GP is broken."""
    with pytest.raises(PlanningError, match="NaN"):
        entropy_at(ConstantBelief(float("nan")), np.zeros((4, 2)))


def test_negative_variance_raises_but_round_off_is_floored() -> None:
    """A clearly negative variance raises; a -1e-12 round-off is floored to VAR_FLOOR."""
    with pytest.raises(PlanningError, match="negative"):
        validated_variance(np.array([0.1, -0.5]), 2)
    assert validated_variance(np.array([-1e-12, 0.0]), 2).tolist() == [VAR_FLOOR, VAR_FLOOR]


def test_wrong_length_and_failing_predict_raise_planning_error() -> None:
    """A variance array of the wrong size, or a predict that raises, become PlanningError."""
    with pytest.raises(PlanningError, match="3 variances for 2"):
        validated_variance(np.ones(3), 2)
    with pytest.raises(PlanningError, match="predict failed"):
        entropy_at(FailingBelief(), np.zeros((2, 2)))


def test_torch_tensors_are_accepted() -> None:
    """A belief returning torch tensors (with grad) works like one returning numpy arrays."""
    var = torch.tensor([0.5, 2.0], dtype=torch.float64, requires_grad=True)
    assert np.allclose(validated_variance(var, 2), [0.5, 2.0])


def test_mean_entropy_along_constant_belief() -> None:
    """Along any polyline the mean entropy of a constant belief is its entropy."""
    pts = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 5.0]])
    h = mean_entropy_along(pts, ConstantBelief(0.3))
    assert h == pytest.approx(0.5 * math.log(2 * math.pi * math.e * 0.3))
    samples = resample_polyline(pts, 1.0)
    assert samples.shape[0] == 16
    assert length_weighted_mean(samples, np.arange(16.0)) == pytest.approx(7.5)
