"""The mission: wires the GP, the planner, the vehicle link, the GCS and zenoh into one run."""

from missiond.mission.runner import MissionRunner, run_mission

__all__ = ["MissionRunner", "run_mission"]
