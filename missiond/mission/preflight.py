"""Check a mission's resources before anything starts: files, URLs, ports, keys, the state directory.

The config loader checks types and ranges; this checks what only exists outside the config: that the
raster and GeoJSON files read, that MAVLink URLs parse and their ports are free, that the zenoh config file
parses, that the state directory is writable and that the boat starts inside the workspace. Every problem
is a `ConfigError` naming the key (one line, exit 2); an exposure that is allowed but risky (listening on a
non-loopback address) is a warning naming it.
"""

from __future__ import annotations

import ipaddress
import logging
import os
import re
import socket
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import shapely.errors
import shapely.geometry

from missiond.config import ConfigError, MissionConfig
from missiond.field import ScalarField, build_field
from missiond.mission.world import build_frame, build_workspace
from missiond.planning import PlanningError, Workspace

logger = logging.getLogger(__name__)

READ_ERRORS = (
    OSError,
    ValueError,
    KeyError,
    IndexError,
    TypeError,
    EOFError,
    zipfile.BadZipFile,
    shapely.errors.ShapelyError,
)
"""What reading a user's file can raise: each becomes a one-line config error naming the key."""

START_MARGIN_M = 50.0
"""How far outside the workspace bounds the boat may start (it drives in to the nearest free point)."""

_URL = re.compile(r"^(?P<kind>udpin|udpout|udp|udpbcast|tcp|tcpin):(?P<host>[^:\s]+):(?P<port>\d+)$")
_SERIAL = re.compile(r"^(/dev/[\w./-]+|COM\d+)(,\d+)?$")
_ENDPOINT = re.compile(r"^(?P<proto>tcp|udp|tls|quic)/(?P<host>[^:/\s]+):(?P<port>\d+)$")
_BINDING_KINDS = {"udpin", "udp", "tcpin"}
"""pymavlink URL kinds that listen on HOST:PORT (the others send to it)."""


@dataclass(frozen=True)
class PreflightReport:
    """What the checks found: the field and workspace they built, and warnings to log."""

    scalar_field: ScalarField
    workspace: Workspace
    warnings: list[str] = field(default_factory=list)


def preflight(config: MissionConfig) -> PreflightReport:
    """Check everything `missiond run` needs; raise ConfigError naming the first bad key."""
    warnings: list[str] = []
    check_state_dir(config.mission.state_dir)
    scalar_field = load_field(config)
    workspace = load_workspace(config, scalar_field)
    if config.mission.vehicle == "sitl":
        check_start(config, workspace)
    else:
        warnings += check_mavlink_url("link.url", config.link.url)
    warnings += check_mavlink_url("gcs.url", config.gcs.url)
    check_signing_key(config.gcs.signing_key_hex)
    warnings += check_zenoh(config)
    for warning in warnings:
        logger.warning("%s", warning)
    return PreflightReport(scalar_field, workspace, warnings)


