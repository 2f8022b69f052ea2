"""Each injected failure's telemetry signature (message, field, text, timing) is compared
with the matching real recording in ../shared/data/sitl: the expected texts and delays are
decoded from the .tlog in the test, then the same injection is made on the simulator over
MAVLink (the SITL's own SIM_* parameters, INJECT_FAILURE, a silent GCS, RC override...)."""

from __future__ import annotations

import math
import re
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import all as M

from sitl.harness import DirectLink, Received
from sitl.sim import SimConfig, Simulator

sys.path.insert(0, str(Path(__file__).parent))
from sitl_recordings import (  # noqa: E402
    Rec,
    first,
    load,
    mode_change,
    param_set_time,
    param_sets,
    text_time,
    texts_after,
)

TOL_S = 0.6  # timing tolerance (recordings are 1x wall-clock, streams sampled at 2-10 Hz)


def _sim_first(log: list[Received], after_s: float, pred) -> Received:
    for r in log:
        if r.t_s >= after_s and pred(r.msg):
            return r
    raise AssertionError("simulator never sent the expected message")


def _sim_text(log: list[Received], after_s: float, prefix: str) -> Received:
    return _sim_first(log, after_s, lambda m: m.get_type() == "STATUSTEXT" and
                      m.text.startswith(prefix))


def _ardu_hover(alt_m: float, north_m: float, params: list[tuple[str, float]] = ()
                ) -> tuple[Simulator, DirectLink]:
    sim = Simulator(SimConfig())
    link = DirectLink(sim)
    link.hb_period_s = 1.0
    link.run(1.0)
    link.send(link.mav.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_ALL, 2, 1))
    for name, hz in (("ATTITUDE", 10), ("GLOBAL_POSITION_INT", 10), ("VFR_HUD", 5),
                     ("SERVO_OUTPUT_RAW", 5), ("GPS_RAW_INT", 5)):
        link.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL,
                          getattr(M, f"MAVLINK_MSG_ID_{name}"), 1e6 / hz)
    for name, value in params:
        link.param_set(name, value)
    link.guided_takeoff(alt_m)
    link.reposition(north_m, 0.0, alt_m)
    link.run(40, until=lambda: math.dist(sim.truth.pos_ned_m[:2], (north_m, 0.0)) < 0.2)
    link.run(3.0)
    return sim, link


def _mode_at(log: list[Received], after_s: float, custom_mode: int) -> Received:
    return _sim_first(log, after_s, lambda m: m.get_type() == "HEARTBEAT" and
                      m.custom_mode == custom_mode)


def test_thrust_loss_signature(sitl_data: Path) -> None:
    rec = load(sitl_data / "thrust_loss.tlog")
    t_fail = param_set_time(rec, "SIM_ENGINE_FAIL")
    idx = int(next(v for _, n, v in param_sets(rec) if n == "SIM_ENGINE_FAIL")).bit_length()
    mul = next(v for _, n, v in param_sets(rec) if n == "SIM_ENGINE_MUL")
    real_text = text_time(rec, t_fail, "Potential Thrust Loss")
    servo = f"servo{idx}_raw"
    real_sat = first(rec, t_fail, lambda r: r.type == "SERVO_OUTPUT_RAW" and
                     getattr(r.msg, servo) >= 1900).t_s - t_fail
    real_thr = first(rec, t_fail, lambda r: r.type == "VFR_HUD" and r.msg.throttle >= 99).t_s
    real_hit = text_time(rec, t_fail, "SIM Hit ground")

    sim, link = _ardu_hover(30.0, 40.0)
    link.param_set("SIM_ENGINE_MUL", mul)
    link.param_set("SIM_ENGINE_FAIL", 1 << (idx - 1))
    t0 = sim.t_s
    link.run(12.0)
    log = link.log
    txt = _sim_text(log, t0, "Potential Thrust Loss")
    assert txt.msg.text == real_text.msg.text  # "Potential Thrust Loss (2)"
    assert txt.msg.severity == real_text.msg.severity == M.MAV_SEVERITY_EMERGENCY
    assert abs((txt.t_s - t0) - (real_text.t_s - t_fail)) < TOL_S
    sat = _sim_first(log, t0, lambda m: m.get_type() == "SERVO_OUTPUT_RAW" and
                     getattr(m, servo) >= 1900).t_s - t0
    assert sat < 1.0 and real_sat < 1.0
    thr = _sim_first(log, t0, lambda m: m.get_type() == "VFR_HUD" and m.throttle >= 99).t_s
    assert abs((thr - t0) - (real_thr - t_fail)) < TOL_S
    hit = _sim_text(log, t0, "SIM Hit ground")
    assert abs((hit.t_s - t0) - (real_hit.t_s - t_fail)) < 1.5
    v_real = float(re.findall(r"[\d.]+", real_hit.msg.text)[0])
    v_sim = float(re.findall(r"[\d.]+", hit.msg.text)[0])
    assert abs(v_sim - v_real) < 2.0
    # no mode change, no disarm, like the real one
    assert sim.truth.mode_name == "GUIDED" and sim.truth.armed


