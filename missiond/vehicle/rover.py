"""ArduPilot Rover's MAVLink conventions the adapter relies on: custom modes and guided type masks."""

from __future__ import annotations

MODES: dict[str, int] = {
    "MANUAL": 0,
    "ACRO": 1,
    "STEERING": 3,
    "HOLD": 4,
    "LOITER": 5,
    "FOLLOW": 6,
    "SIMPLE": 7,
    "AUTO": 10,
    "RTL": 11,
    "SMART_RTL": 12,
    "GUIDED": 15,
    "INITIALISING": 16,
}
MODE_NAMES: dict[int, str] = {number: name for name, number in MODES.items()}

# SET_POSITION_TARGET_*: a set bit means "ignore this field"
# (bits 0-11: x y z vx vy vz ax ay az force yaw yaw_rate).
TYPE_MASK_POSITION = 0x0DFC
TYPE_MASK_VELOCITY = 0x0DE7
TYPE_MASK_VELOCITY_YAW = 0x09E7  # 2535

GUIDED_TIMEOUT_S = 3.0
"""Rover stops when no new guided velocity target arrives within this time."""


def mode_name(custom_mode: int) -> str:
    """Rover mode name, or `MODE(n)` for a number Rover does not define."""
    return MODE_NAMES.get(custom_mode, f"MODE({custom_mode})")


def mode_number(name: str) -> int:
    """Rover custom mode number; ValueError naming the known modes otherwise."""
    try:
        return MODES[name.upper()]
    except KeyError:
        raise ValueError(f"{name!r} is not a Rover mode; known: {', '.join(MODES)}") from None
