"""The `[zenoh]` table: explicit endpoints, never the all-interfaces default or multicast scouting."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from missiond.options import InvalidOptionError, Options, option

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic)/[^:/\s]+:\d{1,5}$")


@dataclass(frozen=True)
class ZenohOptions(Options):
    """Zenoh session: always explicit endpoints, never the all-interfaces default or multicast scouting.

    `cmd` (pause, resume, abort) is served only with `allow_commands = true`; require zenoh
    user/password or TLS and an access-control rule for it through `config_file` (see docs/zenoh.md).
    """

    mode: Literal["peer", "client"] = option("peer", doc="peer, or client of a router")
    listen: list[str] = option(["tcp/127.0.0.1:7447"], doc="endpoints to listen on, tcp/HOST:PORT")
    connect: list[str] = option([], doc="endpoints to connect to (a router in client mode)")
    key_prefix: str = option("missiond", doc="first part of every key: <prefix>/<vehicle_id>/...")
    config_file: str = option("", doc="a zenoh JSON5 config to start from (mode/listen/connect win)")
    allow_commands: bool = option(False, doc="serve the `cmd` queryable (pause, resume, abort)")
    max_payload_bytes: int = option(1024, 64, 1_000_000, doc="largest `sensor` payload taken")
    map_max_bytes: int = option(
        128_000_000, 10_000, 2_000_000_000, doc="largest `map` reply; a larger one is refused with reply_err"
    )
    map_timeout_s: float = option(
        60.0, 1.0, 3600.0, doc="wall seconds a `map` render may take; a slower one is stopped and refused"
    )
    map_heavy_cells: int = option(
        40_000, 4, 1_000_000, doc="`map` grids of more cells render in a child process, one at a time"
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        for endpoint in [*self.listen, *self.connect]:
            if not _ENDPOINT.match(endpoint):
                raise InvalidOptionError(
                    "listen" if endpoint in self.listen else "connect",
                    f"{endpoint!r} is not of the form tcp/HOST:PORT",
                )
        if self.mode == "client" and not self.connect:
            raise InvalidOptionError("connect", "client mode needs at least one connect endpoint (a router)")
        if not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", self.key_prefix):
            raise InvalidOptionError("key_prefix", f"{self.key_prefix!r} must be 1-64 of [A-Za-z0-9_-]")
