"""A pymavlink connection read from the asyncio event loop, speaking MAVLink 2 with our own codec.

`mavutil.mavlink_connection` gives the byte transport for any pymavlink URL (`udpin:`, `udpout:`, `tcp:`,
`/dev/ttyUSB0,57600`). Parsing and encoding use a MAVLink 2 `MAVLink` object owned here rather than the
connection's, whose protocol version pymavlink switches globally on the first byte it sees. The socket is
watched with `loop.add_reader`; a transport without a file descriptor is polled instead. Over UDP each
datagram is parsed on its own, so a garbage datagram can never swallow the valid packet after it.

Exposure: a `udpout:` socket is bound to the interface that routes to its peer (loopback for a
127.0.0.1 peer) rather than to every interface, and a `udpin:` or `tcpin:` URL on a non-loopback
address is logged as a warning naming it. With signing, a frame's signature is checked before its
timestamp is believed, so a forged frame cannot move a stream's timestamp ahead and lock it out.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import hmac
import logging
import socket
import struct
import time
from collections.abc import Callable
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

logger = logging.getLogger(__name__)

MavMessage = Any
"""A pymavlink message object (pymavlink has no type information)."""

_READ_CHUNK = 4096
_MAX_READS_PER_WAKEUP = 256
_POLL_S = 0.01
_PARSE_ERRORS = (mavlink2.MAVError, struct.error, ValueError, IndexError, TypeError)
_SIGNING_EPOCH_S = 1420070400  # MAVLink signing timestamps count 10 us units from 2015-01-01
_NEW_STREAM_MAX_AGE = 60 * 100_000  # a new signed stream may start at most a minute behind us (10 us units)
_SIGNATURE_LEN = 6
_RECEIVE_BUFFER_BYTES = 1 << 20  # a GCS's burst of commands fits (the kernel caps it at rmem_max)
_LISTENING = ("udpin:", "tcpin:", "udp:")


class _VerifyFirstMAVLink(mavlink2.MAVLink):  # type: ignore[misc]
    """pymavlink's MAVLink 2 codec, checking a signature before it accepts the frame's timestamp.

    pymavlink stores a stream's timestamp before comparing the signature, so one forged frame with a
    far-future timestamp on a legitimate (link, system, component) rejects every genuine frame after it.
    """

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        signing = self.signing
        signed_part = bytes(msgbuf[:-_SIGNATURE_LEN])
        expected = hashlib.sha256(signing.secret_key + signed_part).digest()[:_SIGNATURE_LEN]
        if not hmac.compare_digest(expected, bytes(msgbuf[-_SIGNATURE_LEN:])):
            return False
        link_id = msgbuf[-13]
        timestamp = int.from_bytes(msgbuf[-12:-_SIGNATURE_LEN], "little")
        stream = (link_id, srcSystem, srcComponent)
        last = signing.stream_timestamps.get(stream)
        if last is not None and timestamp <= last:
            return False  # a replay, or out of order
        if last is None and timestamp + _NEW_STREAM_MAX_AGE < signing.timestamp:
            return False  # a new stream that starts in the past: a replay of a recorded one
        signing.stream_timestamps[stream] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        return True


def split_url(url: str) -> tuple[str, int | None]:
    """(device, baud): a serial URL may carry its baud rate as `/dev/ttyUSB0,57600`."""
    head, sep, tail = url.rpartition(",")
    if sep and tail.isdigit() and ":" not in head.split("/")[0]:
        return head, int(tail)
    return url, None


class MavlinkTransport:
    """Bytes in and out of one pymavlink connection; every parsed message goes to `on_message`.

    Bad bytes come out as pymavlink `BAD_DATA` messages (robust parsing), so a caller counts them and
    carries on. `close()` stops reading and closes the connection.
    """

    def __init__(
        self,
        url: str,
        *,
        source_system: int,
        source_component: int,
        on_message: Callable[[MavMessage], None],
        baud: int = 57600,
    ) -> None:
        self.url = url
        self.source_system = source_system
        self.source_component = source_component
        self._on_message = on_message
        self._baud = baud
        self._conn: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._poller: asyncio.Task[None] | None = None
        self._reading_fd: int | None = None
        self.read_errors = 0
        self._datagrams = False
        self.mav: Any = _VerifyFirstMAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True

    async def open(self) -> None:
        """Open the connection and start reading it from the event loop."""
        device, baud = split_url(self.url)
        self._conn = await asyncio.to_thread(
            mavutil.mavlink_connection,
            device,
            baud=baud or self._baud,
            source_system=self.source_system,
            source_component=self.source_component,
        )
        self.mav.file = self._conn
        self._datagrams = isinstance(self._conn, mavutil.mavudp)
        self._limit_exposure(device)
        self._loop = asyncio.get_running_loop()
        fd = getattr(self._conn, "fd", None)
        if isinstance(fd, int) and fd >= 0:
            self._loop.add_reader(fd, self._on_readable)
            self._reading_fd = fd
        else:
            self._poller = self._loop.create_task(self._poll(), name=f"mavlink-poll {self.url}")
        logger.info("opened %s as %d/%d", self.url, self.source_system, self.source_component)

    def _limit_exposure(self, device: str) -> None:
        """Bind an outgoing UDP socket to the interface of its peer; warn about a public listener."""
        host = device.split(":")[1] if device.count(":") == 2 else ""
        if device.startswith(_LISTENING) and host and not _is_loopback(host):
            logger.warning("%s listens on %s: reachable from other machines", self.url, host)
        if not self._datagrams:
            return
        sock = self._conn.port
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RECEIVE_BUFFER_BYTES)
        if not device.startswith("udpout:"):
            return
        if sock.getsockname()[1] != 0:  # already bound (pymavlink bound it itself)
            return
        sock.bind((_interface_towards(self._conn.destination_addr), 0))

    def close(self) -> None:
        """Stop reading and close the connection (idempotent)."""
        if self._loop is not None and self._reading_fd is not None:
            self._loop.remove_reader(self._reading_fd)
            self._reading_fd = None
        if self._poller is not None:
            self._poller.cancel()
            self._poller = None
        if self._conn is not None:
            with contextlib.suppress(OSError):
                self._conn.close()
            self._conn = None

    @property
    def is_open(self) -> bool:
        """True between `open` and `close`."""
        return self._conn is not None

    def setup_signing(self, key: bytes, link_id: int) -> None:
        """Sign everything we send and accept only correctly signed messages (MAVLink 2 signing)."""
        if len(key) != 32:
            raise ValueError(f"a MAVLink signing key is 32 bytes, got {len(key)}")
        signing = self.mav.signing
        signing.secret_key = key
        signing.sign_outgoing = True
        signing.allow_unsigned_callback = None
        signing.link_id = link_id
        signing.timestamp = int(max(0.0, time.time() - _SIGNING_EPOCH_S) * 100_000)

    @property
    def signing(self) -> bool:
        """True when MAVLink 2 signing is on."""
        return self.mav.signing.secret_key is not None

    def send(self, message: MavMessage) -> None:
        """Encode as our own component and write (numbered by our sequence counter)."""
        if self._conn is None:
            return
        self.mav.send(message)

    def send_raw(self, buf: bytes) -> None:
        """Write a packet exactly as received from elsewhere (routing)."""
        if self._conn is None:
            return
        self._conn.write(bytes(buf))

    def forward(self, message: MavMessage) -> None:
        """Route a message from another system: raw bytes, or re-signed when this link signs."""
        if not self.signing or message.get_msgId() < 0:
            self.send_raw(message.get_msgbuf())
            return
        mav = self.mav
        saved = (mav.srcSystem, mav.srcComponent, mav.seq)
        mav.srcSystem, mav.srcComponent, mav.seq = (
            message.get_srcSystem(),
            message.get_srcComponent(),
            message.get_seq(),
        )
        try:
            buf = message.pack(mav)
        finally:
            mav.srcSystem, mav.srcComponent, mav.seq = saved
        self.send_raw(buf)

    def _on_readable(self) -> None:
        for _ in range(_MAX_READS_PER_WAKEUP):
            if not self._read_once():
                return

    async def _poll(self) -> None:
        while True:
            while self._read_once():
                pass
            await asyncio.sleep(_POLL_S)

    def _read_once(self) -> bool:
        """Read and dispatch one chunk; False when nothing was waiting."""
        if self._conn is None:
            return False
        try:
            data = self._conn.recv(_READ_CHUNK)
        except OSError as exc:
            self.read_errors += 1
            if self.read_errors % 100 == 1:
                logger.warning("%s: read error %s (%d so far)", self.url, exc, self.read_errors)
            return False
        if not data:
            return False
        self.receive(data, datagram=self._datagrams)
        return True

    def receive(self, data: bytes, *, datagram: bool) -> None:
        """Parse bytes as read from the connection and hand every message (or BAD_DATA) to `on_message`.

        A `datagram` is parsed on its own: what is left of a partial packet at its end is BAD_DATA.
        """
        try:
            messages = self.mav.parse_buffer(bytearray(data)) or []
        except _PARSE_ERRORS as exc:  # robust parsing catches most; a malformed payload can still escape
            messages = [mavlink2.MAVLink_bad_data(bytearray(data), f"unparsable: {exc}")]
        if datagram and self.mav.buf_len() > 0:
            messages.append(
                mavlink2.MAVLink_bad_data(self.mav.buf[self.mav.buf_index :], "truncated datagram")
            )
            self._reset_parser()
        for message in messages:
            self._on_message(message)

    def _reset_parser(self) -> None:
        """Forget a partial packet: over UDP a packet never spans datagrams, so what is left is garbage."""
        mav = self.mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink2.HEADER_LEN_V1 + 2


def _is_loopback(host: str) -> bool:
    return host == "localhost" or host.startswith("127.") or host == "::1"


def _interface_towards(address: tuple[str, int]) -> str:
    """The local address the kernel would send from to reach `address` (127.0.0.1 for loopback)."""
    if _is_loopback(address[0]):
        return "127.0.0.1"
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.connect(address)  # UDP connect sends nothing: it only picks the route
        return str(probe.getsockname()[0])
    except OSError:
        return "0.0.0.0"  # no route yet (interface down): the kernel decides when one appears
    finally:
        probe.close()


def onboard_heartbeat(mav: Any) -> Any:
    """The HEARTBEAT of our own component: an onboard controller, not an autopilot, active."""
    return mav.heartbeat_encode(
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE
    )
