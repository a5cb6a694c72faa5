"""systemd's notify protocol (`Type=notify`, `WatchdogSec=`): READY=1, WATCHDOG=1, STATUS=..., STOPPING=1.

Outside systemd (no `NOTIFY_SOCKET`) every call is a no-op, so the daemon never needs to know.
"""

from __future__ import annotations

import os
import socket


def notify(*states: str) -> bool:
    """Send `states` (e.g. "READY=1", "STATUS=mapping") to systemd; False when not under systemd."""
    address = os.environ.get("NOTIFY_SOCKET")
    if not address:
        return False
    if address.startswith("@"):  # abstract namespace socket
        address = "\0" + address[1:]
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
        sock.connect(address)
        sock.sendall("\n".join(states).encode())
    return True


def watchdog_period_s() -> float | None:
    """Half of `WatchdogSec` (systemd's advice for the ping period), or None when no watchdog is set."""
    usec = os.environ.get("WATCHDOG_USEC")
    pid = os.environ.get("WATCHDOG_PID")
    if not usec or (pid and int(pid) != os.getpid()):
        return None
    return int(usec) / 2e6
