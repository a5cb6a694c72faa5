"""The one exception the planning package raises for bad input or an impossible request."""

from __future__ import annotations

from collections.abc import Sequence

from missiond.errors import MissiondError


class PlanningError(MissiondError, ValueError):
    """A plan request that cannot be served: a start in an obstacle, no free space, a NaN belief.

    `point_m` is the offending position when there is one and `nearest_free_m` the closest free point
    to it, so a caller can retry from there instead of parsing the message.
    """

    def __init__(
        self,
        message: str,
        *,
        point_m: Sequence[float] | None = None,
        nearest_free_m: Sequence[float] | None = None,
    ) -> None:
        super().__init__(message)
        self.point_m = None if point_m is None else (float(point_m[0]), float(point_m[1]))
        self.nearest_free_m = (
            None if nearest_free_m is None else (float(nearest_free_m[0]), float(nearest_free_m[1]))
        )