def _ne_m(lat0: float, lon0: float, lat: float, lon: float) -> tuple[float, float]:
    return ((lat - lat0) * 111_320.0,
            (lon - lon0) * 111_320.0 * math.cos(math.radians(lat0)))


def test_thrust_loss_trajectory(sitl_data: Path) -> None:
    """After the motor failure the real quad (holding a point in GUIDED) spins, stays tilted
    toward the weak motor and loops away while it sinks: the simulated one must come down
    at the same heights over time, as far off, spinning as fast (all read from SIMSTATE)."""
    rec = load(sitl_data / "thrust_loss.tlog")
    t_fail = param_set_time(rec, "SIM_ENGINE_FAIL")
    t_hit = text_time(rec, t_fail, "SIM Hit ground").t_s
    ss = [r for r in rec if r.type == "SIMSTATE" and t_fail - 0.6 <= r.t_s <= t_hit]
    gp = [r for r in rec if r.type == "GLOBAL_POSITION_INT" and t_fail <= r.t_s <= t_hit]
    la0, lo0 = ss[0].msg.lat * 1e-7, ss[0].msg.lng * 1e-7
    real_off = [math.hypot(*_ne_m(la0, lo0, r.msg.lat * 1e-7, r.msg.lng * 1e-7)) for r in ss]
    yaw = [r.msg.yaw for r in ss if r.t_s > t_fail + 0.5]
    spin = sum((b - a + math.pi) % (2 * math.pi) - math.pi
               for a, b in zip(yaw, yaw[1:], strict=False))
    real_spin = spin / (ss[-1].t_s - next(r.t_s for r in ss if r.t_s > t_fail + 0.5))

    def real_alt(dt: float) -> float:
        return min(gp, key=lambda r: abs(r.t_s - t_fail - dt)).msg.relative_alt / 1000.0

    sim, link = _ardu_hover(30.0, 40.0)
    mul = next(v for _, n, v in param_sets(rec) if n == "SIM_ENGINE_MUL")
    fail = next(v for _, n, v in param_sets(rec) if n == "SIM_ENGINE_FAIL")
    p0 = tuple(sim.truth.pos_ned_m[:2])
    link.param_set("SIM_ENGINE_MUL", mul)
    link.param_set("SIM_ENGINE_FAIL", fail)
    t0 = sim.t_s
    alts: dict[int, float] = {}
    off_max = 0.0
    yaw_sim: list[tuple[float, float]] = []
    while not sim.copter.s.on_ground and sim.t_s - t0 < 15.0:
        link.run(0.1)
        dt = sim.t_s - t0
        off_max = max(off_max, math.dist(sim.truth.pos_ned_m[:2], p0))
        if abs(dt - round(dt)) < 0.05:
            alts[round(dt)] = sim.truth.alt_rel_m
        if dt > 0.5:
            yaw_sim.append((dt, sim.copter.s.yaw_rad))
    t_sim_hit = sim.t_s - t0
    off_hit = math.dist(sim.truth.pos_ned_m[:2], p0)
    assert abs(t_sim_hit - (t_hit - t_fail)) < 0.6
    for k in range(1, 7):
        assert abs(alts[k] - real_alt(k)) < 1.5, (k, alts[k], real_alt(k))
    assert 0.7 * max(real_off) <= off_max <= 1.3 * max(real_off)
    assert 0.7 * real_off[-1] <= off_hit <= 1.3 * real_off[-1]
    s_spin = sum((b[1] - a[1] + math.pi) % (2 * math.pi) - math.pi
                 for a, b in zip(yaw_sim, yaw_sim[1:], strict=False)) / (
        yaw_sim[-1][0] - yaw_sim[0][0])
    assert s_spin * real_spin > 0 and 0.75 < s_spin / real_spin < 1.25


