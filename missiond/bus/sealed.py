"""Sealed messages: the daemon's internal keys, authenticated with a per-run secret.

The GP worker's `gp/batch` and `gp/posterior` travel on the public zenoh bus, which anyone who reaches
the port can write. Each message is sealed with HMAC-SHA256 under a secret of `SECRET_BYTES` random
bytes that the daemon draws at start and hands to its children out of band (the spawn pipe: never argv,
never the environment, which `/proc/PID/cmdline` and `/proc/PID/environ` show):

    MAGIC (4) | tag (32) | sender (8) | seq (8) | payload
    tag = HMAC-SHA256(secret, key | 0 | sender | seq | payload)

The key is under the tag, so a batch cannot be replayed as a posterior; `seq` rises with every message a
sender seals, and an `Opener` takes from each sender only a `seq` above the last it took, so a message
captured off the bus and put again is refused too. Unsealed, forged, truncated or replayed messages
raise `MessageRejectedError` with a short reason that callers count.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
import struct
import threading
from dataclasses import dataclass

from missiond.errors import MissiondError

SECRET_BYTES = 32
MAGIC = b"mdS1"
TAG_BYTES = 32
_COUNTERS = struct.Struct(">QQ")
HEADER_BYTES = len(MAGIC) + TAG_BYTES + _COUNTERS.size
SENDERS_KEPT = 16
"""Senders whose last seq is remembered (one per worker started). An older one's replays would open
again: the mapper takes replies from its current worker only, so they are ignored there."""


class MessageRejectedError(MissiondError, ValueError):
    """A message that is not sealed under this run's secret, or a replay; `reason` is what is counted."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def new_secret() -> bytes:
    """A fresh per-run secret."""
    return secrets.token_bytes(SECRET_BYTES)


def _tag(secret: bytes, key: str, counters: bytes, payload: bytes | memoryview) -> bytes:
    # Fed piece by piece: a posterior is megabytes, and concatenating would copy it.
    mac = hmac.new(secret, digestmod=hashlib.sha256)
    mac.update(key.encode())
    mac.update(b"\0")
    mac.update(counters)
    mac.update(payload)
    return mac.digest()


@dataclass(frozen=True)
class Opened:
    """An authentic message: who sealed it, its sequence number, its payload."""

    sender: int
    seq: int
    payload: bytes


class Sealer:
    """Seals one sender's messages; `seq` is the last sequence number used (0: none yet)."""

    def __init__(self, secret: bytes, sender: int, seq: int = 0) -> None:
        if len(secret) < SECRET_BYTES:
            raise ValueError(f"a secret of {len(secret)} bytes is too short (at least {SECRET_BYTES})")
        self._secret = secret
        self.sender = sender
        self.seq = seq
        self._lock = threading.Lock()

    def seal(self, key: str, payload: bytes) -> bytes:
        """`payload` for `key`, sealed with the next sequence number."""
        with self._lock:
            self.seq += 1
            counters = _COUNTERS.pack(self.sender, self.seq)
        return b"".join((MAGIC, _tag(self._secret, key, counters, payload), counters, payload))


class Opener:
    """Opens sealed messages; refuses any `seq` at or below the last taken from its sender.

    `after` maps a sender to the seq already seen (a new worker is told the daemon's current seq, so
    batches put before it started are replays to it). Thread-safe: zenoh calls back on its own threads.
    """

    def __init__(self, secret: bytes, after: dict[int, int] | None = None) -> None:
        self._secret = secret
        self._last: dict[int, int] = dict(after or {})
        self._lock = threading.Lock()

    def open(self, key: str, blob: bytes) -> Opened:
        """The authentic message in `blob` put on `key`; `MessageRejectedError` otherwise."""
        if len(blob) < HEADER_BYTES or not blob.startswith(MAGIC):
            raise MessageRejectedError("not sealed")
        tag = blob[len(MAGIC) : len(MAGIC) + TAG_BYTES]
        counters = blob[len(MAGIC) + TAG_BYTES : HEADER_BYTES]
        # A view, not a slice: a forged posterior of megabytes costs its hash and never a copy.
        if not hmac.compare_digest(tag, _tag(self._secret, key, counters, memoryview(blob)[HEADER_BYTES:])):
            raise MessageRejectedError("bad tag")
        sender, seq = _COUNTERS.unpack(counters)
        with self._lock:
            if seq <= self._last.get(sender, 0):
                raise MessageRejectedError("replayed")
            self._last.pop(sender, None)  # re-inserted: the newest sender is kept longest
            self._last[sender] = seq
            while len(self._last) > SENDERS_KEPT:  # dicts keep insertion order: the oldest sender goes
                del self._last[next(iter(self._last))]
        return Opened(sender, seq, blob[HEADER_BYTES:])
