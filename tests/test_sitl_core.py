"""Simulator core: config validation, failure grammar, physics models, link failures,
robustness against garbage, signing, the asyncio harness on virtual time, the CLI."""

from __future__ import annotations

import asyncio
import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import all as M

from companion.cli import main as cli_main
from sitl import vtime
from sitl.failures import Failure, parse_failure
from sitl.harness import DirectLink, sim_session
from sitl.sim import SimConfig, Simulator
from sitl.vehicle import Battery, BatteryParams, Wind, WindParams


def test_config_validation_names_field() -> None:
    with pytest.raises(ValueError, match="autopilot"):
        SimConfig(autopilot="inav")
    with pytest.raises(ValueError, match="physics_hz"):
        SimConfig(physics_hz=5)
    with pytest.raises(ValueError, match="signing_key"):
        SimConfig(signing_key=b"short")
    with pytest.raises(ValueError, match="plane"):
        SimConfig(autopilot="px4", vehicle="plane")
    assert SimConfig(autopilot="px4").home == (47.397743, 8.545594, 489.0)
    assert SimConfig().home == (-35.363261, 149.165230, 584.0)


def test_failure_grammar_roundtrip() -> None:
    f = parse_failure("motor@30:index=2,mul=0.5")
    assert (f.kind, f.at_s, f.num("index", 0), f.num("mul", 1)) == ("motor", 30.0, 2.0, 0.5)
    assert parse_failure(f.spec()) == f
    g = parse_failure("link_loss@40:dur=30")
    assert (g.at_s, g.end_s) == (40.0, 70.0)
    assert parse_failure("rc_mode@5:mode=loiter").get("mode") == "LOITER"
    for bad, word in (("motor30", "KIND@T"), ("warp@3", "unknown"), ("motor@x", "time"),
                      ("motor@1:index=7", "index"), ("packet_loss@1:pct=120", "pct"),
                      ("motor@1:speed=3", "speed"), ("battery@1:volt=abc", "number")):
        with pytest.raises(ValueError, match=word):
            parse_failure(bad)


def test_battery_sag_and_remaining() -> None:
    b = Battery(BatteryParams(cells=4, capacity_mah=1000, v_full_cell=4.2, v_empty_cell=3.2,
                              r_internal_ohm=0.05))
    assert b.voltage_v == pytest.approx(16.8)
    b.step(36.0, 50.0)  # 50 A for 36 s = 500 mAh
    assert b.consumed_mah == pytest.approx(500.0)
    assert b.remaining_frac == pytest.approx(0.5)
    assert b.ocv_v == pytest.approx(4 * 3.7)
    assert b.voltage_v == pytest.approx(4 * 3.7 - 50 * 0.05)
    assert b.cell_voltage_v == pytest.approx((14.8 - 2.5) / 4)
    b.forced_voltage_v = 10.9
    assert b.voltage_v == 10.9


def test_wind_is_seeded_and_bounded() -> None:
    p = WindParams(mean_ned_mps=(3.0, -1.0, 0.0), gust_std_mps=1.5, gust_tau_s=2.0)
    a, b = Wind(p, random.Random(4)), Wind(p, random.Random(4))
    xs = []
    for _ in range(5000):
        a.step(0.02)
        b.step(0.02)
        xs.append(a.ned_mps[0])
    assert a.ned_mps == b.ned_mps
    mean = sum(xs) / len(xs)
    std = math.sqrt(sum((x - mean) ** 2 for x in xs) / len(xs))
    assert abs(mean - 3.0) < 1.0 and 0.7 < std < 2.3


def _flying(autopilot: str = "ardupilot") -> tuple[Simulator, DirectLink]:
    sim = Simulator(SimConfig(autopilot=autopilot))
    link = DirectLink(sim)
    link.hb_period_s = 1.0
    link.run(1.5)
    if autopilot == "ardupilot":
        link.command_long(M.MAV_CMD_DO_SET_MODE, 1, 4)
    link.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    link.command_long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan,
                      10.0 if autopilot == "ardupilot" else sim.frame.alt0 + 10.0)
    link.run(30, until=lambda: sim.truth.alt_rel_m > 9.9)
    return sim, link