def test_battery_failsafe_signature(sitl_data: Path) -> None:
    rec = load(sitl_data / "battery_failsafe.tlog")
    sets = param_sets(rec)
    setup = [(n, v) for _, n, v in sets if n.startswith("BATT_")]
    steps = [(t, v) for t, n, v in sets if n == "SIM_BATT_VOLTAGE"]
    real_low = text_time(rec, steps[0][0], "Battery 1 is low")
    real_fs = text_time(rec, steps[0][0], "Battery Failsafe")
    real_rtl = mode_change(rec, steps[0][0], 6)
    real_crit = text_time(rec, steps[1][0], "Battery 1 is critical")
    real_land = mode_change(rec, steps[1][0], 9)

    sim, link = _ardu_hover(30.0, 80.0, setup)
    t_low = sim.t_s
    link.param_set("SIM_BATT_VOLTAGE", steps[0][1])
    link.run(real_rtl.t_s - steps[0][0] + 2.0)
    log = link.log
    low = _sim_text(log, t_low, "Battery 1 is low")
    # same text up to the mAh figure; mAh within 25 % (our current model is not SITL's)
    pat = r"Battery 1 is low ([\d.]+)V used (\d+) mAh"
    (v_r, mah_r), (v_s, mah_s) = (re.match(pat, real_low.msg.text).groups(),
                                  re.match(pat, low.msg.text).groups())
    assert v_s == v_r
    assert abs(int(mah_s) - int(mah_r)) < 0.25 * int(mah_r)
    assert low.msg.severity == real_low.msg.severity
    assert abs((low.t_s - t_low) - (real_low.t_s - steps[0][0])) < TOL_S
    fs = _sim_text(log, t_low, "Battery Failsafe")
    assert fs.msg.text == real_fs.msg.text and abs(fs.t_s - low.t_s) < 0.1
    rtl = _mode_at(log, t_low, 6)
    assert abs((rtl.t_s - t_low) - (real_rtl.t_s - steps[0][0])) < 1.1  # 1 Hz heartbeat
    assert rtl.msg.system_status == real_rtl.msg.system_status == M.MAV_STATE_CRITICAL
    bs = _sim_first(log, t_low, lambda m: m.get_type() == "BATTERY_STATUS" and
                    m.charge_state == M.MAV_BATTERY_CHARGE_STATE_LOW)
    assert bs.t_s - low.t_s < 0.6
    # critical step, delay taken from the file
    link.run(steps[1][0] - steps[0][0] - (sim.t_s - t_low))
    t_crit = sim.t_s
    link.param_set("SIM_BATT_VOLTAGE", steps[1][1])
    link.run(real_land.t_s - steps[1][0] + 2.0)
    crit = _sim_text(link.log, t_crit, "Battery 1 is critical")
    assert crit.msg.text.split(" used")[0] == real_crit.msg.text.split(" used")[0]
    assert abs((crit.t_s - t_crit) - (real_crit.t_s - steps[1][0])) < TOL_S
    land = _mode_at(link.log, t_crit, 9)
    assert abs((land.t_s - t_crit) - (real_land.t_s - steps[1][0])) < 1.1


