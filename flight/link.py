"""The MAVLink link: connection URLs, real byte transports and the :class:`MavLink` endpoint.

Public API
----------
``parse_connection_url(url) -> ConnectionUrl``
    Pure. Accepts ``udpin://HOST:PORT``, ``udpout://HOST:PORT``, ``tcpin://HOST:PORT``,
    ``tcpout://HOST:PORT``, ``serial:///dev/ttyAMA0:921600`` (MAVSDK style; ``udp://`` = udpin,
    ``tcp://`` = tcpout) and pymavlink's ``udpin:H:P``, ``udpout:H:P``, ``udp:H:P``, ``tcp:H:P``,
    ``tcpin:H:P``, ``/dev/ttyX,BAUD``. Anything else raises :class:`BadConnectionUrl` listing
    the accepted forms.
``await open_transport(url) -> Transport``
    UDP in/out, TCP in/out (asyncio sockets) or serial (pyserial, non-blocking fd reader).
``MavLink(transport | url, config=LinkConfig(), clock=None)``
    ``async with MavLink(...) as link:`` starts the one task that owns the transport (reads,
    parses with pymavlink ``parse_buffer``, dispatches, reconnects serial/TCP), plus a 1 Hz
    HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, component 191), TIMESYNC requests and the link-loss
    watchdog. Nothing raises out of these tasks: corrupt input is counted in :class:`LinkHealth`.

    - ``link.send(msg)`` / ``link.mav.<name>_encode(...)`` build and send any message (signed when
      a key is configured); every packet in and out goes to the ``.tlog`` when ``tlog_path``.
    - ``link.subscribe("COMMAND_ACK", ..., maxsize=64) -> Subscription``: bounded, drop-oldest
      async queue (``await sub.get()``, ``async for m in sub``); a slow consumer never blocks.
    - ``link.subscribe_commands_to_me(commands={MAV_CMD_USER_1})``: COMMAND_LONG/COMMAND_INT
      addressed to our system/component (operator trigger).
    - ``link.add_listener(fn)``: synchronous ``fn(msg, t_s)`` per accepted message
      (``flight.state.StateTracker.attach`` uses it).
    - ``await link.wait_target(timeout_s) -> TargetInfo``: autopilot found from its HEARTBEAT.
    - ``link.request_message_interval(msg, hz)``, ``link.request_data_stream_all(hz)``
      (fire and forget; use :mod:`flight.commands` to wait for the ACK).
    - ``link.send_statustext(text, severity)``; ``link.health() -> LinkHealth``;
      ``link.subscribe_link_events() -> Subscription`` of :class:`LinkEvent` (lost/regained).
    - ``link.commands`` — a :class:`flight.commands.CommandClient` on this link.

Time is the injected :class:`flight.clock.Clock` (default loop time), so the link runs on
simulated time under :func:`sitl.vtime.run`.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import hashlib
import logging
import re
import time
from collections.abc import Awaitable, Callable, Iterable
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from pymavlink.dialects.v20 import all as mavlink2

from flight.clock import Clock, LoopClock
from flight.errors import BadConnectionUrl, LinkError, LinkTimeout
from flight.telemetry import Autopilot
from flight.tlog import TlogWriter
from flight.transport import Transport
from flight.validation import check_range

log = logging.getLogger(__name__)

mavlink = mavlink2  # the dialect used everywhere in flight/ (common + ardupilotmega + development)

T = TypeVar("T")

# --------------------------------------------------------------------------------------------
# Connection URLs
# --------------------------------------------------------------------------------------------

ACCEPTED_URL_FORMS = (
    "udpin://HOST:PORT",
    "udpout://HOST:PORT",
    "tcpin://HOST:PORT",
    "tcpout://HOST:PORT",
    "serial:///dev/ttyAMA0:921600",
    "udp://[HOST]:PORT (= udpin)",
    "tcp://HOST:PORT (= tcpout)",
    "udpin:HOST:PORT, udpout:HOST:PORT, udp:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT (pymavlink)",
    "/dev/ttyX,BAUD or /dev/ttyX (pymavlink serial, default 57600 baud)",
)

_KINDS = ("udpin", "udpout", "tcpin", "tcpout", "serial")


@dataclass(frozen=True, slots=True)
class ConnectionUrl:
    """A parsed connection URL. ``kind`` is one of udpin/udpout/tcpin/tcpout/serial; network
    kinds use ``host``/``port`` (1..65535), serial uses ``device``/``baud``."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    @property
    def reconnectable(self) -> bool:
        """Serial and TCP links are reopened when they drop; UDP has no connection."""
        return self.kind in ("tcpin", "tcpout", "serial")

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial://{self.device}:{self.baud}"
        return f"{self.kind}://{self.host}:{self.port}"


