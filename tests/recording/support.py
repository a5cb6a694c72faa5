"""A Foxglove WebSocket client and a protobuf wire reader, for the recording tests."""

from __future__ import annotations

import asyncio
import json
import struct
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import websockets
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from websockets.asyncio.client import ClientConnection
from websockets.typing import Subprotocol

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
"""What the foxglove SDK's server speaks (it announces the first) and the protocol's older name."""
MESSAGE_DATA = 0x01
"""Binary opcode of a message: subscription id (u32), log time (u64, ns), payload; little-endian."""


def protobuf_fields(payload: bytes) -> dict[int, list[Any]]:
    """The top-level fields of a protobuf message: varints as ints, fixed64 and fixed32 as raw bytes,
    length-delimited fields as bytes (a nested message, a string or packed data)."""
    fields: dict[int, list[Any]] = {}
    at = 0
    while at < len(payload):
        key, at = _varint(payload, at)
        number, wire = key >> 3, key & 7
        value: Any
        if wire == 0:
            value, at = _varint(payload, at)
        elif wire == 1:
            value, at = payload[at : at + 8], at + 8
        elif wire == 2:
            length, at = _varint(payload, at)
            value, at = payload[at : at + length], at + length
        elif wire == 5:
            value, at = payload[at : at + 4], at + 4
        else:
            raise ValueError(f"wire type {wire} of field {number}")
        fields.setdefault(number, []).append(value)
    return fields


def _varint(data: bytes, at: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[at]
        at += 1
        value |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return value, at
        shift += 7


def doubles(payload: bytes) -> list[float]:
    """Every top-level fixed64 field of a protobuf message, as a double."""
    found = []
    for values in protobuf_fields(payload).values():
        found += [struct.unpack("<d", v)[0] for v in values if isinstance(v, bytes) and len(v) == 8]
    return found


@dataclass
class FoxgloveClient:
    """A client of the Foxglove WebSocket protocol: the advertised channels and the messages received."""

    ws: ClientConnection
    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Advertised channels by topic."""
    received: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)
    """(log time ns, payload) by topic."""
    _subscriptions: dict[int, str] = field(default_factory=dict)

    async def advertised(self, topics: set[str], timeout_s: float) -> None:
        """Read control messages until every topic in `topics` is advertised."""
        async with asyncio.timeout(timeout_s):
            while not topics <= set(self.channels):
                await self._take(await self.ws.recv())

    async def subscribe(self, topics: set[str]) -> None:
        """Subscribe to each topic (advertised before)."""
        subscriptions = []
        for topic in sorted(topics):
            subscription_id = len(self._subscriptions) + 1
            self._subscriptions[subscription_id] = topic
            subscriptions.append({"id": subscription_id, "channelId": self.channels[topic]["id"]})
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    async def receive(self, topics: set[str], timeout_s: float) -> None:
        """Read until at least one message of every topic in `topics` has arrived."""
        async with asyncio.timeout(timeout_s):
            while not topics <= {t for t, got in self.received.items() if got}:
                await self._take(await self.ws.recv())

    async def _take(self, frame: str | bytes) -> None:
        if isinstance(frame, str):
            message = json.loads(frame)
            if message.get("op") == "serverInfo":
                self.server_info = message
            elif message.get("op") == "advertise":
                for channel in message["channels"]:
                    self.channels[channel["topic"]] = channel
            return
        if frame[0] == MESSAGE_DATA:
            subscription_id, log_time_ns = struct.unpack_from("<IQ", frame, 1)
            topic = self._subscriptions.get(subscription_id, "")
            self.received.setdefault(topic, []).append((log_time_ns, frame[13:]))


@asynccontextmanager
async def foxglove_client(url: str) -> AsyncIterator[FoxgloveClient]:
    """Connect to a Foxglove WebSocket server, offering the protocol's subprotocols."""
    offered = [Subprotocol(name) for name in SUBPROTOCOLS]
    async with websockets.connect(url, subprotocols=offered, max_size=None) as ws:
        assert ws.subprotocol in SUBPROTOCOLS, ws.subprotocol
        yield FoxgloveClient(ws)


def messages_by_chunk_end(path: Path) -> list[tuple[int, int]]:
    """(end offset of each chunk, messages in it), from the finished file's chunk index."""
    with path.open("rb") as stream:
        summary = make_reader(stream).get_summary()
        assert summary is not None
        ends = []
        for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            stream.seek(index.chunk_start_offset)
            chunk = next(StreamReader(stream, skip_magic=True, emit_chunks=True).records)
            assert isinstance(chunk, Chunk)
            messages = sum(isinstance(r, Message) for r in breakup_chunk(chunk))
            ends.append((index.chunk_start_offset + index.chunk_length, messages))
    return ends
