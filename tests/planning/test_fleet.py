"""Planning among other boats: their routes to come lower the variance, their wakes are kept clear."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from numpy.typing import NDArray

from missiond.planning import InformativeRRTStar, RRTStarOptions, Workspace
from missiond.planning.fleet import (
    CoordinationOptions,
    FleetPlanner,
    OwnRegion,
    PeerBook,
    PeerRoute,
    RoutesToCome,
    SectorPartition,
    equal_area_partition,
    free_cells,
    min_separation_m,
    sector_partition,
)
from tests.planning.beliefs import BumpBelief, ConstantBelief


@dataclass(frozen=True)
class _Hyper:
    lengthscale_m: tuple[float, float] = (12.0, 12.0)
    signal_variance: float = 1.0
    noise_sd: float = 0.05


class _KnownBelief:
    """A map that knows nothing yet (unit variance everywhere) but has learned its kernel."""

    hyperparameters = _Hyper()
    kernel = "matern32"

    def predict(self, xs: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        n = np.asarray(xs).reshape(-1, 2).shape[0]
        return np.zeros(n), np.ones(n)


WEST = PeerRoute("usv2", position=(25.0, 5.0), waypoints=np.array([[25.0, 5.0], [25.0, 95.0]]))


def _planner(seed: int) -> InformativeRRTStar:
    ws = Workspace(bounds_m=(0, 0, 100, 100), clearance_m=1.0)
    options = RRTStarOptions(n_max=300, decision_radius_m=30.0, completion="x_star", seed=seed)
    return InformativeRRTStar(ws, options)


def test_routes_to_come_lower_the_variance_near_the_route_only() -> None:
    """On the other boat's route the variance falls to about the noise; far from it, it is the map's."""
    belief = RoutesToCome(_KnownBelief(), WEST.samples_to_come(2.0, False), CoordinationOptions())
    _, var = belief.predict(np.array([[25.0, 50.0], [30.0, 50.0], [90.0, 50.0]]))
    assert var[0] < 0.05
    assert var[0] < var[1] < var[2]
    assert var[2] == pytest.approx(1.0, abs=1e-3)
    _, everywhere = belief.predict(np.random.default_rng(0).uniform(0, 100, (500, 2)))
    assert np.all(everywhere <= 1.0 + 1e-12)
    assert np.all(everywhere > 0.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_boat_in_the_west_sends_the_route_east(seed: int) -> None:
    """With another boat's route through the west half, the planned route and its x* go east."""
    fleet = FleetPlanner(_planner(seed), CoordinationOptions(separation_m=10.0))
    route = fleet.plan_among([WEST], (50.0, 5.0), _KnownBelief(), 400.0)
    assert not route.is_empty
    assert route.info.x_star is not None
    assert route.info.x_star[0] > 50.0
    assert route.waypoints[-1][0] > 50.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_no_edge_comes_within_the_separation(seed: int) -> None:
    """Every edge of the route keeps `separation_m` from the other boat's position and route."""
    peer = PeerRoute("usv2", (50.0, 40.0), np.array([[50.0, 40.0], [20.0, 40.0], [20.0, 90.0]]))
    fleet = FleetPlanner(_planner(seed), CoordinationOptions(separation_m=12.0))
    pull = BumpBelief((35.0, 42.0), width_m=8.0)  # the unknown place lies on the other boat's route
    route = fleet.plan_among([peer], (30.0, 20.0), pull, 400.0)
    assert not route.is_empty
    assert min_separation_m(route.waypoints, peer) >= 12.0 - 1e-6
    alone = _planner(seed).plan((30.0, 20.0), pull, 400.0)
    assert min_separation_m(alone.waypoints, peer) < 12.0  # the constraint is what kept it away


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_start_inside_a_zone_plans_but_comes_no_closer(seed: int) -> None:
    """A start 5 m from another route (separation 10 m) still plans, never nearer than 0.9 x 5 m; counted."""
    fleet = FleetPlanner(_planner(seed), CoordinationOptions(separation_m=10.0))
    pull = BumpBelief((22.0, 60.0), width_m=6.0)  # the unknown place lies across the other route
    route = fleet.plan_among([WEST], (30.0, 50.0), pull, 400.0)
    assert not route.is_empty
    assert fleet.starts_in_zone == 1
    assert min_separation_m(route.waypoints, WEST) >= 0.9 * 5.0 - 1e-6


