"""Decoding a .tlog: every decodable message with its record time (:func:`tlog_messages`;
:func:`flight.state.replay_tlog` feeds them through a StateTracker)."""

from __future__ import annotations

from typing import Any

from flight.link_types import mavlink
from flight.tlog import iter_tlog


def tlog_messages(path: Any, msg_ids: Any = None) -> Any:
    """Yield ``(t_s, msg)`` for every decodable packet of a .tlog (``t_s`` = record time,
    Unix seconds). Corrupt records are skipped. ``msg_ids``: a set of message ids to decode
    (the others are skipped unparsed, which is several times faster); None = all."""
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    for rec in iter_tlog(path):
        pkt = rec.packet
        if msg_ids is not None and len(pkt) >= 10 and pkt[0] == 0xFD and (
                pkt[7] | (pkt[8] << 8) | (pkt[9] << 16)) not in msg_ids:
            continue
        try:
            msgs = mav.parse_buffer(pkt) or []
        except Exception:  # noqa: BLE001
            mav.buf = bytearray()
            mav.buf_index = 0
            continue
        for m in msgs:
            name = m.get_type()
            if name == "BAD_DATA" or name.startswith("UNKNOWN"):
                continue
            yield rec.t_s, m
