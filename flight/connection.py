"""Connection URLs: :func:`parse_connection_url` (pure) accepts MAVSDK-style and pymavlink-style
forms and refuses anything else with :class:`flight.errors.BadConnectionUrl` listing them."""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping
from dataclasses import dataclass

from flight.errors import BadConnectionUrl

log = logging.getLogger(__name__)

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


def no_target_detail(counters: Mapping[str, int], url: ConnectionUrl | None,
                     open_error: str | None) -> str:
    """What came back instead of an autopilot HEARTBEAT, with the likely cause."""
    c = counters
    got = f"{c['packets_rx']} packets, {c['bytes_rx']} bytes"
    where = f" on {url}" if url is not None else ""
    if open_error is not None:
        return f"{got}{where}; cannot open it: {open_error}"
    if c["packets_rx"] > 0:
        return f"{got}{where}, none a HEARTBEAT from an autopilot component"
    hint = ""
    if url is not None and url.kind == "tcpout":
        hint = (" (connected but silent: a real ArduPilot SITL serves ONE client per TCP "
                "port — SERIAL0 5760 is taken by MAVProxy/a GCS? use 5762 or 5763)")
    elif url is not None and url.kind == "udpin":
        hint = " (is the autopilot sending to this port? PX4 SITL onboard link: 14540)"
    return f"{got}{where}{hint}"
