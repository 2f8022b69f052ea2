"""The MAVLink link: connection URLs, real byte transports and the :class:`MavLink` endpoint.

Parts: :mod:`flight.connection` (``parse_connection_url``: MAVSDK- and pymavlink-style URLs,
anything else a :class:`BadConnectionUrl` listing the forms), :mod:`flight.transports` (``await
open_transport(url)``: UDP/TCP in/out, serial), :mod:`flight.subscription` (bounded,
drop-oldest queues), :mod:`flight.link_types` (``LinkConfig``, ``LinkHealth``, names); all
re-exported here; :mod:`flight.link_tasks` (the owner, heartbeat, timesync and watchdog
tasks, a mixin).

``MavLink(transport | url, config=LinkConfig(), clock=None)``: ``async with MavLink(...) as
link`` starts the one task that owns the transport (reads, parses, dispatches, reconnects
serial/TCP), a 1 Hz HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, component 191), TIMESYNC requests
and the link-loss watchdog; nothing raises out of them (bad input is counted in
:class:`LinkHealth`). ``send(msg)`` / ``mav.<name>_encode`` (signed with a key; every packet to
the ``.tlog`` with ``tlog_path``); ``subscribe(*types)``; ``subscribe_commands_to_me(commands)``
(COMMAND_LONG/INT to us); ``add_listener(fn(msg, t_s))``; ``await wait_target()``;
``request_message_interval``, ``request_data_stream_all``, ``send_statustext``, ``health()``,
``subscribe_link_events()``; ``commands`` (a :class:`flight.commands.CommandClient`).

Time is the injected :class:`flight.clock.Clock` (default loop time), so the link runs on
simulated time under :func:`sitl.vtime.run`.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import time
from collections.abc import Awaitable, Callable, Iterable
from typing import Any

from pymavlink.dialects.v20 import all as mavlink2

from flight.clock import Clock, LoopClock
from flight.commands import CommandClient
from flight.connection import (
    ACCEPTED_URL_FORMS,
    ConnectionUrl,
    no_target_detail,
    parse_connection_url,
)
from flight.errors import LinkError, LinkTimeout
from flight.link_tasks import _LinkTasks
from flight.link_types import (
    LinkConfig,
    LinkEvent,
    LinkHealth,
    TargetInfo,
    _RateWindow,
    ascii_text,
    command_name,
    link_health,
    make_parser,
    message_id,
    result_name,
)
from flight.subscription import Subscription
from flight.telemetry import Autopilot
from flight.tlog import TlogWriter
from flight.transport import Transport
from flight.transports import SerialTransport, TcpTransport, UdpTransport, open_transport

log = logging.getLogger(__name__)

mavlink = mavlink2  # the dialect used everywhere in flight/ (common + ardupilotmega + development)

__all__ = [
    "ACCEPTED_URL_FORMS", "ConnectionUrl", "LinkConfig", "LinkEvent", "LinkHealth", "MavLink",
    "SerialTransport", "Subscription", "TargetInfo", "TcpTransport", "UdpTransport",
    "ascii_text", "command_name", "mavlink", "message_id", "open_transport",
    "parse_connection_url", "result_name",
]

_GCS_LIKE_TYPES = {
    mavlink.MAV_TYPE_GCS,
    mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
    mavlink.MAV_TYPE_GIMBAL,
    mavlink.MAV_TYPE_ADSB,
    mavlink.MAV_TYPE_CAMERA,
    mavlink.MAV_TYPE_ANTENNA_TRACKER,
}


Listener = Callable[[Any, float], None]


class MavLink(_LinkTasks):
    """An asyncio MAVLink endpoint (see the module docstring for the API)."""

    def __init__(
        self,
        transport: Transport | str | ConnectionUrl | Callable[[], Awaitable[Transport]],
        config: LinkConfig | None = None,
        clock: Clock | None = None,
    ) -> None:
        self.config = config or LinkConfig()
        self.clock: Clock = clock or LoopClock()
        self.url: ConnectionUrl | None = None
        self._factory: Callable[[], Awaitable[Transport]] | None = None
        self._transport: Transport | None = None
        if isinstance(transport, str | ConnectionUrl):
            self.url = parse_connection_url(transport) if isinstance(transport, str) else transport
            u = self.url
            self._factory = lambda: open_transport(u)
        elif callable(transport) and not hasattr(transport, "read"):
            self._factory = transport  # type: ignore[assignment]
        else:
            self._transport = transport  # type: ignore[assignment]
        cfg = self.config
        self.mav = make_parser(cfg)
        self._subs: dict[str, list[Subscription[Any]]] = collections.defaultdict(list)
        self._all_subs: list[Subscription[Any]] = []
        self._link_subs: list[Subscription[LinkEvent]] = []
        self._listeners: list[Listener] = []
        self._tasks: list[asyncio.Task[None]] = []
        self._tlog = TlogWriter(cfg.tlog_path) if cfg.tlog_path else None
        self._wall0_s = time.time()
        self._clock0_s: float | None = None
        self.target: TargetInfo | None = None
        self._target_event: asyncio.Event | None = None
        self._link_listeners: list[Callable[[LinkEvent], None]] = []
        self._last_seq: dict[tuple[int, int], int] = {}
        self._rates = _RateWindow()
        self._bytes = _RateWindow()
        self._closed = False
        self._link_lost = False
        self._last_target_packet_s: float | None = None
        self._last_heartbeat_s: float | None = None
        self.counters: dict[str, int] = collections.Counter()
        self._commands: Any = None
        self._open_error: str | None = None  # last failure to open the transport

    # -- lifecycle ---------------------------------------------------------------------------

    async def __aenter__(self) -> MavLink:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def start(self) -> None:
        """Open the transport (when given a URL/factory) and start the link tasks."""
        if self._target_event is None:
            self._target_event = asyncio.Event()
        self._clock0_s = self.clock.now_s()
        if self._transport is None and self._factory is not None:
            try:
                self._transport = await self._factory()
            except (OSError, LinkError) as exc:
                # a TCP/serial autopilot that is not up yet (SITL still booting, USB not
                # enumerated): keep retrying in the owner task instead of giving up
                if self.url is None or not self.url.reconnectable:
                    raise
                self._open_error = str(exc)
                log.warning("cannot open %s yet (%s); retrying every %.1f s", self.url, exc,
                            self.config.reconnect_backoff_s)
        loop = asyncio.get_running_loop()
        self._tasks.append(loop.create_task(self._owner_task(), name="mavlink-owner"))
        if self.config.heartbeat_hz > 0:
            self._tasks.append(loop.create_task(self._heartbeat_task(), name="mavlink-heartbeat"))
        if self.config.timesync_hz > 0:
            self._tasks.append(loop.create_task(self._timesync_task(), name="mavlink-timesync"))
        self._tasks.append(loop.create_task(self._watchdog_task(), name="mavlink-watchdog"))

    async def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        if self._transport is not None:
            self._transport.close()
        for subs in list(self._subs.values()) + [self._all_subs, self._link_subs]:
            for s in list(subs):
                s.close()
        if self._tlog is not None:
            self._tlog.close()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def commands(self) -> Any:
        """A :class:`flight.commands.CommandClient` bound to this link."""
        if self._commands is None:
            self._commands = CommandClient(self)
        return self._commands

    # -- time --------------------------------------------------------------------------------

    def now_s(self) -> float:
        return self.clock.now_s()

    def wall_time_s(self, t_s: float | None = None) -> float:
        """Unix epoch seconds for companion time ``t_s`` (for .tlog timestamps)."""
        t = self.clock.now_s() if t_s is None else t_s
        return self._wall0_s + (t - (self._clock0_s if self._clock0_s is not None else t))

    # -- sending -----------------------------------------------------------------------------

    def send(self, msg: Any) -> bytes:
        """Pack (and sign) ``msg`` with our sysid/compid/sequence and write it. Never blocks;
        dropped silently (counted) when no transport is open."""
        mav = self.mav
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)
        tr = self._transport
        t = self.clock.now_s()
        if tr is None or tr.closed:
            self.counters["tx_dropped"] += 1
            return buf
        try:
            tr.write(buf)
        except Exception as exc:  # noqa: BLE001 - transport trouble must not crash callers
            self.counters["tx_errors"] += 1
            log.debug("write failed: %s", exc)
            return buf
        self.counters["packets_tx"] += 1
        self.counters["bytes_tx"] += len(buf)
        self._bytes.add(t, "tx", len(buf))
        if self._tlog is not None:
            self._tlog.write(self.wall_time_s(t), buf)
        return buf

    def send_statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_NOTICE) -> None:
        """Send STATUSTEXT to the GCS; texts over 50 chars are split into chunks with an id.

        The text goes out as ASCII (``—`` → ``-``, ``→`` → ``->``, accents dropped): STATUSTEXT
        has no declared encoding and pymavlink/MAVProxy/Mission Planner show UTF-8 as junk."""
        data = ascii_text(text).encode("ascii")
        if len(data) <= 50:
            self.send(self.mav.statustext_encode(severity, data, 0, 0))
            return
        self.counters["statustext_id"] = (self.counters["statustext_id"] % 65535) + 1
        sid = self.counters["statustext_id"]
        chunks = [data[i : i + 50] for i in range(0, len(data), 50)]
        for i, chunk in enumerate(chunks):
            self.send(self.mav.statustext_encode(severity, chunk, sid, i))

    def target_ids(self) -> tuple[int, int]:
        """(sysid, compid) of the autopilot, (config target or 1, 1) before discovery."""
        if self.target is not None:
            return self.target.sysid, self.target.compid
        return self.config.target_sysid or 1, 1

    def request_message_interval(self, msg: str | int, hz: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for ``msg`` (name or id) at ``hz`` (0 = stop, -1 =
        default). Fire and forget; :meth:`flight.commands.CommandClient.set_message_interval`
        waits for the ACK."""
        msg_id = message_id(msg)
        interval_us = 0 if hz < 0 else (-1 if hz == 0 else int(round(1e6 / hz)))
        sysid, compid = self.target_ids()
        self.send(
            self.mav.command_long_encode(
                sysid, compid, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                msg_id, interval_us, 0, 0, 0, 0, 0,
            )
        )

    def request_data_stream_all(self, hz: float) -> None:
        """REQUEST_DATA_STREAM(MAV_DATA_STREAM_ALL) — ArduPilot streams almost nothing on a
        fresh SERIAL port until asked."""
        sysid, compid = self.target_ids()
        self.send(
            self.mav.request_data_stream_encode(
                sysid, compid, mavlink.MAV_DATA_STREAM_ALL, max(1, int(round(hz))), 1
            )
        )

    # -- receiving ---------------------------------------------------------------------------

    def subscribe(self, *msg_types: str, maxsize: int | None = None) -> Subscription[Any]:
        """Bounded queue of messages of ``msg_types`` (names like "COMMAND_ACK"; none = all)."""

        def on_close(sub: Subscription[Any]) -> None:
            for name in msg_types or ("*",):
                lst = self._all_subs if name == "*" else self._subs.get(name, [])
                if sub in lst:
                    lst.remove(sub)

        sub: Subscription[Any] = Subscription(maxsize or self.config.queue_maxsize, on_close)
        if not msg_types:
            self._all_subs.append(sub)
        for name in msg_types:
            self._subs[name.upper()].append(sub)
        return sub

    def subscribe_commands_to_me(
        self, commands: Iterable[int] | None = None, maxsize: int = 32
    ) -> Subscription[Any]:
        """COMMAND_LONG / COMMAND_INT addressed to our sysid and compid (or broadcast 0), e.g.
        ``commands={mavlink.MAV_CMD_USER_1}`` for the operator trigger. Answer with
        ``link.commands.ack(msg, result)``."""
        wanted = set(commands) if commands is not None else None
        me_sys, me_comp = self.config.sysid, self.config.compid
        out: Subscription[Any] = Subscription(maxsize)

        def listener(msg: Any, t_s: float) -> None:
            if msg.get_type() not in ("COMMAND_LONG", "COMMAND_INT"):
                return
            # ours: to our sysid, or to the vehicle's when we send as the vehicle's component
            systems = (0, me_sys, self.mav.srcSystem)
            if msg.target_system not in systems or msg.target_component not in (0, me_comp):
                return
            if wanted is not None and msg.command not in wanted:
                return
            out.put(msg)

        self._listeners.append(listener)

        def on_close(_s: Subscription[Any]) -> None:
            if listener in self._listeners:
                self._listeners.remove(listener)

        out._on_close = on_close
        return out

    def subscribe_link_events(self, maxsize: int = 16) -> Subscription[LinkEvent]:
        sub: Subscription[LinkEvent] = Subscription(
            maxsize, lambda s: self._link_subs.remove(s) if s in self._link_subs else None
        )
        self._link_subs.append(sub)
        return sub

    def add_listener(self, fn: Listener) -> None:
        """Call ``fn(msg, arrival_t_s)`` synchronously for every accepted message. It must be
        fast and must not block; exceptions are logged and counted, never propagated."""
        self._listeners.append(fn)

    def add_link_listener(self, fn: Callable[[LinkEvent], None]) -> None:
        """Call ``fn(LinkEvent)`` when the link is lost or regained."""
        self._link_listeners.append(fn)

    def remove_listener(self, fn: Listener) -> None:
        if fn in self._listeners:
            self._listeners.remove(fn)

    async def wait_message(
        self,
        msg_type: str,
        predicate: Callable[[Any], bool] | None = None,
        timeout_s: float = 5.0,
    ) -> Any:
        """The next ``msg_type`` message for which ``predicate`` holds, or :class:`LinkTimeout`."""
        with self.subscribe(msg_type, maxsize=256) as sub:
            try:
                async with asyncio.timeout(timeout_s):
                    while True:
                        msg = await sub.get()
                        if predicate is None or predicate(msg):
                            return msg
            except TimeoutError:
                raise LinkTimeout(msg_type, timeout_s) from None

    async def wait_target(self, timeout_s: float = 10.0) -> TargetInfo:
        """Wait for the autopilot's HEARTBEAT; :class:`LinkTimeout` if none arrives."""
        if self.target is not None:
            return self.target
        assert self._target_event is not None, "start() the link first"
        try:
            async with asyncio.timeout(timeout_s):
                await self._target_event.wait()
        except TimeoutError:
            raise LinkTimeout(
                "autopilot HEARTBEAT", timeout_s, no_target_detail(self.counters, self.url, self._open_error)) from None
        assert self.target is not None
        return self.target

    def stream_rates_hz(self) -> dict[str, float]:
        """Messages per second by type from the target over the last ~5 s."""
        return {k: round(v, 2) for k, v in sorted(self._rates.rates(self.clock.now_s()).items())}

    def health(self) -> LinkHealth:
        now = self.clock.now_s()
        br = self._bytes.rates(now)
        return link_health(
            self.counters, t_s=now,
            connected=self._transport is not None and not self._transport.closed,
            link_lost=self._link_lost, target=self.target,
            heartbeat_age_s=None if self._last_heartbeat_s is None else now - self._last_heartbeat_s,
            last_packet_age_s=(
                None if self._last_target_packet_s is None else now - self._last_target_packet_s
            ),
            bytes_rx_per_s=br.get("rx", 0.0), bytes_tx_per_s=br.get("tx", 0.0),
            msgs_rx_per_s=sum(self._rates.rates(now).values()),
            tlog_records=0 if self._tlog is None else self._tlog.records)

    def feed(self, data: bytes, t_s: float | None = None) -> int:
        """Parse received bytes and dispatch the messages (normally called by the owner task;
        public for replay and benchmarks). Returns the number of messages dispatched."""
        t = self.clock.now_s() if t_s is None else t_s
        c = self.counters
        c["bytes_rx"] += len(data)
        self._bytes.add(t, "rx", len(data))
        try:
            msgs = self.mav.parse_buffer(data)
        except Exception as exc:  # noqa: BLE001 - pymavlink may raise on odd input
            c["other_errors"] += 1
            log.debug("parser error %s; resetting parser", exc)
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
            self.mav.expected_length = mavlink.HEADER_LEN_V1 + 2
            return 0
        if not msgs:
            return 0
        n = 0
        for msg in msgs:
            if self._handle(msg, t):
                n += 1
        return n

    def _handle(self, msg: Any, t: float) -> bool:
        c = self.counters
        name = msg.get_type()
        if name == "BAD_DATA":
            reason = getattr(msg, "reason", "")
            raw = msg.get_msgbuf()
            if reason.startswith("Bad prefix"):
                c["garbage_bytes"] += len(raw)
            elif "CRC" in reason:
                c["crc_errors"] += 1
            elif "signature" in reason:
                c["bad_signatures"] += 1
            else:
                c["other_errors"] += 1
            if self._tlog is not None and not reason.startswith("Bad prefix"):
                self._tlog.write(self.wall_time_s(t), bytes(raw))
            return False
        if name.startswith("UNKNOWN"):
            c["unknown_msgs"] += 1
            if self._tlog is not None:
                self._tlog.write(self.wall_time_s(t), bytes(msg.get_msgbuf()))
            return False
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        allowed = self.config.allowed_sysids
        if allowed is not None and src_sys not in allowed:
            c["foreign_dropped"] += 1
            return False
        c["packets_rx"] += 1
        key = (src_sys, src_comp)
        seq = msg.get_seq()
        last = self._last_seq.get(key)
        if last is not None:
            gap = (seq - last - 1) & 0xFF
            if gap and gap < 200:  # a big "gap" is a reboot/duplicate, not loss
                c["packets_lost"] += gap
        self._last_seq[key] = seq
        if self._tlog is not None:
            self._tlog.write(self.wall_time_s(t), bytes(msg.get_msgbuf()))
        if name == "HEARTBEAT":
            self._on_heartbeat(msg, t)
        tgt = self.target
        if tgt is not None and src_sys == tgt.sysid:
            self._last_target_packet_s = t
            self._rates.add(t, name)
            if name == "HEARTBEAT" and src_comp == tgt.compid:
                self._last_heartbeat_s = t
        if (name == "TIMESYNC" and msg.tc1 == 0 and src_sys != self.config.sysid
                and (src_sys, src_comp) != (self.mav.srcSystem, self.config.compid)):
            # answer the autopilot's own time-sync request (PX4 sends them)
            self.send(self.mav.timesync_encode(int(self.clock.now_s() * 1e9), msg.ts1))
        for sub in self._subs.get(name, ()):
            sub.put(msg)
        for sub in self._all_subs:
            sub.put(msg)
        for fn in self._listeners:
            try:
                fn(msg, t)
            except Exception:  # noqa: BLE001
                c["listener_errors"] += 1
                log.exception("link listener %r failed on %s", fn, name)
        return True

    def _on_heartbeat(self, msg: Any, t: float) -> None:
        if self.target is not None:
            return
        if msg.type in _GCS_LIKE_TYPES or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
            return
        if msg.get_srcSystem() == self.config.sysid and msg.get_srcComponent() == self.config.compid:
            return
        forced = self.config.target_sysid
        if forced is not None and msg.get_srcSystem() != forced:
            return
        if msg.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
            ap = Autopilot.ARDUPILOT
        elif msg.autopilot == mavlink.MAV_AUTOPILOT_PX4:
            ap = Autopilot.PX4
        else:
            ap = Autopilot.UNKNOWN
        self.target = TargetInfo(
            msg.get_srcSystem(), msg.get_srcComponent(), ap, msg.autopilot, msg.type, t
        )
        self._last_target_packet_s = t
        self._last_heartbeat_s = t
        log.info("target autopilot %s sysid %d compid %d type %d", ap.value,
                 self.target.sysid, self.target.compid, msg.type)
        if self.config.sysid_from_target and self.mav.srcSystem != self.target.sysid:
            log.info("sending as sysid %d (the vehicle's), compid %d", self.target.sysid,
                     self.config.compid)
            self.mav.srcSystem = self.target.sysid
        if self._target_event is not None:
            self._target_event.set()
