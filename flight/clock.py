"""Injected clocks.

Library code never calls ``time.monotonic()`` or ``asyncio.sleep`` directly for flight logic:
it takes a :class:`Clock`. In flight :class:`LoopClock` on a normal asyncio loop is monotonic
wall time; under :class:`sitl.vtime.VirtualTimeLoop` the very same class reads simulated time, so
``asyncio.timeout``/``asyncio.sleep`` and ``Clock.sleep`` all run on the simulated clock.
"""

from __future__ import annotations

import asyncio
from typing import Protocol, runtime_checkable


@runtime_checkable
class Clock(Protocol):
    """Time source: ``now_s()`` seconds (monotonic, arbitrary epoch) and ``sleep(dt_s)``."""

    def now_s(self) -> float: ...

    async def sleep(self, dt_s: float) -> None: ...


class LoopClock:
    """Clock of the running asyncio loop (``loop.time()``): monotonic on a normal loop,
    simulated on a virtual-time loop."""

    def now_s(self) -> float:
        return asyncio.get_running_loop().time()

    async def sleep(self, dt_s: float) -> None:
        await asyncio.sleep(max(0.0, dt_s))


class ManualClock:
    """A clock a test (or a synchronous simulator) advances by hand. ``sleep`` advances it."""

    def __init__(self, t0_s: float = 0.0) -> None:
        self._t_s = float(t0_s)

    def now_s(self) -> float:
        return self._t_s

    def advance(self, dt_s: float) -> None:
        if dt_s < 0:
            raise ValueError(f"ManualClock.advance: dt_s must be >= 0, got {dt_s}")
        self._t_s += dt_s

    async def sleep(self, dt_s: float) -> None:
        self.advance(max(0.0, dt_s))
        await asyncio.sleep(0)
