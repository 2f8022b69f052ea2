"""flight.link + flight.commands: URLs, the link over memory_pipe on virtual time, corrupted
input, link loss, signing, allow-list, tlog, subscriptions, commands with ACK semantics."""

from __future__ import annotations

import asyncio
import math
import random
import socket
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from flight.errors import BadConnectionUrl, CommandRejected, LinkTimeout
from flight.link import ConnectionUrl, LinkConfig, MavLink, mavlink, parse_connection_url
from flight.tlog import iter_tlog
from flight.transport import MemoryTransport, memory_pipe
from sitl import vtime

KEY = bytes(range(32))
def now_10us() -> int:
    """The MAVLink 2 signing clock now (10 us since 2015-01-01). Read at use, not at import:
    the link rejects signed packets more than a minute older than its own clock."""
    return int((time.time() - 1420070400) * 1e5)


# ---------------------------------------------------------------------------- URL parsing


@pytest.mark.parametrize(
    ("url", "want"),
    [
        ("udpin://0.0.0.0:14540", ConnectionUrl("udpin", "0.0.0.0", 14540)),
        ("udpout://127.0.0.1:14550", ConnectionUrl("udpout", "127.0.0.1", 14550)),
        ("tcpin://127.0.0.1:5760", ConnectionUrl("tcpin", "127.0.0.1", 5760)),
        ("tcpout://127.0.0.1:5760", ConnectionUrl("tcpout", "127.0.0.1", 5760)),
        ("serial:///dev/ttyAMA0:921600", ConnectionUrl("serial", device="/dev/ttyAMA0", baud=921600)),
        ("serial:///dev/ttyUSB0", ConnectionUrl("serial", device="/dev/ttyUSB0", baud=57600)),
        ("udp://:14540", ConnectionUrl("udpin", "0.0.0.0", 14540)),
        ("tcp://10.0.0.2:5760", ConnectionUrl("tcpout", "10.0.0.2", 5760)),
        ("udpin:0.0.0.0:14550", ConnectionUrl("udpin", "0.0.0.0", 14550)),
        ("udp:127.0.0.1:14550", ConnectionUrl("udpin", "127.0.0.1", 14550)),
        ("udpout:192.168.1.5:14550", ConnectionUrl("udpout", "192.168.1.5", 14550)),
        ("tcp:127.0.0.1:5762", ConnectionUrl("tcpout", "127.0.0.1", 5762)),
        ("/dev/ttyACM0,115200", ConnectionUrl("serial", device="/dev/ttyACM0", baud=115200)),
        ("/dev/serial0", ConnectionUrl("serial", device="/dev/serial0", baud=57600)),
    ],
)
def test_parse_connection_url_accepted_forms(url: str, want: ConnectionUrl) -> None:
    assert parse_connection_url(url) == want


@pytest.mark.parametrize(
    "url", ["", "http://x:80", "udpin://host", "tcpout://:5760", "udpout://h:70000",
            "/dev/ttyS0,fast", "ttyS0", "serial://", "udp:host"],
)
def test_parse_connection_url_rejects_and_lists_forms(url: str) -> None:
    with pytest.raises(BadConnectionUrl) as ei:
        parse_connection_url(url)
    msg = str(ei.value)
    assert "udpin://HOST:PORT" in msg and "serial:///dev/ttyAMA0:921600" in msg


def test_reconnectable_kinds() -> None:
    assert [parse_connection_url(u).reconnectable for u in
            ("udpin://0.0.0.0:1", "udpout://h:1", "tcpin://h:1", "tcpout://h:1", "/dev/x")] == [
        False, False, True, True, True]


def test_link_config_validates() -> None:
    with pytest.raises(ValueError, match="compid"):
        LinkConfig(compid=0)
    with pytest.raises(ValueError, match="signing_key"):
        LinkConfig(signing_key=b"short")
    with pytest.raises(ValueError, match="link_loss_timeout_s"):
        LinkConfig(link_loss_timeout_s=0.0)


# ---------------------------------------------------------------------------- fake autopilot