def test_gps_loss_signature(sitl_data: Path) -> None:
    rec = load(sitl_data / "gps_loss.tlog")
    t_fail = param_set_time(rec, "SIM_GPS1_ENABLE", 0)
    real_fix = first(rec, t_fail, lambda r: r.type == "GPS_RAW_INT" and r.msg.fix_type <= 1)
    real_ekf = first(rec, t_fail, lambda r: r.type == "EKF_STATUS_REPORT" and
                     r.msg.flags != 0x33F)
    real_var = text_time(rec, t_fail, "EKF variance")
    real_fs = text_time(rec, t_fail, "EKF Failsafe")
    real_land = mode_change(rec, t_fail, 9)

    sim, link = _ardu_hover(30.0, 30.0)
    link.param_set("SIM_GPS1_ENABLE", 0)
    t0 = sim.t_s
    link.run(real_land.t_s - t_fail + 2.0)
    log = link.log
    fix = _sim_first(log, t0, lambda m: m.get_type() == "GPS_RAW_INT" and m.fix_type <= 1)
    assert fix.msg.fix_type == real_fix.msg.fix_type
    assert fix.msg.satellites_visible == real_fix.msg.satellites_visible
    assert abs((fix.t_s - t0) - (real_fix.t_s - t_fail)) < TOL_S
    ekf = _sim_first(log, t0, lambda m: m.get_type() == "EKF_STATUS_REPORT" and m.flags != 0x33F)
    assert ekf.msg.flags == real_ekf.msg.flags
    assert abs((ekf.t_s - t0) - (real_ekf.t_s - t_fail)) < TOL_S
    for real in (real_var, real_fs):
        s = _sim_text(log, t0, real.msg.text)
        assert s.msg.text == real.msg.text and s.msg.severity == real.msg.severity
        assert abs((s.t_s - t0) - (real.t_s - t_fail)) < TOL_S
    land = _mode_at(log, t0, 9)
    assert land.msg.system_status == real_land.msg.system_status
    # the companion cannot take over: GUIDED refused with the firmware's text
    t1 = sim.t_s
    link.command_long(M.MAV_CMD_DO_SET_MODE, 1, 4)
    link.run(0.3)
    assert [a.result for a in link.acks(t1)] == [M.MAV_RESULT_FAILED]
    assert any(t == "Mode change to GUIDED failed: requires position" for _, _, t in
               link.texts(t1))
    link.run(90, until=lambda: not sim.truth.armed)
    assert not sim.truth.armed and sim.truth.on_ground


def test_gcs_loss_signature(sitl_data: Path) -> None:
    rec = load(sitl_data / "gcs_loss.tlog")
    gcs_hb = [r.t_s for r in rec if r.type == "HEARTBEAT" and r.src == 255]
    gap_i = max(range(len(gcs_hb) - 1), key=lambda i: gcs_hb[i + 1] - gcs_hb[i])
    t_last, t_resume = gcs_hb[gap_i], gcs_hb[gap_i + 1]
    real_fs = text_time(rec, t_last, "GCS Failsafe")
    real_rtl = mode_change(rec, t_last, 6)
    real_clr = text_time(rec, t_resume, "GCS Failsafe Cleared")

    sim, link = _ardu_hover(30.0, 50.0, [("FS_GCS_ENABLE", 1.0)])
    link.heartbeat()
    link.hb_period_s = None  # the GCS goes silent
    t0 = sim.t_s
    link.run(t_resume - t_last)
    fs = _sim_text(link.log, t0, "GCS Failsafe")
    assert fs.msg.text == real_fs.msg.text and fs.msg.severity == real_fs.msg.severity
    assert abs((fs.t_s - t0) - (real_fs.t_s - t_last)) < TOL_S
    rtl = _mode_at(link.log, t0, 6)
    assert rtl.msg.system_status == real_rtl.msg.system_status
    t1 = sim.t_s
    link.hb_period_s = 1.0
    link.run(2.0)
    clr = _sim_text(link.log, t1, "GCS Failsafe Cleared")
    assert abs((clr.t_s - t1) - (real_clr.t_s - t_resume)) < TOL_S
    assert sim.truth.mode_name == "RTL"  # no mode change on recovery


