"""Errors of the vehicle link: small, with the fields a caller needs to act on them."""

from __future__ import annotations

from collections.abc import Sequence

from missiond.errors import MissiondError


class VehicleError(MissiondError):
    """Base of every error the vehicle package raises."""


class ConnectTimeoutError(VehicleError):
    """No heartbeat from the target system within the connect timeout."""

    def __init__(self, url: str, target_system: int, timeout_s: float) -> None:
        self.url = url
        self.target_system = target_system
        self.timeout_s = timeout_s
        super().__init__(
            f"no heartbeat from system {target_system} on {url} within {timeout_s:g} s: "
            "is the autopilot (or `missiond sitl`) sending to this address?"
        )


class NotConnectedError(VehicleError):
    """The link was used outside `async with` or after it closed."""

    def __init__(self, what: str) -> None:
        self.what = what
        super().__init__(f"{what} needs an open link: use it inside `async with MavlinkLink(...) as link:`")


class LinkLostError(VehicleError):
    """The autopilot stopped sending heartbeats while we waited for it."""

    def __init__(self, waiting_for: str) -> None:
        self.waiting_for = waiting_for
        super().__init__(f"link lost while waiting for {waiting_for}")


class CommandError(VehicleError):
    """A command was rejected, or not acknowledged after every retry (`result` is then "NO_ACK")."""

    def __init__(self, command: str, params: Sequence[float], result: str) -> None:
        self.command = command
        self.params = tuple(params)
        self.result = result
        shown = ", ".join(f"{p:g}" for p in self.params)
        super().__init__(f"{command}({shown}) failed: {result}")


class ModeChangeError(VehicleError):
    """The heartbeat did not confirm the requested mode in time."""

    def __init__(self, requested: str, current: str, timeout_s: float) -> None:
        self.requested = requested
        self.current = current
        self.timeout_s = timeout_s
        super().__init__(f"mode {requested} not confirmed within {timeout_s:g} s (vehicle reports {current})")


class ArmingNotAllowedError(VehicleError):
    """Arming was requested but the configuration does not allow it."""

    def __init__(self) -> None:
        super().__init__("arming is disabled: set `allow_arm = true` in [link] (simulation only, by default)")
