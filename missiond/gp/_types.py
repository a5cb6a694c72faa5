"""Array and tensor aliases shared by the mapping engine."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import torch

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

DTYPE = torch.float64
"""Every tensor inside missiond.gp is float64: the bounds difference large, nearly equal terms."""


def to_tensor(a: FloatArray) -> torch.Tensor:
    """A float64 CPU tensor sharing memory with ``a`` where numpy allows it."""
    return torch.as_tensor(a, dtype=DTYPE)


def to_numpy(t: torch.Tensor) -> FloatArray:
    """A float64 numpy copy of ``t``, detached from any autograd graph."""
    return np.array(t.detach().cpu().numpy(), dtype=np.float64)
