"""The paper's planner: an RRT* grown toward the entropy maximiser x*, cut at the decision radius r.

Algorithm 2 of the paper, per replan from the root nu_0 = `start`:

1. x* = argmax_x H(x), H(x) = 1/2 log(2 pi e var(x)) (`acquisition.maximise_entropy`).
2. Grow an RRT* from the root until it holds `n_max` nodes: the target is x* with probability epsilon,
   else a uniform free point; steer `step_m` from the nearest node; choose the parent of least path
   cost d among collision-free neighbours within `rewire_radius_m`; rewire neighbours through the new
   node where that shortens their d, shifting the costs of their descendants.
3. Evaluate H at every node in one batched `predict`, accumulate h(v) = h(parent) + (entropy gained on
   the edge), and return root -> S, S = argmax I(v) = h(v) / d(v) over nodes with d(v) <= min(r, budget).

Choices beyond the paper, each an option:

- `entropy_weighting="length"` (default) accumulates h(v) = h(p) + |v - p| (H(v) + H(p)) / 2, so
  I(v) = h(v) / d(v) is exactly the length-weighted mean entropy along the path. The paper's literal
  h(v) = h(p) + H(v) (`"node"`) makes I depend on node spacing and on the units of the field (adding a
  constant to H, i.e. rescaling the field, then changes which path wins).
- Random targets are drawn within `sampling_radius_m` of the root (default min(r, budget)): only nodes within
  path length r can be chosen, so uniform sampling over a 2 km map would waste almost every node.
  `float("inf")` samples the whole reachable free space, as in the paper.
- S must lie at least `min_path_fraction * min(r, budget)` from the root along the tree (if any node
  does), so the path is long enough for the next replan to finish before the boat reaches its end;
  the last plan (budget below r) must spend the budget, to within a step (or a tenth of it).
- Nodes beyond min(r, budget) are not added, so every node counts toward the choice of S.
- `objective` (default `"entropy"`, the paper) is what is averaged along the route: the entropy, the
  posterior variance (`"variance"`) or the variance weighted by the mean's slope (`"gradient"`); see
  `missiond.planning.objective`. H is still what `info.mean_entropy_nats` reports.
- `footprint_m` (unset by default): the variance is scaled by the free share of a disc of that
  radius around each point before the objective, so the edges of the field and of obstacles, where a
  stationary GP's variance is highest, stop drawing the boat along them.
- `final_horizon_m` (unset by default): once the budget left is at most this, a plan may span all of
  it (r grows to the budget, `n_max` in proportion, up to `final_nodes_factor` times; S at least
  `min_path_fraction` of it away), so the end of the survey is chosen over routes that reach the
  largest unmapped area instead of r-long pieces that each fill the nearest gap.
- `completion="x_star"` scores each candidate S by the mean entropy of the route root -> S -> x*, the
  straight segment on to x* sampled at `completion_points` points (with length weighting only). The
  paper's score sees only the r-disc: with r small against the workspace, the best path in the disc
  fills a local gap and the boat wanders (on the Swan window, 60 m in 500 m, whole missions spent in
  one third of it). The completion brings in where the unmapped field is; near x* it fades out.

State between calls: none by default. The daemon passes the end of the previous path as the next
`start`. With `warm_start=True`, a plan whose start equals the previous S reuses the subtree below S
(its costs re-rooted; entropies are always re-evaluated on the new belief). `reset()` drops that tree
and reseeds the generator, so a reset planner repeats its plans exactly. Not thread-safe.

Example::

    planner = InformativeRRTStar(ws, RRTStarOptions(epsilon=0.1, n_max=300, decision_radius_m=30.0, seed=0))
    path = planner.plan(start=(5.0, 5.0), belief=gp, budget_m=400.0)
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from missiond.options import InvalidOptionError, Options, check_choice, option
from missiond.planning.acquisition import AcquisitionOptions, maximise_entropy
from missiond.planning.entropy import VAR_FLOOR, length_weighted_mean, variance_at
from missiond.planning.errors import PlanningError
from missiond.planning.objective import (
    OBJECTIVES,
    ObjectiveName,
    footprint_share,
    footprint_variance,
    objective_at,
)
from missiond.planning.protocol import Belief, PointLike
from missiond.planning.request import PlanRequest
from missiond.planning.route import Route
from missiond.planning.timing import Stopwatch
from missiond.planning.tree import Tree, TreeSnapshot
from missiond.planning.workspace import Workspace

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class RRTStarOptions(Options):
    """Settings of `InformativeRRTStar` (metres, counts, probabilities).

    Defaults: r = 30 m and epsilon = 0.1 as in the paper's best run; a 3 m step gives about one node per
    10 m^2 of the r-disc at n_max = 300; the 6 m rewiring radius (two steps) is the usual RRT* choice.
    """

    epsilon: float = option(0.1, 0.0, 1.0, doc="probability of steering toward x* = argmax entropy")
    n_max: int = option(300, 2, 100000, doc="tree nodes per replan")
    decision_radius_m: float = option(
        30.0, 0.0, 10000.0, open_low=True, doc="r: the chosen node lies within path length r of the root"
    )
    step_m: float = option(3.0, 0.0, 1000.0, open_low=True, doc="steering step from the nearest node")
    rewire_radius_m: float = option(6.0, 0.0, 1000.0, open_low=True, doc="choose-parent and rewire radius")
    seed: int | None = option(0, doc="seed of the planner's random generator (None: fresh entropy)")
    sampling_radius_m: float | None = option(
        None, 0.0, None, open_low=True, doc="random targets within this of the root (None: min(r, budget))"
    )
    min_path_fraction: float = option(
        0.5, 0.0, 1.0, doc="S lies at least this fraction of min(r, budget) from the root, if any node does"
    )
    min_step_m: float = option(
        0.3, 0.0, None, open_low=True, doc="targets closer than this to the tree are skipped"
    )
    entropy_weighting: Literal["length", "node"] = option(
        "length", doc="h(v): length-weighted entropy along the edges, or the paper's sum over nodes"
    )
    completion: Literal["none", "x_star"] = option(
        "none", doc="score S alone (the paper), or by the route root -> S -> x* (straight on to x*)"
    )
    completion_points: int = option(8, 1, 256, doc="entropy samples on each straight completion to x*")
    completion_blocked: Literal["skip", "cut"] = option(
        "skip",
        doc="completion points in obstacles or on land: skipped (the rest counts), or the completion "
        "ends at the first one",
    )
    max_iterations_factor: int = option(10, 1, None, doc="at most this many times n_max growth steps")
    warm_start: bool = option(False, doc="reuse the subtree below S when the next start is S")
    footprint_m: float | None = option(
        None,
        0.0,
        None,
        open_low=True,
        doc="scale the variance by the free share of a disc this wide around each point (unset: off)",
    )
    footprint_kind: Literal["share", "variance"] = option(
        "share",
        doc="footprint_m: scale by the disc's free share, or use its mean variance (land as zero)",
    )
    final_horizon_m: float | None = option(
        None, 0.0, None, open_low=True, doc="with at most this budget left, one plan spans all of it"
    )
    final_nodes_factor: float = option(
        4.0, 1.0, 100.0, doc="final_horizon_m: n_max grows with the horizon / r, at most this many times"
    )
    objective: ObjectiveName = option(
        "entropy",
        doc="averaged along the route: the paper's entropy, the sd, the variance, or slope-weighted variance",
    )
    gradient_weight: float = option(
        1.0, 0.0, None, doc='"gradient" objective: kappa in var * (1 + kappa * slope^2)'
    )
    acquisition: AcquisitionOptions = field(default_factory=AcquisitionOptions)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.min_step_m >= self.step_m:
            raise InvalidOptionError(
                "min_step_m", f"{self.min_step_m:g} must be smaller than step_m ({self.step_m:g})"
            )
        check_choice("completion", self.completion, ("none", "x_star"))
        check_choice("completion_blocked", self.completion_blocked, ("skip", "cut"))
        check_choice("footprint_kind", self.footprint_kind, ("share", "variance"))
        check_choice("objective", self.objective, OBJECTIVES)
        check_choice("entropy_weighting", self.entropy_weighting, ("length", "node"))


class InformativeRRTStar:
    """RRT* informative replanner of the paper (see the module docstring for the algorithm).

    After each `plan`, `last_tree` holds a `TreeSnapshot` of the tree (positions, parents, d, H, h) for
    tests, plots and logs. Example::

        planner = InformativeRRTStar(ws, RRTStarOptions(n_max=300, seed=0))
        path = planner.plan((5.0, 5.0), gp, budget_m=400.0)
        next_path = planner.plan(path.end, gp, budget_m=400.0 - path.length_m)
    """

    def __init__(self, workspace: Workspace, options: RRTStarOptions | None = None) -> None:
        self.workspace = workspace
        self.options = options or RRTStarOptions()
        self._rng = np.random.default_rng(self.options.seed)
        self._warm: Tree | None = None
        self.last_tree: TreeSnapshot | None = None

    def reset(self) -> None:
        """Forget the warm tree and reseed: the next plans repeat those of a fresh planner."""
        self._rng = np.random.default_rng(self.options.seed)
        self._warm = None
        self.last_tree = None

    def plan(self, start: PointLike, belief: Belief, budget_m: float) -> Route:
        """The informative path from `start`, at most min(r, `budget_m`) long (see the module docstring)."""
        request = PlanRequest.open(self, self.workspace, start, budget_m)
        if request.exhausted:
            self._warm = None
            return request.empty()
        root, watch = request.root, request.watch
        ws = self.workspace.reachable_from(root)
        opts = self.options
        final = opts.final_horizon_m is not None and request.budget_m <= opts.final_horizon_m
        limit = request.budget_m if final else min(opts.decision_radius_m, request.budget_m)
        n_max = self._n_max(limit) if final else opts.n_max
        acq = maximise_entropy(ws, belief, self._rng, opts.acquisition)
        watch.add("acquisition", acq.seconds)
        watch.add("acquisition_predict", acq.predict_seconds)
        tree = self._initial_tree(root, limit, n_max)
        self._grow(tree, ws, acq.x_star, limit, watch, n_max)
        with watch("gp_predict"):
            entropy, value = self._values(belief, tree.xy[: tree.n])
        with watch("select"):
            h = self._cumulative_entropy(tree, value)
        completion = None
        if opts.completion == "x_star" and opts.entropy_weighting == "length":
            with watch("gp_predict"):
                completion = self._completion(tree, ws, belief, acq.x_star, value)
        with watch("select"):
            last = request.budget_m < opts.decision_radius_m  # the budget, not r, bounds this plan
            best = self._choose(tree, h, limit, completion, last)
        self.last_tree = tree.snapshot(entropy, h)
        x_star = (float(acq.x_star[0]), float(acq.x_star[1]))
        if best is None:
            self._warm = None
            reason = f"no collision-free step of {opts.step_m:g} m from the start (boxed in)"
            return request.empty(reason, nodes=tree.n, x_star=x_star)
        idx = tree.path_to(best)
        self._warm = tree.subtree(best, limit) if opts.warm_start else None
        points = tree.xy[idx].copy()
        info = request.info(
            nodes=tree.n,
            expected_information=float(h[best] / tree.cost[best]),
            mean_entropy_nats=length_weighted_mean(points, entropy[idx]),
            x_star=x_star,
        )
        path = Route(points, info)
        logger.debug(
            "replan from (%.1f, %.1f): %d nodes, path %.1f m, I = %.3f, %.3f s",
            root[0],
            root[1],
            tree.n,
            path.length_m,
            path.info.expected_information,
            path.info.seconds,
        )
        return path

    def _values(
        self, belief: Belief, xs: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(entropy, objective value) at `xs`: the score's value and the entropy the route reports."""
        opts = self.options
        share = None
        if opts.footprint_m is not None and opts.footprint_kind == "variance":
            disc = footprint_variance(belief, self.workspace.points_free, xs, opts.footprint_m)
            centre = variance_at(belief, xs)
            share = np.maximum(disc, VAR_FLOOR) / centre
        elif opts.footprint_m is not None:
            share = footprint_share(self.workspace.points_free, xs, opts.footprint_m)
        return objective_at(belief, xs, opts.objective, opts.gradient_weight, 0.5 * opts.step_m, share)

    # --- growth --------------------------------------------------------------------------------------

    def _n_max(self, limit_m: float) -> int:
        """Nodes for a final plan `limit_m` long: n_max * limit / r, within [n_max, factor * n_max]."""
        opts = self.options
        grown = opts.n_max * max(1.0, min(opts.final_nodes_factor, limit_m / opts.decision_radius_m))
        return round(grown)

    def _initial_tree(self, root: NDArray[np.float64], limit_m: float, n_max: int) -> Tree:
        warm = self._warm
        if warm is not None and np.allclose(warm.xy[0], root, atol=1e-6):
            pruned = warm.subtree(0, limit_m)
            pruned.xy[0] = root
            return pruned
        return Tree(root, capacity=n_max + 1)

    def _grow(
        self,
        tree: Tree,
        ws: Workspace,
        x_star: NDArray[np.float64],
        limit_m: float,
        watch: Stopwatch,
        n_max: int,
    ) -> None:
        """Add nodes until n_max (or the iteration cap, when the free space around the root is tight)."""
        opts = self.options
        rng = self._rng
        radius = limit_m if opts.sampling_radius_m is None else opts.sampling_radius_m
        root = tree.xy[0].copy()
        samples = np.zeros((0, 2))
        used = 0
        r2 = opts.rewire_radius_m**2
        for _ in range(opts.max_iterations_factor * n_max):
            if tree.n >= n_max:
                break
            if rng.random() < opts.epsilon:
                target = x_star
            else:
                if used == samples.shape[0]:
                    with watch("sampling"):
                        samples = self._samples(ws, rng, root, radius)
                    used = 0
                target = samples[used]
                used += 1
            with watch("nearest_rewire"):
                xy = tree.xy[: tree.n]
                d2 = np.einsum("ij,ij->i", xy - target, xy - target)
                nearest = int(np.argmin(d2))
                dist = math.sqrt(float(d2[nearest]))
                if dist < opts.min_step_m:
                    continue
                new = xy[nearest] + (target - xy[nearest]) * min(1.0, opts.step_m / dist)
                dn2 = np.einsum("ij,ij->i", xy - new, xy - new)
                if float(dn2.min()) < opts.min_step_m**2:
                    continue
                near = np.flatnonzero(dn2 <= r2)
                if near.size == 0:
                    near = np.array([nearest], dtype=np.intp)
                dn = np.sqrt(dn2[near])
            with watch("collision"):
                free = ws.segments_free(xy[near], np.broadcast_to(new, (near.size, 2)))
            if not free.any():
                continue
            with watch("nearest_rewire"):
                via = np.where(free, tree.cost[near] + dn, np.inf)
                k = int(np.argmin(via))
                cost_new = float(via[k])
                if cost_new > limit_m + 1e-9:
                    continue
                i_new = tree.add(new, int(near[k]), cost_new)
                better = free & (cost_new + dn < tree.cost[near] - 1e-9)
                for j, dj in zip(near[better], dn[better], strict=True):
                    tree.reparent(int(j), i_new, cost_new + float(dj))

    def _samples(
        self, ws: Workspace, rng: np.random.Generator, root: NDArray[np.float64], radius_m: float
    ) -> NDArray[np.float64]:
        """A batch of uniform free targets within `radius_m` of the root (the whole space if too tight)."""
        batch = 128
        if math.isfinite(radius_m):
            try:
                return ws.sample_free(rng, batch, center=root, radius_m=radius_m)
            except PlanningError:
                logger.debug("free space within %.1f m of the root is tight; sampling everywhere", radius_m)
        return ws.sample_free(rng, batch)

    # --- choice of S ---------------------------------------------------------------------------------

    def _cumulative_entropy(self, tree: Tree, entropy: NDArray[np.float64]) -> NDArray[np.float64]:
        """h(v) over the tree, parents before children."""
        order = tree.bfs_order()
        h = np.zeros(tree.n)
        parent, xy = tree.parent, tree.xy
        if self.options.entropy_weighting == "node":
            h[0] = entropy[0]
            for v in order[1:]:
                h[v] = h[parent[v]] + entropy[v]
            return h
        child = order[1:]
        par = parent[child]
        gain = 0.5 * (entropy[child] + entropy[par]) * np.linalg.norm(xy[child] - xy[par], axis=1)
        for v, g in zip(child, gain, strict=True):
            h[v] = h[parent[v]] + g
        return h

    def _completion(
        self,
        tree: Tree,
        ws: Workspace,
        belief: Belief,
        x_star: NDArray[np.float64],
        node_value: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Per node v: the length |v - x*| and the entropy integral of the straight segment v -> x*.

        Why: S is chosen within r of the root, and the entropy inside that disc says little about where
        the unmapped field is once r is small against the workspace (60 m in a 500 m window): the path
        that is best inside the disc fills a local gap and the boat wanders. Scoring the route on to x*
        (the entropy maximiser, already found) adds what lies beyond the disc: nodes from which the way
        to the unmapped field is informative win, and near x* the local entropy decides again.
        """
        k = self.options.completion_points
        xy = tree.xy[: tree.n]
        fractions = (np.arange(k) + 0.5) / k
        points = (xy[:, None, :] + fractions[None, :, None] * (x_star - xy)[:, None, :]).reshape(-1, 2)
        value = self._values(belief, points)[1].reshape(tree.n, k)
        # Points on land or in an obstacle are never sampled and their variance stays high: counted,
        # they would draw the boat toward obstacles. A segment with no free point counts as its start.
        free = ws.points_free(points).reshape(tree.n, k)
        length = np.linalg.norm(x_star - xy, axis=1)
        if self.options.completion_blocked == "cut":
            return self._cut_completion(free, value, length)
        count = free.sum(axis=1)
        summed = np.where(free, value, 0.0).sum(axis=1)
        mean = np.where(count > 0, summed / np.maximum(count, 1), node_value)
        return length, length * mean

    @staticmethod
    def _cut_completion(
        free: NDArray[np.bool_], value: NDArray[np.float64], length: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The completion up to its first blocked point only: the line of sight toward x*.

        Why: skipping blocked points leaves a segment behind an obstacle with only its far, unmapped
        end counted, so the nodes behind an obstacle score as if x* were in view and the boat loiters
        there (seen with the variance objective, whose contrast is far larger than entropy's).
        """
        k = free.shape[1]
        seen = np.cumprod(free, axis=1).astype(bool)  # True up to the first blocked point
        count = seen.sum(axis=1)
        seen_length = length * count / k
        summed = np.where(seen, value, 0.0).sum(axis=1)
        return seen_length, seen_length * summed / np.maximum(count, 1)

    def _choose(
        self,
        tree: Tree,
        h: NDArray[np.float64],
        limit_m: float,
        completion: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
        last: bool = False,
    ) -> int | None:
        """S = argmax h / d among nodes at least min_path_fraction * limit away (if any), else all.

        With a completion (length, entropy integral to x*), the mean entropy is that of the whole route
        root -> S -> x*: (h + completion) / (d + length).
        """
        if tree.n < 2:
            return None
        d = tree.cost[1 : tree.n]
        if completion is None:
            score = h[1 : tree.n] / d
        else:
            length, integral = completion[0][1:], completion[1][1:]
            score = (h[1 : tree.n] + integral) / (d + length)
        # The last plan spends what is left (within a step): a shorter one would end the mission
        # early, or below the follower's switch radius, be a route it cannot drive.
        fraction = self.options.min_path_fraction
        slack_m = min(self.options.step_m, 0.1 * limit_m)
        floor_m = max(fraction * limit_m, limit_m - slack_m) if last else fraction * limit_m
        far = d >= floor_m - 1e-9
        if far.any():
            score = np.where(far, score, -np.inf)
        return 1 + int(np.argmax(score))
