"""Operator requests for a forced landing: MAV_CMD_USER_1 to our component (acknowledged,
then handed on) and the local Unix socket of ``forcedland trigger`` (one line
``TRIGGER <reason>``, one reply ``OK state=<STATE>`` or ``ERR ...``). Both end in one callback,
``request(reason)``; the supervisor turns that into a trigger at its next tick."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
from collections.abc import Callable
from pathlib import Path

from flight.link import MavLink

log = logging.getLogger(__name__)

MAV_CMD_USER_1 = 31010
MAV_RESULT_ACCEPTED = 0


async def mavlink_requests(link: MavLink, request: Callable[[str], None]) -> None:
    """Forever: every MAV_CMD_USER_1 addressed to us is acknowledged and requested."""
    sub = link.subscribe_commands_to_me({MAV_CMD_USER_1})
    try:
        while True:
            msg = await sub.get()
            with contextlib.suppress(Exception):
                link.commands.ack(msg, MAV_RESULT_ACCEPTED)
            request(f"MAV_CMD_USER_1 from {msg.get_srcSystem()}/{msg.get_srcComponent()}")
    finally:
        sub.close()


def send_operator_trigger(path: str, reason: str, timeout_s: float = 3.0) -> str:
    """Client side of ``forcedland trigger``: one line to the app's Unix socket, one reply."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout_s)
        s.connect(path)
        s.sendall(("TRIGGER " + reason.replace("\n", " ") + "\n").encode())
        return s.recv(256).decode(errors="replace").strip()


async def serve_operator_socket(request: Callable[[str], None], state: Callable[[], str],
                                path: str) -> asyncio.Server:
    """Unix socket server for ``forcedland trigger`` (removed on exit by the caller).
    ``request(reason)``: the operator's request; ``state()``: the machine state for the reply."""
    p = Path(path)
    with contextlib.suppress(FileNotFoundError):
        p.unlink()

    async def handle(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        try:
            line = (await asyncio.wait_for(r.readline(), 2.0)).decode(errors="replace").strip()
            if line.startswith("TRIGGER"):
                request(line[len("TRIGGER"):].strip() or "forcedland trigger")
                w.write(f"OK state={state()}\n".encode())
            else:
                w.write(b"ERR expected: TRIGGER <reason>\n")
            await w.drain()
        except Exception as e:  # noqa: BLE001
            log.warning("operator socket: %s", e)
        finally:
            w.close()

    return await asyncio.start_unix_server(handle, path=str(p))
