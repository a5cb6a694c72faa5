"""`ZenohBus`: an asyncio adapter around a zenoh session.

zenoh-python has no asyncio API: its callbacks run on zenoh's own threads. They hand each sample to the
event loop with `call_soon_threadsafe` into a bounded queue; when a slow consumer lets the queue fill,
the newest sample is dropped and counted per subscription (`dropped`), so a flood can never grow memory.
Blocking calls (`open`, `get`, `close`) run in a worker thread so the loop never stalls.

Queries are served three ways: `serve` answers on zenoh's thread from a cheap, thread-safe function (the
status), `serve_in_thread` on threads of the bus from one that may take seconds (the map), `serve_async`
hands the query to the loop and replies when a coroutine is done (commands that drive the boat). A
handler that raises `QueryRejectedError` answers with `reply_err` and the reason; the daemon carries on.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import logging
import threading
from collections import Counter
from collections.abc import AsyncGenerator, Awaitable, Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Self, TypeVar

import zenoh

from missiond.bus.options import ZenohOptions
from missiond.errors import MissiondError

logger = logging.getLogger(__name__)

_Item = TypeVar("_Item")
"""What a subscription's queue holds (a message, a liveliness change)."""

QUEUE_SIZE = 64
MAX_QUERY_PAYLOAD = 4096
"""Bytes of a query's payload at most (commands are a few bytes): longer ones are refused unread."""


@dataclass(frozen=True)
class Message:
    """One sample off the bus."""

    key: str
    payload: bytes


@dataclass(frozen=True)
class Request:
    """One query: its selector parameters (the text after `?`) and payload."""

    key: str
    parameters: str
    payload: bytes


@dataclass(frozen=True)
class Reply:
    """One reply to a `get`: `ok` False for `reply_err` (payload is then the reason)."""

    key: str
    ok: bool
    payload: bytes


