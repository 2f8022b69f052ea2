"""Real transports on a normal asyncio loop: serial through a pty, TCP with reconnect."""

from __future__ import annotations

import asyncio
import os
import sys

import pytest

from flight.link import LinkConfig, MavLink, mavlink

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="pty/fd readers are POSIX")


def _hb(sysid: int = 1) -> bytes:
    v = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return bytes(v.heartbeat_encode(2, 12, 0, 0, 3).pack(v))


async def test_serial_link_over_pty() -> None:
    master, slave = os.openpty()
    os.set_blocking(master, False)
    link = MavLink(f"serial://{os.ttyname(slave)}:115200", LinkConfig(heartbeat_hz=10))
    await link.start()
    try:
        os.write(master, _hb())
        target = await link.wait_target(2.0)
        assert target.autopilot.value == "px4"
        data = b""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 2.0
        while b"\xfd" not in data and loop.time() < deadline:
            try:
                data += os.read(master, 1024)
            except BlockingIOError:
                await asyncio.sleep(0.02)
        msgs = mavlink.MAVLink(None).parse_buffer(data[data.index(b"\xfd"):]) or []
        assert msgs and msgs[0].get_type() == "HEARTBEAT" and msgs[0].type == 18
    finally:
        await link.close()
        os.close(master)
        os.close(slave)


async def test_tcpout_reconnects_when_the_server_drops_us() -> None:
    clients: list[asyncio.StreamWriter] = []

    async def on_client(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        clients.append(w)
        w.write(_hb())
        await w.drain()

    server = await asyncio.start_server(on_client, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    link = MavLink(f"tcpout://127.0.0.1:{port}",
                   LinkConfig(reconnect_backoff_s=0.1, heartbeat_hz=0, timesync_hz=0))
    await link.start()
    try:
        await link.wait_target(2.0)
        sub = link.subscribe("HEARTBEAT")
        clients[0].close()  # the autopilot side drops the connection
        async with asyncio.timeout(5.0):
            while link.health().reconnects < 1 or len(clients) < 2:
                await asyncio.sleep(0.05)
            msg = await sub.get()
        assert msg.autopilot == 12 and len(clients) == 2
    finally:
        await link.close()
        server.close()
        await server.wait_closed()
