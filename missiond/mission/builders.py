"""Turn the mission configuration into the pure cores that need the GP: regressor, planner.

The field (`missiond.field.build_field`) and the workspace (`missiond.mission.world`) are built without
it: the preflight check needs no torch.
"""

from __future__ import annotations

from missiond.gp import SVGP, ExactGP, ExactGPOptions, MapperOptions, Regressor, StreamingSGP, SVGPOptions
from missiond.planning import PlannerOptions, Workspace
from missiond.planning.protocol import Planner

__all__ = ["build_planner", "build_regressor"]


def build_regressor(options: MapperOptions, time_scale: float = 1.0) -> Regressor:
    """The configured regressor; learning may take its share of the update period at ``time_scale`` x."""
    regressor_options = options.regressor_options(time_scale)
    learn, seed = options.learn_hyperparameters, options.seed
    if isinstance(regressor_options, ExactGPOptions):
        return ExactGP(regressor_options, learn_hyperparameters=learn, seed=seed)
    if isinstance(regressor_options, SVGPOptions):
        return SVGP(regressor_options, learn_hyperparameters=learn, seed=seed)
    return StreamingSGP(regressor_options, learn_hyperparameters=learn, seed=seed)


def build_planner(section: PlannerOptions, workspace: Workspace) -> Planner:
    """The configured planner; the baselines' horizon is the decision radius r."""
    return section.build(workspace)
