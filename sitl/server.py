"""Serve a :class:`sitl.sim.Simulator` on real sockets, paced at ``speedup`` x real time.

Endpoints (MAVProxy-style URLs): ``tcpin://HOST:PORT`` (listen; every client gets every
byte; ArduPilot SITL default 127.0.0.1:5760), ``udpout://HOST:PORT`` (send there, answer the
sender; PX4 Onboard link default 127.0.0.1:14540), ``udpin://HOST:PORT`` (listen; send to
whoever spoke last). Runs on a normal asyncio loop (not the virtual-time one).

Routing between links, as ArduPilot's ``MAVLink_routing`` and PX4's ``MAVLINK_FORWARD`` do
(so a companion on one port and a GCS on another see each other: the GCS gets the
companion's STATUSTEXT and its MAV_CMD_USER_1 reaches the companion, the companion sees the
GCS HEARTBEAT): every TCP client and every UDP endpoint is a link; a packet from one link is
forwarded to every other link when it is broadcast (no target, or target system 0) or when
its target (system, component) was seen as a source on that link (component 0: any
component of that system); packets for the autopilot itself (its own system and component)
stay local. So a command to (vehicle sysid, 191) reaches a companion only if the companion
uses the vehicle's sysid, as on the real firmware. ``route=False`` turns this off.

``one_client_per_port=True`` mimics real ArduPilot SITL TCP ports (SERIAL0 on 5760,
SERIAL1 on 5762, SERIAL2 on 5763): one client is served at a time; a second client's TCP
connect succeeds (kernel backlog) but it gets no byte until the first one disconnects.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flight.framing import Framer
from sitl.sim import Simulator

log = logging.getLogger(__name__)

DEFAULT_URL = {"ardupilot": "tcpin://127.0.0.1:5760", "px4": "udpout://127.0.0.1:14540"}
# every endpoint the real SITLs open: ArduPilot SERIAL0/1/2 on TCP 5760/5762/5763; PX4 the
# onboard/API link to UDP 14540 and the GCS link to UDP 14550 (QGroundControl listens there)
DEFAULT_URLS = {
    "ardupilot": ["tcpin://127.0.0.1:5760", "tcpin://127.0.0.1:5762", "tcpin://127.0.0.1:5763"],
    "px4": ["udpout://127.0.0.1:14540", "udpout://127.0.0.1:14550"],
}


@dataclass(frozen=True, slots=True)
class Endpoint:
    kind: str  # tcpin | udpout | udpin
    host: str
    port: int


def parse_url(url: str) -> Endpoint:
    """Parse ``tcpin|udpout|udpin://HOST:PORT``; ValueError naming what was wrong."""
    if "://" not in url:
        raise ValueError(f"endpoint {url!r}: expected tcpin://, udpout:// or udpin://HOST:PORT")
    kind, rest = url.split("://", 1)
    if kind not in ("tcpin", "udpout", "udpin"):
        raise ValueError(f"endpoint {url!r}: scheme {kind!r} not one of tcpin, udpout, udpin")
    host, _, port_s = rest.rpartition(":")
    try:
        port = int(port_s)
    except ValueError:
        raise ValueError(f"endpoint {url!r}: port {port_s!r} is not a number") from None
    if not 0 <= port <= 65535 or not host:
        raise ValueError(f"endpoint {url!r}: need HOST:PORT with port in [0, 65535]")
    return Endpoint(kind, host, port)


def _same(proto: _Udp) -> _Udp:
    return proto


class _Framer(Framer[mavlink.MAVLink_message]):
    """Splits one link's byte stream into whole MAVLink frames (CRC-checked with pymavlink's
    decoder; unknown message ids count as garbage, as they fail the firmware's CRC_EXTRA
    check) and the garbage between them, keeping every byte in order
    (:class:`flight.framing.Framer`; token = the decoded message, None for garbage)."""

    def __init__(self) -> None:
        super().__init__(self._decode)
        self.mav = mavlink.MAVLink(None)

    def _decode(self, frame: bytes) -> mavlink.MAVLink_message | None:
        try:
            msg = self.mav.decode(bytearray(frame))
        except Exception:  # noqa: BLE001 - bad CRC: resync at the next byte
            return None
        if msg is None or isinstance(msg, mavlink.MAVLink_unknown):
            return None  # an id without CRC_EXTRA (the firmware drops those too)
        return msg


class _Link:
    """One routing link (a TCP client or a UDP endpoint): where to send, what was seen."""

    def __init__(self, send: object) -> None:
        self.send = send  # Callable[[bytes], None]
        self.framer = _Framer()
        self.seen: set[tuple[int, int]] = set()


class _Udp(asyncio.DatagramProtocol):
    def __init__(self, server: SimServer, remote: tuple[str, int] | None) -> None:
        self.server = server
        self.remote = remote
        self.transport: asyncio.DatagramTransport | None = None
        self.link = _Link(self.send)

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.remote = addr
        self.server._received(self.link, data)

    def send(self, data: bytes) -> None:
        if self.transport is not None and self.remote is not None:
            with contextlib.suppress(OSError):
                self.transport.sendto(data, self.remote)

    def error_received(self, exc: Exception) -> None:  # e.g. ICMP port unreachable
        log.debug("udp error %s", exc)


