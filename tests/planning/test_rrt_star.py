"""InformativeRRTStar: tree invariants, determinism, informativeness, budget and bad input."""

from __future__ import annotations

import numpy as np
import pytest

from missiond.planning import (
    InformativeRRTStar,
    PlanningError,
    RandomPlanner,
    RandomPlannerOptions,
    RRTStarOptions,
    Workspace,
)
from missiond.planning.entropy import mean_entropy_along
from missiond.planning.tree import TreeSnapshot
from tests.planning.beliefs import BumpBelief, ConstantBelief, FailingBelief, SumBelief


def _tree(planner: InformativeRRTStar) -> TreeSnapshot:
    assert planner.last_tree is not None
    return planner.last_tree


def test_every_cost_is_parent_cost_plus_edge(synthetic_ws: Workspace) -> None:
    """d(v) = d(parent) + |v - parent| for every node, after all rewiring."""
    planner = InformativeRRTStar(synthetic_ws, RRTStarOptions(n_max=600, seed=4))
    planner.plan((50.0, 40.0), BumpBelief((70, 30)), 400.0)
    t = _tree(planner)
    child = np.arange(1, t.n)
    edge = np.linalg.norm(t.xy[child] - t.xy[t.parent[child]], axis=1)
    assert np.allclose(t.cost_m[child], t.cost_m[t.parent[child]] + edge, atol=1e-9)
    assert t.cost_m[0] == 0.0


def test_rewiring_never_increases_a_cost(synthetic_ws: Workspace) -> None:
    """No node ends with a higher cost than when it was inserted, and some were improved."""
    planner = InformativeRRTStar(synthetic_ws, RRTStarOptions(n_max=600, seed=5))
    planner.plan((50.0, 40.0), BumpBelief((70, 30)), 400.0)
    t = _tree(planner)
    assert np.all(t.cost_m <= t.cost_at_insert_m + 1e-12)
    assert np.any(t.cost_m < t.cost_at_insert_m - 1e-6)


def test_tree_has_no_cycles_and_one_root(synthetic_ws: Workspace) -> None:
    """Following parents from any node reaches the root in fewer than n steps."""
    planner = InformativeRRTStar(synthetic_ws, RRTStarOptions(n_max=400, seed=6))
    planner.plan((10.0, 50.0), BumpBelief((30, 50)), 400.0)
    t = _tree(planner)
    assert int(np.sum(t.parent < 0)) == 1
    assert t.parent[0] == -1
    for v in range(t.n):
        steps, u = 0, v
        while u != 0:
            u = int(t.parent[u])
            steps += 1
            assert steps < t.n


def test_tree_edges_are_collision_free_and_within_limit(synthetic_ws: Workspace) -> None:
    """Every tree edge is collision-free and no node lies beyond min(r, budget) along the tree."""
    planner = InformativeRRTStar(synthetic_ws, RRTStarOptions(n_max=300, seed=7, decision_radius_m=25.0))
    planner.plan((45.0, 30.0), BumpBelief((70, 30)), 18.0)
    t = _tree(planner)
    assert synthetic_ws.segments_free(t.xy[t.parent[1:]], t.xy[1:]).all()
    assert t.cost_m.max() <= 18.0 + 1e-9


def test_entropy_is_one_batched_predict_per_tree(synthetic_ws: Workspace) -> None:
    """A replan calls predict 1 + refine_iterations times for x* and once for all tree nodes."""
    belief = BumpBelief((70, 30))
    planner = InformativeRRTStar(synthetic_ws, RRTStarOptions(n_max=1000, seed=0))
    path = planner.plan((50.0, 40.0), belief, 400.0)
    assert path.info.nodes == 1000
    assert belief.calls == 1 + planner.options.acquisition.refine_iterations + 1


def test_same_seed_same_path_and_reset_repeats(synthetic_ws: Workspace) -> None:
    """Two planners with one seed give identical paths; reset() makes a planner repeat itself."""
    belief = BumpBelief((70, 30))
    a = InformativeRRTStar(synthetic_ws, RRTStarOptions(seed=11))
    b = InformativeRRTStar(synthetic_ws, RRTStarOptions(seed=11))
    first = a.plan((50.0, 40.0), belief, 400.0)
    assert np.array_equal(first.waypoints, b.plan((50.0, 40.0), belief, 400.0).waypoints)
    second = a.plan((50.0, 40.0), belief, 400.0)
    a.reset()
    assert np.array_equal(first.waypoints, a.plan((50.0, 40.0), belief, 400.0).waypoints)
    assert not np.array_equal(first.waypoints, second.waypoints)


