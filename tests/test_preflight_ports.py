"""The pre-start port check tests a port the way the server will bind it."""

from __future__ import annotations

import socket

import pytest

from missiond.config import ConfigError
from missiond.mission.preflight import check_port_free


def _port_in_time_wait() -> int:
    """A loopback TCP port whose only trace is a server-side connection in TIME_WAIT (listener closed)."""
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    port: int = listener.getsockname()[1]
    client = socket.create_connection(("127.0.0.1", port))
    served, _ = listener.accept()
    served.close()  # the server closes first: its side of the connection enters TIME_WAIT
    client.recv(1)  # the FIN arrived
    client.close()
    listener.close()
    return port


def test_a_port_left_in_time_wait_by_a_stopped_server_is_free() -> None:
    """A restart right after a stop (a client was connected) passes the check, as the server's bind would."""
    port = _port_in_time_wait()
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as bare, pytest.raises(OSError):
        bare.bind(("127.0.0.1", port))  # a bare bind, the old probe, is refused here
    check_port_free("zenoh.listen", "127.0.0.1", port, socket.SOCK_STREAM)


def test_a_port_with_a_live_listener_is_refused_with_its_key() -> None:
    """A server still listening on the port: the check names the key and the address."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as live:
        live.bind(("127.0.0.1", 0))
        live.listen(1)
        port = live.getsockname()[1]
        with pytest.raises(ConfigError, match=rf"zenoh.listen.*127.0.0.1:{port}"):
            check_port_free("zenoh.listen", "127.0.0.1", port, socket.SOCK_STREAM)
