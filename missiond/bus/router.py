"""`missiond router`: a zenoh router for a fleet, with the bus's safe defaults.

Each boat's daemon connects to it as a client (`zenoh.mode = "client"`, `zenoh.connect = [the
router]`), so the boats share one key space without hearing each other by multicast. The router is a
zenoh session in router mode: it listens only on the endpoints given (loopback by default), scouts by
neither multicast nor gossip and connects to nothing; `configs/zenoh-router.json5` is the same for
the stock `zenohd`.

Example::

    with Router(["tcp/127.0.0.1:7447"]):
        ...  # clients connect to tcp/127.0.0.1:7447
"""

from __future__ import annotations

import ipaddress
import json
import logging
import re
import signal
import threading
from collections.abc import Sequence
from types import FrameType, TracebackType
from typing import Any, Self

import zenoh

from missiond.errors import ConfigError

logger = logging.getLogger(__name__)

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic)/(?P<host>[^:/\s]+|\[[0-9a-fA-F:]+\]):(?P<port>\d{1,5})$")


def check_endpoint(endpoint: str) -> bool:
    """Whether `endpoint` (tcp/HOST:PORT) is on loopback; ConfigError naming `--listen` if malformed."""
    match = _ENDPOINT.match(endpoint)
    if match is None or not 0 < int(match["port"]) < 65536:
        raise ConfigError("--listen", f"{endpoint!r} is not of the form tcp/HOST:PORT")
    host = match["host"].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: not loopback as far as we can tell


def router_config(listen: Sequence[str], config_file: str = "") -> zenoh.Config:
    """A router's zenoh config: these endpoints only, no multicast, gossip, connections or shared memory.

    `config_file` (a zenoh JSON5 file) is the start, for TLS or access control; the settings here win.
    """
    for endpoint in listen:
        check_endpoint(endpoint)
    config = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    config.insert_json5("mode", json.dumps("router"))
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", "[]")
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    # as in every missiond session: zenoh's default maps a 16 MB /dev/shm pool per local peer, never unmapped
    config.insert_json5("transport/shared_memory/enabled", "false")
    return config


class Router:
    """`with Router(listen) as router:` a zenoh router session, closed on exit."""

    def __init__(self, listen: Sequence[str] = (DEFAULT_LISTEN,), config_file: str = "") -> None:
        self.listen = list(listen) or [DEFAULT_LISTEN]
        self._config = router_config(self.listen, config_file)
        self._session: zenoh.Session | None = None

    def __enter__(self) -> Self:
        if self._session is not None:
            raise RuntimeError("this Router is already open")
        self._session = zenoh.open(self._config)
        wide = [e for e in self.listen if not check_endpoint(e)]
        if wide:  # told so explicitly: allowed, but said
            logger.warning("zenoh router listens beyond loopback: %s", ", ".join(wide))
        logger.info("zenoh router listening on %s", ", ".join(self.listen))
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        session, self._session = self._session, None
        if session is not None:
            session.close()  # type: ignore[no-untyped-call]

    @property
    def zid(self) -> str:
        """The router's zenoh id."""
        if self._session is None:
            raise RuntimeError("Router is not open: use `with Router(listen) as router:`")
        return str(self._session.info.zid())


def serve(listen: Sequence[str], config_file: str = "", stop: threading.Event | None = None) -> int:
    """Run a router until SIGINT or SIGTERM (or `stop` is set); exit code 0.

    Prints one line once it listens (`missiond router: listening on ...`), for scripts that wait for it.
    """
    stop = stop or threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous: dict[signal.Signals, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, on_signal)
    try:
        with Router(listen, config_file) as router:
            print(f"missiond router: listening on {', '.join(router.listen)} (zid {router.zid})", flush=True)
            stop.wait()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    logger.info("zenoh router closed")
    return 0