def test_different_seeds_grow_different_trees(synthetic_ws: Workspace) -> None:
    """Seeds 1 and 2 build trees with different node positions."""
    belief = BumpBelief((70, 30))
    trees = []
    for seed in (1, 2):
        planner = InformativeRRTStar(synthetic_ws, RRTStarOptions(seed=seed))
        planner.plan((50.0, 40.0), belief, 400.0)
        trees.append(_tree(planner).xy)
    assert trees[0].shape != trees[1].shape or not np.allclose(trees[0], trees[1])


def test_path_gains_more_entropy_than_random_paths(synthetic_ws: Workspace) -> None:
    """Over 12 seeds the RRT* path's mean entropy beats random paths of the same length."""
    belief = BumpBelief((75.0, 30.0), width_m=8.0)
    start = (55.0, 35.0)
    ours, theirs = [], []
    for seed in range(12):
        path = InformativeRRTStar(synthetic_ws, RRTStarOptions(seed=seed)).plan(start, belief, 400.0)
        rand = RandomPlanner(synthetic_ws, RandomPlannerOptions(horizon_m=path.length_m, seed=seed))
        other = rand.plan(start, belief, 400.0)
        assert other.length_m == pytest.approx(path.length_m, rel=0.05)
        ours.append(mean_entropy_along(path.waypoints, belief))
        theirs.append(mean_entropy_along(other.waypoints, belief))
    assert np.mean(ours) > np.mean(theirs) + 0.2
    assert sum(o > t for o, t in zip(ours, theirs, strict=True)) >= 9


def test_epsilon_one_heads_for_x_star(synthetic_ws: Workspace) -> None:
    """With epsilon = 1 the path runs straight toward x*, ending about r closer to it."""
    belief = BumpBelief((90.0, 15.0), width_m=5.0)  # the straight line there is free
    start = np.array([45.0, 35.0])
    planner = InformativeRRTStar(synthetic_ws, RRTStarOptions(epsilon=1.0, seed=0))
    path = planner.plan(start, belief, 400.0)
    assert path.info.x_star is not None
    x_star = np.array(path.info.x_star)
    assert np.linalg.norm(x_star - belief.centre) < 1.0
    gain = np.linalg.norm(start - x_star) - np.linalg.norm(path.end - x_star)
    assert gain > 0.9 * planner.options.decision_radius_m


def test_completion_to_x_star_leaves_a_local_gap_for_the_unmapped_field(synthetic_ws: Workspace) -> None:
    """A small gap of variance beside the start wins the paper's score; scored on to x*, the unmapped
    field beyond r does."""
    start = np.array([45.0, 35.0])
    near = BumpBelief((45.0, 50.0), width_m=5.0, height=0.3)
    belief = SumBelief(near, BumpBelief((95.0, 10.0), width_m=20.0))
    ends = {}
    for completion in ("none", "x_star"):
        options = RRTStarOptions(epsilon=0.1, completion=completion, seed=0)
        ends[completion] = InformativeRRTStar(synthetic_ws, options).plan(start, belief, 400.0).end
    far = np.array([95.0, 10.0])
    assert np.linalg.norm(ends["none"] - near.centre) < 12.0  # the paper's score fills the gap
    gain = np.linalg.norm(start - far) - np.linalg.norm(ends["x_star"] - far)
    # heads for the unmapped field, by the shortest path allowed (min_path_fraction of r): the straight
    # completion is the better way on
    assert gain > 0.45 * RRTStarOptions().decision_radius_m


def test_path_respects_radius_and_budget(synthetic_ws: Workspace) -> None:
    """The path is at most r long, at most the budget when that is smaller, and at least half of it."""
    belief = ConstantBelief(1.0)
    planner = InformativeRRTStar(synthetic_ws, RRTStarOptions(decision_radius_m=30.0, seed=3))
    long = planner.plan((50.0, 40.0), belief, 400.0)
    short = planner.plan((50.0, 40.0), belief, 12.0)
    assert 15.0 - 1e-9 <= long.length_m <= 30.0 + 1e-9
    assert 12.0 - 1.2 - 1e-9 <= short.length_m <= 12.0 + 1e-9  # the last plan spends the budget
    assert long.waypoints[0].tolist() == [50.0, 40.0]