def check_state_dir(path_text: str) -> None:
    """The state directory exists as a directory (or can be made) and is writable."""
    path = Path(path_text)
    if path.exists() and not path.is_dir():
        raise ConfigError("mission.state_dir", f"{path} exists and is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("mission.state_dir", f"cannot create {path}: {exc.strerror or exc}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise ConfigError("mission.state_dir", f"{path} is not writable")


def load_field(config: MissionConfig) -> ScalarField:
    """The configured field; an unreadable or unusable raster is a config error naming `field.*`."""
    options = config.field
    try:
        scalar_field = build_field(options, build_frame(config))
    except ConfigError:
        raise
    except READ_ERRORS as exc:
        key = "field.window_m" if options.window_m and "window" in str(exc) else "field.path"
        problem = _one_line(exc)
        raise ConfigError(key, problem if options.path in problem else f"{options.path}: {problem}") from None
    return scalar_field


def load_workspace(config: MissionConfig, scalar_field: ScalarField) -> Workspace:
    """The configured workspace; bad bounds, obstacles or GeoJSON name their `workspace.*` key."""
    try:
        return build_workspace(config, scalar_field, build_frame(config))
    except ConfigError:
        raise
    except (PlanningError, *READ_ERRORS) as exc:
        raise ConfigError(_workspace_key(config, str(exc)), _one_line(exc)) from None


def _workspace_key(config: MissionConfig, message: str) -> str:
    if config.workspace.obstacles_geojson and "GeoJSON" in message:
        return "workspace.obstacles_geojson"
    if "bounds" in message or "geofence" in message:
        return "workspace.bounds_m"
    if "obstacle" in message:
        return "workspace.obstacles"
    return "workspace"


def check_start(config: MissionConfig, workspace: Workspace) -> None:
    """The simulated boat starts inside the workspace bounds (within a small margin)."""
    x0, y0, width, height = workspace.bounds_m
    x, y = config.sitl.start_x_m, config.sitl.start_y_m
    margin = START_MARGIN_M
    if not (x0 - margin <= x <= x0 + width + margin and y0 - margin <= y <= y0 + height + margin):
        raise ConfigError(
            "sitl.start_x_m",
            f"start ({x:g}, {y:g}) m is outside the workspace [{x0:g}, {x0 + width:g}] x "
            f"[{y0:g}, {y0 + height:g}] m (more than {margin:g} m out)",
        )


def check_mavlink_url(key: str, url: str) -> list[str]:
    """A pymavlink URL that parses, with a valid port that is free when we listen on it."""
    if _SERIAL.match(url):
        return []
    match = _URL.match(url)
    if match is None:
        raise ConfigError(
            key,
            f"{url!r} is not a MAVLink URL (udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, /dev/...)",
        )
    host, port = match["host"], int(match["port"])
    if not 1 <= port <= 65535:
        raise ConfigError(key, f"port {port} is not in [1, 65535]")
    if match["kind"] not in _BINDING_KINDS:
        return []
    check_port_free(
        key, host, port, socket.SOCK_DGRAM if match["kind"].startswith("udp") else socket.SOCK_STREAM
    )
    return _exposure_warning(key, host)


def check_port_free(key: str, host: str, port: int, kind: socket.SocketKind) -> None:
    """Bind HOST:PORT once and release it: a port in use or an address not on this machine is an error.

    A TCP probe binds the way a server does (SO_REUSEADDR): the connections of a daemon that just stopped
    linger in TIME_WAIT for a minute, which the server's own bind ignores and a bare probe would not.
    """
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, kind) as probe:
        if kind == socket.SOCK_STREAM:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError as exc:
            raise ConfigError(key, f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None


def check_signing_key(key_hex: str) -> None:
    """MAVLink 2 signing keys are 32 bytes: 64 hex digits (empty turns signing off)."""
    if key_hex and not re.fullmatch(r"[0-9a-fA-F]{64}", key_hex):
        raise ConfigError(
            "gcs.signing_key_hex", "must be 64 hex digits (a 32-byte key), or empty for no signing"
        )


def check_zenoh(config: MissionConfig) -> list[str]:
    """The zenoh config file parses; listen endpoints are free; non-loopback listening is a warning."""
    options = config.zenoh
    if options.config_file:
        _check_zenoh_file(options.config_file)
    warnings: list[str] = []
    for endpoint in options.listen:
        match = _ENDPOINT.match(endpoint)
        if match is None:
            continue  # the options class already rejects malformed endpoints
        port = int(match["port"])
        if not 1 <= port <= 65535:
            raise ConfigError("zenoh.listen", f"port {port} in {endpoint!r} is not in [1, 65535]")
        if match["proto"] == "tcp":
            check_port_free("zenoh.listen", match["host"], port, socket.SOCK_STREAM)
        warnings += _exposure_warning("zenoh.listen", match["host"])
    return warnings


def _check_zenoh_file(path_text: str) -> None:
    path = Path(path_text)
    if not path.is_file():
        raise ConfigError("zenoh.config_file", f"{path}: no such file")
    import zenoh  # only here: loading a config never imports zenoh

    try:
        zenoh.Config.from_file(str(path))
    except (zenoh.ZError, OSError, ValueError) as exc:
        raise ConfigError("zenoh.config_file", f"{path}: {_one_line(exc)}") from None


def _exposure_warning(key: str, host: str) -> list[str]:
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = host == "localhost"
    if loopback:
        return []
    return [f"{key}: listening on {host}, reachable from other machines (not just this one)"]


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 300 else text[:297] + "..."
