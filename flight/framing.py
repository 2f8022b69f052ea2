"""MAVLink v1/v2 packet framing from raw bytes — the one framer of the code base: reading
.tlog records (:mod:`flight.tlog`), recording a link (:class:`sitl.replay.TlogRecorder`) and the
simulator server's router (:mod:`sitl.server`).

Layout (MAVLink serialisation spec, mavlink.io/en/guide/serialization.html):
v2 ``0xFD len incompat compat seq sysid compid msgid[3] payload[len] crc[2] (signature[13] if
incompat & 0x01)``; v1 ``0xFE len seq sysid compid msgid payload[len] crc[2]``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Generic, TypeVar

MAGIC_V1, MAGIC_V2 = 0xFE, 0xFD
HEADER_LEN = {MAGIC_V1: 6, MAGIC_V2: 10}  # bytes before the payload
IFLAG_SIGNED = 0x01  # the only MAVLink 2 incompat flag defined
SIGNATURE_LEN = 13

T = TypeVar("T")


def packet_len(buf: bytes | bytearray, i: int = 0) -> int | None:
    """Length (bytes) the header starting at ``buf[i]`` declares for its packet, or None when
    ``buf[i]`` is no magic byte or the header's length fields are not in ``buf`` yet."""
    if i >= len(buf):
        return None
    magic = buf[i]
    if magic == MAGIC_V2:
        if i + 3 > len(buf):
            return None
        signed = buf[i + 2] & IFLAG_SIGNED
        return HEADER_LEN[MAGIC_V2] + buf[i + 1] + 2 + (SIGNATURE_LEN if signed else 0)
    if magic == MAGIC_V1:
        if i + 2 > len(buf):
            return None
        return HEADER_LEN[MAGIC_V1] + buf[i + 1] + 2
    return None


def packet_sysid(packet: bytes) -> int | None:
    """Sender system id of a raw MAVLink v1/v2 packet (None if too short / not a packet)."""
    if len(packet) >= 6 and packet[0] == MAGIC_V2:
        return packet[5]
    if len(packet) >= 4 and packet[0] == MAGIC_V1:
        return packet[3]
    return None


def packet_msgid(packet: bytes) -> int | None:
    """Message id of a raw MAVLink v1/v2 packet."""
    if len(packet) >= 10 and packet[0] == MAGIC_V2:
        return packet[7] | (packet[8] << 8) | (packet[9] << 16)
    if len(packet) >= 6 and packet[0] == MAGIC_V1:
        return packet[5]
    return None


class Framer(Generic[T]):
    """Incremental framer for one direction of a byte stream.

    ``feed(data)`` returns the stream so far as ``(chunk, token)`` pieces in order, every byte
    once: a whole packet with the token ``accept(packet)`` gave for it, or garbage between
    packets with token None. A candidate (magic byte, defined flags, declared length) that
    ``accept`` refuses (returns None; e.g. a bad CRC) is not a packet: framing resyncs at the
    next byte. An incomplete packet at the end waits in ``buf`` for more bytes; ``garbage``
    counts the garbage bytes so far."""

    def __init__(self, accept: Callable[[bytes], T | None]) -> None:
        self.buf = bytearray()
        self.garbage = 0
        self._accept = accept

    def feed(self, data: bytes) -> list[tuple[bytes, T | None]]:
        self.buf += data
        buf = self.buf
        out: list[tuple[bytes, T | None]] = []
        n = len(buf)
        i = junk = 0
        while i < n:
            magic = buf[i]
            if magic != MAGIC_V1 and magic != MAGIC_V2:
                i += 1
                continue
            plen = packet_len(buf, i)
            if plen is None:
                break  # header not complete yet
            if magic == MAGIC_V2 and buf[i + 2] & ~IFLAG_SIGNED:
                i += 1  # an undefined incompat flag: not a packet start
                continue
            if i + plen > n:
                break  # packet not complete yet
            frame = bytes(buf[i : i + plen])
            token = self._accept(frame)
            if token is None:
                i += 1
                continue
            if i > junk:
                out.append((bytes(buf[junk:i]), None))
            out.append((frame, token))
            i += plen
            junk = i
        if i > junk:  # skipped bytes before a partial packet (or the end): garbage
            out.append((bytes(buf[junk:i]), None))
        self.garbage += sum(len(c) for c, tok in out if tok is None)
        del buf[:i]
        return out