@settings(max_examples=40, deadline=None)
@given(st.binary(min_size=0, max_size=400))
def test_garbage_never_crashes(data: bytes) -> None:
    sim = Simulator(SimConfig(autopilot="px4", px4_default_streams=False))
    sim.receive(data)
    sim.receive(b"\xfd" + data)
    sim.step(0.05)
    assert sim.truth.t_s == pytest.approx(0.05)


def test_corrupt_and_unknown_are_counted_and_dropped() -> None:
    sim, link = _flying()
    good = link.mav.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 5, 0, 0, 0, 0, 0)
    buf = bytearray(good.pack(link.mav))
    buf[-1] ^= 0xFF  # bad CRC
    before = sim.stats.rx_bad
    sim.receive(bytes(buf))
    sim.receive(bytes(range(256)))  # its 0xFD claims a 254-byte payload ...
    sim.receive(bytes(300))  # ... which line noise completes: dropped as a bad CRC
    link.run(0.2)
    assert sim.stats.rx_bad > before
    assert sim.truth.mode_name == "GUIDED"
    # unknown command and NaN parameters: the firmware's ACK, nothing else
    t0 = sim.t_s
    link.command_long(31999, 1, 2, 3)
    link.command_long(M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7))
    link.command_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, -1, 1, 0, 0,
                     2_000_000_000, 2_000_000_000, 10)
    link.run(0.3)
    res = [(a.command, a.result) for a in link.acks(t0)]
    assert res == [(31999, M.MAV_RESULT_UNSUPPORTED), (M.MAV_CMD_NAV_TAKEOFF, M.MAV_RESULT_FAILED),
                   (M.MAV_CMD_DO_REPOSITION, M.MAV_RESULT_DENIED)]
    assert sim.truth.alt_rel_m == pytest.approx(10.0, abs=0.2)


def test_param_set_and_read_back() -> None:
    sim = Simulator(SimConfig())
    link = DirectLink(sim)
    link.param_set("BATT_LOW_VOLT", 11.5)
    link.param_set("NO_SUCH_PARAM", 1.0)
    link.send(link.mav.param_request_read_encode(1, 1, b"FS_GCS_TIMEOUT", -1))
    got = [r.msg for r in link.run(0.2) if r.msg.get_type() == "PARAM_VALUE"]
    assert [(m.param_id, m.param_value) for m in got] == [("BATT_LOW_VOLT", 11.5),
                                                         ("FS_GCS_TIMEOUT", 5.0)]
    # PX4 encodes integer parameters bytewise (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
    sim = Simulator(SimConfig(autopilot="px4", px4_default_streams=False))
    link = DirectLink(sim, sysid=245)
    link.send(link.mav.param_request_read_encode(1, 1, b"SYS_FAILURE_EN", -1))
    pv = [r.msg for r in link.run(0.2) if r.msg.get_type() == "PARAM_VALUE"][0]
    import struct

    assert pv.param_type == M.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 1


def test_px4_inject_failure_denied_when_disabled() -> None:
    sim = Simulator(SimConfig(autopilot="px4", px4_default_streams=False))
    link = DirectLink(sim, sysid=245)
    import struct

    zero = struct.unpack("<f", struct.pack("<i", 0))[0]
    link.send(link.mav.param_set_encode(1, 1, b"SYS_FAILURE_EN", zero, M.MAV_PARAM_TYPE_INT32))
    link.command_long(M.MAV_CMD_INJECT_FAILURE, 100, 1, 0)
    link.run(0.2)
    assert [a.result for a in link.acks()] == [M.MAV_RESULT_DENIED]


