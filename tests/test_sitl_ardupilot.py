"""ArduPilot flavour: pymavlink flies it over real TCP, and its command semantics match
BEHAVIOUR.md (ACKs for the same commands the real ArduCopter answered)."""

from __future__ import annotations

import asyncio
import math
import socket
import threading
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import all as M

from sitl.harness import DirectLink
from sitl.server import SimServer
from sitl.sim import SimConfig, Simulator


def _ack(link: DirectLink, command: int, since: float) -> int:
    acks = [a for a in link.acks(since) if a.command == command]
    assert len(acks) == 1, f"expected one ACK for {command}, got {acks}"
    return int(acks[0].result)


def _airborne(alt_m: float = 20.0) -> tuple[Simulator, DirectLink]:
    sim = Simulator(SimConfig())
    link = DirectLink(sim)
    link.hb_period_s = 1.0
    link.run(1.5)
    link.command_long(M.MAV_CMD_DO_SET_MODE, 1, 4)
    link.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    link.run(0.2)
    link.command_long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m)
    link.run(40, until=lambda: sim.truth.alt_rel_m > alt_m - 0.05)
    link.run(2.0)
    return sim, link


def test_streams_only_after_request() -> None:
    sim = Simulator(SimConfig())
    link = DirectLink(sim)
    got = {r.msg.get_type() for r in link.run(3.0)}
    assert got == {"HEARTBEAT"}
    link.send(link.mav.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_ALL, 2, 1))
    t0 = sim.t_s
    link.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 100000)
    msgs = link.run(10.0)
    counts: dict[str, int] = {}
    for r in msgs:
        counts[r.msg.get_type()] = counts.get(r.msg.get_type(), 0) + 1
    assert _ack(link, M.MAV_CMD_SET_MESSAGE_INTERVAL, t0) == M.MAV_RESULT_ACCEPTED
    assert 99 <= counts["ATTITUDE"] <= 101  # 10 Hz
    for name in ("SYS_STATUS", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "BATTERY_STATUS",
                 "EKF_STATUS_REPORT", "EXTENDED_SYS_STATE", "VFR_HUD", "SERVO_OUTPUT_RAW"):
        assert 19 <= counts[name] <= 21, name  # 2 Hz from REQUEST_DATA_STREAM
    hb = [r.msg for r in msgs if r.msg.get_type() == "HEARTBEAT"][-1]
    assert (hb.type, hb.autopilot, hb.base_mode, hb.custom_mode, hb.system_status) == (
        M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0x51, 0, M.MAV_STATE_STANDBY)


def test_command_acks_match_arducopter() -> None:
    sim, link = _airborne(20.0)
    lat, lon, _ = sim.frame.to_geodetic(30.0, 0.0, 0.0)
    t0 = sim.t_s
    link.command_long(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, 0, lat, lon, 20)
    link.run(0.2)
    assert _ack(link, M.MAV_CMD_DO_REPOSITION, t0) == M.MAV_RESULT_UNSUPPORTED
    t0 = sim.t_s
    link.command_int(M.MAV_CMD_NAV_TAKEOFF, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0, 0, 0, 0,
                     0, 0, 30)
    link.run(0.2)
    assert _ack(link, M.MAV_CMD_NAV_TAKEOFF, t0) == M.MAV_RESULT_DENIED
    # pilot flips the mode switch to LOITER with sticks centred (as in pilot_override.tlog)
    link.send(link.mav.rc_channels_override_encode(1, 1, 1500, 1500, 1500, 1500, 1685, 0, 0, 0))
    link.run(1.0)
    assert sim.truth.mode_name == "LOITER"
    # SET_POSITION_TARGET_GLOBAL_INT in LOITER: ignored
    p0 = sim.truth.pos_ned_m
    link.send(link.mav.set_position_target_global_int_encode(
        0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0x0FF8, int(lat * 1e7), int(lon * 1e7), 20,
        0, 0, 0, 0, 0, 0, 0, 0))
    link.run(5.0)
    assert math.dist(sim.truth.pos_ned_m, p0) < 0.5
    # DO_REPOSITION param2 = 0 while in LOITER: DENIED, stays in LOITER
    t0 = sim.t_s
    link.command_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, -1, 0, 0, 0,
                     int(lat * 1e7), int(lon * 1e7), 20)
    link.run(0.2)
    assert _ack(link, M.MAV_CMD_DO_REPOSITION, t0) == M.MAV_RESULT_DENIED
    assert sim.truth.mode_name == "LOITER"
    # unknown mode number: FAILED, nothing changes
    t0 = sim.t_s
    link.command_long(M.MAV_CMD_DO_SET_MODE, 1, 77)
    link.run(0.2)
    assert _ack(link, M.MAV_CMD_DO_SET_MODE, t0) == M.MAV_RESULT_FAILED
    assert sim.truth.mode_name == "LOITER"
    # NAV_LAND with a lat/lon 30 m away: lands where it is
    here = sim.truth.pos_ned_m
    t0 = sim.t_s
    link.command_long(M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, lat, lon, 0)
    link.run(60, until=lambda: not sim.truth.armed)
    assert _ack(link, M.MAV_CMD_NAV_LAND, t0) == M.MAV_RESULT_ACCEPTED
    tr = sim.truth
    assert not tr.armed and tr.landed and tr.mode_name == "LAND"
    assert math.dist(tr.pos_ned_m[:2], here[:2]) < 0.5
    assert 0.3 < tr.touchdown_speed_mps < 0.6  # LAND_SPEED 50 cm/s
    texts = [x[2] for x in link.texts(t0)]
    assert any(t.startswith("SIM Hit ground at 0.") for t in texts)
    assert "Disarming motors" in texts