class FakeAutopilot:
    """Minimal vehicle end of a memory pipe: heartbeats, a 10 Hz ATTITUDE, and a command
    handler ``on_command(msg) -> list of (result, progress)`` ACKs (or [] for silence)."""

    def __init__(self, end: MemoryTransport, autopilot: int = mavlink.MAV_AUTOPILOT_PX4,
                 sysid: int = 1, key: bytes | None = None) -> None:
        self.end = end
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = now_10us()
        self.autopilot = autopilot
        self.received: list[Any] = []
        self.on_command: Callable[[Any], list[tuple[int, int]]] = lambda m: [(0, 0)]
        self.streaming = True
        self.tasks: list[asyncio.Task[None]] = []

    def send(self, msg: Any) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.end.write(buf)

    def heartbeat(self, custom_mode: int = 0x03040000) -> Any:
        return self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, self.autopilot, 0x1D,
                                         custom_mode, mavlink.MAV_STATE_STANDBY)

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        self.tasks = [loop.create_task(self._rx()), loop.create_task(self._tx())]

    async def _tx(self) -> None:
        k = 0
        while True:
            if self.streaming:
                if k % 10 == 0:
                    self.send(self.heartbeat())
                self.send(self.mav.attitude_encode(k * 100, 0.1, 0.2, 0.3, 0, 0, 0))
            k += 1
            await asyncio.sleep(0.1)

    async def _rx(self) -> None:
        while True:
            data = await self.end.read()
            if not data:
                return
            for m in self.mav.parse_buffer(data) or []:
                self.received.append(m)
                if m.get_type() in ("COMMAND_LONG", "COMMAND_INT"):
                    for result, progress in self.on_command(m):
                        self.send(self.mav.command_ack_encode(
                            m.command, result, progress, 0, m.get_srcSystem(), m.get_srcComponent()))

    def stop(self) -> None:
        for t in self.tasks:
            t.cancel()


async def _pair(config: LinkConfig | None = None, **fake_kw: Any) -> tuple[MavLink, FakeAutopilot]:
    a, b = memory_pipe()
    fake = FakeAutopilot(b, **fake_kw)
    await fake.run()
    link = MavLink(a, config or LinkConfig())
    await link.start()
    return link, fake


# ---------------------------------------------------------------------------- basic link


def test_heartbeat_discovery_and_our_heartbeat() -> None:
    async def main() -> None:
        link, fake = await _pair()
        target = await link.wait_target(5.0)
        assert (target.sysid, target.compid, target.autopilot.value) == (1, 1, "px4")
        await asyncio.sleep(5.05)
        hbs = [m for m in fake.received if m.get_type() == "HEARTBEAT"]
        assert len(hbs) == 6  # t = 0, 1, ..., 5 s at 1 Hz
        assert {(m.type, m.get_srcComponent(), m.get_srcSystem()) for m in hbs} == {
            (mavlink.MAV_TYPE_ONBOARD_CONTROLLER, 191, 245)}
        rates = link.stream_rates_hz()
        assert rates["ATTITUDE"] == pytest.approx(10.0, abs=0.5)
        assert rates["HEARTBEAT"] == pytest.approx(1.0, abs=0.3)
        h = link.health()
        assert h.packets_lost == 0 and h.crc_errors == 0 and not h.link_lost
        assert h.heartbeat_age_s is not None and h.heartbeat_age_s <= 1.0
        await link.close()
        fake.stop()

    vtime.run(main())


def test_slow_consumer_never_blocks_the_link() -> None:
    async def main() -> None:
        link, fake = await _pair()
        slow = link.subscribe("ATTITUDE", maxsize=5)
        fast = link.subscribe("ATTITUDE", maxsize=1000)
        await asyncio.sleep(10.0)  # nobody reads `slow` for 10 s (100 messages)
        assert len(slow) == 5 and slow.dropped == slow.delivered - 5 >= 95
        assert len(fast) == fast.delivered >= 100 and fast.dropped == 0
        newest = slow.get_nowait()
        assert newest is not None and newest.time_boot_ms >= 9000 - 500  # oldest were dropped
        await link.close()
        fake.stop()

    vtime.run(main())


