"""End to end over real loopback sockets, the way the external checker runs the product.

``forcedland sim`` (ArduPilot flavour, paced at 1x, a subprocess) serves two TCP ports like a
real SITL's SERIAL0/SERIAL1; ``forcedland run --connect tcpout://… --camera world:DIR`` (a
subprocess, wall-clock asyncio) is the only client of the first; this test is the GCS on the
second (pymavlink, sysid 255): GUIDED, arm, NAV_TAKEOFF to 12 m, then MAV_CMD_USER_1 to the
companion (routed through the simulator as ArduPilot routes it). The outcome is read from the
app's decision journal: landed, on the chosen site, and the GCS saw the app's STATUSTEXTs.

Slow (≈ 40 s wall): ``-m "not slow"`` deselects it. No timed assertions: every wait is a
generous bound that only fails a hung run.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.procs import sigint_default

pytestmark = pytest.mark.slow

CLI = [sys.executable, "-c", "import sys; from companion.cli import main; sys.exit(main())"]
HOME = (-35.363261, 149.165230, 584.0)  # ArduPilot SITL home (CMAC)
APP_SYSID, APP_COMPID = 245, 191
# `forcedland run` sends as the vehicle's component (sysid_from_target): a GCS addresses (1, 191)
RUN_SYSID = 1
MAV_CMD_USER_1 = 31010


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


def _journal(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        with contextlib.suppress(json.JSONDecodeError):  # the app may be mid-line
            out.append(json.loads(line))
    return out


def _dist_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    n = math.radians(lat2 - lat1) * 6378137.0
    e = math.radians(lon2 - lon1) * 6378137.0 * math.cos(math.radians(lat1))
    return math.hypot(n, e)


def test_make_world_writes_a_world_centred_on_the_origin(tmp_path: Path) -> None:
    from sitl.world import load_world

    out = tmp_path / "w"
    r = subprocess.run(CLI + ["make-world", "--out", str(out), "--seed", "2",
                              f"--origin={HOME[0]},{HOME[1]},{HOME[2]}", "--size-m", "60,40",
                              "--m-per-px", "0.2"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    w = load_world(out)
    assert (w.width_px, w.height_px) == (300, 200)
    assert (w.origin_lat_deg, w.origin_lon_deg, w.ground_alt_amsl_m) == HOME
    assert w.m_per_px == pytest.approx(0.2)
    assert w.label_at(HOME[0], HOME[1]) == 1  # the guaranteed clear grass field at the centre
    bad = subprocess.run(CLI + ["make-world", "--out", str(tmp_path / "x"), "--size-m", "5,5"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "size_m must be in [10, 5000]" in bad.stderr


@pytest.fixture()
def world_dir(tmp_path: Path) -> Path:
    out = tmp_path / "world"
    r = subprocess.run(CLI + ["make-world", "--out", str(out), "--seed", "5",
                              f"--origin={HOME[0]},{HOME[1]},{HOME[2]}", "--size-m", "160,160"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return out


class _Procs:
    """Subprocesses of one test, output to files, stopped (SIGINT, then kill) at the end."""

    def __init__(self, directory: Path) -> None:
        self.dir = directory
        self.started: list[subprocess.Popen[bytes]] = []
        self.stack = contextlib.ExitStack()

    def start(self, name: str, argv: list[str]) -> subprocess.Popen[bytes]:
        out = self.stack.enter_context(open(self.dir / f"{name}.out", "wb"))  # noqa: SIM115
        p = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT,
                             env=dict(os.environ, PYTHONUNBUFFERED="1"), preexec_fn=sigint_default)
        self.started.append(p)
        return p

    def logs(self) -> str:
        return "\n".join(f"--- {f.name}\n" + f.read_text(errors="replace")[-3000:]
                         for f in sorted(self.dir.glob("*.out")))

    def close(self) -> None:
        for p in reversed(self.started):
            _stop(p)
        self.stack.close()


@pytest.fixture()
def procs(tmp_path: Path) -> Iterator[_Procs]:
    ps = _Procs(tmp_path)
    try:
        yield ps
    finally:
        ps.close()


def test_ardupilot_operator_trigger_lands_on_site_over_tcp(
    tmp_path: Path, world_dir: Path, procs: _Procs
) -> None:
    from pymavlink import mavutil

    port_app, port_gcs = _free_port(), _free_port()
    log_dir = tmp_path / "log"
    cfg = tmp_path / "fl.toml"
    cfg.write_text(f'[triggers]\noperator_socket = "{tmp_path / "fl.sock"}"\n')
    procs.start("sim", CLI + [
        "sim", "--autopilot", "ardupilot", "--home=" + ",".join(map(str, HOME)),
        "--mavlink", f"tcpin://127.0.0.1:{port_app}", "--mavlink", f"tcpin://127.0.0.1:{port_gcs}",
        "--ekf-ready", "1", "--duration", "150"])
    app = procs.start("app", CLI + [
        "run", "--connect", f"tcpout://127.0.0.1:{port_app}", "--camera", f"world:{world_dir}",
        "--config", str(cfg), "--log-dir", str(log_dir), "--duration-s", "150"])
    logs = procs.logs
    deadline = time.monotonic() + 60
    while True:  # the sim needs a moment to import and bind
        try:
            socket.create_connection(("127.0.0.1", port_gcs), timeout=2).close()
            break
        except OSError:
            assert time.monotonic() < deadline, "sim never listened\n" + logs()
            time.sleep(0.3)
    gcs = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port_gcs}", source_system=255,
                                     source_component=190, autoreconnect=False)
    texts: list[str] = []
    seen_app = False
    state: dict[str, Any] = {}
    last_hb = 0.0

    def pump(until: Any, timeout_s: float, what: str) -> None:
        """Read the GCS link (and heartbeat at 1 Hz) until ``until()``, checked 4x a second."""
        nonlocal seen_app, last_hb
        end = time.monotonic() + timeout_s
        next_check = 0.0
        while True:
            if time.monotonic() >= next_check:
                if until():
                    return
                next_check = time.monotonic() + 0.25
            if time.monotonic() > end:
                pytest.fail(f"timed out waiting for {what}; texts {texts}\n{logs()}")
            if time.monotonic() - last_hb > 1.0:
                gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
                last_hb = time.monotonic()
            m = gcs.recv_match(blocking=True, timeout=0.2)
            if m is None:
                continue
            t, src = m.get_type(), (m.get_srcSystem(), m.get_srcComponent())
            if t == "HEARTBEAT" and src == (RUN_SYSID, APP_COMPID):
                seen_app = True
            elif t == "HEARTBEAT" and src == (1, 1):
                state["armed"] = bool(m.base_mode & 128)
                state["mode"] = m.custom_mode
            elif t == "GLOBAL_POSITION_INT":
                state["rel_m"] = m.relative_alt / 1000.0
            elif t == "STATUSTEXT":
                texts.append(m.text)
            elif t == "COMMAND_ACK":
                state[f"ack{m.command}"] = m.result

    pump(lambda: "rel_m" in state and "mode" in state, 30, "autopilot telemetry")
    gcs.mav.request_data_stream_send(1, 1, 0, 4, 1)
    pump(lambda: seen_app, 90, "the companion's HEARTBEAT routed through the sim")
    journal = log_dir / "journal.jsonl"
    pump(lambda: any(e.get("kind") == "start" for e in _journal(journal)), 60, "app start")
    for _ in range(30):  # GUIDED, then arm until the (simulated) EKF is ready
        gcs.mav.set_mode_send(1, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
        state.pop("ack400", None)
        gcs.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        pump(lambda: "ack400" in state, 5, "arm ACK")
        if state["ack400"] == 0:
            break
        t_next = time.monotonic() + 1.0
        pump(lambda: time.monotonic() > t_next, 5, "a second")  # noqa: B023
    assert state["ack400"] == 0, f"arm refused: {state}\n{logs()}"
    gcs.mav.command_long_send(1, 1, 22, 0, 0, 0, 0, 0, 0, 0, 12.0)
    pump(lambda: state.get("rel_m", 0.0) > 11.0, 40, "takeoff to 12 m")
    gcs.mav.command_long_send(RUN_SYSID, APP_COMPID, MAV_CMD_USER_1, 0, 0, 0, 0, 0, 0, 0, 0)

    # the GCS sees the outcome first (routed STATUSTEXT); the journal is complete once the app
    # has stopped (it is flushed on exit)
    pump(lambda: any(t.startswith("FL: landed") for t in texts), 100, "FL: landed")
    pump(lambda: state.get("armed") is False, 20, "disarm")
    _stop(app)  # SIGINT: `forcedland run` ends cleanly (exit 130), journal flushed
    assert app.returncode in (0, 130), logs()
    entries = _journal(journal)
    assert entries and entries[-1]["kind"] == "end", entries[-1:]
    trig = [e for e in entries if e.get("kind") == "trigger"]
    assert trig and trig[0]["cause"] == "operator", trig
    assert not [e for e in entries if e.get("kind") == "error"], \
        [e for e in entries if e.get("kind") == "error"][:3]
    states = [e["new"] for e in entries if e.get("kind") == "state"]
    assert states[:4] == ["TRIGGERED", "SELECTING", "REPOSITIONING", "DESCENDING"], states
    assert states[-1] == "LANDED", states
    td = next(e for e in entries if e.get("kind") == "touchdown")
    assert td["via"] == "DESCENDING" and td["site_class"] == "grass", td
    site = next(e for e in entries if e.get("kind") == "sites")["sites"][0]
    assert td["distance_to_site_m"] <= 1.5, td
    assert _dist_m(td["lat_deg"], td["lon_deg"], site["lat_deg"], site["lon_deg"]) <= 3.0, \
        (td, site)
    cmds = [e for e in entries if e.get("kind") == "command"]
    assert cmds[0]["cmd"] == "reposition" and cmds[-1]["cmd"] == "land", cmds
    acks = [e for e in entries if e.get("kind") == "ack"]
    assert acks and all(a["result"] == "ACCEPTED" for a in acks), acks
    # what the operator sees on the GCS, routed from the companion through the autopilot
    assert "FL: operator request - forced landing" in texts, texts  # ASCII on the wire
    assert any(t.startswith("FL: landed") for t in texts), texts
    gcs.close()


# -- the simulator's routing between links (fast, in-process, real loopback sockets) --------

def _frames(data: bytes, parser: Any) -> list[Any]:
    return parser.parse_buffer(data) or []


async def _routing_run(one_client: bool) -> dict[str, Any]:
    import asyncio

    from pymavlink.dialects.v20 import ardupilotmega as M

    from sitl.server import SimServer
    from sitl.sim import SimConfig, Simulator

    p1, p2 = _free_port(), _free_port()
    server = SimServer(Simulator(SimConfig(ekf_ready_s=1.0)),
                       [f"tcpin://127.0.0.1:{p1}", f"tcpin://127.0.0.1:{p2}"], speedup=4.0,
                       tick_s=0.02, one_client_per_port=one_client)
    task = asyncio.create_task(server.run(30.0))
    await asyncio.sleep(0.3)
    comp = M.MAVLink(None, srcSystem=APP_SYSID, srcComponent=APP_COMPID)  # a companion
    gcs = M.MAVLink(None, srcSystem=255, srcComponent=190)
    comp_rx, gcs_rx = M.MAVLink(None), M.MAVLink(None)
    cr, cw = await asyncio.open_connection("127.0.0.1", p1)
    gr, gw = await asyncio.open_connection("127.0.0.1", p2)
    got: dict[str, Any] = {"comp": [], "gcs": []}

    async def drain(r: asyncio.StreamReader, parser: Any, key: str, secs: float) -> None:
        end = asyncio.get_running_loop().time() + secs
        while (left := end - asyncio.get_running_loop().time()) > 0:
            try:
                data = await asyncio.wait_for(r.read(65536), left)
            except TimeoutError:
                break
            if not data:
                break
            got[key] += _frames(data, parser)

    cw.write(comp.heartbeat_encode(18, 8, 0, 0, 4).pack(comp)
             + b"\x00garbage\xfd\x09junk"  # garbage and a fake frame start between frames
             + comp.statustext_encode(4, b"FL: hello", 0, 0).pack(comp))
    gw.write(gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs))
    await asyncio.gather(drain(cr, comp_rx, "comp", 1.0), drain(gr, gcs_rx, "gcs", 1.0))
    gw.write(gcs.command_long_encode(APP_SYSID, APP_COMPID, MAV_CMD_USER_1, 0,
                                     1, 0, 0, 0, 0, 0, 0).pack(gcs)
             + gcs.command_long_encode(1, APP_COMPID, MAV_CMD_USER_1, 0,
                                       2, 0, 0, 0, 0, 0, 0).pack(gcs)
             + gcs.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(gcs))
    await asyncio.gather(drain(cr, comp_rx, "comp", 1.5), drain(gr, gcs_rx, "gcs", 1.5))
    for w in (cw, gw):
        w.close()
    server.stop()
    await task
    got["forwarded"] = server.forwarded
    return got


def test_sim_routes_between_links_like_the_firmware() -> None:
    import asyncio

    got = asyncio.run(_routing_run(one_client=False))
    comp, gcs = got["comp"], got["gcs"]

    def src(msgs: list[Any], t: str) -> set[tuple[int, int]]:
        return {(m.get_srcSystem(), m.get_srcComponent()) for m in msgs if m.get_type() == t}

    # both links get the autopilot; each sees the other's broadcast HEARTBEAT
    assert {(1, 1), (255, 190)} <= src(comp, "HEARTBEAT")
    assert {(1, 1), (APP_SYSID, APP_COMPID)} <= src(gcs, "HEARTBEAT")
    # the companion's STATUSTEXT reaches the GCS, after garbage on the companion's link
    assert [m.text for m in gcs if m.get_type() == "STATUSTEXT"
            and m.get_srcSystem() == APP_SYSID] == ["FL: hello"]
    # USER_1 to (245, 191) is delivered; to (1, 191) it is not (no such component seen),
    # the arm command for the autopilot stays with the autopilot, which ACKs it to the GCS
    user1 = [m for m in comp if m.get_type() == "COMMAND_LONG"]
    assert [(m.target_system, m.param1) for m in user1] == [(APP_SYSID, 1.0)]
    assert any(m.get_type() == "COMMAND_ACK" and m.command == 400 for m in gcs)
    assert not any(m.get_srcSystem() == 255 and m.get_type() == "HEARTBEAT"
                   for m in gcs)  # never echoed back to its own link
    assert got["forwarded"] >= 3


def test_sim_one_client_per_port_serves_the_first_client_only() -> None:
    import asyncio

    async def run() -> tuple[int, int]:
        from sitl.server import SimServer
        from sitl.sim import SimConfig, Simulator

        port = _free_port()
        server = SimServer(Simulator(SimConfig()), [f"tcpin://127.0.0.1:{port}"], speedup=4.0,
                           tick_s=0.02, one_client_per_port=True)
        task = asyncio.create_task(server.run(30.0))
        await asyncio.sleep(0.3)
        r1, w1 = await asyncio.open_connection("127.0.0.1", port)
        await asyncio.sleep(0.2)
        r2, w2 = await asyncio.open_connection("127.0.0.1", port)  # kernel accepts it

        async def count(r: asyncio.StreamReader, secs: float) -> int:
            n = 0
            end = asyncio.get_running_loop().time() + secs
            while (left := end - asyncio.get_running_loop().time()) > 0:
                try:
                    data = await asyncio.wait_for(r.read(65536), left)
                except TimeoutError:
                    break
                if not data:
                    break
                n += len(data)
            return n

        n1, n2 = await asyncio.gather(count(r1, 1.0), count(r2, 1.0))
        w1.close()  # the first client leaves: the waiting one is served
        n2_after = await count(r2, 1.0)
        w2.close()
        server.stop()
        await task
        assert n1 > 0 and n2_after > 0
        return n2, n2_after

    n2, n2_after = asyncio.run(run())
    assert n2 == 0 and n2_after > 0


def test_framer_keeps_every_byte_and_finds_every_frame_in_garbage() -> None:
    import random

    from pymavlink.dialects.v20 import ardupilotmega as M

    from sitl.server import _Framer

    mav = M.MAVLink(None, srcSystem=APP_SYSID, srcComponent=APP_COMPID)
    rng = random.Random(3)
    stream, sent = b"", []
    for k in range(400):
        if rng.random() < 0.3:  # garbage, often with fake frame starts
            junk = bytearray(rng.randbytes(rng.randint(1, 40)))
            junk[0] = rng.choice((0xFD, 0xFE, junk[0]))
            stream += bytes(junk)
        else:
            text = f"t{k}".encode()
            stream += mav.statustext_encode(4, text, 0, 0).pack(mav)
            sent.append(text.decode())
    framer, pieces, pos = _Framer(), [], 0
    while pos < len(stream):
        step = rng.randint(1, 90)
        pieces += framer.feed(stream[pos:pos + step])
        pos += step
    # a fake start near the end waits for its claimed length: later bytes release it
    pieces += framer.feed(bytes(300))
    assert b"".join(c for c, _ in pieces) + bytes(framer.buf) == stream + bytes(300)
    got = [m.text for _, m in pieces if m is not None and m.get_type() == "STATUSTEXT"]
    assert got == sent  # a fake frame start fails its CRC and the framer resyncs byte by byte


def test_companion_as_vehicle_component_gets_gcs_commands_to_vehicle_191() -> None:
    """With ``sysid_from_target`` our link sends as (1, 191): a GCS command to (1, 191) — what
    QGroundControl/MAVProxy address — is routed to us through the (simulated) autopilot."""
    import asyncio

    from pymavlink.dialects.v20 import ardupilotmega as M

    from flight.link import LinkConfig, MavLink
    from sitl.server import SimServer
    from sitl.sim import SimConfig, Simulator

    async def run() -> tuple[int, list[int], list[tuple[int, int]]]:
        p1, p2 = _free_port(), _free_port()
        server = SimServer(Simulator(SimConfig()), [f"tcpin://127.0.0.1:{p1}",
                                                    f"tcpin://127.0.0.1:{p2}"],
                           speedup=4.0, tick_s=0.02)
        task = asyncio.create_task(server.run(30.0))
        await asyncio.sleep(0.3)
        link = MavLink(f"tcpout://127.0.0.1:{p1}", LinkConfig(sysid_from_target=True))
        await link.start()
        sub = link.subscribe_commands_to_me({MAV_CMD_USER_1})
        await link.wait_target(10.0)
        gcs = M.MAVLink(None, srcSystem=255, srcComponent=190)
        rx = M.MAVLink(None)
        gr, gw = await asyncio.open_connection("127.0.0.1", p2)
        heard: list[tuple[int, int]] = []
        got: list[int] = []
        loop = asyncio.get_running_loop()
        end = loop.time() + 5.0
        sent = False
        while loop.time() < end and not got:
            try:
                data = await asyncio.wait_for(gr.read(65536), 0.2)
            except TimeoutError:
                data = b""
            heard += [(m.get_srcSystem(), m.get_srcComponent())
                      for m in rx.parse_buffer(data) or [] if m.get_type() == "HEARTBEAT"]
            if (1, 191) in heard and not sent:  # the sim learnt our route: command us
                gw.write(gcs.command_long_encode(1, 191, MAV_CMD_USER_1, 0,
                                                 7, 0, 0, 0, 0, 0, 0).pack(gcs))
                sent = True
            with contextlib.suppress(TimeoutError):
                msg = await asyncio.wait_for(sub.get(), 0.05)
                got.append(int(msg.param1))
        src = link.mav.srcSystem
        gw.close()
        await link.close()
        server.stop()
        await task
        return src, got, heard

    src, got, heard = asyncio.run(run())
    assert src == 1 and (1, 191) in heard
    assert got == [7]


def test_tcp_link_started_before_the_autopilot_waits_and_says_why() -> None:
    import asyncio

    from flight.errors import LinkTimeout
    from flight.link import LinkConfig, MavLink
    from sitl.server import SimServer
    from sitl.sim import SimConfig, Simulator

    async def run() -> tuple[str, int]:
        port = _free_port()
        link = MavLink(f"tcpout://127.0.0.1:{port}", LinkConfig(reconnect_backoff_s=0.2))
        await link.start()  # nothing listens yet: no exception, it keeps retrying
        with pytest.raises(LinkTimeout) as e:
            await link.wait_target(0.5)
        server = SimServer(Simulator(SimConfig()), [f"tcpin://127.0.0.1:{port}"], speedup=4.0,
                           tick_s=0.02)
        task = asyncio.create_task(server.run(30.0))
        target = await link.wait_target(10.0)
        await link.close()
        server.stop()
        await task
        return str(e.value), target.sysid

    msg, sysid = asyncio.run(run())
    assert "cannot open it" in msg and "tcpout://127.0.0.1:" in msg, msg
    assert sysid == 1