def test_link_failures() -> None:
    sim, link = _flying()
    for name in ("ATTITUDE", "GLOBAL_POSITION_INT"):
        link.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, getattr(M, f"MAVLINK_MSG_ID_{name}"),
                          1e5)
    link.run(1.0)
    t = sim.t_s
    sim.inject(Failure.make("link_loss", t + 1.0, dur=3.0))
    got = link.run(5.0)
    gap = [r.t_s for r in got if t + 1.01 < r.t_s < t + 3.99]
    assert gap == []
    assert any(r.t_s > t + 4.0 for r in got)
    # latency: a command's ACK comes back 2 x 250 ms later
    t = sim.t_s
    sim.inject(Failure.make("latency", t, ms=250, dur=5))
    link.run(0.05)
    t_cmd = sim.t_s
    link.command_long(M.MAV_CMD_DO_SET_MODE, 1, 4)
    link.run(1.0)
    ack = next(r for r in link.log if r.t_s >= t_cmd and r.msg.get_type() == "COMMAND_ACK")
    assert ack.t_s - t_cmd == pytest.approx(0.5, abs=0.03)
    link.run(5.0)
    # dropped ACKs: the command acts, no ACK
    t = sim.t_s
    sim.inject(Failure.make("ack_drop", t, dur=2))
    link.run(0.05)
    link.command_long(M.MAV_CMD_DO_SET_MODE, 1, 5)
    link.run(0.5)
    assert link.acks(t) == [] and sim.truth.mode_name == "LOITER"
    # 30 % packet loss, then corruption: counted, receiver sees fewer / bad packets
    n0 = sim.stats.tx_dropped
    sim.inject(Failure.make("packet_loss", sim.t_s, pct=30, dur=5))
    got = link.run(5.0)
    assert 0.5 < len([r for r in got if r.msg.get_type() == "ATTITUDE"]) / 50 < 0.9
    assert sim.stats.tx_dropped > n0
    sim.inject(Failure.make("corrupt", sim.t_s, pct=50, dur=2))
    got = link.run(2.0)
    assert sim.stats.tx_corrupted > 10
    assert any(r.msg.get_type() == "BAD_DATA" for r in got)


def test_signing_rejects_unsigned_and_signs_outgoing() -> None:
    key = bytes(range(32))
    sim = Simulator(SimConfig(signing_key=key))
    link = DirectLink(sim)
    link.rx.signing.secret_key = key
    link.command_long(M.MAV_CMD_DO_SET_MODE, 1, 4)  # unsigned: dropped
    link.run(1.2)
    assert link.acks() == [] and sim.stats.rx_bad == 1
    hb = [r for r in link.log if r.msg.get_type() == "HEARTBEAT"]
    assert hb and all(r.msg.get_signed() for r in hb)
    link.mav.signing.secret_key = key
    link.mav.signing.sign_outgoing = True
    link.mav.signing.link_id = 1
    link.mav.signing.timestamp = sim.fw.mav.signing.timestamp + 1  # not older than the vehicle
    link.command_long(M.MAV_CMD_DO_SET_MODE, 1, 4)
    link.run(0.2)
    assert [a.result for a in link.acks()] == [M.MAV_RESULT_ACCEPTED]


def test_gps_glitch_moves_the_estimate_not_the_truth() -> None:
    sim, link = _flying()
    link.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1e5)
    link.run(2.0)
    sim.inject(Failure.make("gps_glitch", sim.t_s, north=30.0, dur=3))
    link.run(0.5)
    gp = [r.msg for r in link.log if r.msg.get_type() == "GLOBAL_POSITION_INT"][-1]
    n, _, _ = sim.frame.to_ned(gp.lat / 1e7, gp.lon / 1e7, 0)
    assert n - sim.truth.pos_ned_m[0] == pytest.approx(30.0, abs=0.5)


def test_truth_history_interpolates() -> None:
    sim, link = _flying()
    t = sim.t_s
    a = sim.truth_at(t - 1.005)  # between two 50 Hz history samples
    assert a.t_s == pytest.approx(t - 1.005)
    h = [x for x in sim._history if abs(x.t_s - (t - 1.005)) <= 0.0200001]
    assert len(h) == 2 and h[0].alt_rel_m < a.alt_rel_m < h[1].alt_rel_m
    w = (t - 1.005 - h[0].t_s) / (h[1].t_s - h[0].t_s)
    assert a.alt_rel_m == pytest.approx(h[0].alt_rel_m + w * (h[1].alt_rel_m - h[0].alt_rel_m))


