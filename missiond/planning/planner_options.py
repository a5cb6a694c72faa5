"""The `[planner]` table: which planner a mission flies and the paper's knobs, declared once.

`PlannerOptions` is the config table itself (the loader fills it from TOML, the docs reference is
generated from it) and gives each planner its own options from the shared knobs. Each knob copies the
default, range and doc of the planner field it feeds (`RRTStarOptions.epsilon`, ...), so it is declared
once, beside the planner that uses it. The baselines take `decision_radius_m` as their horizon and the
RRT*'s step and rewiring radius, so that all planners are compared at the same reach.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal, get_args, get_type_hints

from missiond.options import Options, check_choice, option
from missiond.planning.lawnmower import LawnmowerOptions
from missiond.planning.objective import OBJECTIVES
from missiond.planning.protocol import Planner
from missiond.planning.random_planner import RandomPlannerOptions
from missiond.planning.rig_tree import RIGTreeOptions
from missiond.planning.rrt_star import RRTStarOptions
from missiond.planning.workspace import Workspace


def _like(options: type[Options], name: str, doc: str = "") -> Any:
    """Field `name` of a planner's options class again, with its default, range and doc (or `doc`)."""
    source = next(f for f in dataclasses.fields(options) if f.name == name)  # type: ignore[arg-type]
    meta = source.metadata
    return option(
        source.default, meta["min"], meta["max"], open_low=meta["min_exclusive"], doc=doc or meta["doc"]
    )


@dataclass(frozen=True)
class PlannerOptions(Options):
    """The informative planner and the paper's knobs (epsilon, n_max, decision radius r).

    The baselines use `decision_radius_m` as their horizon so that all planners are comparable; the
    lawnmower fits its lane spacing to the budget unless `line_spacing_m` is set. One default departs
    from the paper: `completion = "x_star"` (see `missiond.planning.rrt_star`); `"none"` is the paper.
    """

    kind: Literal["rrtstar", "rigtree", "random", "lawnmower"] = option(
        "rrtstar", doc="the paper's RRT*, or a baseline"
    )
    epsilon: float = _like(RRTStarOptions, "epsilon")
    n_max: int = _like(RRTStarOptions, "n_max")
    decision_radius_m: float = _like(
        RRTStarOptions,
        "decision_radius_m",
        "r: the chosen node lies within r of the root; baselines' horizon",
    )
    step_m: float = _like(RRTStarOptions, "step_m")
    rewire_radius_m: float = _like(
        RRTStarOptions, "rewire_radius_m", "RRT* rewiring radius; the RIG-tree's near radius"
    )
    completion: Literal["none", "x_star"] = option(
        "x_star",
        doc='score S by the route on to x* ("x_star", measured better on the Swan window) or alone '
        '("none", the paper)',
    )
    completion_blocked: Literal["skip", "cut"] = _like(RRTStarOptions, "completion_blocked")
    final_horizon_m: float | None = _like(RRTStarOptions, "final_horizon_m")
    footprint_m: float | None = _like(RRTStarOptions, "footprint_m")
    footprint_kind: Literal["share", "variance"] = _like(RRTStarOptions, "footprint_kind")
    objective: Literal["entropy", "sd", "variance", "gradient"] = _like(RRTStarOptions, "objective")
    gradient_weight: float = _like(RRTStarOptions, "gradient_weight")
    line_spacing_m: float | None = _like(LawnmowerOptions, "line_spacing_m")
    replan_at_fraction: float = option(
        0.7, 0.0, 1.0, open_low=True, doc="replan when this much of the current route is driven"
    )
    seed: int = option(0, doc="seed of the planner's random generator")

    def __post_init__(self) -> None:
        super().__post_init__()
        check_choice("kind", self.kind, get_args(get_type_hints(PlannerOptions)["kind"]))
        check_choice("completion_blocked", self.completion_blocked, ("skip", "cut"))
        check_choice("footprint_kind", self.footprint_kind, ("share", "variance"))
        check_choice("objective", self.objective, OBJECTIVES)

    def rrt_star(self) -> RRTStarOptions:
        """The options of `InformativeRRTStar`."""
        return RRTStarOptions(
            epsilon=self.epsilon,
            n_max=self.n_max,
            decision_radius_m=self.decision_radius_m,
            step_m=self.step_m,
            rewire_radius_m=self.rewire_radius_m,
            completion=self.completion,
            completion_blocked=self.completion_blocked,
            final_horizon_m=self.final_horizon_m,
            footprint_m=self.footprint_m,
            footprint_kind=self.footprint_kind,
            objective=self.objective,
            gradient_weight=self.gradient_weight,
            seed=self.seed,
        )

    def rig_tree(self) -> RIGTreeOptions:
        """The options of `RIGTree`: the decision radius as horizon, the same step and reach."""
        return RIGTreeOptions(
            horizon_m=self.decision_radius_m,
            n_max=self.n_max,
            step_m=self.step_m,
            near_radius_m=self.rewire_radius_m,
            seed=self.seed,
        )

    def random(self) -> RandomPlannerOptions:
        """The options of `RandomPlanner`: the decision radius as horizon."""
        return RandomPlannerOptions(horizon_m=self.decision_radius_m, seed=self.seed)

    def lawnmower(self) -> LawnmowerOptions:
        """The options of `Lawnmower`."""
        return LawnmowerOptions(line_spacing_m=self.line_spacing_m, seed=self.seed)

    def build(self, workspace: Workspace) -> Planner:
        """The planner of `kind` in `workspace` (`missiond.planning.registry.PLANNERS`)."""
        # Imported here: the registry imports this module for the options methods its entries name.
        from missiond.planning.registry import build_planner

        return build_planner(self, workspace)