def test_without_peers_the_plan_is_the_inner_planners() -> None:
    """No other boat: the fleet planner's route is the plain planner's, waypoint for waypoint."""
    fleet = FleetPlanner(_planner(3))
    alone = _planner(3).plan((50.0, 5.0), ConstantBelief(1.0), 400.0)
    together = fleet.plan((50.0, 5.0), ConstantBelief(1.0), 400.0)
    np.testing.assert_array_equal(alone.waypoints, together.waypoints)
    assert fleet.workspace is fleet.inner.workspace


def test_a_lost_boat_leaves_the_plan_after_the_timeout() -> None:
    """A boat whose liveliness went away stays for `peer_timeout_s`, then is dropped; heard again, back."""
    book = PeerBook(timeout_s=10.0)
    other = PeerRoute("usv3", (70.0, 70.0))
    book.heard(WEST, 0.0)
    book.heard(other, 0.0)
    book.lost("usv2", 5.0)
    assert [p.vehicle_id for p in book.current(14.9)] == ["usv2", "usv3"]
    assert [p.vehicle_id for p in book.current(15.0)] == ["usv3"]
    book.heard(WEST, 20.0)
    assert [p.vehicle_id for p in book.current(20.0)] == ["usv2", "usv3"]


_OBSTACLES = [
    [[20.0, 20.0], [40.0, 20.0], [40.0, 45.0]],
    [[60.0, 55.0], [80.0, 55.0], [80.0, 75.0], [60.0, 75.0]],
]


@pytest.mark.parametrize("k", [2, 3, 4])
def test_a_partition_covers_the_free_water_in_equal_areas(k: int) -> None:
    """Every free cell belongs to one of k regions, each within 3 % of a k-th of the free water."""
    ws = Workspace(bounds_m=(0, 0, 100, 60), obstacles=_OBSTACLES, clearance_m=1.5)
    partition = equal_area_partition(ws, k)
    cells = free_cells(ws)
    labels = partition.region_of(cells)
    assert set(labels.tolist()) == set(range(k))
    counts = np.bincount(labels, minlength=k)
    assert counts.sum() == cells.shape[0]
    np.testing.assert_allclose(counts / cells.shape[0], 1.0 / k, rtol=0.03)
    assert equal_area_partition(ws, k).centres_m.tolist() == partition.centres_m.tolist()  # deterministic


def test_boats_get_distinct_regions_nearest_them() -> None:
    """Two boats, one in the west and one in the east, each get the region on their side."""
    ws = Workspace(bounds_m=(0, 0, 100, 60), clearance_m=1.0)
    partition = equal_area_partition(ws, 2)
    west, east = partition.assign([(10.0, 30.0), (90.0, 30.0)])
    assert west != east
    assert partition.region_of(np.array([[10.0, 30.0]]))[0] == west
    assert partition.region_of(np.array([[90.0, 30.0]]))[0] == east


def test_own_region_discounts_the_variance_outside_it_only() -> None:
    """Inside the boat's region the variance is the map's; outside it is `outside_share` of it."""
    ws = Workspace(bounds_m=(0, 0, 100, 100), clearance_m=1.0)
    partition = equal_area_partition(ws, 2)
    mine = partition.assign([(5.0, 50.0), (95.0, 50.0)])[0]
    belief = OwnRegion(_KnownBelief(), partition, mine, 0.1)
    _, var = belief.predict(np.array([[10.0, 50.0], [90.0, 50.0]]))
    np.testing.assert_allclose(var, [1.0, 0.1])
    assert belief.hyperparameters is _KnownBelief.hyperparameters


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_with_a_partition_the_route_stays_in_the_own_region(seed: int) -> None:
    """Two boats side by side in the south: with the partition, x* lies in the boat's own half."""
    options = CoordinationOptions(separation_m=5.0, outside_region_variance=0.1)
    fleet = FleetPlanner(_planner(seed), options)
    peer = PeerRoute("usv2", (60.0, 5.0), np.array([[60.0, 5.0], [60.0, 15.0]]))
    route = fleet.plan_among([peer], (40.0, 5.0), _KnownBelief(), 400.0)
    assert fleet.partition is not None
    assert fleet.region is not None
    assert route.info.x_star is not None
    assert fleet.partition.region_of(np.array([route.info.x_star]))[0] == fleet.region
    assert fleet.region != fleet.partition.assign([(40.0, 5.0), (60.0, 5.0)])[1]


