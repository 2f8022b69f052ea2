"""Byte transports under the MAVLink link.

A transport moves raw bytes; framing and parsing belong to :mod:`flight.link`. Real transports
(UDP, TCP, serial) live in ``flight.link``; :func:`memory_pipe` gives two connected in-process
ends, used by the simulator and the closed-loop scenarios on a virtual-time loop.
"""

from __future__ import annotations

import asyncio
from typing import Protocol, runtime_checkable


@runtime_checkable
class Transport(Protocol):
    """A bidirectional byte stream (datagram boundaries may or may not be kept)."""

    async def read(self) -> bytes:
        """Next chunk of received bytes; ``b""`` only when closed."""
        ...

    def write(self, data: bytes) -> None:
        """Queue bytes for sending. Never blocks; may drop when the peer is gone."""
        ...

    def close(self) -> None: ...

    @property
    def closed(self) -> bool: ...


class MemoryTransport:
    """One end of an in-process pipe. ``write`` on one end is ``read`` on the other.

    ``max_chunks`` bounds the receive queue: when the reader is not keeping up, the oldest
    chunks are dropped (like a UART FIFO overflowing) and counted in ``dropped_chunks``.
    """

    def __init__(self, max_chunks: int = 4096) -> None:
        self._rx: asyncio.Queue[bytes] = asyncio.Queue(maxsize=max_chunks)
        self.peer: MemoryTransport | None = None
        self._closed = False
        self.dropped_chunks = 0
        self.bytes_written = 0

    def _deliver(self, data: bytes) -> None:
        if self._closed:
            return
        if self._rx.full():
            self._rx.get_nowait()
            self.dropped_chunks += 1
        self._rx.put_nowait(data)

    async def read(self) -> bytes:
        if self._closed and self._rx.empty():
            return b""
        data = await self._rx.get()
        return data

    def write(self, data: bytes) -> None:
        if self._closed or not data or self.peer is None:
            return
        self.bytes_written += len(data)
        self.peer._deliver(bytes(data))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._rx.put_nowait(b"") if not self._rx.full() else None
        if self.peer is not None and not self.peer._closed:
            self.peer._deliver(b"")

    @property
    def closed(self) -> bool:
        return self._closed


def memory_pipe(max_chunks: int = 4096) -> tuple[MemoryTransport, MemoryTransport]:
    """Two connected :class:`MemoryTransport` ends ``(a, b)``."""
    a, b = MemoryTransport(max_chunks), MemoryTransport(max_chunks)
    a.peer, b.peer = b, a
    return a, b
