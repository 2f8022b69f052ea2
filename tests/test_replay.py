"""sitl.replay: the real recordings replay as live sources on virtual time; recording a link."""

from __future__ import annotations

import asyncio
import math
import re
from collections import Counter
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import all as mav

import sitl.vtime
from flight.tlog import iter_tlog
from flight.transport import memory_pipe
from sitl.replay import TlogRecorder, TlogReplay, packet_msgid, packet_sysid

_SIZE_RE = re.compile(
    r"duration ([\d.]+) s \(first to last record\); (\d+) records \((\d+) from the vehicle"
)


def readme_facts(sitl_data: Path) -> dict[Path, tuple[float, int, int]]:
    """{tlog path: (duration s, records, records from the vehicle)} from both READMEs."""
    facts: dict[Path, tuple[float, int, int]] = {}
    for d in (sitl_data, sitl_data / "px4"):
        text = (d / "README.md").read_text()
        for sec in re.split(r"^## ", text, flags=re.M)[1:]:
            name = sec.split("\n", 1)[0].strip()
            m = _SIZE_RE.search(sec)
            if name.endswith(".tlog") and m:
                facts[d / name] = (float(m.group(1)), int(m.group(2)), int(m.group(3)))
    return facts


def test_every_real_recording_reads_as_its_readme_says(sitl_data: Path) -> None:
    facts = readme_facts(sitl_data)
    files = sorted(sitl_data.glob("*.tlog")) + sorted((sitl_data / "px4").glob("*.tlog"))
    assert len(files) == 13 and set(files) == set(facts)
    for path in files:
        duration_s, n_records, n_vehicle = facts[path]
        recs = list(iter_tlog(path))
        assert len(recs) == n_records, path.name
        assert sum(packet_sysid(r.packet) == 1 for r in recs) == n_vehicle, path.name
        assert recs[-1].t_s - recs[0].t_s == pytest.approx(duration_s, abs=0.051), path.name
        rep = TlogReplay(path, sysid=None)
        assert len(rep.records) == n_records


def parse_counts(chunks: list[bytes]) -> Counter[int]:
    """Message counts by id as pymavlink's parser sees the byte stream (bad data: id -1;
    ids no pymavlink dialect knows, e.g. PX4's 380/410/411, come back as UNKNOWN_<id>)."""
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    counts: Counter[int] = Counter()
    for c in chunks:
        for m in parser.parse_buffer(c) or []:
            kind = m.get_type()
            if kind == "BAD_DATA":
                counts[-1] += 1
            elif kind.startswith("UNKNOWN_"):
                counts[int(kind.split("_")[1])] += 1
            else:
                counts[m.get_msgId()] += 1
    return counts


