"""The real byte transports behind :class:`flight.transport.Transport`: UDP in/out, TCP in/out
(asyncio sockets) and serial (pyserial, non-blocking fd reader); :func:`open_transport` opens
one from a connection URL. In-process: :func:`flight.transport.memory_pipe`."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from typing import Any

from flight.connection import ConnectionUrl, parse_connection_url
from flight.errors import LinkError
from flight.transport import Transport

log = logging.getLogger(__name__)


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