def _bad(url: str, why: str) -> BadConnectionUrl:
    return BadConnectionUrl(
        f"bad connection URL {url!r}: {why}; accepted forms: " + "; ".join(ACCEPTED_URL_FORMS)
    )


def _host_port(url: str, rest: str, default_host: str) -> tuple[str, int]:
    m = re.fullmatch(r"(\[[0-9a-fA-F:.]+\]|[^:/\s]*):(\d{1,5})/?", rest)
    if not m:
        raise _bad(url, f"expected HOST:PORT, got {rest!r}")
    host, port = m.group(1).strip("[]") or default_host, int(m.group(2))
    if not 1 <= port <= 65535:
        raise _bad(url, f"port {port} outside 1..65535")
    return host, port


def _serial(url: str, device: str, baud_s: str | None) -> ConnectionUrl:
    if not device:
        raise _bad(url, "missing serial device")
    baud = 57600
    if baud_s is not None:
        if not baud_s.isdigit() or not 300 <= int(baud_s) <= 20_000_000:
            raise _bad(url, f"baud {baud_s!r} is not an integer in 300..20000000")
        baud = int(baud_s)
    return ConnectionUrl("serial", device=device, baud=baud)


def parse_connection_url(url: str) -> ConnectionUrl:
    """Parse ``url`` (see :data:`ACCEPTED_URL_FORMS`) into a :class:`ConnectionUrl`. Pure."""
    if not isinstance(url, str) or not url.strip():
        raise _bad(str(url), "empty")
    u = url.strip()
    m = re.fullmatch(r"([a-z]+)://(.*)", u)
    if m:
        scheme, rest = m.group(1), m.group(2)
        if scheme == "serial":
            sm = re.fullmatch(r"(/?[^:,]+)(?:[:,](\d+))?", rest)
            if not sm:
                raise _bad(u, "expected serial:///dev/DEVICE:BAUD")
            return _serial(u, sm.group(1), sm.group(2))
        alias = {"udp": "udpin", "tcp": "tcpout"}.get(scheme, scheme)
        if alias not in _KINDS:
            raise _bad(u, f"unknown scheme {scheme!r}")
        default_host = "0.0.0.0" if alias in ("udpin", "tcpin") else ""
        host, port = _host_port(u, rest, default_host)
        if not host:
            raise _bad(u, "missing host")
        return ConnectionUrl(alias, host=host, port=port)
    m = re.fullmatch(r"(udpin|udpout|udp|tcp|tcpin):(.*)", u)
    if m:
        alias = {"udp": "udpin", "tcp": "tcpout"}.get(m.group(1), m.group(1))
        default_host = "0.0.0.0" if alias in ("udpin", "tcpin") else ""
        host, port = _host_port(u, m.group(2), default_host)
        if not host:
            raise _bad(u, "missing host")
        return ConnectionUrl(alias, host=host, port=port)
    m = re.fullmatch(r"(/dev/[^,\s]+|COM\d+)(?:,(\S+))?", u)
    if m:
        return _serial(u, m.group(1), m.group(2))
    raise _bad(u, "unrecognised form")


# --------------------------------------------------------------------------------------------
# Real transports (asyncio). In-process: flight.transport.memory_pipe.
# --------------------------------------------------------------------------------------------


class _ChunkQueue:
    """Bounded drop-oldest byte-chunk queue shared by the socket transports."""

    def __init__(self, max_chunks: int = 4096) -> None:
        self.q: asyncio.Queue[bytes] = asyncio.Queue(maxsize=max_chunks)
        self.dropped = 0

    def put(self, data: bytes) -> None:
        if self.q.full():
            self.q.get_nowait()
            self.dropped += 1
        self.q.put_nowait(data)