def test_statustext_helper_chunks_long_texts() -> None:
    async def main() -> None:
        link, fake = await _pair()
        link.send_statustext("FL: short", mavlink.MAV_SEVERITY_WARNING)
        long = "FL: battery critical - forced landing at site 1 grass 38 m NE, descending now"
        link.send_statustext(long)
        await asyncio.sleep(0.1)
        texts = [m for m in fake.received if m.get_type() == "STATUSTEXT"]
        assert texts[0].text == "FL: short" and texts[0].severity == 4 and texts[0].id == 0
        chunks = texts[1:]
        assert len(chunks) == 2 and {c.id for c in chunks} == {1}
        assert [c.chunk_seq for c in chunks] == [0, 1]
        assert "".join(c.text for c in chunks) == long
        await link.close()
        fake.stop()

    vtime.run(main())


def test_commands_to_our_component_user1() -> None:
    async def main() -> None:
        link, fake = await _pair()
        sub = link.subscribe_commands_to_me({mavlink.MAV_CMD_USER_1})
        # addressed to us, to someone else, and another command to us
        fake.send(fake.mav.command_long_encode(245, 191, mavlink.MAV_CMD_USER_1, 0, 7, 0, 0, 0, 0, 0, 0))
        fake.send(fake.mav.command_long_encode(245, 190, mavlink.MAV_CMD_USER_1, 0, 8, 0, 0, 0, 0, 0, 0))
        fake.send(fake.mav.command_long_encode(245, 191, mavlink.MAV_CMD_USER_2, 0, 9, 0, 0, 0, 0, 0, 0))
        msg = await sub.get(timeout_s=1.0)
        assert msg.command == mavlink.MAV_CMD_USER_1 and msg.param1 == 7
        assert len(sub) == 0
        link.commands.ack(msg, mavlink.MAV_RESULT_ACCEPTED)
        await asyncio.sleep(0.1)
        acks = [m for m in fake.received if m.get_type() == "COMMAND_ACK"]
        assert [(a.command, a.result, a.target_system) for a in acks] == [
            (mavlink.MAV_CMD_USER_1, 0, 1)]
        await link.close()
        fake.stop()

    vtime.run(main())


# ---------------------------------------------------------------------------- commands


def test_command_retries_use_confirmation_counter() -> None:
    async def main() -> None:
        link, fake = await _pair()
        await link.wait_target(5.0)
        fake.on_command = lambda m: [] if m.confirmation < 2 else [(0, 0)]
        ack = await link.commands.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,),
                                               timeout_s=0.5, retries=3)
        assert ack.accepted and ack.attempts == 3
        sent = [m.confirmation for m in fake.received if m.get_type() == "COMMAND_LONG"]
        assert sent == [0, 1, 2]
        assert ack.latency_s == pytest.approx(1.0, abs=0.05)
        await link.close()
        fake.stop()

    vtime.run(main())


def test_command_ack_to_the_vehicle_sysid_we_send_as_is_ours() -> None:
    """sysid_from_target: we send as (1, 191), so the autopilot ACKs to (1, 191) — that ACK is
    ours (it used to be dropped: the command timed out and `forcedland run` never landed)."""
    async def main() -> None:
        link, fake = await _pair(LinkConfig(sysid_from_target=True))
        await link.wait_target(5.0)
        await asyncio.sleep(1.1)  # a heartbeat as the vehicle's component
        ack = await link.commands.command_long(mavlink.MAV_CMD_NAV_LAND, timeout_s=0.5,
                                               retries=0)
        assert ack.accepted and ack.attempts == 1
        cmds = [m for m in fake.received if m.get_type() == "COMMAND_LONG"]
        assert [(m.get_srcSystem(), m.get_srcComponent()) for m in cmds] == [(1, 191)]
        hb_src = {m.get_srcSystem() for m in fake.received if m.get_type() == "HEARTBEAT"}
        assert 1 in hb_src
        await link.close()
        fake.stop()

    vtime.run(main())


