"""The live view: a Foxglove WebSocket server publishing the recording's channels as the mission goes.

The server (the foxglove SDK's, in its own threads) has a `foxglove.Context` of its own: what it sends
never touches the file. A viewer that subscribes late is sent the newest map, route, track, plan and
status again (`channels.LATCHED`), since they change rarely; poses and samples simply flow on. A slow
client loses its oldest messages (the server's per-client backlog), never the mission its time.
"""

from __future__ import annotations

import ipaddress
import logging
import threading
from collections import Counter
from collections.abc import Callable

import foxglove
from foxglove.websocket import ChannelView, Client, ServerListener

from missiond.recording.channels import LATCHED, open_channels
from missiond.recording.options import ViewerOptions

logger = logging.getLogger(__name__)

SERVER_NAME = "missiond"


class _Subscriptions(ServerListener):
    """The server's listener: which topics clients subscribe to (called on the server's threads)."""

    def __init__(self, wake: Callable[[], None]) -> None:
        self.wake = wake
        self.lock = threading.Lock()
        self.count: Counter[str] = Counter()
        self.fresh: set[str] = set()

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        with self.lock:
            self.count[channel.topic] += 1
            self.fresh.add(channel.topic)
        self.wake()

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        with self.lock:
            self.count[channel.topic] = max(0, self.count[channel.topic] - 1)


class LiveView:
    """The WebSocket server and its channels; `write` publishes, `tick` repeats latched data to newcomers."""

    def __init__(
        self, options: ViewerOptions, channel_metadata: dict[str, dict[str, str]], wake: Callable[[], None]
    ) -> None:
        self._context = foxglove.Context()
        self._subscriptions = _Subscriptions(wake)
        self._latest: dict[str, tuple[bytes, int]] = {}
        self._channels = open_channels(self._context, channel_metadata)
        self._server = foxglove.start_server(
            name=SERVER_NAME,
            host=options.host,
            port=options.port,
            context=self._context,
            server_listener=self._subscriptions,
            message_backlog_size=options.backlog_messages,
        )
        self.host = options.host
        self.port = self._server.port
        if not ipaddress.ip_address(self.host).is_loopback:
            logger.warning(
                "live view bound to %s, not loopback: anyone who reaches it sees the mission", self.host
            )
        logger.info(
            "live view on ws://%s:%d (Foxglove: open docs/foxglove-layout.json)", self.host, self.port
        )

    @property
    def address(self) -> str:
        """`HOST:PORT` the server is bound to."""
        return f"{self.host}:{self.port}"

    def subscriptions(self) -> int:
        """Client subscriptions open now, over every topic."""
        with self._subscriptions.lock:
            return sum(self._subscriptions.count.values())

    def write(self, topic: str, payload: bytes, t_ns: int) -> None:
        """Publish one message to the clients subscribed to `topic`."""
        if topic in LATCHED:
            self._latest[topic] = (payload, t_ns)
        self._channels[topic].log(payload, log_time=t_ns)

    def tick(self) -> None:
        """Send the newest latched messages again on the topics a client has just subscribed to."""
        with self._subscriptions.lock:
            fresh, self._subscriptions.fresh = self._subscriptions.fresh, set()
        for topic in fresh:
            if topic in self._latest:
                payload, t_ns = self._latest[topic]
                self._channels[topic].log(payload, log_time=t_ns)

    def close(self) -> None:
        """Stop the server (its clients are disconnected)."""
        self._server.stop()