class UdpTransport(asyncio.DatagramProtocol):
    """UDP. ``udpin`` binds HOST:PORT and replies to the last sender; ``udpout`` sends to
    HOST:PORT (and receives the answers on its ephemeral port)."""

    def __init__(self, url: ConnectionUrl) -> None:
        self.url = url
        self._rx = _ChunkQueue()
        self._tr: asyncio.DatagramTransport | None = None
        self._peer: tuple[Any, ...] | None = None
        self._closed = False

    async def open(self) -> UdpTransport:
        loop = asyncio.get_running_loop()
        if self.url.kind == "udpin":
            await loop.create_datagram_endpoint(lambda: self, local_addr=(self.url.host, self.url.port))
        else:
            await loop.create_datagram_endpoint(lambda: self, remote_addr=(self.url.host, self.url.port))
            self._peer = (self.url.host, self.url.port)
        return self

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._tr = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        if self.url.kind == "udpin":
            self._peer = addr
        self._rx.put(data)

    def error_received(self, exc: Exception) -> None:
        log.debug("udp error: %s", exc)

    def connection_lost(self, exc: Exception | None) -> None:
        self._closed = True
        self._rx.put(b"")

    async def read(self) -> bytes:
        if self._closed and self._rx.q.empty():
            return b""
        return await self._rx.q.get()

    def write(self, data: bytes) -> None:
        if self._closed or self._tr is None or self._peer is None:
            return
        try:
            if self.url.kind == "udpin":
                self._tr.sendto(data, self._peer)
            else:
                self._tr.sendto(data)
        except OSError as exc:
            log.debug("udp send failed: %s", exc)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            if self._tr is not None:
                self._tr.close()
            self._rx.put(b"")

    @property
    def closed(self) -> bool:
        return self._closed


class TcpTransport:
    """TCP stream. ``tcpout`` connects to HOST:PORT; ``tcpin`` listens and serves the first
    (latest) client. ``read`` returns ``b""`` when the connection drops (the link reopens)."""

    _MAX_WRITE_BUFFER = 1 << 20

    def __init__(self, url: ConnectionUrl) -> None:
        self.url = url
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._server: asyncio.AbstractServer | None = None
        self._client_ready = asyncio.Event()
        self._closed = False

    async def open(self) -> TcpTransport:
        if self.url.kind == "tcpout":
            self._reader, self._writer = await asyncio.open_connection(self.url.host, self.url.port)
            self._client_ready.set()
        else:
            self._server = await asyncio.start_server(self._on_client, self.url.host, self.url.port)
        return self

    async def _on_client(self, r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        if self._writer is not None:
            self._writer.close()
        self._reader, self._writer = r, w
        self._client_ready.set()

    async def read(self) -> bytes:
        if self._closed:
            return b""
        await self._client_ready.wait()
        assert self._reader is not None
        try:
            data = await self._reader.read(65536)
        except (ConnectionError, OSError):
            data = b""
        if not data:
            if self._server is not None and not self._closed:
                # tcpin: wait for the next client on the same listening socket
                self._client_ready.clear()
                self._writer = None
                return await self.read()
            self._closed = True
        return data

    def write(self, data: bytes) -> None:
        w = self._writer
        if self._closed or w is None or w.is_closing():
            return
        if w.transport.get_write_buffer_size() > self._MAX_WRITE_BUFFER:
            return  # peer not reading: drop rather than grow without bound
        w.write(data)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._writer is not None:
            self._writer.close()
        if self._server is not None:
            self._server.close()
        self._client_ready.set()

    @property
    def closed(self) -> bool:
        return self._closed


class SerialTransport:
    """Serial port through pyserial, read with a non-blocking fd reader on the loop."""

    def __init__(self, url: ConnectionUrl) -> None:
        self.url = url
        self._ser: Any = None
        self._rx = _ChunkQueue()
        self._closed = False

    async def open(self) -> SerialTransport:
        import serial  # pyserial

        try:
            self._ser = serial.Serial(self.url.device, self.url.baud, timeout=0, write_timeout=0)
        except (serial.SerialException, OSError) as exc:
            raise LinkError(f"cannot open serial {self.url.device} @ {self.url.baud}: {exc}") from exc
        asyncio.get_running_loop().add_reader(self._ser.fileno(), self._on_readable)
        return self

    def _on_readable(self) -> None:
        try:
            data = self._ser.read(self._ser.in_waiting or 1)
        except Exception as exc:  # device unplugged
            log.warning("serial read failed: %s", exc)
            self.close()
            return
        if data:
            self._rx.put(bytes(data))

    async def read(self) -> bytes:
        if self._closed and self._rx.q.empty():
            return b""
        return await self._rx.q.get()

    def write(self, data: bytes) -> None:
        if self._closed or self._ser is None:
            return
        with contextlib.suppress(Exception):  # write timeout 0: drop what does not fit
            self._ser.write(data)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._ser is not None:
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self._ser.fileno())
            with contextlib.suppress(Exception):
                self._ser.close()
        self._rx.put(b"")

    @property
    def closed(self) -> bool:
        return self._closed


