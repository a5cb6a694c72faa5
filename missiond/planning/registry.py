"""Planners by name: the `[planner] kind` a config names -> the class that plans, and its options.

Every planner takes a workspace and its own frozen options; `PlannerOptions` derives each planner's
options from the table's shared knobs (the baselines' horizon is the decision radius r). An entry pairs
the two, so adding a planner is one line here and its name in `PlannerOptions.kind` (a test checks
that both list the same names).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Generic, TypeVar

from missiond.errors import ConfigError
from missiond.planning.lawnmower import Lawnmower
from missiond.planning.planner_options import PlannerOptions
from missiond.planning.protocol import Planner
from missiond.planning.random_planner import RandomPlanner
from missiond.planning.rig_tree import RIGTree
from missiond.planning.rrt_star import InformativeRRTStar
from missiond.planning.workspace import Workspace

OptionsT = TypeVar("OptionsT")


@dataclass(frozen=True)
class PlannerEntry(Generic[OptionsT]):
    """A planner class and the `PlannerOptions` method that gives it its own options."""

    cls: Callable[[Workspace, OptionsT], Planner]
    options: Callable[[PlannerOptions], OptionsT]

    def build(self, workspace: Workspace, section: PlannerOptions) -> Planner:
        """The planner in `workspace`, with its options from the `[planner]` table."""
        return self.cls(workspace, self.options(section))


def _entry(
    cls: Callable[[Workspace, OptionsT], Planner], options: Callable[[PlannerOptions], OptionsT]
) -> PlannerEntry[Any]:
    """An entry whose class and options method mypy has checked agree (the mapping's `Any` would not)."""
    return PlannerEntry(cls, options)


PLANNERS: Mapping[str, PlannerEntry[Any]] = MappingProxyType(
    {
        "rrtstar": _entry(InformativeRRTStar, PlannerOptions.rrt_star),  # the paper's replanner
        "rigtree": _entry(RIGTree, PlannerOptions.rig_tree),
        "random": _entry(RandomPlanner, PlannerOptions.random),
        "lawnmower": _entry(Lawnmower, PlannerOptions.lawnmower),
    }
)
"""`[planner] kind` -> planner; the names are `PlannerOptions.kind`'s."""


def planner_entry(kind: str) -> PlannerEntry[Any]:
    """The entry named `kind`; a ConfigError naming `planner.kind` and the known names if there is none."""
    try:
        return PLANNERS[kind]
    except KeyError:
        known = ", ".join(repr(name) for name in PLANNERS)
        raise ConfigError("planner.kind", f"{kind!r} is not one of {known}") from None


def build_planner(section: PlannerOptions, workspace: Workspace) -> Planner:
    """The planner `section.kind` names, in `workspace`."""
    return planner_entry(section.kind).build(workspace, section)
