"""The zenoh bus: how the daemon's tasks and the outside world share state."""

from missiond.bus.keys import VehicleKeys
from missiond.bus.zenoh_bus import Message, ZenohBus, zenoh_config

__all__ = ["Message", "VehicleKeys", "ZenohBus", "zenoh_config"]
