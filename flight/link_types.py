"""The link's parameters (:class:`LinkConfig`), what it reports (:class:`TargetInfo`,
:class:`LinkEvent`, :class:`LinkHealth`), plain-ASCII text for MAVLink text fields and
MAVLink names (message ids, MAV_CMD / MAV_RESULT names)."""

from __future__ import annotations

import collections
import hashlib
import logging
import time
import unicodedata
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import all as mavlink2

from flight.telemetry import Autopilot
from flight.validation import check_range

log = logging.getLogger(__name__)

mavlink = mavlink2

_ASCII_MAP = str.maketrans({"\u2014": "-", "\u2013": "-", "\u2212": "-", "\u2192": "->",
                            "\u2190": "<-", "\u2248": "~", "\u00b0": " deg", "\u2026": "...",
                            "\u00b1": "+/-", "\u2264": "<=", "\u2265": ">=", "\u00d7": "x",
                            "\u2018": "'", "\u2019": "'", "\u201c": '"', "\u201d": '"'})


def ascii_text(text: str) -> str:
    """``text`` as plain ASCII for MAVLink text fields (common symbols spelled out, accents
    dropped, anything else ``?``)."""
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


# ------------------------------------------------------------------ health


_COUNTED = ("packets_rx", "packets_tx", "packets_lost", "crc_errors", "bad_signatures",
            "garbage_bytes", "other_errors", "unknown_msgs", "foreign_dropped",
            "listener_errors", "bytes_rx", "bytes_tx", "reconnects")


def link_health(counters: Mapping[str, int], **rest: Any) -> LinkHealth:
    """A :class:`LinkHealth` from the link's counters (and its loss rate) plus ``rest``."""
    rx, lost = counters.get("packets_rx", 0), counters.get("packets_lost", 0)
    counted: dict[str, Any] = {k: counters.get(k, 0) for k in _COUNTED}
    return LinkHealth(**counted, loss_pct=100.0 * lost / (rx + lost) if rx + lost else 0.0,
                      **rest)


# ------------------------------------------------------------------ the parser

SIGNING_EPOCH_UNIX_S = 1420070400  # MAVLink 2 signing timestamps: 10 us since 2015-01-01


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


def make_parser(cfg: LinkConfig) -> _MAVLinkParser:
    """The link's pymavlink parser/encoder as ``cfg`` says: our ids, robust parsing, and with
    a signing key signed outgoing packets (unsigned accepted from RADIO_STATUS only)."""
    mav = _MAVLinkParser(None, srcSystem=cfg.sysid, srcComponent=cfg.compid)
    mav.robust_parsing = True
    if cfg.signing_key is not None:
        s = mav.signing
        s.secret_key = cfg.signing_key
        s.link_id = cfg.signing_link_id
        s.sign_outgoing = True
        s.timestamp = int((time.time() - SIGNING_EPOCH_UNIX_S) * 1e5)
        s.allow_unsigned_callback = lambda _mav, msg_id: msg_id == mavlink.MAVLINK_MSG_ID_RADIO_STATUS
    return mav
