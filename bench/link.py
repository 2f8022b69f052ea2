"""Link throughput and added latency, on one core, with the real recordings.

Every vehicle packet of ``../shared/data/sitl/*.tlog`` and ``px4/*.tlog`` is pushed through a
:func:`flight.transport.memory_pipe` into a :class:`flight.link.MavLink` with a
:class:`flight.state.StateTracker` attached and one subscriber task draining a typed
subscription — the full receive path the companion uses (parse_buffer → counters/sequence →
tlog-less dispatch → decode into VehicleState → queue → consumer).

- throughput: the stream written in 4 KiB chunks (like UDP/serial reads), messages decoded and
  dispatched per second of wall time;
- added latency: one packet at a time, from ``write`` on the far end of the pipe to the
  subscriber holding the message (perf_counter), median and p99.

Last line: ``msgs_per_s=… latency_ms_p50=…``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import asyncio  # noqa: E402
import contextlib  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flight.link import LinkConfig, MavLink  # noqa: E402
from flight.state import StateTracker  # noqa: E402
from flight.tlog import iter_tlog  # noqa: E402
from flight.transport import memory_pipe  # noqa: E402

DATA = Path(os.environ.get("FORCEDLAND_SHARED_DATA", ROOT.parent / "shared" / "data")) / "sitl"


def vehicle_packets() -> tuple[list[bytes], int]:
    """Vehicle packets (sysid 1) of every recording whose message id the dialect knows, and
    how many unknown ones (LINK_NODE_STATUS, EVENT, ... : counted by the link, not dispatched)
    were left out."""
    from flight.link import mavlink

    pkts: list[bytes] = []
    unknown = 0
    for f in sorted(DATA.glob("*.tlog")) + sorted((DATA / "px4").glob("*.tlog")):
        for rec in iter_tlog(f):
            p = rec.packet
            if len(p) > 9 and p[0] == 0xFD and p[5] == 1:  # MAVLink 2, sysid 1: the vehicle
                msg_id = p[7] | (p[8] << 8) | (p[9] << 16)
                if msg_id in mavlink.mavlink_map:
                    pkts.append(p)
                else:
                    unknown += 1
    return pkts, unknown


async def throughput(pkts: list[bytes]) -> tuple[float, int, float, float]:
    a, b = memory_pipe(max_chunks=1 << 20)
    link = MavLink(a, LinkConfig(heartbeat_hz=0, timesync_hz=0, link_loss_timeout_s=60))
    tracker = StateTracker().attach(link)
    sub = link.subscribe(maxsize=1 << 20)
    got = 0

    async def consumer() -> None:
        nonlocal got
        while True:
            await sub.get()
            got += 1

    await link.start()
    cons = asyncio.get_running_loop().create_task(consumer())
    stream = b"".join(pkts)
    chunks = [stream[i:i + 4096] for i in range(0, len(stream), 4096)]
    t0 = time.perf_counter()
    c0 = time.process_time()
    for i, ch in enumerate(chunks):
        b.write(ch)
        if i % 64 == 63:
            await asyncio.sleep(0)
    while got < len(pkts) and time.perf_counter() - t0 < 60:
        await asyncio.sleep(0)
    dt = time.perf_counter() - t0
    cpu = time.process_time() - c0
    cons.cancel()
    await link.close()
    assert tracker.decoded > 0
    return got / dt, got, dt, cpu


async def latency(pkts: list[bytes], n: int = 3000) -> list[float]:
    a, b = memory_pipe()
    link = MavLink(a, LinkConfig(heartbeat_hz=0, timesync_hz=0, link_loss_timeout_s=60))
    StateTracker().attach(link)
    sub = link.subscribe(maxsize=16)
    await link.start()
    lat: list[float] = []
    step = max(1, len(pkts) // n)
    for p in pkts[::step][:n]:
        t0 = time.perf_counter()
        b.write(p)
        await sub.get(timeout_s=5.0)
        lat.append((time.perf_counter() - t0) * 1000.0)
    await link.close()
    return lat


def main() -> None:
    with contextlib.suppress(AttributeError, OSError):  # pin to one core
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    pkts, unknown = vehicle_packets()
    rate, got, dt, cpu = asyncio.run(throughput(pkts))
    lat = asyncio.run(latency(pkts))
    lat.sort()
    p50 = statistics.median(lat)
    p99 = lat[int(0.99 * (len(lat) - 1))]
    print(f"{'measure':<34}{'value':>14}")
    print(f"{'recorded vehicle packets':<34}{len(pkts):>14d}")
    print(f"{'  (unknown ids left out)':<34}{unknown:>14d}")
    print(f"{'dispatched to subscriber':<34}{got:>14d}")
    print(f"{'wall time (s)':<34}{dt:>14.3f}")
    print(f"{'cpu time (s)':<34}{cpu:>14.3f}")
    print(f"{'messages/s wall (one core)':<34}{rate:>14.0f}")
    print(f"{'messages/s per cpu-second':<34}{got / cpu:>14.0f}")
    print(f"{'added latency p50 (ms)':<34}{p50:>14.4f}")
    print(f"{'added latency p99 (ms)':<34}{p99:>14.4f}")
    print(f"msgs_per_s={rate:.0f} latency_ms_p50={p50:.4f}")


if __name__ == "__main__":
    main()