class SimServer:
    """Steps ``sim`` every ``tick_s`` of simulated time, paced to ``speedup`` x wall time
    (``speedup`` = 0: as fast as possible), moving bytes to and from the endpoints."""

    def __init__(self, sim: Simulator, urls: list[str], speedup: float = 1.0,
                 tick_s: float = 0.01, route: bool = True,
                 one_client_per_port: bool = False) -> None:
        if speedup < 0:
            raise ValueError(f"speedup={speedup!r} must be >= 0")
        self.sim = sim
        self.endpoints = [parse_url(u) for u in urls]
        self.speedup = speedup
        self.tick_s = tick_s
        self._tcp_writers: set[asyncio.StreamWriter] = set()
        self._udps: list[_Udp] = []
        self._servers: list[asyncio.base_events.Server] = []
        self.achieved_speedup = 0.0
        self._stop = False
        self.route = route
        self.one_client_per_port = one_client_per_port
        self._links: list[_Link] = []
        self.forwarded = 0  # packets routed from one link to another

    def _received(self, link: _Link, data: bytes) -> None:
        """Bytes from ``link``: to the simulator (in order, whole frames per call so two
        clients never interleave inside a frame) and routed to the other links."""
        if not self.route:
            self.sim.receive(data)
            return
        own_sys, own_comp = self.sim.config.sysid, self.sim.config.compid
        for chunk, msg in link.framer.feed(data):
            self.sim.receive(chunk)
            if msg is None:
                continue
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            link.seen.add(src)
            tsys = getattr(msg, "target_system", 0)
            tcomp = getattr(msg, "target_component", 0)
            if tsys == own_sys and tcomp == own_comp:
                continue  # for the autopilot itself (ArduPilot: handled locally only)
            for other in self._links:
                if other is link:
                    continue
                if tsys == 0 or any(s == tsys and (tcomp == 0 or c == tcomp)
                                    for s, c in other.seen):
                    other.send(chunk)  # type: ignore[operator]
                    self.forwarded += 1

    def stop(self) -> None:
        """Ask :meth:`run` to return after the current tick (callable from any thread)."""
        self._stop = True

    async def _on_tcp(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                      lock: asyncio.Lock | None = None) -> None:
        if lock is not None and lock.locked():
            log.info("tcp client %s waits: this port serves one client at a time",
                     writer.get_extra_info("peername"))
        try:
            async with lock if lock is not None else contextlib.nullcontext():
                await self._serve_tcp(reader, writer)
        except asyncio.CancelledError:  # server shutting down: end quietly (no asyncio
            writer.close()              # "Exception in callback" noise on exit)

    async def _serve_tcp(self, reader: asyncio.StreamReader,
                         writer: asyncio.StreamWriter) -> None:
        def send(data: bytes) -> None:
            with contextlib.suppress(ConnectionError, OSError, RuntimeError):
                writer.write(data)

        link = _Link(send)
        self._links.append(link)
        self._tcp_writers.add(writer)
        try:
            while True:
                data = await reader.read(4096)
                if not data:
                    break
                self._received(link, data)
        except (ConnectionError, OSError):
            pass
        finally:
            self._tcp_writers.discard(writer)
            with contextlib.suppress(ValueError):
                self._links.remove(link)
            writer.close()

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        for ep in self.endpoints:
            if ep.kind == "tcpin":
                handler = functools.partial(
                    self._on_tcp, lock=asyncio.Lock() if self.one_client_per_port else None)
                self._servers.append(await asyncio.start_server(handler, ep.host, ep.port))
            else:
                remote = (ep.host, ep.port) if ep.kind == "udpout" else None
                local = (ep.host, 0) if ep.kind == "udpout" else (ep.host, ep.port)
                proto = _Udp(self, remote)
                await loop.create_datagram_endpoint(functools.partial(_same, proto),
                                                    local_addr=local)
                self._udps.append(proto)
                self._links.append(proto.link)

    def _send(self, data: bytes) -> None:
        for w in list(self._tcp_writers):
            try:
                w.write(data)
            except (ConnectionError, OSError):
                self._tcp_writers.discard(w)
        for u in self._udps:
            u.send(data)

    async def run(self, duration_s: float | None = None) -> None:
        """Run until ``duration_s`` of simulated time (None: forever)."""
        await self.start()
        wall0 = time.monotonic()
        sim0 = self.sim.t_s
        try:
            while not self._stop and (duration_s is None or self.sim.t_s - sim0 < duration_s):
                self.sim.step(self.tick_s)
                out = self.sim.pop_outgoing()
                if out:
                    self._send(out)
                elapsed_sim = self.sim.t_s - sim0
                if self.speedup > 0:
                    wait = wall0 + elapsed_sim / self.speedup - time.monotonic()
                    await asyncio.sleep(max(0.0, wait))
                else:
                    await asyncio.sleep(0)
                wall = time.monotonic() - wall0
                self.achieved_speedup = elapsed_sim / wall if wall > 0 else 0.0
        finally:
            await self.close()

    async def close(self) -> None:
        for s in self._servers:
            s.close()
        for w in list(self._tcp_writers):
            w.close()
        for u in self._udps:
            if u.transport is not None:
                u.transport.close()
