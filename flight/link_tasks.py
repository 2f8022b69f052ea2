"""The background tasks of a :class:`flight.link.MavLink`: the one task that owns the transport
(reads, feeds the parser, reopens a serial/TCP transport that closed or was not up yet), the
1 Hz HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER), TIMESYNC requests and the link-loss watchdog
(:class:`flight.link_types.LinkEvent` to subscribers and listeners). Nothing raises out of
them. A mixin of :class:`flight.link.MavLink`.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import all as mavlink

from flight.link_types import LinkEvent

if TYPE_CHECKING:
    from flight.clock import Clock
    from flight.connection import ConnectionUrl
    from flight.link_types import LinkConfig, TargetInfo
    from flight.subscription import Subscription
    from flight.transport import Transport

log = logging.getLogger("flight.link")  # the link's own log, as before the split


class _LinkTasks:
    """The owner, heartbeat, timesync and watchdog tasks; the state lives on MavLink."""

    if TYPE_CHECKING:  # provided by MavLink
        config: LinkConfig
        clock: Clock
        url: ConnectionUrl | None
        mav: Any
        counters: dict[str, int]
        target: TargetInfo | None
        _transport: Transport | None
        _factory: Callable[[], Awaitable[Transport]] | None
        _closed: bool
        _open_error: str | None
        _link_lost: bool
        _last_target_packet_s: float | None
        _link_subs: list[Subscription[LinkEvent]]
        _link_listeners: list[Callable[[LinkEvent], None]]

        def feed(self, data: bytes, t_s: float | None = None) -> int: ...
        def send(self, msg: Any) -> bytes: ...

    async def _owner_task(self) -> None:
        while not self._closed:
            tr = self._transport
            if tr is None or tr.closed:
                if not await self._reopen():
                    return
                continue
            try:
                data = await tr.read()
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # noqa: BLE001
                log.warning("transport read failed: %s", exc)
                data = b""
            if not data:
                if tr is self._transport:
                    tr.close()
                if self._factory is None or (self.url is not None and not self.url.reconnectable):
                    log.info("transport closed; link task ends")
                    return
                continue
            try:
                self.feed(data)
            except Exception:  # noqa: BLE001 - never let the link task die
                self.counters["other_errors"] += 1
                log.exception("unexpected error while handling received bytes")

    async def _reopen(self) -> bool:
        if self._factory is None:
            return False
        while not self._closed:
            await self.clock.sleep(self.config.reconnect_backoff_s)
            try:
                self._transport = await self._factory()
                self.counters["reconnects"] += 1
                self.mav.buf = bytearray()
                self.mav.buf_index = 0
                if self._open_error is not None:
                    log.warning("link open (%s) after: %s", self.url, self._open_error)
                else:
                    log.info("link reopened (%s)", self.url)
                self._open_error = None
                return True
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # noqa: BLE001
                if self._open_error is None:
                    log.warning("cannot reopen %s (%s); retrying every %.1f s", self.url, exc,
                                self.config.reconnect_backoff_s)
                else:
                    log.info("reconnect failed: %s", exc)
                self._open_error = str(exc)
        return False

    # -- periodic tasks ----------------------------------------------------------------------

    async def _heartbeat_task(self) -> None:
        period = 1.0 / self.config.heartbeat_hz
        while not self._closed:
            try:
                self.send(
                    self.mav.heartbeat_encode(
                        mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                        0, 0, mavlink.MAV_STATE_ACTIVE,
                    )
                )
            except Exception:  # noqa: BLE001
                log.exception("heartbeat send failed")
            await self.clock.sleep(period)

    async def _timesync_task(self) -> None:
        period = 1.0 / self.config.timesync_hz
        while not self._closed:
            await self.clock.sleep(period)
            if self.target is None:
                continue
            try:
                self.send(self.mav.timesync_encode(0, int(self.clock.now_s() * 1e9)))
            except Exception:  # noqa: BLE001
                log.exception("timesync send failed")

    async def _watchdog_task(self) -> None:
        timeout = self.config.link_loss_timeout_s
        period = min(0.1, timeout / 10)
        start = self.clock.now_s()
        while not self._closed:
            await self.clock.sleep(period)
            now = self.clock.now_s()
            last = self._last_target_packet_s
            silence = now - (last if last is not None else start)
            lost = silence > timeout
            if lost != self._link_lost:
                self._link_lost = lost
                ev = LinkEvent(now, lost, silence)
                if lost and last is None:
                    log.warning("no autopilot yet: nothing from it for %.1f s on %s%s", silence,
                                self.url, f" ({self._open_error})" if self._open_error else "")
                elif lost:
                    log.warning("link lost: nothing from the autopilot for %.1f s", silence)
                else:
                    log.warning("link regained (%s)", self.url)
                for sub in list(self._link_subs):
                    sub.put(ev)
                for fn in list(self._link_listeners):
                    try:
                        fn(ev)
                    except Exception:  # noqa: BLE001
                        log.exception("link-event listener failed")