def test_a_dropped_boat_gives_its_region_back() -> None:
    """With one of two peers dropped the fleet is split in two again, not three."""
    options = CoordinationOptions(separation_m=5.0, outside_region_variance=0.1)
    fleet = FleetPlanner(_planner(0), options)
    other = PeerRoute("usv3", (90.0, 90.0))
    fleet.plan_among([WEST, other], (50.0, 5.0), _KnownBelief(), 200.0)
    assert fleet.partition is not None
    assert fleet.partition.k == 3
    fleet.plan_among([other], (50.0, 5.0), _KnownBelief(), 200.0)
    assert fleet.partition.k == 2


def test_boats_with_ids_agree_on_their_regions_wherever_they_are() -> None:
    """Three boats, each planning at its own position, take the regions their ids' ranks give: distinct."""
    options = CoordinationOptions(separation_m=5.0, outside_region_variance=0.1)
    where = {"usv1": (60.0, 50.0), "usv2": (10.0, 50.0), "usv3": (90.0, 90.0)}
    regions = []
    for me, position in where.items():
        fleet = FleetPlanner(_planner(0), options, vehicle_id=me)
        peers = [PeerRoute(other, xy) for other, xy in where.items() if other != me]
        fleet.plan_among(peers, position, _KnownBelief(), 100.0)
        assert fleet.partition is not None
        assert fleet.region is not None
        regions.append(fleet.region)
        assert fleet.region == fleet.partition.in_order()[sorted(where).index(me)]
    assert sorted(regions) == [0, 1, 2]


@pytest.mark.parametrize("k", [2, 3])
def test_sectors_from_a_corner_split_the_water_equally_and_all_touch_it(k: int) -> None:
    """Sectors around the south-west corner: k shares of the free water, each reaching the corner."""
    ws = Workspace(bounds_m=(0, 0, 100, 60), obstacles=_OBSTACLES, clearance_m=1.5)
    partition = sector_partition(ws, k, (2.0, 2.0))
    cells = free_cells(ws)
    counts = np.bincount(partition.region_of(cells), minlength=k)
    assert counts.sum() == cells.shape[0]
    np.testing.assert_allclose(counts / cells.shape[0], 1.0 / k, rtol=0.03)
    near_corner = partition.region_of(
        np.array(
            [[2.0 + 3.0 * np.cos(a), 2.0 + 3.0 * np.sin(a)] for a in np.linspace(0.01, np.pi / 2 - 0.01, 200)]
        )
    )
    assert set(near_corner.tolist()) == set(range(k))  # no boat crosses another's sector to reach its own
    assert partition.in_order()[0] == partition.region_of(np.array([[2.0, 55.0]]))[0]  # the north one first


def test_an_anchor_gives_the_boats_sectors_and_a_bad_one_is_refused() -> None:
    """With `region_anchor_m` the planner splits the water in sectors; an anchor of 3 numbers is refused."""
    options = CoordinationOptions(separation_m=5.0, outside_region_variance=0.1, region_anchor_m=[5.0, 5.0])
    fleet = FleetPlanner(_planner(0), options, vehicle_id="usv1")
    fleet.plan_among([PeerRoute("usv2", (15.0, 5.0))], (5.0, 5.0), _KnownBelief(), 100.0)
    assert fleet.partition is not None
    assert fleet.partition.k == 2
    assert isinstance(fleet.partition, SectorPartition)  # not the cells' power diagram
    with pytest.raises(ValueError, match="region_anchor_m"):
        CoordinationOptions(region_anchor_m=[1.0, 2.0, 3.0])
