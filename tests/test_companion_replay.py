"""companion.replay: ``forcedland replay`` on every recording in ``../shared/data/sitl`` (plane/
and px4/ too) gives the trigger and decision sequence of the live app fed the same packets.

The live side is assembled here, on its own: the recording's packets played over a memory
link at their offsets by this file's player, which acknowledges every command; the app's
journal (what it wrote to disk) is the record of what it did. Replay's lines must match it —
every trigger, state change, mode attribution, STATUSTEXT and motion command, in order and
at the same time (to the 0.01 s both are rounded to)."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import all as mav

from companion.app import ForcedLandingApp
from companion.config import AppConfig, LogConfig
from companion.journal import Journal, read_journal
from companion.replay import replay_tlog
from flight.adapters import make_adapter
from flight.link import LinkConfig, MavLink
from flight.tlog import iter_tlog
from flight.transport import memory_pipe
from sitl import vtime

pytestmark = pytest.mark.slow  # every recording, twice (5–50 s each on a loaded machine)

RECORDINGS = ([f"{n}.tlog" for n in ("battery_failsafe", "companion_takeover", "gcs_loss",
                                     "gps_loss", "nominal", "pilot_override",
                                     "plane_engine_out", "thrust_loss")]
              + [f"plane/{n}.tlog" for n in ("glide_naive_mission", "glide_thr_max_0",
                                             "glide_wind", "guided_engine_out")]
              + [f"px4/px4_{n}.tlog" for n in ("battery_failure", "companion_takeover",
                                               "nominal", "offboard", "pilot_override")])


def test_the_list_is_every_recording(sitl_data: Path) -> None:
    on_disk = sorted(str(p.relative_to(sitl_data)) for p in sitl_data.rglob("*.tlog"))
    assert on_disk == sorted(RECORDINGS)


def _live_journal(path: Path, log_dir: Path) -> tuple[list[dict[str, Any]], float]:
    """The app fed ``path`` by a player written here; its journal records and the loop time
    of the first packet."""
    recs = list(iter_tlog(path))
    span = recs[-1].t_s - recs[0].t_s

    async def main() -> float:
        app_end, veh_end = memory_pipe()
        loop = asyncio.get_running_loop()
        start = loop.time()
        acker = mav.MAVLink(None, srcSystem=1, srcComponent=1)

        async def play() -> None:
            for r in recs:
                delay = start + (r.t_s - recs[0].t_s) - loop.time()
                if delay > 0:
                    await asyncio.sleep(delay)
                veh_end.write(r.packet)

        async def ack() -> None:
            parser = mav.MAVLink(None)
            parser.robust_parsing = True
            while data := await veh_end.read():
                for m in parser.parse_buffer(data) or []:
                    if m.get_type() in ("COMMAND_LONG", "COMMAND_INT"):
                        veh_end.write(acker.command_ack_encode(
                            m.command, mav.MAV_RESULT_ACCEPTED, 0, 0, m.get_srcSystem(),
                            m.get_srcComponent()).pack(acker))

        tasks = [asyncio.create_task(play()), asyncio.create_task(ack())]
        link = MavLink(app_end, LinkConfig(timesync_hz=0, heartbeat_hz=0))
        await link.start()
        adapter = await make_adapter(link, None, timeout_s=30.0)
        cfg = AppConfig(log=LogConfig(log_dir=str(log_dir)))
        journal = Journal(log_dir)
        app = ForcedLandingApp(cfg, link, adapter, None, journal, vtime=True)
        await app.run(start + span + 0.5 - loop.time())
        journal.close()
        for t in tasks:
            t.cancel()
        await link.close()
        return start

    start = vtime.run(main())
    return read_journal(log_dir), start


def _from_journal(recs: list[dict[str, Any]], start: float) -> list[tuple[Any, ...]]:
    out: list[tuple[Any, ...]] = []
    for r in recs:
        t = round(r["t_s"] - start, 2)
        k = r["kind"]
        if k == "trigger":
            out.append((t, "trigger", r["cause"], r["severity"]))
        elif k == "state":
            out.append((t, "state", r["new"]))
        elif k == "mode" and r["who"] != "ours":
            out.append((t, "mode", r["who"], r["new"]))
        elif k == "status" and not r["text"].startswith("FL: internal error"):
            out.append((t, "status", r["text"]))
        elif k in ("command", "suppressed"):
            out.append((t, "motion", r["action"]["action"], k == "suppressed"))
    return out


def _from_replay(lines: list[dict[str, Any]]) -> list[tuple[Any, ...]]:
    out: list[tuple[Any, ...]] = []
    for d in lines:
        t, k = d["t_rel_s"], d["kind"]
        if k == "trigger":
            out.append((t, "trigger", d["cause"], d["severity"]))
        elif k == "state":
            out.append((t, "state", d["to"]))
        elif k == "mode":
            out.append((t, "mode", d["who"], d["mode"]))
        elif d["action"] == "SendStatus":
            out.append((t, "status", d["text"]))
        elif d["action"] in ("Reposition", "LandHere", "DeployParachute"):
            out.append((t, "motion", d["action"], "suppressed" in d))
    return out


@pytest.mark.parametrize("name", RECORDINGS)
def test_replay_is_what_the_live_app_does(sitl_data: Path, tmp_path: Path, name: str) -> None:
    path = sitl_data / name
    journal, start = _live_journal(path, tmp_path)
    live = _from_journal(journal, start)
    replay = _from_replay(list(replay_tlog(path, AppConfig())))
    assert [x[1:] for x in replay] == [x[1:] for x in live]
    # the same instants (both rounded to 0.01 s, the journal's from its millisecond stamps)
    assert [x[0] for x in replay] == pytest.approx([x[0] for x in live], abs=0.011)
    # and it is not empty where the recording holds a failure or a pilot's mode change
    if "nominal" not in name:
        assert any(x[1] in ("trigger", "mode") for x in live), "nothing happened"
