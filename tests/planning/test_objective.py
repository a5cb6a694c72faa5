"""The informative RRT*'s objectives: entropy (the paper), variance and slope-weighted variance."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from numpy.typing import NDArray

from missiond.options import InvalidOptionError
from missiond.planning import InformativeRRTStar, PlanningError, RRTStarOptions, Workspace
from missiond.planning.entropy import entropy_at
from missiond.planning.objective import ObjectiveName, footprint_share, footprint_variance, objective_at
from missiond.planning.planner_options import PlannerOptions
from tests.planning.beliefs import BumpBelief, ConstantBelief, SumBelief


@dataclass(frozen=True)
class _Hyper:
    lengthscale_m: tuple[float, float]
    outputscale: float


class RampBelief:
    """The same variance everywhere; the mean rises `slope` per metre east of `x0_m` and is flat west."""

    def __init__(self, x0_m: float, slope: float, var: float = 0.5) -> None:
        self.x0_m, self.slope, self.var = x0_m, slope, var
        self.hyperparameters = _Hyper((10.0, 10.0), 1.0)

    def predict(self, xs: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        x = np.asarray(xs)[:, 0]
        return self.slope * np.maximum(x - self.x0_m, 0.0), np.full(x.shape[0], self.var)


def test_entropy_objective_is_the_papers_entropy() -> None:
    """With the default objective the value is H itself, and H is the same for every objective."""
    belief = BumpBelief((50.0, 50.0), width_m=10.0)
    xs = np.array([[50.0, 50.0], [60.0, 45.0], [90.0, 10.0]])
    names: tuple[ObjectiveName, ...] = ("entropy", "sd", "variance", "gradient")
    for name in names:
        entropy, value = objective_at(belief, xs, name)
        np.testing.assert_allclose(entropy, entropy_at(belief, xs), rtol=1e-12)
        if name == "entropy":
            np.testing.assert_allclose(value, entropy, rtol=1e-12)
        elif name == "sd":
            np.testing.assert_allclose(value, np.sqrt(belief.predict(xs)[1]), rtol=1e-12)
        else:  # a belief without hyperparameters has no slope scale: the gradient weight is 1
            np.testing.assert_allclose(value, belief.predict(xs)[1], rtol=1e-12)


def test_gradient_weight_follows_the_means_slope_in_prior_sds_per_lengthscale() -> None:
    """var * (1 + kappa * (l * slope)^2 / s): 10 m lengthscale, slope 0.1 per m, s = 1 gives 1 + kappa."""
    belief = RampBelief(x0_m=50.0, slope=0.1)
    xs = np.array([[20.0, 50.0], [80.0, 50.0]])
    _, value = objective_at(belief, xs, "gradient", gradient_weight=2.0, step_m=1.0)
    np.testing.assert_allclose(value, [0.5, 0.5 * (1.0 + 2.0)], rtol=1e-9)


def test_variance_objective_leaves_a_refinement_gap_for_unmapped_water(synthetic_ws: Workspace) -> None:
    """Entropy's log makes a gap of var 0.05 in a well-mapped area (var 1e-4) worth going to; on the
    variance it is worth little against a large unmapped area of var 1 beyond it."""
    start = np.array([50.0, 50.0])
    gap = BumpBelief((50.0, 68.0), width_m=3.0, height=0.05, floor=1e-4)
    unmapped = BumpBelief((50.0, 10.0), width_m=6.0, height=1.0, floor=0.0)
    belief = SumBelief(gap, unmapped)
    ends = {}
    names: tuple[ObjectiveName, ...] = ("entropy", "variance")
    for name in names:
        options = RRTStarOptions(epsilon=0.0, completion="none", objective=name, seed=0)
        ends[name] = InformativeRRTStar(synthetic_ws, options).plan(start, belief, 400.0).end
    assert np.linalg.norm(ends["entropy"] - gap.centre) < 10.0
    assert np.linalg.norm(ends["variance"] - unmapped.centre) < np.linalg.norm(start - unmapped.centre) - 12.0


def test_gradient_objective_goes_where_the_bed_varies(synthetic_ws: Workspace) -> None:
    """With the variance the same everywhere, entropy is indifferent; the slope weight sends
    the route east."""
    belief = RampBelief(x0_m=60.0, slope=0.2)
    options = RRTStarOptions(epsilon=0.0, objective="gradient", seed=0)
    path = InformativeRRTStar(synthetic_ws, options).plan((50.0, 90.0), belief, 400.0)
    assert path.end[0] > 65.0
    assert path.info.mean_entropy_nats == pytest.approx(float(entropy_at(belief, path.end[None, :])[0]))


def test_unknown_objective_is_refused() -> None:
    """A misspelt objective names the option and the known names."""
    with pytest.raises(InvalidOptionError, match="objective"):
        RRTStarOptions(objective="varience")  # type: ignore[arg-type]


def test_planner_table_passes_the_objective_on() -> None:
    """`[planner] objective` and `gradient_weight` reach the RRT*'s options; entropy is the default."""
    assert PlannerOptions().rrt_star().objective == "entropy"
    rrt = PlannerOptions(objective="gradient", gradient_weight=3.0).rrt_star()
    assert (rrt.objective, rrt.gradient_weight) == ("gradient", 3.0)


