"""The baselines: RIG-tree, random paths and the lawnmower survey."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from shapely import affinity, distance, points
from shapely.geometry import LineString, Polygon

from missiond.gp import ExactGP, Hyperparameters
from missiond.planning import (
    Lawnmower,
    LawnmowerOptions,
    PlanningError,
    RandomPlanner,
    RandomPlannerOptions,
    RIGTree,
    RIGTreeOptions,
    Workspace,
)
from missiond.planning.entropy import mean_entropy_along
from missiond.planning.lawnmower import narrowest_heading_deg
from missiond.planning.protocol import Planner
from tests.planning.beliefs import BumpBelief, ConstantBelief
from tests.planning.conftest import SWAN_NPZ


def test_rig_tree_executes_a_prefix_of_its_best_branch(synthetic_ws: Workspace) -> None:
    """The RIG-tree path is at most execute_fraction of the horizon and collects positive information."""
    opts = RIGTreeOptions(horizon_m=30.0, execute_fraction=0.5, seed=0)
    path = RIGTree(synthetic_ws, opts).plan((50.0, 40.0), BumpBelief((70, 30)), 400.0)
    assert 0.0 < path.length_m <= 15.0 + 1e-9
    assert path.info.expected_information > 0
    assert synthetic_ws.path_free(path.waypoints)


def test_rig_tree_prefers_the_uncertain_region(synthetic_ws: Workspace) -> None:
    """Over 8 seeds RIG-tree paths gain more mean entropy than random paths of the same length."""
    belief = BumpBelief((75.0, 30.0), width_m=8.0)
    start = (55.0, 35.0)
    ours, theirs = [], []
    for seed in range(8):
        path = RIGTree(synthetic_ws, RIGTreeOptions(seed=seed, execute_fraction=1.0)).plan(
            start, belief, 400.0
        )
        other = RandomPlanner(synthetic_ws, RandomPlannerOptions(horizon_m=path.length_m, seed=seed))
        ours.append(mean_entropy_along(path.waypoints, belief))
        theirs.append(mean_entropy_along(other.plan(start, belief, 400.0).waypoints, belief))
    assert np.mean(ours) > np.mean(theirs)


@pytest.mark.parametrize(
    "make",
    [
        lambda ws, seed: RIGTree(ws, RIGTreeOptions(seed=seed)),
        lambda ws, seed: RandomPlanner(ws, RandomPlannerOptions(seed=seed)),
    ],
    ids=["rig_tree", "random"],
)
def test_seeded_baselines_repeat_and_differ(
    synthetic_ws: Workspace, make: Callable[[Workspace, int], Planner]
) -> None:
    """Same seed, same path; another seed, another path; reset() repeats the first plan."""
    belief = BumpBelief((70, 30))
    a, b, c = make(synthetic_ws, 1), make(synthetic_ws, 1), make(synthetic_ws, 2)
    pa = a.plan((50.0, 40.0), belief, 400.0)
    assert np.array_equal(pa.waypoints, b.plan((50.0, 40.0), belief, 400.0).waypoints)
    assert not np.array_equal(pa.waypoints, c.plan((50.0, 40.0), belief, 400.0).waypoints)
    a.reset()
    assert np.array_equal(pa.waypoints, a.plan((50.0, 40.0), belief, 400.0).waypoints)


def test_random_path_has_the_full_horizon_in_open_water() -> None:
    """In an empty workspace a random path is exactly min(horizon, budget) long."""
    ws = Workspace(bounds_m=(0, 0, 200, 200))
    planner = RandomPlanner(ws, RandomPlannerOptions(horizon_m=30.0))
    assert planner.plan((100.0, 100.0), ConstantBelief(1.0), 400.0).length_m == pytest.approx(30.0)
    assert planner.plan((100.0, 100.0), ConstantBelief(1.0), 7.5).length_m == pytest.approx(7.5)


def test_lawnmower_on_an_empty_field_is_the_textbook_pattern() -> None:
    """Ten 100 m lanes 10 m apart, alternating direction, joined by 10 m turns."""
    ws = Workspace(bounds_m=(0, 0, 100, 100))
    path = Lawnmower(ws, LawnmowerOptions(line_spacing_m=10.0)).plan((0.0, 5.0), ConstantBelief(1.0), 1e6)
    assert path.length_m == pytest.approx(10 * 100 + 9 * 10)
    ys = np.unique(np.round(path.waypoints[1:, 1], 6))
    assert ys.tolist() == [5.0 + 10.0 * k for k in range(10)]


def test_lawnmower_covers_the_free_space_around_obstacles(synthetic_ws: Workspace) -> None:
    """The survey is collision-free, within half a spacing of most free points and 1.5 of all."""
    spacing = 8.0
    path = Lawnmower(synthetic_ws, LawnmowerOptions(line_spacing_m=spacing)).plan(
        (5.0, 5.0), ConstantBelief(1.0), 1e6
    )
    assert synthetic_ws.path_free(path.waypoints)
    line = LineString(path.waypoints)
    probes = synthetic_ws.sample_free(np.random.default_rng(0), 400)
    d = distance(line, points(probes))
    assert np.mean(d <= spacing / 2 + 0.5) > 0.9
    assert d.max() <= 1.5 * spacing


def _swan_window_with_land() -> Workspace:
    """A 500 m x 500 m window of the Swan shoreline data where land cuts into the water."""
    ws = Workspace.from_raster(SWAN_NPZ, clearance_m=2.0, window_m=(500.0, 0.0, 500.0, 500.0))
    assert ws.free_area_m2 < 0.85 * 500.0 * 500.0, "the window must hold land"
    return ws


@pytest.mark.parametrize(
    ("where", "budget_m"), [("synthetic", 600.0), ("synthetic", 1500.0), ("swan", 2500.0)]
)
def test_lawnmower_fits_its_spacing_to_cover_the_workspace_within_budget(
    synthetic_ws: Workspace, where: str, budget_m: float
) -> None:
    """The fitted pattern reaches every part of the workspace, fits the budget and uses most of it."""
    ws = synthetic_ws if where == "synthetic" else _swan_window_with_land()
    start = (5.0, 5.0) if where == "synthetic" else ws.sample_free(np.random.default_rng(0), 1)[0]
    planner = Lawnmower(ws)
    path = planner.plan(start, ConstantBelief(1.0), budget_m)
    spacing = planner.last_spacing_m
    assert 0.95 * budget_m <= path.length_m <= budget_m + 1e-6
    assert ws.path_free(path.waypoints)
    probes = ws.reachable_from(start).sample_free(np.random.default_rng(1), 500)
    d = distance(LineString(path.waypoints), points(probes))
    assert np.mean(d <= 0.5 * spacing + 1.0) > 0.9
    assert d.max() <= 1.5 * spacing
    x0, y0, x1, y1 = ws.reachable_from(start).free_region.bounds
    lo, hi = path.waypoints.min(axis=0), path.waypoints.max(axis=0)
    assert np.all(lo <= np.array([x0, y0]) + spacing)
    assert np.all(hi >= np.array([x1, y1]) - spacing)


def _long_segments(waypoints: np.ndarray, min_m: float) -> np.ndarray:
    """The unit directions of the segments longer than `min_m` (the lanes, not the turns)."""
    seg = np.diff(waypoints, axis=0)
    length = np.linalg.norm(seg, axis=1)
    keep = length > min_m
    out: np.ndarray = seg[keep] / length[keep, None]
    return out


@pytest.mark.parametrize(("width_m", "height_m"), [(300.0, 120.0), (120.0, 300.0)])
@pytest.mark.parametrize("budget_m", [700.0, 1333.0, 2900.0])
def test_lawnmower_on_a_rectangle_spends_the_budget_along_the_longer_side(
    width_m: float, height_m: float, budget_m: float
) -> None:
    """On an open rectangle the fitted survey is exactly the budget long and its lanes run along the longer
    side, whichever way the rectangle lies."""
    ws = Workspace(bounds_m=(0, 0, width_m, height_m))
    planner = Lawnmower(ws)
    path = planner.plan((10.0, 10.0), ConstantBelief(1.0), budget_m)
    assert path.length_m == pytest.approx(budget_m, abs=1e-6)
    assert ws.path_free(path.waypoints)
    longer = np.array([1.0, 0.0]) if width_m > height_m else np.array([0.0, 1.0])
    lanes = _long_segments(path.waypoints, 0.5 * max(width_m, height_m))
    assert len(lanes) >= 2
    assert np.allclose(np.abs(lanes @ longer), 1.0, atol=1e-9)
    assert planner.last_heading_deg == (0.0 if width_m > height_m else 90.0)


def test_lawnmower_partial_lane_halves_the_last_gap() -> None:
    """What the full lanes leave is flown as a partial lane midway between the last two lanes, against
    the direction of the last one."""
    ws = Workspace(bounds_m=(0, 0, 300, 120))
    budget_m = 3 * 300.0 + 2 * 40.0 + 20.0 + 100.0  # 3 lanes 40 m apart (4 need 1,295 m), 100 m partial
    planner = Lawnmower(ws)
    path = planner.plan((0.0, 20.0), ConstantBelief(1.0), budget_m)
    assert planner.last_spacing_m == pytest.approx(40.0)
    assert path.length_m == pytest.approx(budget_m, abs=1e-6)
    ys = np.round(path.waypoints[:, 1], 6)
    assert sorted(set(ys.tolist()) - {20.0, 60.0, 100.0}) == [80.0], "lanes at 20, 60, 100; partial at 80"
    assert path.waypoints[-1, 1] == pytest.approx(80.0)
    last_lane = path.waypoints[-3] - path.waypoints[-4]
    partial = path.waypoints[-1] - path.waypoints[-2]
    assert float(last_lane[0] * partial[0]) < 0.0
    assert np.linalg.norm(partial) == pytest.approx(100.0)


def test_lawnmower_spends_the_budget_where_land_cuts_the_lanes(synthetic_ws: Workspace) -> None:
    """With obstacles and with the Swan shore cutting lanes the survey is collision-free and spends at
    least 95 % of the budget, at every budget tried."""
    swan = _swan_window_with_land()
    cases = [(synthetic_ws, (5.0, 5.0), b) for b in (350.0, 800.0, 1700.0)]
    start = swan.sample_free(np.random.default_rng(0), 1)[0]
    cases += [(swan, start, b) for b in (1960.0, 3100.0)]
    for ws, where, budget_m in cases:
        path = Lawnmower(ws).plan(where, ConstantBelief(1.0), budget_m)
        assert ws.path_free(path.waypoints), budget_m
        assert 0.95 * budget_m <= path.length_m <= budget_m + 1e-6, (budget_m, path.length_m)


def test_lawnmower_is_deterministic(synthetic_ws: Workspace) -> None:
    """Two planners, or one after reset(), give the same survey to the bit, whatever the seed."""
    a = Lawnmower(synthetic_ws, LawnmowerOptions(seed=1))
    b = Lawnmower(synthetic_ws, LawnmowerOptions(seed=2))
    first = a.plan((5.0, 5.0), ConstantBelief(1.0), 900.0).waypoints
    assert np.array_equal(first, b.plan((5.0, 5.0), BumpBelief((70, 30)), 900.0).waypoints)
    a.reset()
    assert np.array_equal(first, a.plan((5.0, 5.0), ConstantBelief(1.0), 900.0).waypoints)


@pytest.mark.parametrize("angle_deg", [0.0, 20.0, 90.0, 135.0])
def test_narrowest_heading_is_the_longer_side_of_a_rotated_rectangle(angle_deg: float) -> None:
    """A 200 m x 50 m rectangle turned by the angle is narrowest across its long side's direction; a
    square's tie goes to the x axis."""
    rect = affinity.rotate(Polygon([(0, 0), (200, 0), (200, 50), (0, 50)]), angle_deg, origin=(0, 0))
    assert narrowest_heading_deg(rect) == pytest.approx(angle_deg % 180.0, abs=1e-6)
    square = affinity.rotate(Polygon([(0, 0), (80, 0), (80, 80), (0, 80)]), 90.0, origin=(0, 0))
    assert narrowest_heading_deg(square) == pytest.approx(0.0, abs=1e-6)


