"""flight.framing: the one MAVLink v1/v2 framer (tlog reading, the recorder, the sim server)."""

from __future__ import annotations

import random

import pytest
from pymavlink.dialects.v10 import ardupilotmega as M1
from pymavlink.dialects.v20 import ardupilotmega as M2

import flight.tlog
import sitl.replay
import sitl.server
from flight.framing import Framer, packet_len, packet_msgid, packet_sysid


def _v2(text: str, sysid: int = 7, sign: bool = False) -> bytes:
    mav = M2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if sign:
        mav.signing.secret_key = bytes(range(32))
        mav.signing.link_id = 1
        mav.signing.sign_outgoing = True
    return bytes(mav.statustext_encode(4, text.encode(), 0, 0).pack(mav))


def _hb(custom_mode: int) -> bytes:
    mav = M2.MAVLink(None, srcSystem=1, srcComponent=1)
    return bytes(mav.heartbeat_encode(2, 3, 0x81, custom_mode, 4, 3).pack(mav))


def _v1() -> bytes:
    mav = M1.MAVLink(None, srcSystem=3, srcComponent=1)
    return bytes(mav.heartbeat_encode(2, 3, 0, 0, 4, 3).pack(mav))


def test_lengths_and_header_fields() -> None:
    v1, v2, signed = _v1(), _v2("abc"), _v2("abc", sign=True)
    assert packet_len(v1) == len(v1) == 6 + 9 + 2
    assert packet_len(v2) == len(v2) == 10 + 4 + 2  # STATUSTEXT: trailing zeros trimmed
    assert packet_len(signed) == len(signed) == len(v2) + 13
    assert packet_len(b"\x00" + v2, 1) == len(v2)
    assert packet_len(v2[:2]) is None and packet_len(v1[:1]) is None and packet_len(b"\x55") is None
    assert (packet_sysid(v1), packet_msgid(v1)) == (3, 0)
    assert (packet_sysid(v2), packet_msgid(v2)) == (7, 253)
    assert packet_sysid(b"\xfd\x00") is None and packet_msgid(b"junk") is None


def test_every_byte_once_every_packet_found_in_garbage() -> None:
    rng = random.Random(5)
    stream, packets = b"", []
    for k in range(300):
        r = rng.random()
        if r < 0.3:  # garbage with fake packet starts, some with an undefined incompat flag
            junk = bytearray(rng.randbytes(rng.randint(3, 30)))
            junk[0] = rng.choice((0xFD, 0xFE, junk[0]))
            junk[2] |= 0x02 if junk[0] == 0xFD and rng.random() < 0.5 else 0
            stream += bytes(junk)
        else:
            p = _v2(f"m{k}", sign=r > 0.9) if r < 0.95 else _v1()
            stream += p
            packets.append(p)
    valid = set(packets)
    f: Framer[bool] = Framer(lambda pkt: True if pkt in valid else None)  # stands in for a CRC
    pieces, pos = [], 0
    while pos < len(stream):
        step = rng.randint(1, 70)
        pieces += f.feed(stream[pos:pos + step])
        pos += step
    pieces += f.feed(bytes(300))  # releases any fake start still waiting for its length
    assert b"".join(c for c, _ in pieces) + bytes(f.buf) == stream + bytes(300)
    assert [c for c, tok in pieces if tok] == packets
    assert f.garbage == sum(len(c) for c, tok in pieces if tok is None) > 0


def test_undefined_incompat_flag_and_partial_packet() -> None:
    p = _v2("hello")
    f: Framer[bool] = Framer(lambda pkt: True)
    bad = bytearray(p)
    bad[2] = 0x04
    assert f.feed(bytes(bad[:3])) == [(bytes(bad[:3]), None)]  # not a start: released at once
    assert f.garbage == 3 and f.buf == bytearray()
    f = Framer(lambda pkt: True)
    assert f.feed(p[:-1]) == [] and bytes(f.buf) == p[:-1]
    assert f.feed(p[-1:]) == [(p, True)] and f.buf == bytearray() and f.garbage == 0


@pytest.mark.parametrize("check_crc", [True, False])
def test_recorder_and_server_frame_alike(check_crc: bool) -> None:
    """The recorder's CRC check (CRC_EXTRA) and the server's decoder agree on known ids."""
    good = _hb(4)
    corrupt = bytearray(_hb(5))
    corrupt[-1] ^= 0x01
    stream = b"\x01\x02" + good + bytes(corrupt) + good
    server = sitl.server._Framer()
    rec = Framer(sitl.replay._crc_check(check_crc))
    got_server = [c for c, m in server.feed(stream) if m is not None]
    got_rec = [c for c, ok in rec.feed(stream) if ok]
    assert got_server == [good, good]
    assert got_rec == ([good, good] if check_crc else [good, bytes(corrupt), good])
    assert isinstance(server, Framer) and not hasattr(flight.tlog, "_packet_len")