def test_command_in_progress_then_result_and_errors() -> None:
    async def main() -> None:
        link, fake = await _pair()
        await link.wait_target(5.0)
        loop = asyncio.get_running_loop()

        def in_progress(m: Any) -> list[tuple[int, int]]:
            loop.call_later(3.0, lambda: fake.send(fake.mav.command_ack_encode(
                m.command, 0, 100, 0, 245, 191)))
            return [(mavlink.MAV_RESULT_IN_PROGRESS, 10)]

        fake.on_command = in_progress
        ack = await link.commands.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, (0,) * 6 + (20,),
                                               timeout_s=0.5)
        assert ack.acks == (5, 0) and ack.attempts == 1 and ack.latency_s == pytest.approx(3.0, abs=0.05)

        fake.on_command = lambda m: [(mavlink.MAV_RESULT_DENIED, 0)]
        with pytest.raises(CommandRejected) as ei:
            await link.commands.command_int(mavlink.MAV_CMD_DO_REPOSITION, 0, (-1, 1, 0, math.nan),
                                            1, 2, 3.0, want="reposition")
        assert ei.value.result == "MAV_RESULT_DENIED" and ei.value.command == "MAV_CMD_DO_REPOSITION"
        assert "reposition" in str(ei.value)

        fake.on_command = lambda m: []
        with pytest.raises(LinkTimeout) as et:
            await link.commands.command_long(mavlink.MAV_CMD_NAV_LAND, (), timeout_s=0.2, retries=2)
        assert "MAV_CMD_NAV_LAND" in et.value.want and et.value.got == "no COMMAND_ACK"
        n_land = sum(1 for m in fake.received
                     if m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_NAV_LAND)
        assert n_land == 3

        # PX4 DO_SET_MODE: ACCEPTED then the real result decides
        fake.on_command = lambda m: [(0, 0), (mavlink.MAV_RESULT_TEMPORARILY_REJECTED, 0)]
        with pytest.raises(CommandRejected) as er:
            await link.commands.command_long(mavlink.MAV_CMD_DO_SET_MODE, (1, 3, 0), acks=2)
        assert er.value.result == "MAV_RESULT_TEMPORARILY_REJECTED"
        fake.on_command = lambda m: [(0, 0)]  # only one ACK: the first stands
        ack = await link.commands.command_long(mavlink.MAV_CMD_DO_SET_MODE, (1, 4, 3), acks=2)
        assert ack.accepted and ack.acks == (0,)
        await link.close()
        fake.stop()

    vtime.run(main())


def test_command_options_are_the_same_for_long_and_int() -> None:
    """target / retries / timeout_s / want / check mean the same for COMMAND_LONG and _INT."""
    async def main() -> None:
        link, fake = await _pair()
        await link.wait_target(5.0)
        fake.on_command = lambda m: []
        for send in (
            lambda **kw: link.commands.command_int(mavlink.MAV_CMD_DO_REPOSITION, 6, (-1,),
                                                   1, 2, 3.0, **kw),
            lambda **kw: link.commands.command_long(mavlink.MAV_CMD_DO_REPOSITION, (-1,), **kw),
        ):
            fake.received.clear()
            with pytest.raises(LinkTimeout) as et:
                await send(target=(1, 5), retries=1, timeout_s=0.2, want="over the site")
            assert "over the site" in et.value.want and et.value.timeout_s == pytest.approx(0.4)
            cmds = [m for m in fake.received if m.get_type().startswith("COMMAND_")]
            assert [(m.target_system, m.target_component) for m in cmds] == [(1, 5), (1, 5)]
        fake.on_command = lambda m: [(mavlink.MAV_RESULT_DENIED, 0)]
        ack = await link.commands.command_int(mavlink.MAV_CMD_DO_REPOSITION, 6, (), check=False)
        assert ack.result_name == "MAV_RESULT_DENIED" and ack.attempts == 1
        await link.close()
        fake.stop()

    vtime.run(main())


# ---------------------------------------------------------------------------- robustness