def test_lawnmower_fixed_narrow_spacing_covers_only_a_corner_of_a_large_window() -> None:
    """With 10 m lanes a 2,500 m budget ends in one part of the Swan window; the fitted one does not."""
    ws = _swan_window_with_land()
    start = ws.sample_free(np.random.default_rng(0), 1)[0]
    probes = ws.reachable_from(start).sample_free(np.random.default_rng(1), 500)
    fixed = Lawnmower(ws, LawnmowerOptions(line_spacing_m=10.0)).plan(start, ConstantBelief(1.0), 2500.0)
    fitted = Lawnmower(ws).plan(start, ConstantBelief(1.0), 2500.0)
    far_fixed = distance(LineString(fixed.waypoints), points(probes)).max()
    far_fitted = distance(LineString(fitted.waypoints), points(probes)).max()
    assert far_fixed > 2.0 * far_fitted


def test_lawnmower_heading_rotates_the_lanes() -> None:
    """At heading 90 degrees the lanes run along y."""
    ws = Workspace(bounds_m=(0, 0, 60, 60))
    path = Lawnmower(ws, LawnmowerOptions(line_spacing_m=10.0, heading_deg=90.0)).plan(
        (5.0, 0.0), ConstantBelief(1.0), 1e6
    )
    seg = np.diff(path.waypoints, axis=0)
    long = seg[np.linalg.norm(seg, axis=1) > 20]
    assert np.allclose(long[:, 0], 0.0, atol=1e-9)