def test_a_broken_mean_is_refused() -> None:
    """A NaN mean under the gradient objective raises PlanningError, not a silent NaN score."""

    class NanMean(ConstantBelief):
        def predict(self, xs: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
            _, var = super().predict(xs)
            return np.full(var.shape[0], np.nan), var

    with pytest.raises(PlanningError, match="mean"):
        objective_at(NanMean(1.0), np.array([[1.0, 1.0]]), "gradient")


def test_cut_completion_counts_only_the_line_of_sight_to_x_star() -> None:
    """A completion blocked at its third of four points counts its first two (half its length); one
    blocked at its first point counts nothing, one never blocked counts whole."""
    free = np.array([[True, True, False, True], [False, True, True, True], [True, True, True, True]])
    value = np.array([[1.0, 3.0, 100.0, 100.0], [100.0, 1.0, 1.0, 1.0], [1.0, 1.0, 1.0, 5.0]])
    length, integral = InformativeRRTStar._cut_completion(free, value, np.array([8.0, 8.0, 8.0]))
    np.testing.assert_allclose(length, [4.0, 0.0, 8.0])
    np.testing.assert_allclose(integral, [4.0 * 2.0, 0.0, 8.0 * 2.0])


def test_completion_blocked_is_checked_by_the_planner_table() -> None:
    """`[planner] completion_blocked` reaches the RRT*; a misspelt value names the option."""
    assert PlannerOptions(completion_blocked="cut").rrt_star().completion_blocked == "cut"
    with pytest.raises(InvalidOptionError, match="completion_blocked"):
        PlannerOptions(completion_blocked="clip")  # type: ignore[arg-type]


def test_final_horizon_lets_the_last_plans_reach_past_r(synthetic_ws: Workspace) -> None:
    """With 80 m left and final_horizon_m = 100, a plan may be up to 80 m long (r = 30 otherwise), and
    with 200 m left the horizon is r again."""
    belief = BumpBelief((90.0, 90.0), width_m=8.0)
    start = (50.0, 50.0)
    plain = InformativeRRTStar(synthetic_ws, RRTStarOptions(seed=0)).plan(start, belief, 80.0)
    options = RRTStarOptions(final_horizon_m=100.0, seed=0)
    final = InformativeRRTStar(synthetic_ws, options).plan(start, belief, 80.0)
    early = InformativeRRTStar(synthetic_ws, options).plan(start, belief, 200.0)
    assert plain.length_m <= 30.0 + 1e-9
    assert early.length_m <= 30.0 + 1e-9
    assert 30.0 < final.length_m <= 80.0 + 1e-9
    assert np.linalg.norm(final.end - belief.centre) < np.linalg.norm(plain.end - belief.centre) - 10.0
    assert final.info.nodes > RRTStarOptions().n_max  # n_max grew with the horizon


def test_footprint_share_is_about_half_on_an_edge_and_a_quarter_in_a_corner(synthetic_ws: Workspace) -> None:
    """The free share of a 10 m disc: whole in open water, about half on the field's edge, about a
    quarter in its corner."""
    xs = np.array([[50.0, 85.0], [50.0, 99.0], [99.0, 1.0]])  # the free region is 1 m inside the field
    share = footprint_share(synthetic_ws.points_free, xs, 10.0)
    assert share[0] == 1.0
    assert 0.4 <= share[1] <= 0.65
    assert 0.2 <= share[2] <= 0.4


def test_footprint_keeps_the_route_off_the_fields_edge(synthetic_ws: Workspace) -> None:
    """A stationary GP's variance peaks on the edge; with the footprint an interior gap of lower
    variance wins instead."""
    start = np.array([50.0, 75.0])
    edge = BumpBelief((50.0, 100.0), width_m=5.0, height=1.0, floor=1e-3)
    inner = BumpBelief((50.0, 52.0), width_m=5.0, height=0.2, floor=0.0)
    belief = SumBelief(edge, inner)
    ends = {}
    for footprint_m in (None, 10.0):
        options = RRTStarOptions(epsilon=0.0, completion="none", footprint_m=footprint_m, seed=0)
        ends[footprint_m] = InformativeRRTStar(synthetic_ws, options).plan(start, belief, 400.0).end
    assert ends[None][1] > 85.0
    assert ends[10.0][1] < 65.0


def test_footprint_variance_is_the_discs_mean_with_land_as_zero(synthetic_ws: Workspace) -> None:
    """With the same variance everywhere the disc's mean variance is that variance times its free share;
    near a bump it is the bump's average over the disc, below its peak."""
    xs = np.array([[50.0, 85.0], [50.0, 99.0]])
    flat = footprint_variance(ConstantBelief(2.0), synthetic_ws.points_free, xs, 10.0)
    np.testing.assert_allclose(flat, 2.0 * footprint_share(synthetic_ws.points_free, xs, 10.0))
    bump = BumpBelief((50.0, 85.0), width_m=5.0, height=1.0, floor=0.0)
    disc = footprint_variance(bump, synthetic_ws.points_free, xs[:1], 10.0)
    assert 0.2 < disc[0] < 0.9