def _serve_in_thread(sim: Simulator, url: str, speedup: float) -> tuple[SimServer, threading.Thread]:
    server = SimServer(sim, [url], speedup=speedup, tick_s=0.02)
    th = threading.Thread(target=lambda: asyncio.run(server.run(300.0)), daemon=True)
    th.start()
    return server, th


@pytest.mark.slow
def test_pymavlink_flies_ardupilot_over_tcp() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sim = Simulator(SimConfig(ekf_ready_s=1.0))
    server, th = _serve_in_thread(sim, f"tcpin://127.0.0.1:{port}", speedup=10.0)
    try:
        deadline = time.monotonic() + 5
        while True:
            try:
                m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255,
                                               source_component=190, dialect="ardupilotmega")
                break
            except OSError:
                assert time.monotonic() < deadline
                time.sleep(0.1)
        assert m.wait_heartbeat(timeout=5) is not None
        m.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_ALL, 4, 1)

        def cmd(command: int, *p: float) -> int:
            pp = list(p) + [0.0] * (7 - len(p))
            m.mav.command_long_send(1, 1, command, 0, *pp)
            ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=3,
                               condition=f"COMMAND_ACK.command=={command}")
            assert ack is not None, f"no ACK for {command}"
            return int(ack.result)

        def wait(pred, timeout_wall_s: float, what: str) -> None:  # bounds only (slow CI)
            end = time.monotonic() + timeout_wall_s
            while not pred():
                assert time.monotonic() < end, f"{what}: truth {sim.truth}"
                m.mav.heartbeat_send(6, 8, 0, 0, 0)
                m.recv_match(blocking=True, timeout=0.1)

        time.sleep(0.3)
        assert cmd(M.MAV_CMD_DO_SET_MODE, 1, 4) == M.MAV_RESULT_ACCEPTED
        assert cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert cmd(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 20) == M.MAV_RESULT_ACCEPTED
        wait(lambda: sim.truth.alt_rel_m > 19.8, 30, "takeoff")
        lat, lon, _ = sim.frame.to_geodetic(0.0, 20.0, 0.0)
        m.mav.set_position_target_global_int_send(0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                  0x0FF8, int(lat * 1e7), int(lon * 1e7), 20,
                                                  0, 0, 0, 0, 0, 0, 0, 0)
        wait(lambda: math.dist(sim.truth.pos_ned_m, (0.0, 20.0, -20.0)) < 0.3, 30, "setpoint")
        lat, lon, _ = sim.frame.to_geodetic(30.0, 20.0, 0.0)
        m.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                               M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, math.nan,
                               int(lat * 1e7), int(lon * 1e7), 25)
        ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
        assert ack is not None and ack.command == M.MAV_CMD_DO_REPOSITION
        assert ack.result == M.MAV_RESULT_ACCEPTED
        wait(lambda: math.dist(sim.truth.pos_ned_m, (30.0, 20.0, -25.0)) < 0.3, 30, "reposition")
        assert cmd(M.MAV_CMD_DO_SET_MODE, 1, 9) == M.MAV_RESULT_ACCEPTED
        wait(lambda: not sim.truth.armed, 60, "land and disarm")
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
        assert hb is not None
        tr = sim.truth
        assert tr.landed and math.dist(tr.pos_ned_m[:2], (30.0, 20.0)) < 0.3
        m.close()
    finally:
        server.stop()
        th.join(timeout=5)
        assert not th.is_alive()
