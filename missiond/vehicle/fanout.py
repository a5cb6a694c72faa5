"""One producer, many `async for` consumers, each with its own bounded queue (oldest dropped when full)."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator
from typing import Generic, TypeVar

logger = logging.getLogger(__name__)

T = TypeVar("T")


class _Closed:
    """Sentinel that ends every subscriber's iteration."""


_CLOSED = _Closed()


class Fanout(Generic[T]):
    """Publish from the event loop; `subscribe()` yields everything published after it started.

    A slow consumer never blocks the producer: its queue drops its oldest item and `dropped` counts it.
    """

    def __init__(self, name: str, maxsize: int) -> None:
        self.name = name
        self.maxsize = maxsize
        self.dropped = 0
        self._queues: set[asyncio.Queue[T | _Closed]] = set()
        self._closed = False

    def publish(self, item: T) -> None:
        for queue in self._queues:
            if queue.full():
                queue.get_nowait()
                self.dropped += 1
                if self.dropped % 100 == 1:
                    logger.warning("%s: a slow consumer dropped %d items so far", self.name, self.dropped)
            queue.put_nowait(item)

    def close(self) -> None:
        """End every subscription (after the items already queued)."""
        self._closed = True
        for queue in self._queues:
            if queue.full():
                queue.get_nowait()
            queue.put_nowait(_CLOSED)

    async def subscribe(self) -> AsyncIterator[T]:
        if self._closed:
            return
        queue: asyncio.Queue[T | _Closed] = asyncio.Queue(self.maxsize)
        self._queues.add(queue)
        try:
            while True:
                item = await queue.get()
                if isinstance(item, _Closed):
                    return
                yield item
        finally:
            self._queues.discard(queue)