async def open_transport(url: str | ConnectionUrl) -> Transport:
    """Open a real transport for ``url`` (string or :class:`ConnectionUrl`)."""
    u = parse_connection_url(url) if isinstance(url, str) else url
    try:
        if u.kind in ("udpin", "udpout"):
            return await UdpTransport(u).open()
        if u.kind in ("tcpin", "tcpout"):
            return await TcpTransport(u).open()
        return await SerialTransport(u).open()
    except OSError as exc:
        raise LinkError(f"cannot open {u}: {exc}") from exc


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


# --------------------------------------------------------------------------------------------
# The link
# --------------------------------------------------------------------------------------------

_GCS_LIKE_TYPES = {
    mavlink.MAV_TYPE_GCS,
    mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
    mavlink.MAV_TYPE_GIMBAL,
    mavlink.MAV_TYPE_ADSB,
    mavlink.MAV_TYPE_CAMERA,
    mavlink.MAV_TYPE_ANTENNA_TRACKER,
}

_SIGNING_EPOCH_UNIX_S = 1420070400  # MAVLink 2 signing timestamps: 10 us since 2015-01-01

_ASCII_MAP = str.maketrans({"\u2014": "-", "\u2013": "-", "\u2212": "-", "\u2192": "->",
                            "\u2190": "<-", "\u2248": "~", "\u00b0": " deg", "\u2026": "...",
                            "\u00b1": "+/-", "\u2264": "<=", "\u2265": ">=", "\u00d7": "x",
                            "\u2018": "'", "\u2019": "'", "\u201c": '"', "\u201d": '"'})


def ascii_text(text: str) -> str:
    """``text`` as plain ASCII for MAVLink text fields (common symbols spelled out, accents
    dropped, anything else ``?``)."""
    import unicodedata

    t = text.translate(_ASCII_MAP)
    if t.isascii():
        return t
    t = unicodedata.normalize("NFKD", t)
    return "".join(c for c in t if not unicodedata.combining(c)).encode(
        "ascii", "replace").decode("ascii")


@dataclass(frozen=True, slots=True)
class LinkConfig:
    """Link parameters.

    sysid: our MAVLink system id, 1..255 (245: like a MAVSDK/QGC companion; not 255 so an
        ArduPilot GCS failsafe is not masked by our heartbeat).
    compid: our component id, 1..255 (191 = MAV_COMP_ID_ONBOARD_COMPUTER).
    heartbeat_hz: our HEARTBEAT rate, 0 (off) or 0.2..10 Hz.
    timesync_hz: TIMESYNC request rate for clock mapping, 0 (off) or 0.1..10 Hz.
    link_loss_timeout_s: no packet from the target for this long = link lost, 0.2..60 s.
    signing_key: 32-byte MAVLink 2 secret key; when set we sign and reject unsigned packets.
    signing_link_id: 0..255.
    allowed_sysids: packets from other system ids are counted and dropped (None = all).
    target_sysid: force the autopilot system id instead of discovering it (None = discover).
    tlog_path: record every packet in and out here (None = no recording).
    queue_maxsize: default bound of subscription queues, 1..100000.
    reconnect_backoff_s: wait between reconnect attempts (serial/TCP), 0.05..30 s.
    sysid_from_target: once the autopilot is found, send with ITS system id (keeping our
        compid): the MAVLink convention for a vehicle's own onboard computer. Then a GCS
        command to (vehicle, 191) — what QGroundControl/MAVProxy send — is routed to us by
        ArduPilot/PX4 (they only forward to (sysid, compid) pairs seen on a link) and our
        STATUSTEXT shows as the vehicle's. Off: we stay ``sysid`` (245 default).
    """

    sysid: int = 245
    compid: int = 191
    heartbeat_hz: float = 1.0
    timesync_hz: float = 1.0
    link_loss_timeout_s: float = 2.0
    signing_key: bytes | None = None
    signing_link_id: int = 0
    allowed_sysids: frozenset[int] | None = None
    target_sysid: int | None = None
    tlog_path: str | None = None
    queue_maxsize: int = 256
    reconnect_backoff_s: float = 1.0
    sysid_from_target: bool = False

    def __post_init__(self) -> None:
        def rng(name: str, v: float, lo: float, hi: float, zero_ok: bool = False) -> None:
            if not (zero_ok and v == 0):
                check_range(f"LinkConfig.{name}", v, lo, hi)

        rng("sysid", self.sysid, 1, 255)
        rng("compid", self.compid, 1, 255)
        rng("heartbeat_hz", self.heartbeat_hz, 0.2, 10, zero_ok=True)
        rng("timesync_hz", self.timesync_hz, 0.1, 10, zero_ok=True)
        rng("link_loss_timeout_s", self.link_loss_timeout_s, 0.2, 60)
        rng("signing_link_id", self.signing_link_id, 0, 255)
        rng("queue_maxsize", self.queue_maxsize, 1, 100000)
        rng("reconnect_backoff_s", self.reconnect_backoff_s, 0.05, 30)
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError(f"LinkConfig.signing_key must be 32 bytes, got {len(self.signing_key)}")
        if self.target_sysid is not None:
            rng("target_sysid", self.target_sysid, 1, 255)


