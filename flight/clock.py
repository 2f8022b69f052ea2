"""Injected clocks, and the one autopilot-to-companion clock mapping.

Library code never calls ``time.monotonic()`` or ``asyncio.sleep`` directly for flight logic:
it takes a :class:`Clock`. In flight :class:`LoopClock` on a normal asyncio loop is monotonic
wall time; under :class:`sitl.vtime.VirtualTimeLoop` the very same class reads simulated time, so
``asyncio.timeout``/``asyncio.sleep`` and ``Clock.sleep`` all run on the simulated clock.

:class:`TimeMapper` maps autopilot boot time (``time_boot_ms``/``time_usec``) to the companion
clock. TIMESYNC round trips (the minimum-RTT sample of the last 20, offset = midpoint − tc1)
when the autopilot answers; otherwise a lower-envelope arrival regression: per 1-s bin the
minimum of (arrival − boot time) — transport delay is >= 0, so the minimum is the best
estimate (cf. NTP's minimum-delay filter) — then a least-squares line through the last 30 bin
minima (offset and drift, |drift| <= 1000 ppm). The envelope removes queueing delay, the line
follows clock drift. A backwards jump of the boot time by > 1 s (reboot) resets it.
"""

from __future__ import annotations

import asyncio
import collections
import math
from typing import Protocol, runtime_checkable

from flight.validation import check_range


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


class TimeMapper:
    """Autopilot boot seconds → companion seconds (see the module docstring).

    bins [1, 10000]: 1-s bin minima kept for the arrival regression; timesync_samples
    [1, 10000]: TIMESYNC round trips kept (the minimum-RTT one is used)."""

    def __init__(self, bins: int = 30, timesync_samples: int = 20) -> None:
        check_range("TimeMapper.bins", bins, 1, 10000)
        check_range("TimeMapper.timesync_samples", timesync_samples, 1, 10000)
        self._bins: collections.OrderedDict[int, tuple[float, float]] = collections.OrderedDict()
        self._max_bins = bins
        self._ts: collections.deque[tuple[float, float]] = collections.deque(maxlen=timesync_samples)
        self._last_boot_s: float | None = None
        self._fit: tuple[float, float] | None = None  # offset at boot 0, drift (s/s)
        self.source = ""
        self.resets = 0

    def reset(self) -> None:
        self._bins.clear()
        self._ts.clear()
        self._fit = None
        self.source = ""
        self.resets += 1

    def observe(self, boot_s: float, arrival_s: float) -> None:
        """A message stamped ``boot_s`` (autopilot) arrived at ``arrival_s`` (companion)."""
        if not (math.isfinite(boot_s) and math.isfinite(arrival_s)) or boot_s <= 0:
            return
        if self._last_boot_s is not None and boot_s < self._last_boot_s - 1.0:
            self.reset()
        self._last_boot_s = boot_s if self._last_boot_s is None else max(self._last_boot_s, boot_s)
        off = arrival_s - boot_s
        k = int(boot_s)
        cur = self._bins.get(k)
        if cur is None or off < cur[1]:
            self._bins[k] = (boot_s, off)
            if cur is None:
                while len(self._bins) > self._max_bins:
                    self._bins.popitem(last=False)
                self._refit()
            elif len(self._bins) <= 2:
                self._refit()

    def observe_timesync(self, sent_s: float, autopilot_s: float, received_s: float) -> None:
        """A TIMESYNC round trip: our ``sent_s``, the autopilot's ``autopilot_s`` (boot), our
        ``received_s``."""
        rtt = received_s - sent_s
        if not (0 <= rtt < 1.0) or autopilot_s <= 0:
            return
        self._ts.append((rtt, (sent_s + received_s) / 2 - autopilot_s))

    def _refit(self) -> None:
        pts = list(self._bins.values())
        if len(pts) < 3:
            b = min(p[1] for p in pts)
            self._fit = (b, 0.0)
            return
        n = len(pts)
        mx = sum(p[0] for p in pts) / n
        my = sum(p[1] for p in pts) / n
        sxx = sum((p[0] - mx) ** 2 for p in pts)
        d = 0.0 if sxx <= 0 else sum((p[0] - mx) * (p[1] - my) for p in pts) / sxx
        d = max(-1e-3, min(1e-3, d))  # crystal drift is < 1000 ppm
        b = my - d * mx
        self._fit = (b, d)

    def offset_s(self, boot_s: float | None = None) -> float | None:
        """companion_t − autopilot_boot_t (at ``boot_s`` when drift is known), or None."""
        if self._ts:
            self.source = "timesync"
            return min(self._ts)[1]
        if self._fit is None:
            return None
        self.source = "arrival"
        b, d = self._fit
        x = boot_s if boot_s is not None else (self._last_boot_s or 0.0)
        return b + d * x

    def to_companion(self, boot_s: float) -> float | None:
        off = self.offset_s(boot_s)
        return None if off is None else boot_s + off
