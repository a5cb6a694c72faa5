"""Planning among other boats: their routes to come count as samples, and their wakes are kept clear.

A fleet maps one area with one shared map, so a boat that plans alone drives where another boat is
already going. `FleetPlanner` wraps any planner and, given the other boats' positions and the parts of
their routes they have not driven yet (`PeerRoute`), changes two things of each plan:

- **The belief** (`RoutesToCome`): the others' routes are samples to come. Their variance reduction is
  counted before they are measured, by pseudo-inputs every `route_spacing_m` along each route (with
  `count_goal`, also on the straight line on to the peer's x*: off by default, it measured worse,
  docs/benchmarks/fleet.md: the line to x* is crossed out as known long before it is driven, and the
  other boats are pushed to the edges of the field), combined with the map's own
  posterior as a Bayesian committee machine combines two experts on one prior (Tresp 2000):
  1/var = 1/var_map + 1/var_routes - 1/s, where var_routes is the prior's variance given the
  pseudo-inputs alone and s the prior variance. The map's `predict` gives no covariances, so the exact
  conditioning is out of reach; this is its usual stand-in, exact where the two sources see
  independent places, never raising a variance and never below zero.
- **The workspace**: every peer's position and route, dilated by `separation_m`, is an obstacle for
  this plan (a collision-like constraint on every candidate edge, on sampling and on x*). A start
  already inside such a zone (the other boat's survey, planned alone, crossed our route's end) keeps
  from that boat at least 0.9 of its distance now, so the plan never brings the boats closer; it is
  counted (`starts_in_zone`).
- **The region** (`outside_region_variance` < 1): the free water is split into as many regions of equal
  area as there are boats (`equal_area_partition`, a power diagram; it depends on the workspace and
  the fleet's size only, so every boat computes the same one), the i-th boat by vehicle id takes the
  i-th region along the longer side, and outside its own region a boat counts only that share of the
  variance (`OwnRegion`). The discount scales the variance, so it relaxes by itself: once the own
  region is known better than the share of the rest, the rest is worth a visit. A boat dropped from
  the plan (`PeerBook`) leaves a smaller fleet, split again.

The kernel of the pseudo-inputs is the map's: its `hyperparameters` (lengthscale, outputscale, noise)
and `kernel` name are read by attribute, as `learned_noise_var` does, so planning does not import the GP
package; a belief without them (the flat prior of the first plan) uses `prior_lengthscale_m`.

Example::

    fleet = FleetPlanner(InformativeRRTStar(ws, RRTStarOptions(seed=0)), CoordinationOptions())
    peers = [PeerRoute("usv2", position=(50.0, 10.0), waypoints=[(50.0, 10.0), (50.0, 60.0)])]
    route = fleet.plan_among(peers, start=(5.0, 5.0), belief=gp, budget_m=400.0)
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import LineString, Point
from shapely.geometry.base import BaseGeometry

from missiond.options import InvalidOptionError, Options, option
from missiond.planning.entropy import as_float_array, learned_noise_var, resample_polyline
from missiond.planning.errors import PlanningError
from missiond.planning.protocol import Belief, PointLike
from missiond.planning.route import Route
from missiond.planning.workspace import QUAD_SEGS, Workspace

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

MAX_PSEUDO_INPUTS = 1500
"""Pseudo-inputs at most (the spacing is widened to fit): bounds the m x m Cholesky of a plan."""

_JITTER = 1e-8

ESCAPE_FRACTION = 0.9
"""A start within `separation_m` of a peer keeps this fraction of its distance now from that peer."""


@dataclass(frozen=True)
class CoordinationOptions(Options):
    """How a boat plans around the others: the separation it keeps and how their routes are counted."""

    separation_m: float = option(
        10.0, 0.0, 10000.0, doc="keep this far from the other boats' positions and planned routes"
    )
    route_spacing_m: float = option(
        2.0, 0.0, 1000.0, open_low=True, doc="one sample to come every this far along another boat's route"
    )
    count_goal: bool = option(
        False, doc="count the straight line from another boat's route end on to its x* as route to come"
    )
    prior_lengthscale_m: float = option(
        10.0, 0.0, 100000.0, open_low=True, doc="lengthscale of the routes' samples before the map has one"
    )
    outside_region_variance: float = option(
        0.1,
        0.0,
        1.0,
        open_low=True,
        doc="share of the map's variance a boat counts outside its own region of the fleet's equal-area "
        "partition (1: no partition)",
    )
    region_anchor_m: list[float] = option(
        [],
        doc="[x, y]: the regions are equal-area sectors around this point (boats launched together "
        "there each start at the edge of their own region); []: compact equal-area cells",
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        anchor = self.region_anchor_m
        if len(anchor) not in (0, 2) or not all(math.isfinite(float(v)) for v in anchor):
            raise InvalidOptionError("region_anchor_m", f"{anchor!r}: [] or a finite [x, y] in metres")


@dataclass(frozen=True)
class PeerRoute:
    """Another boat: where it is, the route it has not driven yet (from its position), where it heads."""

    vehicle_id: str
    position: tuple[float, float]
    waypoints: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    goal: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        pts = np.asarray(self.waypoints, dtype=np.float64).reshape(-1, 2)
        object.__setattr__(self, "waypoints", pts)
        object.__setattr__(self, "position", (float(self.position[0]), float(self.position[1])))

    @property
    def track(self) -> FloatArray:
        """The polyline the boat will drive: its position, then its remaining waypoints."""
        here = np.asarray(self.position, dtype=np.float64).reshape(1, 2)
        if self.waypoints.shape[0] and np.allclose(self.waypoints[0], here[0]):
            return self.waypoints.copy()
        return np.vstack([here, self.waypoints])

    def keep_out(self, separation_m: float) -> BaseGeometry:
        """The region within `separation_m` of the boat and its route, and a sliver more.

        A buffer's arcs are chords (QUAD_SEGS a quarter circle), which cut up to r (1 - cos(pi / 4q))
        inside the true distance: 4.8 cm at 10 m, and plans that grazed them kept 9.97 m. Dilated by
        r / cos(pi / 4q), the chords lie outside it, so a plan clear of the region keeps `separation_m`.
        """
        track = self.track
        geom: BaseGeometry = Point(track[0]) if track.shape[0] == 1 else LineString(track)
        circumscribed_m = separation_m / math.cos(math.pi / (4 * QUAD_SEGS))
        return geom.buffer(circumscribed_m, quad_segs=QUAD_SEGS)

    def samples_to_come(self, spacing_m: float, count_goal: bool) -> FloatArray:
        """Points every `spacing_m` along the route (and on to the goal, with `count_goal`)."""
        track = self.track
        if count_goal and self.goal is not None:
            track = np.vstack([track, np.asarray(self.goal, dtype=np.float64).reshape(1, 2)])
        return resample_polyline(track, spacing_m, max_points=MAX_PSEUDO_INPUTS)


def stationary_kernel(
    name: str, lengthscale_m: Sequence[float], outputscale: float
) -> Callable[[FloatArray, FloatArray], FloatArray]:
    """k(a, b) on numpy arrays for the map's stationary kernels (RBF for any other, e.g. attentive)."""
    ls = np.asarray(lengthscale_m, dtype=np.float64).reshape(-1)
    ls = np.broadcast_to(ls, (2,))

    def kern(a: FloatArray, b: FloatArray) -> FloatArray:
        d = (a[:, None, :] - b[None, :, :]) / ls
        r2 = np.einsum("ijk,ijk->ij", d, d)
        values: FloatArray
        if name == "matern32":
            r = math.sqrt(3.0) * np.sqrt(r2)
            values = (1.0 + r) * np.exp(-r)
        elif name == "matern52":
            r = math.sqrt(5.0) * np.sqrt(r2)
            values = (1.0 + r + r * r / 3.0) * np.exp(-r)
        else:
            values = np.exp(-0.5 * r2)
        return outputscale * values

    return kern