def test_harness_on_virtual_time() -> None:
    async def scenario() -> tuple[float, float]:
        async with sim_session(SimConfig(autopilot="px4")) as s:
            mav = M.MAVLink(None, srcSystem=245, srcComponent=190)
            rx = M.MAVLink(None)
            rx.robust_parsing = True
            seen: list[str] = []

            async def reader() -> None:
                while True:
                    data = await s.transport.read()
                    if not data:
                        return
                    seen.extend(m.get_type() for m in rx.parse_buffer(data) or [])

            task = asyncio.create_task(reader())
            await asyncio.sleep(1.0)
            for cmd in (mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
                        mav.command_long_encode(1, 1, 22, 0, 0, 0, 0, math.nan, math.nan,
                                                math.nan, s.sim.frame.alt0 + 15)):
                s.transport.write(cmd.pack(mav))
            tr = await s.wait_until(lambda t: t.alt_rel_m > 14.5, timeout_s=30, what="15 m")
            with pytest.raises(TimeoutError, match="100 m"):
                await s.wait_until(lambda t: t.alt_rel_m > 100, timeout_s=2, what="100 m")
            task.cancel()
            assert "COMMAND_ACK" in seen and "ATTITUDE" in seen
            return tr.t_s, asyncio.get_running_loop().time()

    t_sim, t_loop = vtime.run(scenario())
    assert 10.0 < t_sim < 25.0 and t_loop >= t_sim


def test_cli_sim_runs_and_rejects_bad_specs(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["sim", "--fail", "warp@1"]) == 2
    assert "unknown" in capsys.readouterr().err
    assert cli_main(["sim", "--autopilot", "px4", "--mavlink", "udpout://127.0.0.1:9",
                     "--speedup", "0", "--duration", "2", "--fail", "gps_loss@1"]) == 0
    assert "done t=2.0" in capsys.readouterr().out


def test_ardupilot_rc_loss_and_ekf_variance_failsafes() -> None:
    sim, link = _flying()
    t = sim.t_s
    sim.inject(Failure.make("rc_loss", t))
    link.run(2.0)
    fs = [x for x in link.texts(t) if x[2] == "Radio Failsafe"]
    assert len(fs) == 1 and fs[0][0] - t == pytest.approx(1.0, abs=0.05)
    assert sim.truth.mode_name == "RTL"
    hb = [r.msg for r in link.log if r.msg.get_type() == "HEARTBEAT"][-1]
    assert hb.system_status == M.MAV_STATE_CRITICAL
    sim2, link2 = _flying()
    t = sim2.t_s
    sim2.inject(Failure.make("ekf_variance", t))
    link2.run(2.0)
    texts = [x[2] for x in link2.texts(t)]
    assert texts[:2] == ["EKF variance", "EKF Failsafe: changed to LAND Mode"]
    assert sim2.truth.mode_name == "LAND"


def test_battery_drop_and_rate() -> None:
    sim, link = _flying()
    r0 = sim.battery.remaining_frac
    sim.inject(Failure.make("battery", sim.t_s, drop=40))
    link.run(0.1)
    assert r0 - sim.battery.remaining_frac == pytest.approx(0.40, abs=0.01)
    sim.inject(Failure.make("battery", sim.t_s, rate=2.0))
    r1 = sim.battery.remaining_frac
    link.run(5.0)
    assert r1 - sim.battery.remaining_frac == pytest.approx(0.10 + 5.0 * 28 / 3.6 / 3300,
                                                            abs=0.01)


def test_parachute_needs_chute_enabled() -> None:
    sim, link = _flying()
    t = sim.t_s
    link.command_long(M.MAV_CMD_DO_PARACHUTE, 2)
    link.run(0.2)
    assert [a.result for a in link.acks(t)] == [M.MAV_RESULT_FAILED]
    link.param_set("CHUTE_ENABLED", 1)
    link.param_set("CHUTE_ALT_MIN", 5)  # we hover at 10 m; the default minimum is 10 m
    t = sim.t_s
    link.command_long(M.MAV_CMD_DO_PARACHUTE, 2)
    link.run(10.0, until=lambda: sim.truth.on_ground)
    assert [a.result for a in link.acks(t)] == [M.MAV_RESULT_ACCEPTED]
    assert not sim.truth.armed and sim.truth.on_ground
    assert sim.truth.touchdown_speed_mps == pytest.approx(4.5, abs=0.3)