def test_corrupted_megabyte_is_counted_and_dropped() -> None:
    """>= 1 MB of garbage, truncated frames, CRC errors, bad/missing signatures and foreign
    sysids, on a signed link with a sysid allow-list: everything counted, nothing raised, the
    good packets still get through."""

    async def main() -> None:
        rng = random.Random(7)
        a, b = memory_pipe(max_chunks=100000)
        cfg = LinkConfig(signing_key=KEY, allowed_sysids=frozenset({1}), heartbeat_hz=0,
                         timesync_hz=0)
        link = MavLink(a, cfg)
        await link.start()
        good = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        good.signing.secret_key, good.signing.sign_outgoing, good.signing.timestamp = KEY, True, now_10us()
        wrongkey = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        wrongkey.signing.secret_key, wrongkey.signing.sign_outgoing = bytes(32), True
        wrongkey.signing.timestamp = now_10us() + 10**9  # far future: must not block the stream
        unsigned = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        foreign = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
        foreign.signing.secret_key, foreign.signing.sign_outgoing, foreign.signing.timestamp = KEY, True, now_10us()

        def pkt(m: Any, k: int) -> bytes:
            buf = m.attitude_encode(k, 0.1, 0.2, 0.3, 0, 0, 0).pack(m)
            m.seq = (m.seq + 1) % 256
            return bytes(buf)

        no_magic = bytes.maketrans(b"\xfd\xfe", b"\x00\x01")

        def garbage(n: int) -> bytes:  # no 0xFD/0xFE: cannot start a frame
            return rng.randbytes(n).translate(no_magic)

        want = {"good": 0, "crc": 0, "sig": 0, "foreign": 0, "garbage": 0}
        stream = bytearray()
        k = 0
        while len(stream) < 1_100_000:
            k += 1
            kind = rng.choice(["good", "good", "good", "crc", "sig", "unsigned", "foreign",
                               "garbage", "truncated"])
            if kind == "good":
                stream += pkt(good, k)
                want["good"] += 1
            elif kind == "crc":
                p = bytearray(pkt(good, k))
                p[12] ^= 0x55  # payload byte: CRC no longer matches
                stream += p
                want["crc"] += 1
            elif kind in ("sig", "unsigned"):
                stream += pkt(wrongkey if kind == "sig" else unsigned, k)
                want["sig"] += 1
            elif kind == "foreign":
                stream += pkt(foreign, k)
                want["foreign"] += 1
            elif kind == "garbage":
                n = rng.randint(1, 400)
                stream += garbage(n)
                want["garbage"] += n
            else:  # a frame cut short after its header, then other bytes: a CRC error
                p = pkt(good, k)
                cut = rng.randint(10, len(p) - 16)  # header intact, payload/CRC cut
                tail = bytearray(garbage(len(p) - cut))
                if tail[0] == p[cut]:
                    tail[0] ^= 0x01
                stream += p[:cut] + tail
                want["crc"] += 1
        got_good = link.subscribe("ATTITUDE", maxsize=100000)
        for i in range(0, len(stream), 997):  # odd chunking splits frames across reads
            b.write(bytes(stream[i:i + 997]))
            if i % (997 * 50) == 0:
                await asyncio.sleep(0)
        await asyncio.sleep(1.0)
        h = link.health()
        assert len(stream) >= 1_000_000 and h.bytes_rx == len(stream)
        assert h.crc_errors == want["crc"]
        assert h.bad_signatures == want["sig"]
        assert h.foreign_dropped == want["foreign"]
        assert h.garbage_bytes == want["garbage"]
        assert len(got_good) == want["good"] == h.packets_rx
        assert link._tasks[0].done() is False  # the owner task survived
        # and the link still works afterwards
        b.write(pkt(good, 1))
        m = await got_good.get(timeout_s=1.0)
        assert m.get_type() == "ATTITUDE"
        await link.close()

    vtime.run(main())


def test_link_loss_reported_within_timeout_and_regained() -> None:
    async def main() -> None:
        link, fake = await _pair(LinkConfig(link_loss_timeout_s=1.5))
        events = link.subscribe_link_events()
        await link.wait_target(5.0)
        await asyncio.sleep(10.0)
        fake.streaming = False
        t_stop = asyncio.get_running_loop().time()
        ev = await events.get(timeout_s=5.0)
        assert ev.lost and 1.5 < ev.t_s - t_stop + 0.1 <= 2.0  # last packet <= 0.1 s before
        assert link.health().link_lost
        await asyncio.sleep(3.0)
        fake.streaming = True
        ev2 = await events.get(timeout_s=2.0)
        assert not ev2.lost and not link.health().link_lost
        await link.close()
        fake.stop()

    vtime.run(main())


