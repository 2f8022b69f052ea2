"""``forcedland replay``: the live app itself (:class:`companion.app.ForcedLandingApp`, the real
link, adapter, mode attribution, vehicle view, trigger monitor and state machine) on virtual
time (:func:`sitl.vtime.run`), fed a recording's packets at their recorded offsets by a
stand-in vehicle (:class:`RecordedVehicle`) — so what replay shows is what the live app would
have decided, by construction.

The recording cannot react: the stand-in acknowledges every command ACCEPTED (its mode and
position keep following the recording), and there is no camera unless one is given (a
selection then finds the camera dead). Yields dicts, in order: ``kind`` trigger (``cause``,
``severity``, ``detail``), state (``from``, ``to``), action (:func:`~companion.statemachine.
action_to_dict`; a motion command as sent, ``suppressed`` if it was not), mode (``who``,
``mode``, ``why``: a change by the autopilot's failsafe or a pilot), each with ``t_s`` (recording epoch, s) and ``t_rel_s`` (s from its first record)."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import all as mavlink

from companion.app import ForcedLandingApp
from companion.camera_source import FrameSource
from companion.config import AppConfig
from companion.journal import Journal
from companion.sites import SiteFinder
from flight.adapters import make_adapter
from flight.link import LinkConfig, MavLink
from flight.tlog import TlogRecord, iter_tlog
from flight.transport import Transport, memory_pipe
from sitl import vtime

COMMANDS = ("COMMAND_LONG", "COMMAND_INT")
ADAPTER_WAIT_S = 30.0  # for the recording's first autopilot HEARTBEAT
END_MARGIN_S = 0.5  # the app runs on this long after the last record


class RecordedVehicle:
    """Plays ``records`` to ``end`` at their recorded offsets (on the running loop's clock)
    and acknowledges every command it reads ACCEPTED, from the recording's vehicle."""

    def __init__(self, end: Transport, records: list[TlogRecord], sysid: int = 1,
                 compid: int = 1) -> None:
        self.end = end
        self.records = records
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.start_t_s = 0.0  # loop time of the first record
        self.commands: list[tuple[float, str, int]] = []  # (loop t, message, command id)

    async def play(self) -> None:
        loop = asyncio.get_running_loop()
        self.start_t_s = loop.time()
        t0 = self.records[0].t_s
        for r in self.records:
            wait = self.start_t_s + (r.t_s - t0) - loop.time()
            if wait > 0:
                await asyncio.sleep(wait)
            self.end.write(r.packet)

    async def answer(self) -> None:
        loop = asyncio.get_running_loop()
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        while True:
            data = await self.end.read()
            if not data:
                return
            for m in parser.parse_buffer(data) or []:
                if m.get_type() not in COMMANDS:
                    continue
                self.commands.append((loop.time(), m.get_type(), int(m.command)))
                self.end.write(self.mav.command_ack_encode(
                    m.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, m.get_srcSystem(),
                    m.get_srcComponent()).pack(self.mav))


async def run_app_on_records(records: list[TlogRecord], cfg: AppConfig, journal: Journal,
                             camera: FrameSource | None = None, finder: SiteFinder | None = None
                             ) -> tuple[list[dict[str, Any]], RecordedVehicle]:
    """The app fed ``records`` by a :class:`RecordedVehicle` until the last one (+ 0.5 s) on
    the running (virtual-time) loop; returns its trace (``t_s`` on the loop clock) and the
    stand-in (the commands it was sent)."""
    trace: list[dict[str, Any]] = []
    app_end, veh_end = memory_pipe()
    veh = RecordedVehicle(veh_end, records)
    tasks = [asyncio.create_task(veh.answer(), name="replay-answer"),
             asyncio.create_task(veh.play(), name="replay-play")]
    link = MavLink(app_end, LinkConfig(timesync_hz=0, heartbeat_hz=0))
    await link.start()
    try:
        kind = None if cfg.autopilot.kind == "auto" else cfg.autopilot.kind
        adapter = await make_adapter(link, kind, timeout_s=ADAPTER_WAIT_S)
        app = ForcedLandingApp(cfg, link, adapter, camera, journal, vtime=True,
                               finder=finder, trace=trace.append)
        loop = asyncio.get_running_loop()
        span_s = records[-1].t_s - records[0].t_s
        await app.run(max(0.0, veh.start_t_s + span_s + END_MARGIN_S - loop.time()))
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await link.close()
    return trace, veh


def replay_tlog(path: str | Path, cfg: AppConfig, journal_dir: str | Path | None = None, *,
                camera: FrameSource | None = None, finder: SiteFinder | None = None
                ) -> Iterator[dict[str, Any]]:
    """``forcedland replay`` of the .tlog at ``path`` (see the module docstring); the app's
    journal goes to ``journal_dir`` (None: kept in memory only); ``camera`` / ``finder``: what
    the app sees and selects with (default: no camera)."""
    records = list(iter_tlog(path))
    if not records:
        raise ValueError(f"replay: no MAVLink records in {path}")
    t0 = records[0].t_s

    async def main() -> tuple[list[dict[str, Any]], float]:
        journal = Journal(journal_dir)  # None: in memory only
        try:
            trace, veh = await run_app_on_records(records, cfg, journal, camera, finder)
        finally:
            journal.close()
        return trace, veh.start_t_s

    trace, start = vtime.run(main())
    for d in trace:
        rel = d["t_s"] - start
        yield {**d, "t_s": t0 + rel, "t_rel_s": round(rel, 2)}


replay_tlog_open_loop = replay_tlog  # the former name (the vehicle still does not react)