def test_pilot_override_signature(sitl_data: Path) -> None:
    rec = load(sitl_data / "pilot_override.tlog")
    ov = [r for r in rec if r.type == "RC_CHANNELS_OVERRIDE"]
    first_ov = ov[0]
    real_loiter = mode_change(rec, first_ov.t_s, 5)
    sim, link = _ardu_hover(30.0, 10.0)
    t0 = sim.t_s
    m = first_ov.msg
    link.send(link.mav.rc_channels_override_encode(1, 1, m.chan1_raw, m.chan2_raw, m.chan3_raw,
                                                   m.chan4_raw, m.chan5_raw, 0, 0, 0))
    link.run(2.0)
    lo = _mode_at(link.log, t0, 5)
    assert lo.t_s - t0 <= (real_loiter.t_s - first_ov.t_s) + 1.0
    assert not [t for t in link.texts(t0) if "LOITER" in t[2]]  # no text with the switch


def _px4_hover(sim: Simulator, link: DirectLink, north_m: float, rec: list[Rec]) -> None:
    link.run(1.5)
    for r in rec:  # the same SET_MESSAGE_INTERVAL requests as the recording
        if r.type == "COMMAND_LONG" and r.msg.command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            link.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, r.msg.param1, r.msg.param2)
    link.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    link.command_long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan,
                      sim.frame.alt0 + 20.0)
    link.run(40, until=lambda: sim.truth.mode_name == "AUTO.LOITER" and sim.truth.alt_rel_m > 19)
    lat, lon, alt = sim.frame.to_geodetic(north_m, 0.0, -20.0)
    link.command_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL, -1, 1, 0, math.nan,
                     int(lat * 1e7), int(lon * 1e7), alt)
    link.run(40, until=lambda: math.dist(sim.truth.pos_ned_m[:2], (north_m, 0.0)) < 0.5)
    link.run(5.0)


def test_px4_battery_failure_signature(sitl_data: Path) -> None:
    rec = load(sitl_data / "px4" / "px4_battery_failure.tlog")
    inj = first(rec, 0, lambda r: r.type == "COMMAND_LONG" and
                r.msg.command == M.MAV_CMD_INJECT_FAILURE, vehicle=False)
    real_land = mode_change(rec, inj.t_s, 0x06040000)
    real_texts = texts_after(rec, inj.t_s, real_land.t_s)
    real_cs = {}
    for r in rec:
        if r.t_s > inj.t_s and r.type == "BATTERY_STATUS" and r.msg.charge_state not in real_cs:
            real_cs[r.msg.charge_state] = r.t_s - inj.t_s

    sim = Simulator(SimConfig(autopilot="px4"))
    link = DirectLink(sim, sysid=245)
    link.hb_period_s = 1.0
    _px4_hover(sim, link, 40.0, rec)
    t0 = sim.t_s
    link.command_long(M.MAV_CMD_INJECT_FAILURE, inj.msg.param1, inj.msg.param2, inj.msg.param3)
    link.run(real_land.t_s - inj.t_s + 1.0)
    assert [a.result for a in link.acks(t0)] == [M.MAV_RESULT_ACCEPTED]
    sim_texts = link.texts(t0)
    for t_r, sev_r, text_r in real_texts:
        match = [x for x in sim_texts if x[2] == text_r and x[1] == sev_r and
                 abs((x[0] - t0) - (t_r - inj.t_s)) < TOL_S]
        assert match, f"missing {text_r!r} (sev {sev_r}) at +{t_r - inj.t_s:.2f} s"
    land = _mode_at(link.log, t0, 0x06040000)
    assert abs((land.t_s - t0) - (real_land.t_s - inj.t_s)) < 1.1
    sim_cs = {}
    for r in link.log:
        if r.t_s > t0 and r.msg.get_type() == "BATTERY_STATUS" and \
                r.msg.charge_state not in sim_cs:
            sim_cs[r.msg.charge_state] = r.t_s - t0
    for state, dt in real_cs.items():
        if state == M.MAV_BATTERY_CHARGE_STATE_OK:
            continue
        assert abs(sim_cs[state] - dt) < 1.1, (state, sim_cs.get(state), dt)  # 0.5 Hz stream
    link.run(60, until=lambda: not sim.truth.armed)
    assert not sim.truth.armed and sim.truth.landed
    assert "Disarmed by landing\t" in [t[2] for t in link.texts(t0)]  # PX4 text, tab and all
    assert math.dist(sim.truth.pos_ned_m[:2], (40.0, 0.0)) < 1.0  # landed in place