@dataclass(frozen=True, slots=True)
class TargetInfo:
    """The autopilot this link talks to, from its HEARTBEAT."""

    sysid: int
    compid: int
    autopilot: Autopilot
    autopilot_raw: int  # MAV_AUTOPILOT
    mav_type: int  # MAV_TYPE
    t_s: float


@dataclass(frozen=True, slots=True)
class LinkEvent:
    t_s: float
    lost: bool  # True: link lost; False: regained
    silence_s: float  # time since the last packet from the target


@dataclass(frozen=True, slots=True)
class LinkHealth:
    """Link counters and rates at ``t_s`` (companion clock)."""

    t_s: float
    connected: bool
    link_lost: bool
    target: TargetInfo | None
    heartbeat_age_s: float | None
    last_packet_age_s: float | None
    packets_rx: int
    packets_tx: int
    packets_lost: int  # from sequence-number gaps, per (sysid, compid)
    loss_pct: float
    crc_errors: int
    bad_signatures: int
    garbage_bytes: int  # bytes that did not start a packet
    other_errors: int  # bad length/flags, parser exceptions
    unknown_msgs: int  # valid framing, message id not in the dialect
    foreign_dropped: int  # packets from sysids outside the allow-list
    listener_errors: int
    bytes_rx: int
    bytes_tx: int
    bytes_rx_per_s: float
    bytes_tx_per_s: float
    msgs_rx_per_s: float
    reconnects: int
    tlog_records: int


