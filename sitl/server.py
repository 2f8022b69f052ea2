"""Serve a :class:`sitl.sim.Simulator` on real sockets, paced at ``speedup`` x real time.

Endpoints (MAVProxy-style URLs): ``tcpin://HOST:PORT`` (listen; every client gets every
byte; ArduPilot SITL default 127.0.0.1:5760), ``udpout://HOST:PORT`` (send there, answer the
sender; PX4 Onboard link default 127.0.0.1:14540), ``udpin://HOST:PORT`` (listen; send to
whoever spoke last). Runs on a normal asyncio loop (not the virtual-time one).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import time
from dataclasses import dataclass

from sitl.sim import Simulator

log = logging.getLogger(__name__)

DEFAULT_URL = {"ardupilot": "tcpin://127.0.0.1:5760", "px4": "udpout://127.0.0.1:14540"}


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


class _Udp(asyncio.DatagramProtocol):
    def __init__(self, server: SimServer, remote: tuple[str, int] | None) -> None:
        self.server = server
        self.remote = remote
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.remote = addr
        self.server.sim.receive(data)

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
                 tick_s: float = 0.01) -> None:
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

    def stop(self) -> None:
        """Ask :meth:`run` to return after the current tick (callable from any thread)."""
        self._stop = True

    async def _on_tcp(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._tcp_writers.add(writer)
        try:
            while True:
                data = await reader.read(4096)
                if not data:
                    break
                self.sim.receive(data)
        except (ConnectionError, OSError):
            pass
        finally:
            self._tcp_writers.discard(writer)
            writer.close()

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        for ep in self.endpoints:
            if ep.kind == "tcpin":
                self._servers.append(await asyncio.start_server(self._on_tcp, ep.host, ep.port))
            else:
                remote = (ep.host, ep.port) if ep.kind == "udpout" else None
                local = (ep.host, 0) if ep.kind == "udpout" else (ep.host, ep.port)
                proto = _Udp(self, remote)
                await loop.create_datagram_endpoint(functools.partial(_same, proto),
                                                    local_addr=local)
                self._udps.append(proto)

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