def test_px4_offboard_loss_signature(sitl_data: Path) -> None:
    rec = load(sitl_data / "px4" / "px4_offboard.tlog")
    sps = [r for r in rec if r.type == "SET_POSITION_TARGET_GLOBAL_INT"]
    t_stop = sps[-1].t_s
    real_fs = text_time(rec, t_stop, "Failsafe activated")
    real_pos = mode_change(rec, t_stop, 0x00030000)
    sim = Simulator(SimConfig(autopilot="px4"))
    link = DirectLink(sim, sysid=245)
    link.hb_period_s = 1.0
    _px4_hover(sim, link, 0.0, rec)
    m = sps[0].msg
    lat, lon, _ = sim.frame.to_geodetic(0.0, 30.0, 0.0)

    def sp() -> None:
        link.send(link.mav.set_position_target_global_int_encode(
            0, 1, 1, m.coordinate_frame, m.type_mask, int(lat * 1e7), int(lon * 1e7), m.alt,
            0, 0, 0, 0, 0, 0, 0, 0))
    p0 = sim.truth.pos_ned_m
    for _ in range(20):  # ignored in Hold
        sp()
        link.run(0.1)
    assert math.dist(sim.truth.pos_ned_m, p0) < 0.3
    t_mode = sim.t_s
    link.command_long(M.MAV_CMD_DO_SET_MODE, 1, 6)
    for _ in range(100):
        sp()
        link.run(0.1)
    assert [a.result for a in link.acks(t_mode) if a.command == M.MAV_CMD_DO_SET_MODE] == [
        M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_ACCEPTED]
    assert math.dist(sim.truth.pos_ned_m[:2], (0.0, 30.0)) < 1.0
    assert abs(sim.truth.alt_rel_m - m.alt) < 0.6  # relative-altitude frame honoured
    t0 = sim.t_s
    link.run(4.0)
    fs = _sim_text(link.log, t0, "Failsafe activated")
    assert fs.msg.severity == real_fs.msg.severity
    assert abs((fs.t_s - t0) - (real_fs.t_s - t_stop)) < TOL_S
    pos = _mode_at(link.log, t0, 0x00030000)
    assert abs((pos.t_s - t0) - (real_pos.t_s - t_stop)) < 1.1
    assert pos.msg.system_status == real_pos.msg.system_status == M.MAV_STATE_CRITICAL


@pytest.mark.parametrize("recording", ["px4_nominal.tlog"])
def test_px4_default_rates_and_modes(sitl_data: Path, recording: str) -> None:
    rec = load(sitl_data / "px4" / recording)
    hb = first(rec, 0, lambda r: r.type == "HEARTBEAT")
    sim = Simulator(SimConfig(autopilot="px4"))
    link = DirectLink(sim, sysid=245)
    got = link.run(10.0)
    counts: dict[str, int] = {}
    for r in got:
        counts[r.msg.get_type()] = counts.get(r.msg.get_type(), 0) + 1
    assert 990 <= counts["ATTITUDE"] <= 1001
    assert 495 <= counts["GLOBAL_POSITION_INT"] <= 501
    assert 9 <= counts["HEARTBEAT"] <= 11
    h = [r.msg for r in got if r.msg.get_type() == "HEARTBEAT"][-1]
    assert (h.type, h.autopilot, h.base_mode, h.custom_mode, h.system_status) == (
        hb.msg.type, hb.msg.autopilot, hb.msg.base_mode, hb.msg.custom_mode, hb.msg.system_status)