class RoutesToCome:
    """A belief whose variance counts the samples other boats will take (see the module docstring).

    A `missiond.planning.protocol.Belief`: the mean is the map's, the variance is lowered near `inputs`.
    """

    def __init__(self, belief: Belief, inputs: FloatArray, options: CoordinationOptions) -> None:
        self.belief = belief
        self.inputs = np.asarray(inputs, dtype=np.float64).reshape(-1, 2)
        hyper = getattr(belief, "hyperparameters", None)
        lengthscale = getattr(hyper, "lengthscale_m", None)
        signal = getattr(hyper, "signal_variance", None)
        if lengthscale is None or not isinstance(signal, int | float) or signal <= 0:
            lengthscale, signal = (options.prior_lengthscale_m,) * 2, 1.0
        self.prior_variance = float(signal)
        noise = learned_noise_var(belief)
        self.noise_var = noise if noise is not None else 0.01 * self.prior_variance
        self._kernel = stationary_kernel(
            str(getattr(belief, "kernel", "rbf")), lengthscale, self.prior_variance
        )
        gram = self._kernel(self.inputs, self.inputs)
        gram[np.diag_indices_from(gram)] += self.noise_var + _JITTER * self.prior_variance
        self._chol = np.linalg.cholesky(gram)

    @property
    def hyperparameters(self) -> Any:
        """The map's hyperparameters (the RIG-tree reads the learned noise from them)."""
        return getattr(self.belief, "hyperparameters", None)

    def routes_variance(self, xs: FloatArray) -> FloatArray:
        """The variance at `xs` given the pseudo-inputs alone: s - k(x,Z) (K + sigma^2 I)^-1 k(Z,x)."""
        import scipy.linalg

        cross = self._kernel(self.inputs, xs)
        half = scipy.linalg.solve_triangular(self._chol, cross, lower=True)
        explained: FloatArray = np.einsum("ij,ij->j", half, half)
        return np.maximum(self.prior_variance - explained, self.noise_var)

    def predict(self, xs: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The map's mean; its variance combined with the routes' (a committee of two experts)."""
        points = np.asarray(xs, dtype=np.float64).reshape(-1, 2)
        mean, var = self.belief.predict(points)
        var_map = np.maximum(as_float_array(var).reshape(-1), 1e-300)
        precision = 1.0 / var_map + 1.0 / self.routes_variance(points) - 1.0 / self.prior_variance
        return as_float_array(mean).reshape(-1), 1.0 / np.maximum(precision, 1.0 / var_map)


PARTITION_CELLS = 4000
"""Free-water cells the partition is computed on (about; the cell is sized from the free area)."""

PARTITION_TOLERANCE = 0.02
"""The regions' areas are balanced to within this share of an equal share."""


@dataclass(frozen=True)
class RegionPartition:
    """The free water split into `k` regions of about equal area: a power diagram of `centres_m`.

    A point belongs to the region i minimising |x - c_i|^2 - w_i (`weights_m2`): a Voronoi diagram whose
    weights were tuned until every region holds the same share of the free cells (capacity-constrained
    Lloyd iterations, as in Balzer et al. 2009). Compact regions, each boat's own to explore first.
    """

    centres_m: FloatArray
    weights_m2: FloatArray
    axis: int = 0
    """The workspace's longer side (0: x, 1: y), along which `in_order` sorts the regions."""

    @property
    def k(self) -> int:
        """The number of regions."""
        return int(self.centres_m.shape[0])

    def region_of(self, xs: FloatArray) -> NDArray[np.intp]:
        """The region index of each point (n, 2), obstacles or not."""
        pts = np.asarray(xs, dtype=np.float64).reshape(-1, 2)
        d2 = ((pts[:, None, :] - self.centres_m[None, :, :]) ** 2).sum(axis=2)
        labels: NDArray[np.intp] = np.argmin(d2 - self.weights_m2[None, :], axis=1)
        return labels

    def in_order(self) -> list[int]:
        """The regions sorted by their centres along the longer side (then the other): the i-th boat's."""
        c = self.centres_m
        return [int(i) for i in np.lexsort((c[:, 1 - self.axis], c[:, self.axis]))]

    def assign(self, positions: Sequence[tuple[float, float]]) -> list[int]:
        """A region for each boat, all distinct, the least total distance from boats to region centres."""
        import scipy.optimize

        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
        cost = np.linalg.norm(pos[:, None, :] - self.centres_m[None, :, :], axis=2)
        rows, cols = scipy.optimize.linear_sum_assignment(cost)
        regions = [0] * pos.shape[0]
        for row, col in zip(rows, cols, strict=True):
            regions[int(row)] = int(col)
        return regions


def free_cells(workspace: Workspace, cells: int = PARTITION_CELLS) -> FloatArray:
    """The centres of a regular grid's free cells, about `cells` of them over the free water."""
    x0, y0, width, height = workspace.bounds_m
    cell_m = math.sqrt(max(workspace.free_area_m2, 1e-9) / cells)
    xs = x0 + (np.arange(max(1, math.ceil(width / cell_m))) + 0.5) * cell_m
    ys = y0 + (np.arange(max(1, math.ceil(height / cell_m))) + 0.5) * cell_m
    gx, gy = np.meshgrid(xs, ys)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    free: FloatArray = pts[workspace.points_free(pts)]
    return free


def equal_area_partition(workspace: Workspace, k: int, rounds: int = 40) -> RegionPartition:
    """`k` regions of the free water of about equal area (see `RegionPartition`); deterministic.

    Starts from `k` equal strips along the longer side; each round balances the weights (gradient
    steps on the semi-discrete transport dual: a region short of cells grows) and moves each centre to
    its region's centroid.
    """
    pts = free_cells(workspace)
    if pts.shape[0] < k:
        raise PlanningError(f"too little free water to split between {k} boats")
    _, _, width, height = workspace.bounds_m
    axis = 0 if width >= height else 1
    order = np.argsort(pts[:, axis], kind="stable")
    centres = np.array([pts[group].mean(axis=0) for group in np.array_split(order, k)])
    weights = np.zeros(k)
    target = pts.shape[0] / k
    step_m2 = 0.5 * workspace.free_area_m2 / k
    for _ in range(rounds):
        partition = RegionPartition(centres, weights, axis)
        for _ in range(50):
            counts = np.bincount(partition.region_of(pts), minlength=k)
            short = (target - counts) / target
            if np.max(np.abs(short)) <= PARTITION_TOLERANCE:
                break
            weights = weights + step_m2 * short
            partition = RegionPartition(centres, weights, axis)
        labels = partition.region_of(pts)
        moved = np.array(
            [pts[labels == i].mean(axis=0) if np.any(labels == i) else centres[i] for i in range(k)]
        )
        done = float(np.max(np.linalg.norm(moved - centres, axis=1))) < 1e-3 * math.sqrt(step_m2)
        centres = moved
        if done:
            break
    return _balanced(RegionPartition(centres, weights, axis), pts, target, step_m2)


def _balanced(partition: RegionPartition, pts: FloatArray, target: float, step_m2: float) -> RegionPartition:
    """The weights balanced once more for the final centres (the last move shifted the areas)."""
    weights = partition.weights_m2
    for _ in range(200):
        counts = np.bincount(partition.region_of(pts), minlength=partition.k)
        short = (target - counts) / target
        if np.max(np.abs(short)) <= PARTITION_TOLERANCE:
            break
        weights = weights + 0.5 * step_m2 * short
        partition = dataclasses.replace(partition, weights_m2=weights)
    return partition


@dataclass(frozen=True)
class SectorPartition:
    """The free water split into `k` sectors of about equal area around `anchor_m`.

    For boats launched together from one place (a corner of the area, a slipway): every sector touches
    the launch point, so no boat first crosses another's region to reach its own, as it does with
    compact cells (measured on the Swan window, launched from its south-west corner: the boat of the
    far cell drove about 300 m of its 1000 m to get there, docs/benchmarks/fleet.md). A point's
    sector is found by its bearing from the anchor, counted from `start_rad` (the far side of the
    largest empty bearing gap, so a corner's sectors are not cut in two) against `edges_rad`.
    """

    anchor_m: FloatArray
    start_rad: float
    edges_rad: FloatArray
    """The k - 1 inner edges, radians after `start_rad`, increasing."""
    centres_m: FloatArray
    """Each sector's centroid of free cells (`assign` uses them)."""

    @property
    def k(self) -> int:
        """The number of regions."""
        return int(self.edges_rad.shape[0]) + 1

    def _bearing(self, xs: FloatArray) -> FloatArray:
        pts = np.asarray(xs, dtype=np.float64).reshape(-1, 2) - self.anchor_m
        bearing: FloatArray = np.mod(np.arctan2(pts[:, 1], pts[:, 0]) - self.start_rad, 2.0 * math.pi)
        return bearing

    def region_of(self, xs: FloatArray) -> NDArray[np.intp]:
        """The sector index of each point (n, 2)."""
        labels: NDArray[np.intp] = np.searchsorted(self.edges_rad, self._bearing(xs), side="right")
        return labels

    def in_order(self) -> list[int]:
        """The sectors by decreasing bearing: from a south-west corner, the north-west one first."""
        return list(range(self.k))[::-1]

    def assign(self, positions: Sequence[tuple[float, float]]) -> list[int]:
        """A sector for each boat, all distinct, the least total distance to the sectors' centroids."""
        return RegionPartition(self.centres_m, np.zeros(self.k)).assign(positions)


def sector_partition(workspace: Workspace, k: int, anchor_m: Sequence[float]) -> SectorPartition:
    """`k` sectors of the free water around `anchor_m`, each holding about 1/k of the free cells."""
    pts = free_cells(workspace)
    if pts.shape[0] < k:
        raise PlanningError(f"too little free water to split between {k} boats")
    anchor = np.asarray(anchor_m, dtype=np.float64).reshape(2)
    raw = np.sort(np.mod(np.arctan2(pts[:, 1] - anchor[1], pts[:, 0] - anchor[0]), 2.0 * math.pi))
    gaps = np.diff(np.append(raw, raw[0] + 2.0 * math.pi))
    start = float(raw[(int(np.argmax(gaps)) + 1) % raw.shape[0]])
    partition = SectorPartition(anchor, start, np.zeros(0), np.zeros((1, 2)))
    bearing = np.sort(partition._bearing(pts))
    edges = np.quantile(bearing, np.arange(1, k) / k)
    partition = dataclasses.replace(partition, edges_rad=np.asarray(edges, dtype=np.float64))
    labels = partition.region_of(pts)
    centres = np.array([pts[labels == i].mean(axis=0) if np.any(labels == i) else anchor for i in range(k)])
    return dataclasses.replace(partition, centres_m=centres)


class OwnRegion:
    """A belief that counts only `outside_share` of the map's variance outside the boat's own region.

    Boats of a fleet each explore their own region first: elsewhere the variance is discounted as if
    another boat were about to measure it. The discount scales the variance, so once a boat's region is
    better known than `outside_share` of the rest, the others' regions are worth a visit again.
    """

    def __init__(
        self, belief: Belief, partition: RegionPartition | SectorPartition, region: int, outside_share: float
    ) -> None:
        self.belief = belief
        self.partition = partition
        self.region = region
        self.outside_share = float(outside_share)

    @property
    def hyperparameters(self) -> Any:
        """The map's hyperparameters (the RIG-tree reads the learned noise from them)."""
        return getattr(self.belief, "hyperparameters", None)

    @property
    def kernel(self) -> Any:
        """The map's kernel name (`RoutesToCome` reads it)."""
        return getattr(self.belief, "kernel", "rbf")

    def predict(self, xs: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The map's mean; its variance, times `outside_share` outside the own region."""
        points = np.asarray(xs, dtype=np.float64).reshape(-1, 2)
        mean, var = self.belief.predict(points)
        share = np.where(self.partition.region_of(points) == self.region, 1.0, self.outside_share)
        return as_float_array(mean).reshape(-1), as_float_array(var).reshape(-1) * share


class _WorkspacePlanner(Protocol):
    """A planner that plans in its `workspace` attribute (every planner of this package)."""

    workspace: Workspace

    def plan(self, start: PointLike, belief: Belief, budget_m: float) -> Route: ...

    def reset(self) -> None: ...


class FleetPlanner:
    """`inner`, planning around other boats: see the module docstring.

    A `missiond.planning.protocol.Planner`: `plan` plans among the peers last given to `set_peers`
    (none: exactly `inner`'s plan); `plan_among(peers, ...)` sets them and plans.
    """

    def __init__(
        self, inner: _WorkspacePlanner, options: CoordinationOptions | None = None, vehicle_id: str = ""
    ) -> None:
        self.inner = inner
        self.vehicle_id = vehicle_id
        """This boat's id: with the peers' ids it orders the boats onto the partition's regions."""
        self.workspace = inner.workspace
        self.options = options or CoordinationOptions()
        self.peers: tuple[PeerRoute, ...] = ()
        self.starts_in_zone = 0
        """Plans whose start lay within `separation_m` of a peer (a disc was cut out to leave)."""
        self.partition: RegionPartition | SectorPartition | None = None
        """The fleet's equal-area regions (with `outside_region_variance` < 1 and peers to plan among)."""
        self.region: int | None = None
        """This boat's region of `partition`."""
        self._fleet: frozenset[str] = frozenset()
        self._partitions: dict[int, RegionPartition | SectorPartition] = {}

    def reset(self) -> None:
        """Reset the inner planner (the peers are kept: they are the world, not the planner's state)."""
        self.inner.reset()

    def set_peers(self, peers: Sequence[PeerRoute]) -> None:
        """The other boats the next plans are made around."""
        self.peers = tuple(peers)

    def plan_among(
        self, peers: Sequence[PeerRoute], start: PointLike, belief: Belief, budget_m: float
    ) -> Route:
        """`set_peers(peers)`, then `plan(start, belief, budget_m)`."""
        self.set_peers(peers)
        return self.plan(start, belief, budget_m)

    def plan(self, start: PointLike, belief: Belief, budget_m: float) -> Route:
        """The inner planner's route on the routes-to-come belief, in the workspace less the peers' zones."""
        if not self.peers:
            return self.inner.plan(start, belief, budget_m)
        root = self.workspace.check_start(start)
        workspace = self._workspace_around(root)
        inputs = np.vstack(
            [p.samples_to_come(self.options.route_spacing_m, self.options.count_goal) for p in self.peers]
        )
        if inputs.shape[0] > MAX_PSEUDO_INPUTS:  # widen the spacing evenly rather than drop a route
            inputs = inputs[np.linspace(0, inputs.shape[0] - 1, MAX_PSEUDO_INPUTS).astype(int)]
        counted: Belief = RoutesToCome(belief, inputs, self.options)
        if self.options.outside_region_variance < 1.0:
            partition, region = self._update_region(root)
            counted = OwnRegion(counted, partition, region, self.options.outside_region_variance)
        self.inner.workspace = workspace
        try:
            return self.inner.plan(root, counted, budget_m)
        finally:
            self.inner.workspace = self.workspace

    def _update_region(self, root: FloatArray) -> tuple[RegionPartition | SectorPartition, int]:
        """This boat's region, chosen again whenever the fleet's boats change (one joined or was dropped).

        The partition depends on the workspace and the number of boats only, so every boat computes the
        same one. With a `vehicle_id` the i-th boat by id takes the i-th region along the longer side:
        every boat agrees, whenever it plans. Without one, the boats' positions now are assigned to the
        nearest regions (measured: boats planning a few seconds apart then chose the same region once).
        """
        fleet = frozenset(p.vehicle_id for p in self.peers)
        if fleet == self._fleet and self.partition is not None and self.region is not None:
            return self.partition, self.region
        k = len(self.peers) + 1
        if k not in self._partitions:
            anchor = self.options.region_anchor_m
            self._partitions[k] = (
                sector_partition(self.workspace, k, anchor)
                if anchor
                else equal_area_partition(self.workspace, k)
            )
        self.partition, self._fleet = self._partitions[k], fleet
        if self.vehicle_id:
            ids = sorted({self.vehicle_id, *fleet})
            self.region = self.partition.in_order()[ids.index(self.vehicle_id)]
        else:
            positions = [(float(root[0]), float(root[1]))] + [p.position for p in self.peers]
            self.region = self.partition.assign(positions)[0]
        logger.info("fleet of %d: this boat explores region %d first", k, self.region)
        return self.partition, self.region

    def _workspace_around(self, root: FloatArray) -> Workspace:
        """The workspace less every peer's zone; a start already too close only may not come closer."""
        zones = []
        for peer in self.peers:
            separation = self.options.separation_m
            now_m = min_separation_m(root.reshape(1, 2), peer)
            if now_m < separation:  # e.g. the other boat's survey crossed our route's end
                self.starts_in_zone += 1
                separation = ESCAPE_FRACTION * now_m
            if separation > 0.0:
                zones.append(peer.keep_out(separation))
        if not zones:
            return self.workspace
        try:
            return self.workspace.excluding(shapely.union_all(zones))
        except PlanningError as exc:  # the peers' zones cover all the water: plan as if alone
            logger.warning("the other boats' zones leave no free space (%s); planning without them", exc)
            return self.workspace


class PeerBook:
    """The other boats as last heard, for the plan: a boat whose liveliness is lost leaves it after a grace.

    `heard(peer, now_s)` keeps a boat's newest position and route; `lost(vehicle_id, now_s)` notes that
    its liveliness token went away. `current(now_s)` gives the boats to plan around: every one heard,
    except those lost for `timeout_s` or longer (`fleet.peer_timeout_s`, mission seconds: a link loss
    shorter than that keeps a boat in the plan; at `scaled:N` the wall grace is timeout_s / N, so at a
    fast clock a router restart of a few wall seconds does drop it until it is heard again). A dropped
    boat's samples stay in the map; its area is simply planned as unknown again. A boat heard again
    after it was lost is back.
    """

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = float(timeout_s)
        self._peers: dict[str, PeerRoute] = {}
        self._lost_at_s: dict[str, float] = {}

    def heard(self, peer: PeerRoute, now_s: float) -> None:
        """`peer`'s newest position and route (it is alive again if it was lost)."""
        self._peers[peer.vehicle_id] = peer
        self._lost_at_s.pop(peer.vehicle_id, None)

    def lost(self, vehicle_id: str, now_s: float) -> None:
        """`vehicle_id`'s liveliness token disappeared at `now_s`."""
        if vehicle_id in self._peers:
            self._lost_at_s.setdefault(vehicle_id, now_s)

    def current(self, now_s: float) -> tuple[PeerRoute, ...]:
        """The boats to plan around at `now_s`; those lost for `timeout_s` are forgotten."""
        for vehicle_id, since_s in list(self._lost_at_s.items()):
            if now_s - since_s >= self.timeout_s:
                del self._peers[vehicle_id], self._lost_at_s[vehicle_id]
        return tuple(self._peers[k] for k in sorted(self._peers))


def min_separation_m(route: FloatArray, peer: PeerRoute) -> float:
    """The least distance between a route (polyline) and a peer's position and route, metres."""
    pts = np.asarray(route, dtype=np.float64).reshape(-1, 2)
    mine: BaseGeometry = Point(pts[0]) if pts.shape[0] == 1 else LineString(pts)
    track = peer.track
    theirs: BaseGeometry = Point(track[0]) if track.shape[0] == 1 else LineString(track)
    return float(mine.distance(theirs))