def test_lawnmower_on_swan_is_collision_free_and_truncated(swan_ws: Workspace) -> None:
    """On the Swan shoreline the survey goes around land and stops at the budget."""
    start = swan_ws.sample_free(np.random.default_rng(2), 1)[0]
    path = Lawnmower(swan_ws, LawnmowerOptions(line_spacing_m=40.0)).plan(
        start, ConstantBelief(1.0), 20_000.0
    )
    assert path.length_m == pytest.approx(20_000.0)
    assert swan_ws.path_free(path.waypoints)


@pytest.mark.parametrize("kind", ["rig", "random", "lawnmower"])
def test_baselines_zero_budget_and_nan_belief(synthetic_ws: Workspace, kind: str) -> None:
    """Zero budget gives an empty path with a reason; a NaN belief raises PlanningError."""
    planner: Planner
    if kind == "rig":
        planner = RIGTree(synthetic_ws)
    elif kind == "random":
        planner = RandomPlanner(synthetic_ws)
    else:
        planner = Lawnmower(synthetic_ws)
    empty = planner.plan((50.0, 40.0), ConstantBelief(1.0), 0.0)
    assert empty.is_empty
    assert "budget" in empty.info.reason
    with pytest.raises(PlanningError, match="NaN"):
        planner.plan((50.0, 40.0), ConstantBelief(float("nan")), 100.0)


