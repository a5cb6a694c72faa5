"""The name -> class registries of planners and regressors: every configured name resolves, no other does."""

from __future__ import annotations

import dataclasses
from typing import get_args, get_type_hints

import pytest

from missiond.config import ConfigError, load_config
from missiond.gp import MapperOptions
from missiond.gp.options import ModelName
from missiond.gp.registry import REGRESSORS, regressor_class
from missiond.mission.builders import build_regressor
from missiond.planning import PlannerOptions, Workspace
from missiond.planning.registry import PLANNERS, planner_entry

WORKSPACE = Workspace((0.0, 0.0, 100.0, 100.0), [], 1.0)
PLANNER_KINDS = get_args(get_type_hints(PlannerOptions)["kind"])
MODELS = get_args(ModelName)


def test_the_planner_registry_names_exactly_the_configurable_kinds() -> None:
    """`PLANNERS` and `PlannerOptions.kind` list the same names."""
    assert set(PLANNERS) == set(PLANNER_KINDS)


@pytest.mark.parametrize("kind", PLANNER_KINDS)
def test_each_planner_kind_builds_its_class_with_the_tables_options(kind: str) -> None:
    """`[planner] kind = NAME` builds the registered class, given the options its entry derives."""
    section = PlannerOptions(kind=kind, seed=7)  # type: ignore[arg-type]
    planner = section.build(WORKSPACE)
    entry = PLANNERS[kind]
    assert type(planner) is entry.cls
    assert planner.options == entry.options(section)  # type: ignore[attr-defined]
    assert planner.workspace is WORKSPACE  # type: ignore[attr-defined]


def test_an_unknown_planner_name_is_a_config_error_naming_it() -> None:
    """A name no planner has is refused with the key, the name and the names there are."""
    with pytest.raises(ConfigError, match=r"^planner\.kind: 'dubins' is not one of 'rrtstar', ") as caught:
        planner_entry("dubins")
    assert caught.value.key == "planner.kind"


def test_a_config_naming_an_unknown_planner_is_refused_on_load() -> None:
    """The config loader refuses the name before any registry is asked (exit code 2, one line)."""
    with pytest.raises(ConfigError, match=r"^planner\.kind: "):
        load_config(None, overrides=["planner.kind=dubins"], environ={})


def test_the_regressor_registry_names_exactly_the_configurable_models() -> None:
    """`REGRESSORS` and `[gp] model` list the same names."""
    assert set(REGRESSORS) == set(MODELS)


@pytest.mark.parametrize("model", MODELS)
def test_each_model_builds_its_class_with_its_own_options(model: str) -> None:
    """`[gp] model = NAME` builds the registered class, with the options `regressor_options` gives it."""
    options = dataclasses.replace(MapperOptions(), model=model, seed=3)  # type: ignore[arg-type]
    regressor = build_regressor(options)
    registered: object = REGRESSORS[model]
    assert type(regressor) is registered
    assert getattr(regressor, "options", None) == options.regressor_options()


def test_an_unknown_regressor_name_is_a_config_error_naming_it() -> None:
    """A name no regressor has is refused with the key, the name and the names there are."""
    with pytest.raises(ConfigError, match=r"^gp\.model: 'kriging' is not one of 'streaming', ") as caught:
        regressor_class("kriging")
    assert caught.value.key == "gp.model"
