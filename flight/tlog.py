"""The standard .tlog format (QGroundControl / MAVProxy): records of an 8-byte big-endian
unsigned timestamp in microseconds since the Unix epoch followed by one raw MAVLink packet.

Reading is done by framing each packet from its own header (v1 0xFE / v2 0xFD, signed
packets included; :func:`flight.framing.packet_len`), so a corrupt record is skipped and
counted instead of derailing the rest.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from flight.framing import packet_len

log = logging.getLogger(__name__)

_TS = struct.Struct(">Q")


@dataclass(frozen=True, slots=True)
class TlogRecord:
    t_s: float  # Unix epoch seconds of the record
    packet: bytes  # one raw MAVLink packet (v1 or v2)


def iter_tlog(path: str | Path) -> Iterator[TlogRecord]:
    """Yield the records of a .tlog in file order. Bytes that do not frame as
    ``timestamp + packet`` are skipped one at a time (logged once with a count)."""
    data = Path(path).read_bytes()
    i, n, skipped = 0, len(data), 0
    while i + 8 < n:
        (ts_us,) = _TS.unpack_from(data, i)
        plen = packet_len(data, i + 8)
        if plen is None or i + 8 + plen > n:
            i += 1
            skipped += 1
            continue
        yield TlogRecord(ts_us / 1e6, data[i + 8 : i + 8 + plen])
        i += 8 + plen
    if skipped:
        log.warning("%s: skipped %d bytes that did not frame as tlog records", path, skipped)


class TlogWriter:
    """Append records to a .tlog file. ``write(t_s, packet)`` with Unix epoch seconds."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: BinaryIO = open(self.path, "ab")  # noqa: SIM115 - closed in close()
        self.records = 0

    def write(self, t_s: float, packet: bytes) -> None:
        self._f.write(_TS.pack(int(round(t_s * 1e6)) & ~0x3) + packet)
        self.records += 1

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