def test_seq_gaps_count_as_loss() -> None:
    async def main() -> None:
        a, b = memory_pipe()
        link = MavLink(a, LinkConfig(heartbeat_hz=0, timesync_hz=0))
        await link.start()
        v = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        for k in range(100):
            buf = v.attitude_encode(k, 0, 0, 0, 0, 0, 0).pack(v)
            v.seq = (v.seq + 1) % 256
            if k % 10 != 3:  # drop 10 of 100
                b.write(buf)
        await asyncio.sleep(0.1)
        h = link.health()
        assert h.packets_rx == 90 and h.packets_lost == 10 and h.loss_pct == pytest.approx(10.0)
        await link.close()

    vtime.run(main())


def test_signing_outgoing_and_tlog_records_both_directions(tmp_path: Path) -> None:
    async def main() -> None:
        tlog = tmp_path / "link.tlog"
        link, fake = await _pair(LinkConfig(signing_key=KEY, tlog_path=str(tlog)), key=KEY)
        await link.wait_target(5.0)
        await asyncio.sleep(3.0)
        fake.stop()  # the vehicle falls silent, then the link drains and closes
        await asyncio.sleep(0.5)
        await link.close()
        h = link.health()  # after close: every packet it counted is in the tlog, and no more
        # our packets verify with the key on the vehicle side
        checker = mavlink.MAVLink(None)
        checker.signing.secret_key = KEY
        checker.robust_parsing = True
        ours = [m for m in fake.received if m.get_srcSystem() == 245]
        assert ours and all(m.get_signed() for m in ours)
        recs = list(iter_tlog(tlog))
        n_out = sum(1 for r in recs if r.packet[5] == 245)
        n_in = sum(1 for r in recs if r.packet[5] == 1)
        assert (n_in, n_out) == (h.packets_rx, h.packets_tx)
        assert all(recs[i].t_s <= recs[i + 1].t_s for i in range(len(recs) - 1))
        return None

    vtime.run(main())


def test_reconnect_after_transport_drop() -> None:
    async def main() -> None:
        ends: list[MemoryTransport] = []

        async def factory() -> MemoryTransport:
            a, b = memory_pipe()
            ends.append(b)
            return a

        link = MavLink(factory, LinkConfig(reconnect_backoff_s=0.5, heartbeat_hz=0, timesync_hz=0))
        await link.start()
        v = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        hb = v.heartbeat_encode(2, 12, 0, 0, 3).pack(v)
        ends[0].write(hb)
        await link.wait_target(1.0)
        ends[0].close()  # cable pulled
        await asyncio.sleep(1.0)
        assert len(ends) == 2 and link.health().reconnects == 1
        sub = link.subscribe("HEARTBEAT")
        ends[1].write(hb)
        assert (await sub.get(timeout_s=1.0)).autopilot == 12
        await link.close()

    vtime.run(main())


async def test_udp_transport_roundtrip_on_localhost() -> None:
    """Real sockets on 127.0.0.1 (normal loop): udpin link answers the sender it heard."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    free = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    free.bind(("127.0.0.1", 0))
    port = free.getsockname()[1]
    free.close()
    link = MavLink(f"udpin://127.0.0.1:{port}", LinkConfig(heartbeat_hz=5))
    await link.start()
    try:
        v = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        sock.sendto(v.heartbeat_encode(2, 3, 0, 0, 3).pack(v), ("127.0.0.1", port))
        target = await link.wait_target(2.0)
        assert target.autopilot.value == "ardupilot"
        loop = asyncio.get_running_loop()
        data = b""
        async with asyncio.timeout(2.0):
            while not data:
                data = await loop.sock_recv(sock, 1024)
        msgs = mavlink.MAVLink(None).parse_buffer(data) or []
        assert msgs and msgs[0].get_type() == "HEARTBEAT" and msgs[0].get_srcComponent() == 191
    finally:
        await link.close()
        sock.close()
