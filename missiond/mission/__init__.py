"""The mission: wires the GP, the planner, the vehicle link, the GCS and zenoh into one run.

The runner is imported lazily: importing `missiond.mission` loads neither the vehicle link, zenoh nor torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from missiond.lazy import lazy_exports

if TYPE_CHECKING:
    from missiond.mission.runner import MissionRunner, run_mission

__all__ = ["MissionRunner", "run_mission"]

_LAZY = dict.fromkeys(__all__, "runner")


__getattr__ = lazy_exports(__name__, _LAZY, globals())
