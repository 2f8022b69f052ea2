"""tlog record and replay (the standard .tlog format of :mod:`flight.tlog`).

* :class:`TlogReplay` plays a recording as a live MAVLink source: each packet is written to a
  :class:`flight.transport.Transport` at its recorded offset (divided by ``speed``) on an
  injected :class:`flight.clock.Clock`, so it runs on ``sitl.vtime`` virtual time too.
* :class:`TlogRecorder` wraps any Transport and records every MAVLink packet read from and
  written to it (framed per direction by :class:`flight.framing.Framer`, CRC-checked for known message ids; bytes that do not
  frame are counted in ``garbage_bytes``, not recorded — a .tlog holds packets only).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import all as mav_all
from pymavlink.generator.mavcrc import x25crc

from flight.clock import Clock, LoopClock
from flight.framing import HEADER_LEN, Framer, packet_msgid, packet_sysid
from flight.tlog import TlogRecord, TlogWriter, iter_tlog
from flight.transport import Transport

log = logging.getLogger(__name__)

@dataclass(frozen=True, slots=True)
class ReplayStats:
    """Result of a replay: packets/bytes written, recorded span (s) and clock time taken (s)."""

    packets: int
    bytes: int
    recorded_span_s: float
    elapsed_s: float
    bytes_received: int


class TlogReplay:
    """Replay a .tlog as a live source.

    path: the .tlog; speed: playback rate (> 0; ``math.inf`` or 0 = as fast as possible);
    sysid: only packets from this system (default 1, the vehicle in the recordings;
    None = every packet, both directions); clock: time source (default :class:`LoopClock`);
    start_s/end_s: offsets (s from the first selected record) bounding the replayed part.
    The records are read once at construction (bad bytes skipped by :func:`iter_tlog`).
    """

    def __init__(
        self,
        path: str | Path,
        speed: float = 1.0,
        sysid: int | None = 1,
        clock: Clock | None = None,
        start_s: float = 0.0,
        end_s: float = math.inf,
    ) -> None:
        if math.isnan(speed) or speed < 0:
            raise ValueError(f"TlogReplay.speed must be >= 0 (0 or inf = unpaced), got {speed}")
        if math.isnan(start_s) or math.isnan(end_s) or start_s < 0 or end_s < start_s:
            raise ValueError(f"TlogReplay needs 0 <= start_s <= end_s, got {start_s}, {end_s}")
        if sysid is not None and not 0 <= sysid <= 255:
            raise ValueError(f"TlogReplay.sysid must be in [0, 255] or None, got {sysid}")
        self.path = Path(path)
        self.speed = float(speed)
        self.sysid = sysid
        self.clock: Clock = clock if clock is not None else LoopClock()
        recs = [r for r in iter_tlog(self.path) if sysid is None or packet_sysid(r.packet) == sysid]
        if not recs:
            raise ValueError(f"TlogReplay: no records{'' if sysid is None else f' from sysid {sysid}'} in {self.path}")
        t0 = recs[0].t_s
        self.records: list[TlogRecord] = [r for r in recs if start_s <= r.t_s - t0 <= end_s]
        self.t0_s = self.records[0].t_s if self.records else t0
        self.packets_sent = 0

    @property
    def unpaced(self) -> bool:
        return self.speed == 0 or math.isinf(self.speed)

    @property
    def recorded_span_s(self) -> float:
        return self.records[-1].t_s - self.records[0].t_s if self.records else 0.0

    async def run(self, transport: Transport, drain: bool = True) -> ReplayStats:
        """Write every record to ``transport`` at its offset; returns when all are written
        (or the transport closes). With ``drain`` whatever the peer sends is read and
        discarded meanwhile (counted in ``bytes_received``)."""
        received = [0]
        drainer: asyncio.Task[None] | None = None
        if drain:
            drainer = asyncio.ensure_future(self._drain(transport, received))
        start = self.clock.now_s()
        sent_bytes = 0
        try:
            for rec in self.records:
                if transport.closed:
                    log.info("replay %s: transport closed after %d packets", self.path.name, self.packets_sent)
                    break
                if self.unpaced:
                    await asyncio.sleep(0)  # let the reader keep up
                else:
                    wait = start + (rec.t_s - self.t0_s) / self.speed - self.clock.now_s()
                    if wait > 0:
                        await self.clock.sleep(wait)
                transport.write(rec.packet)
                self.packets_sent += 1
                sent_bytes += len(rec.packet)
        finally:
            if drainer is not None:
                drainer.cancel()
                await asyncio.gather(drainer, return_exceptions=True)
        return ReplayStats(
            self.packets_sent, sent_bytes, self.recorded_span_s, self.clock.now_s() - start, received[0]
        )

    @staticmethod
    async def _drain(transport: Transport, received: list[int]) -> None:
        while True:
            data = await transport.read()
            if not data:
                return
            received[0] += len(data)


_CRC_EXTRA: dict[int, int] = {}


def _crc_extras() -> dict[int, int]:
    """CRC_EXTRA per message id of every dialect pymavlink ships (``all``), cached."""
    if not _CRC_EXTRA:
        _CRC_EXTRA.update({mid: cls.crc_extra for mid, cls in mav_all.mavlink_map.items()})
    return _CRC_EXTRA


def _crc_check(check_crc: bool) -> Callable[[bytes], bool | None]:
    """``accept`` for :class:`flight.framing.Framer`: True when the packet's CRC (with its
    message's CRC_EXTRA) matches or its id is unknown (framed by length only), else None."""
    if not check_crc:
        return lambda pkt: True
    extras = _crc_extras()

    def accept(pkt: bytes) -> bool | None:
        mid = packet_msgid(pkt)
        extra = extras.get(mid) if mid is not None else None
        if extra is None:
            return True  # unknown message id: framed by length only
        payload_end = HEADER_LEN[pkt[0]] + pkt[1]
        crc = x25crc(pkt[1:payload_end])
        crc.accumulate(bytes([extra]))
        return True if crc.crc == (pkt[payload_end] | (pkt[payload_end + 1] << 8)) else None

    return accept


