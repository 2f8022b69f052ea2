"""A bounded, drop-oldest async queue: what every subscription of :class:`flight.link.MavLink`
hands out (a slow consumer never blocks the link)."""

from __future__ import annotations

import asyncio
import collections
import logging
from collections.abc import Callable
from typing import Generic, TypeVar

from flight.errors import LinkError, LinkTimeout

log = logging.getLogger(__name__)

T = TypeVar("T")


# --------------------------------------------------------------------------------------------
# Subscriptions
# --------------------------------------------------------------------------------------------


class Subscription(Generic[T]):
    """A bounded, drop-oldest async queue. ``put`` never blocks; ``dropped`` counts losses."""

    def __init__(self, maxsize: int, on_close: Callable[[Subscription[T]], None] | None = None):
        if maxsize < 1:
            raise ValueError(f"Subscription.maxsize must be >= 1, got {maxsize}")
        self.maxsize = maxsize
        self._q: collections.deque[T] = collections.deque()
        self._waiter: asyncio.Future[None] | None = None
        self._on_close = on_close
        self.dropped = 0
        self.delivered = 0
        self.closed = False

    def put(self, item: T) -> None:
        if self.closed:
            return
        if len(self._q) >= self.maxsize:
            self._q.popleft()
            self.dropped += 1
        self._q.append(item)
        self.delivered += 1
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(None)

    def get_nowait(self) -> T | None:
        return self._q.popleft() if self._q else None

    def __len__(self) -> int:
        return len(self._q)

    async def get(self, timeout_s: float | None = None) -> T:
        """Next item; raises :class:`LinkTimeout` after ``timeout_s`` (None = wait forever)."""
        while not self._q:
            if self.closed:
                raise LinkError("subscription closed")
            loop = asyncio.get_running_loop()
            self._waiter = loop.create_future()
            try:
                if timeout_s is None:
                    await self._waiter
                else:
                    try:
                        async with asyncio.timeout(timeout_s):
                            await self._waiter
                    except TimeoutError:
                        raise LinkTimeout("next message on subscription", timeout_s) from None
            finally:
                self._waiter = None
        return self._q.popleft()

    async def next_matching(self, mine: Callable[[T], bool], deadline_s: float,
                            now_s: Callable[[], float]) -> T | None:
        """The next item ``mine`` accepts before ``deadline_s`` on the clock ``now_s`` (s);
        None at the deadline (the items it skips are consumed)."""
        while True:
            remaining_s = deadline_s - now_s()
            if remaining_s <= 0:
                return None
            try:
                m = await self.get(timeout_s=remaining_s)
            except LinkTimeout:
                return None
            if mine(m):
                return m

    def __aiter__(self) -> Subscription[T]:
        return self

    async def __anext__(self) -> T:
        try:
            return await self.get()
        except LinkError:
            raise StopAsyncIteration from None

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(None)
        if self._on_close is not None:
            self._on_close(self)

    def __enter__(self) -> Subscription[T]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