@pytest.mark.parametrize("name", ["px4/px4_nominal.tlog", "nominal.tlog"])
def test_replay_on_virtual_time_matches_the_recording(sitl_data: Path, name: str) -> None:
    path = sitl_data / name
    duration_s, n_records, n_vehicle = readme_facts(sitl_data)[path]
    vehicle = [r for r in iter_tlog(path) if packet_sysid(r.packet) == 1]
    want = Counter(packet_msgid(r.packet) for r in vehicle)

    async def main() -> tuple[list[bytes], list[float], float, int]:
        a, b = memory_pipe()
        loop = asyncio.get_running_loop()
        got: list[bytes] = []
        times: list[float] = []

        async def reader() -> None:
            while True:
                data = await b.read()
                if not data:
                    return
                got.append(data)
                times.append(loop.time())

        task = asyncio.ensure_future(reader())
        b.write(b"\xfd\x00garbage from the client")  # ignored (drained) by the replay
        stats = await TlogReplay(path, speed=1.0).run(a)
        await asyncio.sleep(0.01)
        a.close()
        await task
        assert stats.packets == n_vehicle and stats.bytes_received > 0
        return got, times, stats.elapsed_s, a.dropped_chunks + b.dropped_chunks

    got, times, elapsed, dropped = sitl.vtime.run(main())
    assert dropped == 0
    assert len(got) == n_vehicle
    counts = parse_counts(got)
    assert counts == want
    assert sum(counts.values()) == n_vehicle
    # timing: each packet at its recorded offset on the virtual clock
    span = vehicle[-1].t_s - vehicle[0].t_s
    assert elapsed == pytest.approx(span, abs=1e-6)
    assert span == pytest.approx(duration_s, abs=1.5)  # README: first-to-last of all records
    for i in (0, 100, len(vehicle) // 2, len(vehicle) - 1):
        assert times[i] - times[0] == pytest.approx(vehicle[i].t_s - vehicle[0].t_s, abs=1e-6)


def test_replay_speed_and_filters(sitl_data: Path) -> None:
    path = sitl_data / "px4" / "px4_offboard.tlog"
    duration_s, n_records, n_vehicle = readme_facts(sitl_data)[path]

    async def play(**kw: object) -> tuple[float, int, int]:
        a, b = memory_pipe()
        n = [0]

        async def reader() -> None:
            while await b.read():
                n[0] += 1

        task = asyncio.ensure_future(reader())
        stats = await TlogReplay(path, **kw).run(a)  # type: ignore[arg-type]
        await asyncio.sleep(0)
        a.close()
        await task
        return stats.elapsed_s, n[0], stats.packets

    span = TlogReplay(path).recorded_span_s
    el, n, pk = sitl.vtime.run(play(speed=20.0))
    assert el == pytest.approx(span / 20.0, abs=1e-6) and n == pk == n_vehicle
    el, n, pk = sitl.vtime.run(play(speed=math.inf, sysid=None))
    assert el == 0.0 and n == pk == n_records
    el, n, pk = sitl.vtime.run(play(speed=0.0, sysid=None, start_s=10.0, end_s=20.0))
    all_recs = list(iter_tlog(path))
    in_window = sum(10.0 <= r.t_s - all_recs[0].t_s <= 20.0 for r in all_recs)
    assert pk == n == in_window
    with pytest.raises(ValueError, match="speed"):
        TlogReplay(path, speed=-1.0)
    with pytest.raises(ValueError, match="sysid 77"):
        TlogReplay(path, sysid=77)


def test_recorder_writes_every_packet_both_ways(tmp_path: Path) -> None:
    m_veh = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    m_gcs = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    hb = [m_veh.heartbeat_encode(2, 3, 0x51, i, 3).pack(m_veh) for i in range(5)]
    att = [m_veh.attitude_encode(i, 0.1, 0.2, 0.3, 0, 0, 0).pack(m_veh) for i in range(5)]
    cmd = m_gcs.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(m_gcs)
    stream = b"".join(h + a for h, a in zip(hb, att, strict=True))
    noise = b"\x00\x11\xfd\x05junk"
    path = tmp_path / "rec.tlog"

    async def main() -> TlogRecorder:
        a, b = memory_pipe()
        clock = iter(range(1000))
        rec = TlogRecorder(a, path, wall_clock=lambda: 1.7e9 + next(clock))
        # the vehicle side writes in odd-sized chunks with garbage before it
        data = noise + stream
        for i in range(0, len(data), 7):
            b.write(data[i : i + 7])
        got = b""
        while len(got) < len(data):
            got += await rec.read()
        rec.write(cmd[:10])
        rec.write(cmd[10:])
        assert await b.read() == cmd[:10]
        rec.close()
        return rec

    rec = sitl.vtime.run(main())
    recs = list(iter_tlog(path))
    assert [r.packet for r in recs] == [p for pair in zip(hb, att, strict=True) for p in pair] + [cmd]
    assert rec.records == 11
    assert rec.garbage_bytes == len(noise)
    ts = [r.t_s for r in recs]
    assert ts == sorted(ts) and ts[0] >= 1.7e9
    # what was recorded replays
    rep = TlogReplay(path, sysid=255)
    assert [r.packet for r in rep.records] == [cmd]