def test_plane_engine_out_signature(sitl_data: Path) -> None:
    rec = load(sitl_data / "plane_engine_out.tlog")
    t_fail = param_set_time(rec, "SIM_ENGINE_FAIL")
    mask = int(next(v for _, n, v in param_sets(rec) if n == "SIM_ENGINE_FAIL"))
    mul = next(v for _, n, v in param_sets(rec) if n == "SIM_ENGINE_MUL")
    guided = mode_change(rec, 0, 15)
    real_sink = first(rec, t_fail, lambda r: r.type == "VFR_HUD" and r.msg.climb < -1).t_s
    real_thr = first(rec, t_fail, lambda r: r.type == "VFR_HUD" and r.msg.throttle > 90).t_s
    real_slow = first(rec, t_fail, lambda r: r.type == "VFR_HUD" and r.msg.airspeed < 18).t_s
    real_hit = text_time(rec, t_fail, "SIM Hit ground")
    real_texts = texts_after(rec, t_fail, real_hit.t_s)
    repo = first(rec, 0, lambda r: r.type == "COMMAND_INT" and
                 r.msg.command == M.MAV_CMD_DO_REPOSITION, vehicle=False)

    sim = Simulator(SimConfig(vehicle="plane"))
    link = DirectLink(sim)
    link.hb_period_s = 1.0
    link.run(1.0)
    link.send(link.mav.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_ALL, 5, 1))
    link.command_long(M.MAV_CMD_DO_SET_MODE, 1, 13)
    link.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    link.run(8.0)
    t_rep = sim.t_s
    m = repo.msg
    link.command_int(M.MAV_CMD_DO_REPOSITION, m.frame, m.param1, m.param2, m.param3, m.param4,
                     m.x, m.y, m.z)
    link.run(40.0)
    assert _mode_at(link.log, t_rep, guided.msg.custom_mode).msg.custom_mode == 15
    assert abs(sim.truth.alt_rel_m - m.z) < 2.0
    t_nl = sim.t_s
    link.command_long(M.MAV_CMD_NAV_LAND)
    link.run(0.2)
    assert [a.result for a in link.acks(t_nl)] == [M.MAV_RESULT_UNSUPPORTED]  # no NAV_LAND in Plane
    link.param_set("SIM_ENGINE_MUL", mul)
    link.param_set("SIM_ENGINE_FAIL", mask)
    t0 = sim.t_s
    link.run(real_hit.t_s - t_fail + 10.0)
    log = link.log
    sink = _sim_first(log, t0, lambda x: x.get_type() == "VFR_HUD" and x.climb < -1).t_s
    assert abs((sink - t0) - (real_sink - t_fail)) < 1.0
    thr = _sim_first(log, t0, lambda x: x.get_type() == "VFR_HUD" and x.throttle > 90).t_s
    assert abs((thr - t0) - (real_thr - t_fail)) < 1.5
    slow = _sim_first(log, t0, lambda x: x.get_type() == "VFR_HUD" and x.airspeed < 18).t_s
    assert abs((slow - t0) - (real_slow - t_fail)) < 2.5
    hit = _sim_text(log, t0, "SIM Hit ground")
    assert abs((hit.t_s - t0) - (real_hit.t_s - t_fail)) < 0.15 * (real_hit.t_s - t_fail)
    # ArduPlane says nothing and changes nothing: the only text is the simulator's own
    assert [x[2] for x in real_texts] == [real_hit.msg.text]
    assert [x[2] for x in link.texts(t0)] == [hit.msg.text]
    assert sim.truth.mode_name == "GUIDED" and sim.truth.armed