def test_px4_pilot_takeover_needs_manual_control() -> None:
    sim, link = _flying("px4")
    t = sim.t_s
    link.command_long(M.MAV_CMD_DO_SET_MODE, 1, 3)  # POSCTL without MANUAL_CONTROL
    link.run(0.2)
    assert [a.result for a in link.acks(t)] == [M.MAV_RESULT_ACCEPTED,
                                                M.MAV_RESULT_TEMPORARILY_REJECTED]
    assert [x[2] for x in link.texts(t)] == ["Switching to Position is currently not available\t"]
    t = sim.t_s
    for _ in range(10):
        link.send(link.mav.manual_control_encode(1, 0, 0, 500, 0, 0))
        link.run(0.1)
    link.command_long(M.MAV_CMD_DO_SET_MODE, 1, 3)
    for _ in range(10):
        link.send(link.mav.manual_control_encode(1, 0, 0, 500, 0, 0))
        link.run(0.1)
    assert [a.result for a in link.acks(t)] == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_ACCEPTED]
    assert sim.truth.mode_name == "POSCTL"


def _upload(link: DirectLink, items: list[tuple[int, int, float, float, float]]) -> list[object]:
    """MISSION_COUNT / MISSION_REQUEST(_INT) / MISSION_ITEM_INT handshake; returns replies
    (ArduPlane asks with MISSION_REQUEST, id 40, like the real one)."""
    link.send(link.mav.mission_count_encode(1, 1, len(items), 0))
    replies: list[object] = []
    for _ in range(len(items) + 1):
        got = [r.msg for r in link.run(0.05) if r.msg.get_type().startswith("MISSION_")
               and r.msg.get_type() != "MISSION_CURRENT"]
        replies.extend(got)
        for m in got:
            if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                cmd, frame, lat, lon, alt = items[m.seq]
                link.send(link.mav.mission_item_int_encode(
                    1, 1, m.seq, frame, cmd, 0, 1, 0, 0, 0, 0, int(lat * 1e7), int(lon * 1e7),
                    alt, 0))
    return replies


def test_mission_upload_download_and_auto_landing() -> None:
    sim, link = _flying()
    site = sim.frame.to_geodetic(30.0, -20.0, 0.0)
    wp = sim.frame.to_geodetic(30.0, 0.0, 0.0)
    home = sim.frame.to_geodetic(0.0, 0.0, 0.0)
    items = [(M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL, home[0], home[1], home[2]),
             (M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, wp[0], wp[1], 15.0),
             (M.MAV_CMD_NAV_LAND, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, site[0], site[1], 0.0)]
    replies = _upload(link, items)
    types = [m.get_type() for m in replies]
    assert types == ["MISSION_REQUEST_INT"] * 3 + ["MISSION_ACK"]
    assert replies[-1].type == M.MAV_MISSION_ACCEPTED
    link.send(link.mav.mission_request_list_encode(1, 1, 0))
    cnt = [r.msg for r in link.run(0.1) if r.msg.get_type() == "MISSION_COUNT"]
    assert [c.count for c in cnt] == [3]
    link.send(link.mav.mission_request_int_encode(1, 1, 2, 0))
    back = [r.msg for r in link.run(0.1) if r.msg.get_type() == "MISSION_ITEM_INT"][0]
    assert (back.command, back.x, back.y) == (M.MAV_CMD_NAV_LAND, int(site[0] * 1e7),
                                              int(site[1] * 1e7))
    t = sim.t_s
    link.command_long(M.MAV_CMD_DO_SET_MISSION_CURRENT, 1)
    link.command_long(M.MAV_CMD_DO_SET_MODE, 1, 3)
    link.run(0.2)
    assert [a.result for a in link.acks(t)] == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_ACCEPTED]
    link.run(90, until=lambda: not sim.truth.armed)
    tr = sim.truth
    assert not tr.armed and tr.on_ground
    assert math.dist(tr.pos_ned_m[:2], (30.0, -20.0)) < 1.0


