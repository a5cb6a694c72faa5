"""Route splice: a new plan joined onto the route the boat is driving, without a stop.

A replan starts at the end of the route being driven (it was planned from there while the boat was still
on its way). The boat keeps its segment: the new route begins at the waypoint before the one it is
heading for, so the follower's cross-track reference does not jump.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def splice(route: FloatArray, waypoint_index: int, plan: FloatArray) -> FloatArray:
    """The route from the segment the boat is on (the waypoint before `waypoint_index`) to the plan's end.

    `plan` starts at the route's end (it was planned from there); its first point is not repeated.
    """
    keep = route[max(waypoint_index - 1, 0) :]
    if len(keep) == 0:
        return np.asarray(plan, dtype=np.float64)
    return np.vstack([keep, np.asarray(plan, dtype=np.float64)[1:]])