def _fitted_gp(noise_sd: float) -> ExactGP:
    """An exact GP at fixed hyperparameters (noise sd `noise_sd`) fitted on a track in one corner."""
    rng = np.random.default_rng(3)
    x = np.column_stack([np.linspace(45.0, 60.0, 120), np.full(120, 38.0) + rng.normal(0, 1.0, 120)])
    y = np.sin(x[:, 0] / 10.0) + rng.normal(0.0, noise_sd, 120)
    hyper = Hyperparameters(lengthscale_m=(12.0, 12.0), outputscale=1.0, noise_sd=noise_sd, mean=0.0)
    gp = ExactGP(hyperparameters=hyper, learn_hyperparameters=False, seed=0)
    gp.update(x, y)
    return gp


def test_rig_tree_gain_uses_the_gps_learned_noise(synthetic_ws: Workspace) -> None:
    """The gain 1/2 log(1 + var / sigma^2) takes sigma from the GP: it matches that noise set by hand,
    not another, and it falls as the GP's noise grows."""
    start = (50.0, 40.0)
    gains = []
    for noise_sd in (0.05, 0.5):
        gp = _fitted_gp(noise_sd)
        learned = RIGTree(synthetic_ws, RIGTreeOptions(seed=0)).plan(start, gp, 400.0)
        by_hand = RIGTree(synthetic_ws, RIGTreeOptions(seed=0, noise_var=noise_sd**2)).plan(start, gp, 400.0)
        other = RIGTree(synthetic_ws, RIGTreeOptions(seed=0, noise_var=0.2)).plan(start, gp, 400.0)
        assert learned.info.expected_information == pytest.approx(by_hand.info.expected_information)
        assert np.array_equal(learned.waypoints, by_hand.waypoints)
        assert learned.info.expected_information != pytest.approx(other.info.expected_information)
        gains.append(learned.info.expected_information)
    assert gains[0] > gains[1] > 0.0


def test_rig_tree_falls_back_without_a_learned_noise(synthetic_ws: Workspace) -> None:
    """A belief with no hyperparameters uses fallback_noise_var."""
    belief = BumpBelief((70, 30))
    default = RIGTree(synthetic_ws, RIGTreeOptions(seed=0)).plan((50.0, 40.0), belief, 400.0)
    named = RIGTree(synthetic_ws, RIGTreeOptions(seed=0, noise_var=0.01)).plan((50.0, 40.0), belief, 400.0)
    assert default.info.expected_information == pytest.approx(named.info.expected_information)
