"""The route the boat starts on: the paper's Algorithm 1, line 1 (a random collision-free survey).

A resumed mission that already has a belief plans on it instead; if that plan is empty, it surveys.
The survey is long enough to still be driving when the first batch is learned and the first replan
is ready: at least two GP update periods at cruise speed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from missiond.planning import PlanningError, RandomPlanner, RandomPlannerOptions, Route, Workspace
from missiond.planning.flat_belief import FlatBelief
from missiond.planning.protocol import Belief, Planner


@dataclass(frozen=True)
class SurveyPlan:
    """How the first route is made."""

    initial_survey_s: float
    update_period_s: float
    cruise_speed_mps: float
    seed: int

    @property
    def length_m(self) -> float:
        """The survey's length: its time, at least two update periods, at cruise speed."""
        return max(self.initial_survey_s, 2.0 * self.update_period_s) * self.cruise_speed_mps


def initial_route(
    plan: SurveyPlan,
    workspace: Workspace,
    planner: Planner,
    start: NDArray[np.float64],
    belief: Belief | None,
    budget_left_m: float,
) -> Route:
    """A plan on `belief` when there is one and it is not empty, else a random survey from `start`."""
    if belief is not None:
        route = planner.plan(start, belief, budget_left_m)
        if not route.is_empty:
            return route
    options = RandomPlannerOptions(horizon_m=plan.length_m, seed=plan.seed)
    survey = RandomPlanner(workspace, options).plan(start, FlatBelief(), plan.length_m)
    if survey.is_empty:
        raise PlanningError(f"no initial survey from {start.tolist()}: {survey.info.reason}")
    return survey
