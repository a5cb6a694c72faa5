"""Mapping engine: Gaussian-process regressors for a 2D scalar field.

``StreamingSGP`` (Bui et al. 2017) is the default; ``ExactGP`` and ``SVGP`` are the paper's baselines
and ``SGPR`` (Titsias 2009) the batch reference. All share the :class:`Regressor` interface::

    from missiond.gp import StreamingSGP, StreamingSGPOptions
    gp = StreamingSGP(StreamingSGPOptions(inducing_ratio=0.15, max_inducing=2000), seed=0)
    report = gp.update(x, y)          # x (n, 2) metres, y (n,)
    mean, var = gp.predict(xs)        # the field's mean and variance (no sensor noise), float64
    gp2 = StreamingSGP.from_state_bytes(gp.state_bytes())
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from missiond.gp.options import (
    KERNELS,
    ExactGPOptions,
    KernelName,
    LearningOptions,
    MapperOptions,
    SGPROptions,
    StreamingSGPOptions,
    SVGPOptions,
)
from missiond.lazy import lazy_exports

if TYPE_CHECKING:
    from missiond.gp.exact_gp import ExactGP
    from missiond.gp.hyperparameters import HyperparameterBounds, Hyperparameters
    from missiond.gp.inducing import InducingSelection, pivoted_cholesky
    from missiond.gp.learning import LearningResult, LearningWarning
    from missiond.gp.linalg import FactorisationError, IllConditionedWarning
    from missiond.gp.protocol import Regressor
    from missiond.gp.report import UpdateReport
    from missiond.gp.sgpr import SGPR
    from missiond.gp.state_dispatch import load_state
    from missiond.gp.streaming_sgp import StreamingSGP
    from missiond.gp.svgp import SVGP

# The regressors load torch: imported on first use, so that reading the [gp] options does not.
_LAZY = {
    "ExactGP": "exact_gp",
    "HyperparameterBounds": "hyperparameters",
    "Hyperparameters": "hyperparameters",
    "InducingSelection": "inducing",
    "pivoted_cholesky": "inducing",
    "LearningResult": "learning",
    "LearningWarning": "learning",
    "FactorisationError": "linalg",
    "IllConditionedWarning": "linalg",
    "Regressor": "protocol",
    "UpdateReport": "report",
    "SGPR": "sgpr",
    "load_state": "state_dispatch",
    "StreamingSGP": "streaming_sgp",
    "SVGP": "svgp",
}


__getattr__ = lazy_exports(__name__, _LAZY, globals())

__all__ = [
    "KERNELS",
    "SGPR",
    "SVGP",
    "ExactGP",
    "ExactGPOptions",
    "FactorisationError",
    "HyperparameterBounds",
    "Hyperparameters",
    "IllConditionedWarning",
    "InducingSelection",
    "KernelName",
    "LearningOptions",
    "LearningResult",
    "LearningWarning",
    "MapperOptions",
    "Regressor",
    "SGPROptions",
    "SVGPOptions",
    "StreamingSGP",
    "StreamingSGPOptions",
    "UpdateReport",
    "load_state",
    "pivoted_cholesky",
]