class _RateWindow:
    """Counts per key over a sliding window of 1-s buckets (for rates in Hz)."""

    def __init__(self, window_s: int = 5) -> None:
        self.window_s = window_s
        self._buckets: collections.deque[tuple[int, dict[Any, float]]] = collections.deque()

    def add(self, t_s: float, key: Any, amount: float = 1.0) -> None:
        sec = int(t_s // 1)
        if not self._buckets or self._buckets[-1][0] != sec:
            self._buckets.append((sec, {}))
            while self._buckets and self._buckets[0][0] <= sec - self.window_s - 1:
                self._buckets.popleft()
        d = self._buckets[-1][1]
        d[key] = d.get(key, 0.0) + amount

    def rates(self, t_s: float) -> dict[Any, float]:
        sec = int(t_s // 1)
        total: dict[Any, float] = {}
        full = [b for b in self._buckets if sec - self.window_s <= b[0] < sec]
        if not full:
            return {}
        span = max(1, sec - min(b[0] for b in full))
        for _, d in full:
            for k, v in d.items():
                total[k] = total.get(k, 0.0) + v
        return {k: v / span for k, v in total.items()}


Listener = Callable[[Any, float], None]


class _MAVLinkParser(mavlink2.MAVLink):
    """pymavlink's MAVLink with one fix: the signature is verified *before* the stream's
    timestamp is advanced, so a forged packet with a far-future timestamp cannot make every
    later genuine packet look replayed."""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        h = hashlib.sha256()
        h.update(self.signing.secret_key)
        h.update(msgbuf[:-6])
        if h.digest()[:6] != bytes(msgbuf[-6:]):
            return False
        return bool(super().check_signature(msgbuf, srcSystem, srcComponent))


class MavLink:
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
        self.mav = _MAVLinkParser(None, srcSystem=cfg.sysid, srcComponent=cfg.compid)
        self.mav.robust_parsing = True
        if cfg.signing_key is not None:
            s = self.mav.signing
            s.secret_key = cfg.signing_key
            s.link_id = cfg.signing_link_id
            s.sign_outgoing = True
            s.timestamp = int((time.time() - _SIGNING_EPOCH_UNIX_S) * 1e5)
            s.allow_unsigned_callback = lambda _mav, msg_id: msg_id == mavlink.MAVLINK_MSG_ID_RADIO_STATUS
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
            from flight.commands import CommandClient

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
                "autopilot HEARTBEAT", timeout_s, self._no_target_detail()) from None
        assert self.target is not None
        return self.target

    def _no_target_detail(self) -> str:
        """What came back instead of an autopilot HEARTBEAT, with the likely cause."""
        c = self.counters
        got = f"{c['packets_rx']} packets, {c['bytes_rx']} bytes"
        where = f" on {self.url}" if self.url is not None else ""
        if self._open_error is not None:
            return f"{got}{where}; cannot open it: {self._open_error}"
        if c["packets_rx"] > 0:
            return f"{got}{where}, none a HEARTBEAT from an autopilot component"
        hint = ""
        if self.url is not None and self.url.kind == "tcpout":
            hint = (" (connected but silent: a real ArduPilot SITL serves ONE client per TCP "
                    "port — SERIAL0 5760 is taken by MAVProxy/a GCS? use 5762 or 5763)")
        elif self.url is not None and self.url.kind == "udpin":
            hint = " (is the autopilot sending to this port? PX4 SITL onboard link: 14540)"
        return f"{got}{where}{hint}"

    def stream_rates_hz(self) -> dict[str, float]:
        """Messages per second by type from the target over the last ~5 s."""
        return {k: round(v, 2) for k, v in sorted(self._rates.rates(self.clock.now_s()).items())}

    def health(self) -> LinkHealth:
        now = self.clock.now_s()
        c = self.counters
        rx = c["packets_rx"]
        lost = c["packets_lost"]
        br = self._bytes.rates(now)
        msg_rates = self._rates.rates(now)
        return LinkHealth(
            t_s=now,
            connected=self._transport is not None and not self._transport.closed,
            link_lost=self._link_lost,
            target=self.target,
            heartbeat_age_s=None if self._last_heartbeat_s is None else now - self._last_heartbeat_s,
            last_packet_age_s=(
                None if self._last_target_packet_s is None else now - self._last_target_packet_s
            ),
            packets_rx=rx,
            packets_tx=c["packets_tx"],
            packets_lost=lost,
            loss_pct=100.0 * lost / (rx + lost) if rx + lost else 0.0,
            crc_errors=c["crc_errors"],
            bad_signatures=c["bad_signatures"],
            garbage_bytes=c["garbage_bytes"],
            other_errors=c["other_errors"],
            unknown_msgs=c["unknown_msgs"],
            foreign_dropped=c["foreign_dropped"],
            listener_errors=c["listener_errors"],
            bytes_rx=c["bytes_rx"],
            bytes_tx=c["bytes_tx"],
            bytes_rx_per_s=br.get("rx", 0.0),
            bytes_tx_per_s=br.get("tx", 0.0),
            msgs_rx_per_s=sum(msg_rates.values()),
            reconnects=c["reconnects"],
            tlog_records=0 if self._tlog is None else self._tlog.records,
        )

    # -- the owner task ----------------------------------------------------------------------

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


def message_id(msg: str | int) -> int:
    """MAVLink message id from a name ("GLOBAL_POSITION_INT") or an int."""
    if isinstance(msg, int):
        return msg
    mid = getattr(mavlink, f"MAVLINK_MSG_ID_{msg.upper()}", None)
    if mid is None:
        raise ValueError(f"unknown MAVLink message name {msg!r}")
    return int(mid)


def command_name(cmd: int) -> str:
    """``MAV_CMD_...`` name of a command id (or ``MAV_CMD_<n>``)."""
    entry = mavlink.enums["MAV_CMD"].get(cmd)
    return entry.name if entry is not None else f"MAV_CMD_{cmd}"


def result_name(result: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT_{result}"