def test_plane_glide_landing_by_mission_falls_short() -> None:
    sim = Simulator(SimConfig(vehicle="plane"))
    link = DirectLink(sim)
    link.hb_period_s = 1.0
    link.run(1.0)
    link.command_long(M.MAV_CMD_DO_SET_MODE, 1, 13)
    link.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    link.run(8.0)
    lat, lon, _ = sim.frame.to_geodetic(0.0, 0.0, 0.0)
    link.command_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, -1, 1, 0, 0,
                     int(lat * 1e7), int(lon * 1e7), 110)
    link.run(60.0)
    link.param_set("SIM_ENGINE_MUL", 0)
    link.param_set("SIM_ENGINE_FAIL", 4)
    link.param_set("THR_MAX", 0)
    p = sim.truth.pos_ned_m
    site_ne = (p[0] + 800.0, p[1])
    site = sim.frame.to_geodetic(site_ne[0], site_ne[1], 0.0)
    replies = _upload(link, [(M.MAV_CMD_NAV_WAYPOINT, 0, lat, lon, sim.frame.alt0),
                             (M.MAV_CMD_NAV_LAND, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, site[0],
                              site[1], 0.0)])
    assert replies[-1].type == M.MAV_MISSION_ACCEPTED
    t = sim.t_s
    link.command_long(M.MAV_CMD_DO_SET_MISSION_CURRENT, 1)
    link.command_long(M.MAV_CMD_DO_SET_MODE, 1, 10)
    link.run(0.2)
    assert [a.result for a in link.acks(t)] == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_ACCEPTED]
    h0 = sim.truth.alt_rel_m
    link.run(200, until=lambda: sim.truth.on_ground)
    tr = sim.truth
    assert tr.on_ground and tr.mode_name == "AUTO"
    short_m = math.dist(tr.pos_ned_m[:2], site_ne)
    # real ArduPlane: 800 m from 112 m landed 315.6 m short (BEHAVIOUR.md): the 8 deg slope
    # needs L/D 7 at the minimum airspeed; our glider (L/D ~6 there) also comes down short
    assert 50.0 < short_m < 450.0 and 90.0 < h0 < 130.0


def _px4_hover(alt_rel_m: float = 20.0) -> tuple[Simulator, DirectLink]:
    sim = Simulator(SimConfig(autopilot="px4"))
    link = DirectLink(sim)
    link.hb_period_s = 1.0
    link.run(1.5)
    link.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    link.command_long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan,
                      sim.frame.alt0 + alt_rel_m)
    return sim, link


def _px4_reposition(link: DirectLink, north_m: float, alt_rel_m: float) -> None:
    sim = link.sim
    lat, lon, _ = sim.frame.to_geodetic(north_m, 0.0, 0.0)
    link.command_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_INT, -1, 1, 0, math.nan,
                     int(lat * 1e7), int(lon * 1e7), sim.frame.alt0 + alt_rel_m)


