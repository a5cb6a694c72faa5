"""Mapping engine: Gaussian-process regressors for a 2D scalar field.

``StreamingSGP`` (Bui et al. 2017) is the default; ``ExactGP`` and ``SVGP`` are the paper's baselines
and ``SGPR`` (Titsias 2009) the batch reference. All share the :class:`Regressor` interface::

    from missiond.gp import StreamingSGP, Hyperparameters
    gp = StreamingSGP(inducing_ratio=0.15, max_inducing=2000, seed=0)
    report = gp.update(x, y)          # x (n, 2) metres, y (n,)
    mean, var = gp.predict(xs)        # latent mean and variance, float64
    gp2 = StreamingSGP.from_state_bytes(gp.state_bytes())
"""

from __future__ import annotations

from missiond.gp import state as _state
from missiond.gp.exact_gp import ExactGP
from missiond.gp.hyperparameters import HyperparameterBounds, Hyperparameters
from missiond.gp.inducing import InducingSelection, pivoted_cholesky
from missiond.gp.learning import LearningWarning
from missiond.gp.linalg import FactorisationError, IllConditionedWarning
from missiond.gp.options import ExactGPOptions, SGPROptions, StreamingSGPOptions, SVGPOptions
from missiond.gp.protocol import Regressor
from missiond.gp.report import UpdateReport
from missiond.gp.sgpr import SGPR
from missiond.gp.streaming_sgp import StreamingSGP
from missiond.gp.svgp import SVGP

_CLASSES: dict[str, type[StreamingSGP] | type[ExactGP] | type[SVGP] | type[SGPR]] = {
    "StreamingSGP": StreamingSGP,
    "ExactGP": ExactGP,
    "SVGP": SVGP,
    "SGPR": SGPR,
}


def load_state(blob: bytes) -> Regressor:
    """Restore any regressor from its ``state_bytes()``, dispatching on the model named in the header."""
    head, _ = _state.unpack(blob)
    cls = _CLASSES.get(str(head.get("model")))
    if cls is None:
        raise ValueError(f"unknown model {head.get('model')!r} in state")
    return cls.from_state_bytes(blob)


__all__ = [
    "SGPR",
    "SVGP",
    "ExactGP",
    "ExactGPOptions",
    "FactorisationError",
    "HyperparameterBounds",
    "Hyperparameters",
    "IllConditionedWarning",
    "InducingSelection",
    "LearningWarning",
    "Regressor",
    "SGPROptions",
    "SVGPOptions",
    "StreamingSGP",
    "StreamingSGPOptions",
    "UpdateReport",
    "load_state",
    "pivoted_cholesky",
]