class TlogRecorder:
    """A Transport that forwards to ``inner`` and records every packet both ways to a .tlog.

    wall_clock: Unix-epoch seconds for the record timestamps (default ``time.time``; under
    virtual time pass e.g. ``lambda: epoch0 + loop.time()``); check_crc: drop mis-framed
    bytes by CRC for known message ids (counted in ``garbage_bytes``).
    """

    def __init__(
        self,
        inner: Transport,
        path: str | Path,
        wall_clock: Callable[[], float] = time.time,
        check_crc: bool = True,
    ) -> None:
        self.inner = inner
        self.writer = TlogWriter(path)
        self.wall_clock = wall_clock
        self._rx = Framer(_crc_check(check_crc))
        self._tx = Framer(_crc_check(check_crc))
        self._recording = True

    @property
    def records(self) -> int:
        return self.writer.records

    @property
    def garbage_bytes(self) -> int:
        return self._rx.garbage + self._tx.garbage

    async def read(self) -> bytes:
        data = await self.inner.read()
        if data:
            self._record(self._rx.feed(data))
        return data

    def write(self, data: bytes) -> None:
        if data:
            self._record(self._tx.feed(data))
        self.inner.write(data)

    def _record(self, pieces: list[tuple[bytes, bool | None]]) -> None:
        packets = [p for p, ok in pieces if ok]
        if not packets or not self._recording:
            return
        t = self.wall_clock()
        for p in packets:
            self.writer.write(t, p)

    def close(self) -> None:
        self._recording = False
        self.writer.close()
        self.inner.close()

    @property
    def closed(self) -> bool:
        return self.inner.closed