def _assert_px4_lands_and_disarms(sim: Simulator, link: DirectLink) -> None:
    t = sim.t_s
    link.command_long(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
    link.run(90, until=lambda: not sim.truth.armed)
    tr = sim.truth
    assert not tr.armed and tr.on_ground and tr.landed
    texts = {x[2]: x[0] for x in link.texts(t)}
    assert "Landing detected\t" in texts and "Disarmed by landing\t" in texts
    # COM_DISARM_LAND 2 s after the land detector, as recorded ("Disarmed by landing")
    assert texts["Disarmed by landing\t"] - texts["Landing detected\t"] == pytest.approx(
        2.0, abs=0.05)


def test_px4_reposition_during_takeoff_then_land_disarms() -> None:
    sim, link = _px4_hover(20.0)
    link.run(40, until=lambda: sim.truth.alt_rel_m > 8.0)
    assert sim.truth.mode_name == "AUTO.TAKEOFF"
    _px4_reposition(link, 30.0, 15.0)  # before the takeoff altitude: Hold flies there
    link.run(25)
    tr = sim.truth
    assert tr.mode_name == "AUTO.LOITER"
    assert tr.pos_ned_m == pytest.approx((30.0, 0.0, -15.0), abs=0.3)
    _assert_px4_lands_and_disarms(sim, link)
    assert math.dist(sim.truth.pos_ned_m[:2], (30.0, 0.0)) < 0.5


def test_px4_land_during_takeoff_disarms() -> None:
    sim, link = _px4_hover(20.0)
    link.run(40, until=lambda: sim.truth.alt_rel_m > 5.0)
    assert sim.truth.mode_name == "AUTO.TAKEOFF"
    _assert_px4_lands_and_disarms(sim, link)


def test_px4_rc_mode_is_a_pilot_takeover_mid_reposition() -> None:
    sim, link = _px4_hover(20.0)
    link.run(40, until=lambda: sim.truth.mode_name == "AUTO.LOITER" and
             sim.truth.alt_rel_m > 19.5)
    _px4_reposition(link, 60.0, 20.0)
    link.run(9.0)
    t = sim.t_s
    n0, v0 = sim.truth.pos_ned_m[0], sim.truth.vel_ned_mps[0]
    assert v0 > 3.5
    sim.inject(parse_failure(f"rc_mode@{t:.2f}:mode=posctl"))
    link.run(12.0)
    # the pilot's GCS (255/190, the only GCS heartbeat) gets PX4's two DO_SET_MODE ACKs
    acks = [(a.command, a.result, a.target_system, a.target_component) for a in link.acks(t)]
    assert acks == [(M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED, 255, 190)] * 2
    assert link.texts(t) == []  # PX4 says nothing on an accepted mode change
    hbs = [r for r in link.log if r.t_s >= t and r.msg.get_type() == "HEARTBEAT"
           and r.msg.get_srcSystem() == 1]
    first = next(r for r in hbs if r.msg.custom_mode == 0x00030000)
    assert all(r.msg.custom_mode == 0x03040000 for r in hbs if r.t_s < first.t_s)
    assert all(r.msg.custom_mode == 0x00030000 for r in hbs if r.t_s >= first.t_s)
    # armed POSCTL: custom + stabilize + manual input + armed (recorded 0xd1), still ACTIVE
    assert (first.msg.base_mode, first.msg.system_status) == (0xD1, M.MAV_STATE_ACTIVE)
    assert t + 0.6 <= first.t_s <= t + 1.7  # switched 0.6 s on; HEARTBEAT at 1 Hz
    cm = [r.msg for r in link.log if r.t_s > t + 0.7 and r.msg.get_type() == "CURRENT_MODE"]
    assert cm and all((c.custom_mode, c.intended_custom_mode) == (0x30000, 0x30000) for c in cm)
    # brakes (recorded: 7.3 m from 4.6 m/s) and holds position and height, no sink
    tr = sim.truth
    assert sim.truth.mode_name == "POSCTL"
    assert 3.0 < tr.pos_ned_m[0] - n0 < 9.0
    assert math.hypot(*tr.vel_ned_mps[:2]) < 0.2
    p1 = tr.pos_ned_m
    link.run(10.0)
    assert math.dist(sim.truth.pos_ned_m, p1) < 0.3
    assert sim.truth.alt_rel_m == pytest.approx(20.0, abs=0.3)


def test_px4_rc_mode_names_and_position_check() -> None:
    sim, link = _px4_hover(15.0)
    link.run(40, until=lambda: sim.truth.alt_rel_m > 14.5 and
             sim.truth.mode_name == "AUTO.LOITER")
    # ArduPilot-style name: LAND -> AUTO.LAND, then the usual landing and disarm
    t = sim.t_s
    sim.inject(Failure.make("rc_mode", t, mode="LAND"))
    link.run(1.5)
    assert sim.truth.mode_name == "AUTO.LAND"
    assert [a.result for a in link.acks(t)] == [M.MAV_RESULT_ACCEPTED] * 2
    # without a position estimate Position mode is refused, as PX4 refuses the pilot's switch
    sim2, link2 = _px4_hover(15.0)
    link2.run(40, until=lambda: sim2.truth.alt_rel_m > 14.5 and
              sim2.truth.mode_name == "AUTO.LOITER")
    t = sim2.t_s
    sim2.inject(Failure.make("ekf_variance", t))  # position estimate unusable
    sim2.inject(Failure.make("rc_mode", t, mode="LOITER"))
    link2.run(0.3)
    assert [a.result for a in link2.acks(t)] == [M.MAV_RESULT_ACCEPTED,
                                                 M.MAV_RESULT_TEMPORARILY_REJECTED]
    assert [x[2] for x in link2.texts(t)][:1] == [
        "Switching to Position is currently not available\t"]
    assert sim2.truth.mode_name != "POSCTL"  # (PX4's own position failsafe lands it)