@pytest.mark.parametrize("completion", ["none", "x_star"])
def test_the_last_plan_spends_the_budget(synthetic_ws: Workspace, completion: str) -> None:
    """With less budget than r, the path uses it to within a tenth: a shorter one ends the mission early."""
    belief = BumpBelief((90.0, 15.0), width_m=5.0)  # the completion prefers short paths toward it
    options = RRTStarOptions(completion=completion, seed=1)  # type: ignore[arg-type]
    for budget_m in (5.0, 10.0, 25.0):
        path = InformativeRRTStar(synthetic_ws, options).plan((45.0, 35.0), belief, budget_m)
        assert 0.9 * budget_m - 1e-9 <= path.length_m <= budget_m + 1e-9


def test_zero_budget_gives_empty_path_with_reason(synthetic_ws: Workspace) -> None:
    """A zero budget returns the start alone and says why."""
    path = InformativeRRTStar(synthetic_ws).plan((50.0, 40.0), ConstantBelief(1.0), 0.0)
    assert path.is_empty
    assert path.length_m == 0.0
    assert "budget" in path.info.reason


def test_boxed_in_start_gives_empty_path_with_reason() -> None:
    """A start in a free pocket smaller than one minimum step returns an empty path with a reason."""
    ring = [(-1, -1), (11, -1), (11, 11), (-1, 11)]
    hole = [(4.9, 4.9), (5.1, 4.9), (5.1, 5.1), (4.9, 5.1)]
    from shapely.geometry import Polygon

    ws = Workspace(bounds_m=(-5, -5, 20, 20), obstacles=[Polygon(ring, [hole])])
    path = InformativeRRTStar(ws, RRTStarOptions(max_iterations_factor=2)).plan(
        (5.0, 5.0), ConstantBelief(1.0), 50
    )
    assert path.is_empty
    assert "boxed in" in path.info.reason


def test_bad_input_raises_planning_error(synthetic_ws: Workspace) -> None:
    """A start in an obstacle, a NaN belief, a failing belief or a NaN budget raise PlanningError."""
    planner = InformativeRRTStar(synthetic_ws)
    with pytest.raises(PlanningError, match="inside an obstacle"):
        planner.plan((35.0, 25.0), ConstantBelief(1.0), 100.0)
    with pytest.raises(PlanningError, match="NaN"):
        planner.plan((50.0, 40.0), ConstantBelief(float("nan")), 100.0)
    with pytest.raises(PlanningError, match="predict failed"):
        planner.plan((50.0, 40.0), FailingBelief(), 100.0)
    with pytest.raises(PlanningError, match="finite"):
        planner.plan((50.0, 40.0), ConstantBelief(1.0), float("nan"))


def test_options_are_validated() -> None:
    """Out-of-range options raise ValueError at construction."""
    with pytest.raises(ValueError, match="epsilon"):
        RRTStarOptions(epsilon=1.5)
    with pytest.raises(ValueError, match="min_step_m"):
        RRTStarOptions(step_m=0.2)


def test_warm_start_reuses_the_subtree_below_s(synthetic_ws: Workspace) -> None:
    """With warm_start, replanning from the previous end keeps its subtree; costs stay consistent."""
    belief = BumpBelief((80.0, 35.0), width_m=10.0)
    planner = InformativeRRTStar(synthetic_ws, RRTStarOptions(seed=0, warm_start=True, n_max=400))
    first = planner.plan((50.0, 40.0), belief, 400.0)
    assert planner._warm is not None
    kept = planner._warm.n
    second = planner.plan(first.end, belief, 400.0)
    t = _tree(planner)
    child = np.arange(1, t.n)
    edge = np.linalg.norm(t.xy[child] - t.xy[t.parent[child]], axis=1)
    assert np.allclose(t.cost_m[child], t.cost_m[t.parent[child]] + edge, atol=1e-9)
    assert kept >= 1
    assert np.array_equal(second.waypoints[0], first.end)


def test_swan_replan_is_collision_free(swan_ws: Workspace) -> None:
    """On the Swan shoreline workspace a replan near the shore stays off the land margin."""
    rng = np.random.default_rng(0)
    start = swan_ws.sample_free(rng, 1)[0]
    belief = BumpBelief(start + 40.0, width_m=30.0)
    path = InformativeRRTStar(swan_ws, RRTStarOptions(seed=0)).plan(start, belief, 1000.0)
    assert swan_ws.path_free(path.waypoints)
    assert 15.0 <= path.length_m <= 30.0 + 1e-9
