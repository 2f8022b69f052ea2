"""The foundation pieces every area relies on: virtual time, memory pipe, errors, CLI."""

from __future__ import annotations

import asyncio
import time

import pytest

from companion.cli import build_parser
from flight.clock import LoopClock, ManualClock
from flight.errors import CommandRejected, LinkTimeout
from flight.transport import memory_pipe
from sitl import vtime


def test_virtual_time_runs_faster_than_real_time_and_is_exact() -> None:
    async def main() -> tuple[float, float]:
        clock = LoopClock()
        a, b = memory_pipe()

        async def producer() -> None:
            for i in range(100):
                a.write(b"%d" % i)
                await clock.sleep(0.5)

        task = asyncio.create_task(producer())
        got = [await b.read() for _ in range(100)]
        assert got[-1] == b"99"
        t_last = clock.now_s()
        with pytest.raises(TimeoutError):
            async with asyncio.timeout(30.0):
                await asyncio.sleep(3600)
        await task
        return t_last, clock.now_s()

    wall0 = time.monotonic()
    t_last, t_end = vtime.run(main())
    assert t_last == pytest.approx(49.5)
    assert t_end == pytest.approx(79.5)
    assert time.monotonic() - wall0 < 2.0


def test_memory_pipe_drops_oldest_when_reader_is_slow() -> None:
    async def main() -> tuple[int, bytes]:
        a, b = memory_pipe(max_chunks=3)
        for i in range(5):
            a.write(bytes([i]))
        return b.dropped_chunks, await b.read()

    dropped, first = vtime.run(main())
    assert dropped == 2
    assert first == bytes([2])


def test_manual_clock_refuses_going_backwards() -> None:
    c = ManualClock(10.0)
    c.advance(2.5)
    assert c.now_s() == 12.5
    with pytest.raises(ValueError, match="dt_s must be >= 0"):
        c.advance(-1.0)


def test_errors_say_what_was_wanted_and_what_came_back() -> None:
    e = CommandRejected("MAV_RESULT_DENIED", "MAV_CMD_DO_REPOSITION", want="fly to site 1")
    assert "MAV_RESULT_DENIED" in str(e) and "fly to site 1" in str(e)
    t = LinkTimeout("COMMAND_ACK for MAV_CMD_NAV_LAND", 1.5, got="nothing")
    assert isinstance(t, TimeoutError) and "1.50 s" in str(t)


def test_cli_help_renders_for_every_subcommand() -> None:
    parser = build_parser()
    assert parser.prog == "forcedland"
    assert "demo" in parser.format_help()
    sub_action = next(a for a in parser._actions if a.dest == "command")
    names = sorted(sub_action.choices)  # type: ignore[arg-type]
    for required in ("sim", "check", "state", "select", "eval-sites", "geolocate", "terrain",
                     "run", "demo", "replay", "report", "config"):
        assert required in names
    for name in names:
        text = sub_action.choices[name].format_help()  # type: ignore[index]
        assert text.startswith(f"usage: forcedland {name}")
