"""Regressors by name: the `[gp] model` a config names -> the class that maps.

One entry per regressor, each built the same way (its own options, whether to learn hyperparameters, a
seed), so the daemon's worker and the benchmark build theirs through `regressor_class` instead of each
keeping an if-chain. The options class a name takes is `MapperOptions.regressor_options`'s; a test
checks that both agree on every name. Importing this module loads torch: the config loader never does.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any, Protocol

from missiond.errors import ConfigError
from missiond.gp.exact_gp import ExactGP
from missiond.gp.protocol import Regressor
from missiond.gp.streaming_sgp import StreamingSGP
from missiond.gp.svgp import SVGP


class RegressorClass(Protocol):
    """A regressor's constructor: its own options (`MapperOptions.regressor_options`), learning, a seed."""

    def __call__(self, options: Any, *, learn_hyperparameters: bool, seed: int) -> Regressor:
        """A new regressor that has seen no data."""
        ...


REGRESSORS: Mapping[str, RegressorClass] = MappingProxyType(
    {
        "streaming": StreamingSGP,  # the daemon's default (Bui, Nguyen and Turner 2017)
        "exact": ExactGP,  # the paper's full GP baseline
        "svgp": SVGP,  # the paper's sparse variational baseline (Hensman et al. 2013)
    }
)
"""`[gp] model` -> regressor class; the names are `missiond.gp.options.ModelName`'s."""


def regressor_class(model: str) -> RegressorClass:
    """The class named `model`; a ConfigError naming `gp.model` and the known names if there is none."""
    try:
        return REGRESSORS[model]
    except KeyError:
        known = ", ".join(repr(name) for name in REGRESSORS)
        raise ConfigError("gp.model", f"{model!r} is not one of {known}") from None
