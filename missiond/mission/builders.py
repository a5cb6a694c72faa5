"""Turn the mission configuration into the pure cores that need the GP: regressor, planner.

The field (`missiond.field.build_field`) and the workspace (`missiond.mission.world`) are built without
it: the preflight check needs no torch.
"""

from __future__ import annotations

import dataclasses

from missiond.gp import MapperOptions, Regressor
from missiond.gp.registry import regressor_class
from missiond.planning import PlannerOptions, Workspace
from missiond.planning.protocol import Planner

__all__ = ["build_planner", "build_regressor"]


def build_regressor(
    options: MapperOptions, time_scale: float = 1.0, *, capped_by_steps: bool = False
) -> Regressor:
    """The configured regressor; learning may take its share of the update period at ``time_scale`` x.

    With `capped_by_steps`, learning has no wall-clock cap, only its step limits: the benchmark's runs
    then give the same numbers on any machine load (a wall cap would stop learning where the CPU is slow).
    """
    regressor_options = options.regressor_options(time_scale)
    if capped_by_steps:
        regressor_options = dataclasses.replace(regressor_options, max_learning_s=None)
    build = regressor_class(options.model)
    return build(regressor_options, learn_hyperparameters=options.learn_hyperparameters, seed=options.seed)


def build_planner(section: PlannerOptions, workspace: Workspace) -> Planner:
    """The configured planner; the baselines' horizon is the decision radius r."""
    return section.build(workspace)