class QueryRejectedError(MissiondError):
    """A query the daemon refuses (malformed selector, unknown command): answered with `reply_err`."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def zenoh_config(section: ZenohOptions) -> zenoh.Config:
    """A zenoh config with explicit endpoints and multicast scouting always off.

    Zenoh's own default listens on every interface and scouts by multicast; a boat's computer must
    not do either unless the operator writes it into `zenoh.config_file` and the endpoints here.
    Shared memory is off too: by default each session puts messages over 3 KB (posteriors, batches,
    map replies, the status) into a 16 MB pool of its own in /dev/shm that every local peer maps, so the
    daemon's resident memory held each peer's pool, and a restarted GP worker's new one beside the dead
    worker's, never unmapped (+16 MB a restart in the soak). Over loopback a copy of a 1 MB posterior
    costs nothing that matters, and a reply larger than the pool never used it.
    """
    config = zenoh.Config.from_file(section.config_file) if section.config_file else zenoh.Config()
    config.insert_json5("mode", json.dumps(section.mode))
    config.insert_json5("listen/endpoints", json.dumps(section.listen))
    config.insert_json5("connect/endpoints", json.dumps(section.connect))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("transport/shared_memory/enabled", "false")
    return config


class ZenohBus:
    """`async with ZenohBus(section) as bus:` opens a session and closes it (and its entities) on exit."""

    def __init__(self, section: ZenohOptions) -> None:
        self._section = section
        self._session: zenoh.Session | None = None
        self._entities: list[Any] = []
        self.dropped: Counter[str] = Counter()
        """Samples dropped per subscribed key because its queue was full."""
        self.deepest: Counter[str] = Counter()
        """The deepest each subscription's queue has been."""
        self.queries_rejected = 0
        self._pools: list[concurrent.futures.ThreadPoolExecutor] = []
        """The threads of `serve_in_thread`, shut down with the session."""

    async def __aenter__(self) -> Self:
        if self._session is not None:
            raise RuntimeError("this ZenohBus is already open")
        config = zenoh_config(self._section)
        self._session = await asyncio.to_thread(zenoh.open, config)
        logger.info(
            "zenoh session open (%s, listen %s, connect %s)",
            self._section.mode,
            self._section.listen,
            self._section.connect,
        )
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        session, self._session = self._session, None
        for entity in reversed(self._entities):
            entity.undeclare()
        self._entities.clear()
        for pool in self._pools:
            pool.shutdown(wait=False, cancel_futures=True)  # an answer in flight finishes on its own
        self._pools.clear()
        if session is not None:
            await asyncio.to_thread(session.close)

    @property
    def session(self) -> zenoh.Session:
        """The open zenoh session; raises if the bus is not entered."""
        if self._session is None:
            raise RuntimeError("ZenohBus is not open: use `async with ZenohBus(section) as bus:`")
        return self._session

    def put(self, key: str, payload: bytes, *, must_arrive: bool = False) -> None:
        """Publish `payload` on `key`.

        Zenoh drops a sample when its transmit queue is congested (fine for a status or a pose: the next
        one supersedes it). `must_arrive` blocks on congestion instead, for data that is not repeated.
        """
        if must_arrive:
            self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
        else:
            self.session.put(key, payload)

    def put_json(self, key: str, value: object) -> None:
        """Publish value as JSON."""
        self.put(key, json.dumps(value, default=float).encode())

    async def subscribe(
        self,
        key: str,
        queue_size: int = QUEUE_SIZE,
        *,
        keep_newest: bool = False,
        admit: Callable[[str, bytes], bytes | None] | None = None,
    ) -> AsyncGenerator[Message, None]:
        """`async for message in bus.subscribe("missiond/usv1/**")`: samples as they arrive.

        A full queue drops the arriving sample, or with `keep_newest` the oldest queued one (for data
        where the newest supersedes the rest). `admit(key, payload)` runs on zenoh's thread before the
        queue: the payload to queue, or None to drop it (so a flood of forged messages never takes the
        place of a real one in the queue); it must be cheap, thread-safe and never raise.
        """
        loop = asyncio.get_running_loop()
        queue: asyncio.Queue[Message] = asyncio.Queue(queue_size)

        def enqueue(message: Message) -> None:
            if keep_newest and queue.full():
                queue.get_nowait()
                self.dropped[key] += 1
            try:
                queue.put_nowait(message)
            except asyncio.QueueFull:
                self.dropped[key] += 1
            self.deepest[key] = max(self.deepest[key], queue.qsize())

        def on_sample(sample: zenoh.Sample) -> None:  # runs on a zenoh thread
            sample_key, payload = str(sample.key_expr), sample.payload.to_bytes()
            admitted = payload if admit is None else admit(sample_key, payload)
            if admitted is not None:
                loop.call_soon_threadsafe(enqueue, Message(sample_key, admitted))

        async for message in self._until_closed(self.session.declare_subscriber(key, on_sample), queue):
            yield message

    async def _until_closed(
        self, subscriber: Any, queue: asyncio.Queue[_Item]
    ) -> AsyncGenerator[_Item, None]:
        """What a subscriber's callback queues, until the consumer stops; then the subscriber is undeclared.

        (Unless the bus's close undeclared it already.)
        """
        self._entities.append(subscriber)
        try:
            while True:
                yield await queue.get()
        finally:
            if subscriber in self._entities:
                self._entities.remove(subscriber)
                subscriber.undeclare()

    def serve(self, key: str, answer: Callable[[Request], bytes | None]) -> None:
        """Answer `get` on `key` with `answer(request)` on a zenoh thread (keep it a cheap, safe read).

        None sends no reply (nothing to say yet); `QueryRejectedError` sends `reply_err` with the reason.
        """

        def on_query(query: zenoh.Query) -> None:
            request = self._request(query)
            if request is None:
                return
            try:
                payload = answer(request)
            except QueryRejectedError as exc:
                self.queries_rejected += 1
                query.reply_err(exc.reason.encode())
                return
            except Exception:  # a failing answer must not kill zenoh's thread
                logger.exception("queryable %s failed", key)
                query.reply_err(b"internal error")
                return
            if payload is not None:
                query.reply(key, payload)

        self._entities.append(self.session.declare_queryable(key, on_query))

    def serve_in_thread(
        self, key: str, answer: Callable[[Request], bytes | None], *, threads: int = 2, pending: int = 8
    ) -> None:
        """Like `serve`, but `answer` runs on one of `threads` threads of the bus, never on zenoh's.

        For answers that may take seconds (a large map): on zenoh's thread they would hold every message
        behind them on that link. Past `pending` queries waiting, a query is refused with `reply_err`.
        """
        pool = concurrent.futures.ThreadPoolExecutor(threads, thread_name_prefix=f"zenoh {key}")
        self._pools.append(pool)
        waiting = threading.BoundedSemaphore(pending)

        def respond(query: zenoh.Query, request: Request) -> None:
            try:
                payload = answer(request)
                if payload is not None:
                    query.reply(key, payload)
            except QueryRejectedError as exc:
                self.queries_rejected += 1
                query.reply_err(exc.reason.encode())
            except Exception:  # a failing answer must not end the thread
                logger.exception("queryable %s failed", key)
                query.reply_err(b"internal error")
            finally:
                waiting.release()
                query.drop()  # type: ignore[no-untyped-call]

        def on_query(query: zenoh.Query) -> None:
            request = self._request(query)
            if request is None:
                return
            if not waiting.acquire(blocking=False):
                self.queries_rejected += 1
                query.reply_err(f"busy: {pending} queries on {key} are waiting: ask again".encode())
                return
            try:
                pool.submit(respond, query, request)
            except RuntimeError:  # the bus is closing
                waiting.release()

        self._entities.append(self.session.declare_queryable(key, on_query))

    def serve_async(self, key: str, answer: Callable[[Request], Awaitable[bytes]]) -> None:
        """Answer `get` on `key` from the event loop: `await answer(request)`, then reply."""
        loop = asyncio.get_running_loop()

        async def respond(query: zenoh.Query, request: Request) -> None:
            try:
                payload = await answer(request)
                query.reply(key, payload)
            except QueryRejectedError as exc:
                self.queries_rejected += 1
                query.reply_err(exc.reason.encode())
            except Exception:
                logger.exception("queryable %s failed", key)
                query.reply_err(b"internal error")
            finally:
                query.drop()  # type: ignore[no-untyped-call]

        def on_query(query: zenoh.Query) -> None:
            request = self._request(query)
            if request is not None:
                loop.call_soon_threadsafe(lambda: loop.create_task(respond(query, request)))

        self._entities.append(self.session.declare_queryable(key, on_query))

    def _request(self, query: zenoh.Query) -> Request | None:
        payload = query.payload
        size = len(payload) if payload is not None else 0
        if size > MAX_QUERY_PAYLOAD:
            self.queries_rejected += 1
            query.reply_err(f"payload of {size} bytes is over {MAX_QUERY_PAYLOAD}".encode())
            return None
        body = payload.to_bytes() if payload is not None else b""
        return Request(str(query.key_expr), str(query.parameters), body)

    def declare_alive(self, key: str) -> None:
        """A liveliness token on `key`, withdrawn when the bus closes (or the process dies)."""
        self._entities.append(self.session.liveliness().declare_token(key))

    async def liveliness(self, key: str, queue_size: int = 1024) -> AsyncGenerator[tuple[str, bool], None]:
        """`async for token, alive in bus.liveliness("missiond/*/alive")`: the tokens there now, then changes.

        `alive` is False when a token goes away (its session closed, or its process or link died). A full
        queue drops the change and counts it in `dropped` (tokens change rarely: only a flood fills it).
        """
        loop = asyncio.get_running_loop()
        queue: asyncio.Queue[tuple[str, bool]] = asyncio.Queue(queue_size)

        def enqueue(change: tuple[str, bool]) -> None:
            try:
                queue.put_nowait(change)
            except asyncio.QueueFull:
                self.dropped[key] += 1

        def on_change(sample: zenoh.Sample) -> None:  # runs on a zenoh thread
            change = (str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
            loop.call_soon_threadsafe(enqueue, change)

        subscriber = self.session.liveliness().declare_subscriber(key, on_change, history=True)
        async for change in self._until_closed(subscriber, queue):
            yield change

    async def get(self, selector: str, timeout_s: float = 2.0, payload: bytes | None = None) -> list[Message]:
        """Query `selector`; the successful replies that arrived within the timeout."""
        replies = await self.query(selector, timeout_s, payload)
        return [Message(r.key, r.payload) for r in replies if r.ok]

    async def query(self, selector: str, timeout_s: float = 2.0, payload: bytes | None = None) -> list[Reply]:
        """Query `selector`; every reply (ok or error) within the timeout."""
        return await asyncio.to_thread(query_blocking, self.session, selector, timeout_s, payload)


def query_blocking(
    session: zenoh.Session, selector: str, timeout_s: float, payload: bytes | None = None
) -> list[Reply]:
    """A blocking `get` on an open session (for clients without a loop)."""
    found: list[Reply] = []
    for reply in session.get(selector, timeout=timeout_s, payload=payload):
        if reply.ok is not None:
            found.append(Reply(str(reply.ok.key_expr), True, reply.ok.payload.to_bytes()))
        elif reply.err is not None:
            found.append(Reply(selector, False, reply.err.payload.to_bytes()))
    return found
