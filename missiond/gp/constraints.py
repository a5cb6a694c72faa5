"""Smooth two-sided bounds for positive hyperparameters.

Raw and constrained values are named apart, as in GPyTorch (``raw_lengthscale`` / ``lengthscale``).
"""

from __future__ import annotations

import math

import torch
from torch.nn.functional import softplus

_EDGE = 1e-9  # fraction of the log-width kept clear of each bound, so the inverse is finite


class LogSoftplusInterval:
    r"""Map an unbounded raw value r to a value in (lower, upper) with softplus in log space.

    .. math::
        \log v = \log l + \operatorname{softplus}(r) - \operatorname{softplus}(r - W),
        \qquad W = \log(u / l),

    equivalently :math:`v = l (1 + e^r) / (1 + e^r l / u)`. Between the bounds, r is close to
    :math:`\log(v / l)`, so a gradient step on r is a *relative* change of v whatever its units
    (a lengthscale of 3 m or of 300 m moves by the same fraction); near a bound the map flattens
    smoothly, so learning cannot leave [l, u]; the gradient vanishes only deep in saturation.

    Example:
        >>> c = LogSoftplusInterval(1.0, 500.0)
        >>> round(float(c.transform(torch.tensor(c.inverse(25.0), dtype=torch.float64))), 9)
        25.0
    """

    def __init__(self, lower: float, upper: float) -> None:
        if not (math.isfinite(lower) and math.isfinite(upper) and 0.0 < lower < upper):
            raise ValueError(f"bounds must satisfy 0 < lower < upper < inf; got ({lower}, {upper})")
        self.lower = float(lower)
        self.upper = float(upper)
        self._log_lower = math.log(self.lower)
        self._width = math.log(self.upper / self.lower)

    def transform(self, raw: torch.Tensor) -> torch.Tensor:
        """The constrained value for ``raw`` (any shape, differentiable)."""
        log_v = self._log_lower + softplus(raw) - softplus(raw - self._width)
        return torch.exp(log_v).clamp(self.lower, self.upper)  # exp can round one ulp outside

    def inverse(self, value: float) -> float:
        """The raw value whose transform is ``value``, clipped just inside the bounds."""
        t = math.log(min(max(value, self.lower), self.upper) / self.lower)
        t = min(max(t, _EDGE * self._width), (1.0 - _EDGE) * self._width)
        return math.log(math.expm1(t)) - math.log(-math.expm1(t - self._width))
