"""A virtual-time asyncio event loop: deterministic and faster than real time.

``loop.time()`` is simulated seconds. Whenever every task is waiting, the loop jumps straight
to the next scheduled timer instead of blocking, so ``asyncio.sleep``, ``asyncio.timeout``,
``wait_for`` and :class:`flight.clock.LoopClock` all run on simulated time. Only in-process
transports (:func:`flight.transport.memory_pipe`) may be used: real sockets would be starved.

Usage::

    result = sitl.vtime.run(main())          # like asyncio.run, on simulated time
"""

from __future__ import annotations

import asyncio
import selectors
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

T = TypeVar("T")


class _VirtualSelector(selectors.BaseSelector):
    """Delegates to a real selector but never blocks: a wait of ``timeout`` s advances
    the loop's virtual clock by ``timeout`` instead."""

    def __init__(self, loop_ref: list[VirtualTimeLoop]) -> None:
        self._real = selectors.DefaultSelector()
        self._loop_ref = loop_ref

    def register(self, fileobj: Any, events: int, data: Any = None) -> selectors.SelectorKey:
        return self._real.register(fileobj, events, data)

    def unregister(self, fileobj: Any) -> selectors.SelectorKey:
        return self._real.unregister(fileobj)

    def modify(self, fileobj: Any, events: int, data: Any = None) -> selectors.SelectorKey:
        return self._real.modify(fileobj, events, data)

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        ready = self._real.select(0)
        if ready or timeout is None or timeout <= 0:
            if not ready and timeout is None:
                # Nothing scheduled at all: wait for a real event (thread callbacks).
                return self._real.select(0.05)
            return ready
        self._loop_ref[0]._advance(timeout)
        return []

    def close(self) -> None:
        self._real.close()

    def get_map(self) -> Any:
        return self._real.get_map()


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """Selector event loop whose ``time()`` is simulated seconds starting at ``t0_s``."""

    def __init__(self, t0_s: float = 0.0) -> None:
        ref: list[VirtualTimeLoop] = []
        super().__init__(_VirtualSelector(ref))
        ref.append(self)
        self._vt_s = float(t0_s)

    def time(self) -> float:
        return self._vt_s

    def _advance(self, dt_s: float) -> None:
        self._vt_s += dt_s


async def wait_for(pred: Callable[[], bool], timeout_s: float, what: str = "condition",
                   poll_s: float = 0.1) -> None:
    """Poll ``pred()`` every ``poll_s`` of loop time (simulated under :func:`run`) until it
    holds; TimeoutError names what was awaited."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not pred():
        if loop.time() >= deadline:
            raise TimeoutError(f"waited {timeout_s:g} s for {what}")
        await asyncio.sleep(poll_s)


def run(coro: Coroutine[Any, Any, T], t0_s: float = 0.0) -> T:
    """Run ``coro`` to completion on a fresh :class:`VirtualTimeLoop` (like ``asyncio.run``)."""
    loop = VirtualTimeLoop(t0_s)
    try:
        asyncio.set_event_loop(loop)
        return loop.run_until_complete(coro)
    finally:
        try:
            _cancel_all(loop)
            loop.run_until_complete(loop.shutdown_asyncgens())
        finally:
            asyncio.set_event_loop(None)
            loop.close()


def _cancel_all(loop: asyncio.AbstractEventLoop) -> None:
    tasks = [t for t in asyncio.all_tasks(loop) if not t.done()]
    for t in tasks:
        t.cancel()
    if tasks:
        loop.run_until_complete(asyncio.gather(*tasks, return_exceptions=True))