def test_px4_companion_takeover(sitl_data: Path) -> None:
    rec = load(sitl_data / "px4" / "px4_companion_takeover.tlog")
    inj = first(rec, 0, lambda r: r.type == "COMMAND_LONG" and
                r.msg.command == M.MAV_CMD_INJECT_FAILURE, vehicle=False)
    comp = [r for r in rec if r.src == 245 and r.msg.get_srcComponent() == 191 and
            r.type in ("COMMAND_INT", "COMMAND_LONG")]
    fs_land = mode_change(rec, inj.t_s, 0x06040000)
    back = mode_change(rec, comp[1].t_s, 0x03040000)
    sim = Simulator(SimConfig(autopilot="px4"))
    gcs = DirectLink(sim, sysid=245, compid=190)
    gcs.hb_period_s = 1.0
    _px4_hover(sim, gcs, 40.0, rec)
    companion = DirectLink(sim, sysid=245, compid=191)
    companion.log = gcs.log  # one radio, one log
    companion.keep = False
    t0 = sim.t_s
    gcs.command_long(M.MAV_CMD_INJECT_FAILURE, inj.msg.param1, inj.msg.param2, inj.msg.param3)
    gcs.run(60, until=lambda: any(t[2].startswith("Failsafe activated") for t in gcs.texts(t0)))
    site = sim.frame.to_geodetic(40.0, 25.0, -20.0)

    def reposition() -> float:
        t = sim.t_s
        companion.command_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL, -1, 1, 0, math.nan,
                              int(site[0] * 1e7), int(site[1] * 1e7), site[2])
        gcs.run(0.1)
        acks = [a for a in gcs.acks(t) if a.command == M.MAV_CMD_DO_REPOSITION]
        assert [(a.result, a.target_system, a.target_component) for a in acks] == [
            (M.MAV_RESULT_ACCEPTED, 245, 191)]
        return t

    reposition()
    gcs.run(20, until=lambda: sim.truth.mode_name == "AUTO.LAND")
    land_at = sim.t_s - t0
    assert abs(land_at - (fs_land.t_s - inj.t_s)) < 1.1  # PX4 still imposes its Land
    assert sim.truth.pos_ned_m[1] > 10.0  # flew east through the announced Hold
    gcs.run(comp[1].t_s - fs_land.t_s)
    t2 = reposition()
    gcs.run(3.0)
    lo = _mode_at(gcs.log, t2, 0x03040000)
    assert abs((lo.t_s - t2) - (back.t_s - comp[1].t_s)) < 1.1  # 1 Hz heartbeat
    assert lo.msg.system_status == back.msg.system_status == M.MAV_STATE_ACTIVE
    gcs.run(30, until=lambda: math.dist(sim.truth.pos_ned_m[:2], (40.0, 25.0)) < 1.5)
    companion.command_long(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
    gcs.run(60, until=lambda: not sim.truth.armed)
    tr = sim.truth
    assert not tr.armed and math.dist(tr.pos_ned_m[:2], (40.0, 25.0)) < 1.5


def test_ardupilot_companion_takeover(sitl_data: Path) -> None:
    rec = load(sitl_data / "companion_takeover.tlog")
    sets = param_sets(rec)
    setup = [(n, v) for _, n, v in sets if n.startswith("BATT_")]
    volt = next(v for _, n, v in sets if n == "SIM_BATT_VOLTAGE")
    comp = [r for r in rec if r.src == 255 and r.msg.get_srcComponent() == 191 and
            r.type in ("COMMAND_INT", "COMMAND_LONG")]
    sim, gcs = _ardu_hover(30.0, 80.0, setup)
    companion = DirectLink(sim, sysid=255, compid=191)
    companion.log = gcs.log
    companion.keep = False
    gcs.param_set("SIM_BATT_VOLTAGE", volt)
    gcs.run(20, until=lambda: sim.truth.mode_name == "RTL")
    t = sim.t_s
    for r in comp[:2]:  # the recorded DO_SET_MODE GUIDED then DO_REPOSITION, verbatim
        m = r.msg
        if r.type == "COMMAND_LONG":
            companion.command_long(m.command, m.param1, m.param2, m.param3, m.param4, m.param5,
                                   m.param6, m.param7)
        else:
            companion.command_int(m.command, m.frame, m.param1, m.param2, m.param3, m.param4,
                                  m.x, m.y, m.z)
        gcs.run(0.1)
    acks = [(a.command, a.result, a.target_component) for a in gcs.acks(t)]
    assert acks == [(M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED, 191),
                    (M.MAV_CMD_DO_REPOSITION, M.MAV_RESULT_ACCEPTED, 191)]
    n, e, _ = sim.frame.to_ned(comp[1].msg.x / 1e7, comp[1].msg.y / 1e7, 0.0)
    gcs.run(30, until=lambda: math.dist(sim.truth.pos_ned_m[:2], (n, e)) < 0.3)
    assert sim.truth.mode_name == "GUIDED"  # the low failsafe does not re-assert RTL
    companion.command_long(M.MAV_CMD_DO_SET_MODE, 1, 9)
    gcs.run(90, until=lambda: not sim.truth.armed)
    assert math.dist(sim.truth.pos_ned_m[:2], (n, e)) < 0.3
