"""flight.state against every real recording, checked against the README timelines (read at
test time), plus mode tables, time mapping and NaN guards."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import pytest

from flight.link import mavlink
from flight.state import (
    StateTracker,
    TimeMapper,
    ardupilot_custom_mode,
    normalise_mode,
    px4_custom_mode,
    tlog_messages,
)
from flight.telemetry import Autopilot, BatteryChargeState, FlightMode, LandedState
from flight.tlog import iter_tlog

ARDU_FILES = ["nominal", "battery_failsafe", "thrust_loss", "gps_loss", "pilot_override",
              "companion_takeover", "gcs_loss", "plane_engine_out"]
PX4_FILES = ["px4_nominal", "px4_battery_failure", "px4_offboard", "px4_pilot_override",
             "px4_companion_takeover"]


def _path(sitl_data: Path, name: str) -> Path:
    return sitl_data / ("px4" if name.startswith("px4_") else "") / f"{name}.tlog"


def _readme_timeline(sitl_data: Path, name: str) -> list[tuple[float, str, str]]:
    """(t, kind, text) lines of the ``## name.tlog`` section's Timeline block."""
    readme = (sitl_data / "px4" / "README.md" if name.startswith("px4_")
              else sitl_data / "README.md").read_text()
    sec = readme.split(f"## {name}.tlog", 1)[1].split("\n## ", 1)[0]
    block = sec.split("**Timeline**", 1)[1].split("```", 2)[1]
    out = []
    for line in block.splitlines():
        m = re.match(r"\s+(\d+\.\d+)\s+(\w+)\s+(.*)$", line)
        if m:
            out.append((float(m.group(1)), m.group(2), m.group(3)))
    return out


def _expected(sitl_data: Path, name: str) -> dict[str, list[tuple[float, Any]]]:
    exp: dict[str, list[tuple[float, Any]]] = {"mode": [], "charge": [], "text": [], "arm": [],
                                               "landed": []}
    for t, kind, text in _readme_timeline(sitl_data, name):
        if kind == "mode":
            m = re.search(r"custom_mode \S+ -> \S+ \((\w+)\)", text) or re.search(
                r"custom_mode \S+ \((\w+)\)", text) or re.search(r"sub \d+ = ([\w.]+)\)", text)
            assert m, text
            exp["mode"].append((t, m.group(1)))
        elif kind == "battery":
            m = re.search(r"charge_state (?:MAV_BATTERY_CHARGE_STATE_)?(\w+)", text)
            assert m, text
            exp["charge"].append((t, m.group(1)))
        elif kind in ("statustext", "text"):
            m = re.search(r'STATUSTEXT sev=(\d) \(\w+\): "(.*)"$', text)
            assert m, text
            exp["text"].append((t, (int(m.group(1)), m.group(2))))
        elif kind == "arm":
            exp["arm"].append((t, "DISARMED" not in text))
        elif kind == "landed":
            m = re.search(r"landed_state (?:MAV_LANDED_STATE_)?(\w+)", text)
            assert m, text
            exp["landed"].append((t, m.group(1)))
    return exp


def _decoded(path: Path) -> tuple[StateTracker, dict[str, list[tuple[float, Any]]]]:
    t0 = next(iter(iter_tlog(path))).t_s
    tr = StateTracker(statustext_max=10000)
    got: dict[str, list[tuple[float, Any]]] = {k: [] for k in ("mode", "charge", "arm", "landed")}
    last: dict[str, Any] = {}
    for t, msg in tlog_messages(path):
        if not tr.update(msg, t):
            continue
        st = tr.state
        vals = {
            "mode": st.mode_name or None,
            "charge": None if st.battery is None or st.battery.charge_state is BatteryChargeState.UNDEFINED
            else st.battery.charge_state.name,
            "arm": st.armed if st.heartbeat_t_s is not None else None,
            "landed": None if st.landed_state is LandedState.UNDEFINED else st.landed_state.name,
        }
        for k, v in vals.items():
            if v is not None and last.get(k, object()) != v:
                got[k].append((round(t - t0, 2), v))
                last[k] = v
    got["text"] = [(round(s.t_s - t0, 2), (s.severity, s.text)) for s in tr.statustexts]
    return tr, got


def _match(got: list[tuple[float, Any]], want: list[tuple[float, Any]], tol_s: float = 0.06) -> None:
    assert [v for _, v in got] == [v for _, v in want], (got, want)
    for (tg, vg), (tw, _) in zip(got, want, strict=True):
        assert abs(tg - tw) <= tol_s, f"{vg}: decoded at {tg}, README says {tw}"


@pytest.mark.parametrize("name", ARDU_FILES + PX4_FILES)
def test_recording_decodes_and_matches_readme(sitl_data: Path, name: str) -> None:
    tr, got = _decoded(_path(sitl_data, name))
    want = _expected(sitl_data, name)
    st = tr.state
    assert tr.invalid_values == 0 and tr.decoded > 4000
    assert st.autopilot is (Autopilot.PX4 if name.startswith("px4_") else Autopilot.ARDUPILOT)
    assert st.position is not None and st.attitude is not None and st.gps is not None
    assert st.battery is not None and st.estimator is not None and st.home is not None
    assert st.servo is not None and st.firmware_version in ("4.7.0-dev", "1.16.0-dev")
    assert st.time_sync_source == "arrival" and st.autopilot_time_offset_s is not None
    _match(got["mode"], want["mode"])
    # README lists only changes of charge state (first line = initial)
    _match(got["charge"], want["charge"])
    _match(got["landed"], want["landed"])
    _match(got["arm"], want["arm"])
    # every STATUSTEXT of the README timeline, and severity <= WARNING ones exactly
    want_texts = want["text"]
    got_texts = [x for x in got["text"] if x[1] in {v for _, v in want_texts}]
    _match(got_texts, want_texts)
    assert [v for _, v in got["text"] if v[0] <= 4] == [v for _, v in want_texts if v[0] <= 4]


def test_failsafe_facts_from_behaviour(sitl_data: Path) -> None:
    """Spot values the companion's triggers rely on."""
    tr, got = _decoded(_path(sitl_data, "gps_loss"))
    est = tr.state.estimator
    assert est is not None and est.flags == 0xA7 and not est.ok and not est.pos_horiz_ok
    assert tr.state.gps is not None and tr.state.gps.fix_type == 1 and tr.state.gps.satellites == 3
    tr, got = _decoded(_path(sitl_data, "px4_battery_failure"))
    b = tr.state.battery
    assert b is not None and b.voltage_v == pytest.approx(14.4) and b.cell_voltages_v == ()
    assert b.charge_state is BatteryChargeState.EMERGENCY and b.current_a == pytest.approx(-1.0)
    assert tr.state.rangefinder_m == pytest.approx(0.0, abs=0.3)  # SIH DISTANCE_SENSOR on ground
    tr, got = _decoded(_path(sitl_data, "px4_offboard"))
    assert tr.state.intended_mode is FlightMode.OFFBOARD and tr.state.standard_mode == 0


def test_mode_tables_roundtrip() -> None:
    assert normalise_mode(Autopilot.ARDUPILOT, 2, 5) == (FlightMode.POSITION, "LOITER")
    assert normalise_mode(Autopilot.ARDUPILOT, 1, 15) == (FlightMode.GUIDED, "GUIDED")
    assert normalise_mode(Autopilot.ARDUPILOT, 1, 12) == (FlightMode.HOLD, "LOITER")
    assert normalise_mode(Autopilot.PX4, 2, 0x03040000) == (FlightMode.HOLD, "AUTO.LOITER")
    assert normalise_mode(Autopilot.PX4, 2, 0x00030000) == (FlightMode.POSITION, "POSCTL")
    assert normalise_mode(Autopilot.PX4, 2, 0x00060000) == (FlightMode.OFFBOARD, "OFFBOARD")
    assert normalise_mode(Autopilot.ARDUPILOT, 2, 99) == (FlightMode.OTHER, "MODE_99")
    for mode, num in [(FlightMode.GUIDED, 4), (FlightMode.LAND, 9), (FlightMode.POSITION, 5),
                      (FlightMode.RTL, 6), (FlightMode.STABILIZED, 0), (FlightMode.HOLD, 17)]:
        assert ardupilot_custom_mode(mode) == num
        assert normalise_mode(Autopilot.ARDUPILOT, 2, num)[0] is mode
    for mode, mm in [(FlightMode.HOLD, (4, 3)), (FlightMode.LAND, (4, 6)),
                     (FlightMode.TAKEOFF, (4, 2)), (FlightMode.POSITION, (3, 0)),
                     (FlightMode.OFFBOARD, (6, 0))]:
        assert px4_custom_mode(mode) == mm
        main, sub = mm
        assert normalise_mode(Autopilot.PX4, 2, (sub << 24) | (main << 16))[0] is mode


def test_time_mapper_arrival_regression_recovers_offset_and_drift() -> None:
    import random

    rng = random.Random(3)
    tm = TimeMapper()
    offset, drift = 1000.0, 50e-6  # companion = boot * (1 + drift) + offset
    for k in range(3000):  # 60 s at 50 Hz, 0-40 ms queueing delay, 5 % with 0 delay
        boot = 10.0 + k * 0.02
        delay = 0.0 if rng.random() < 0.05 else rng.uniform(0, 0.04)
        tm.observe(boot, boot * (1 + drift) + offset + delay)
    for boot in (40.0, 69.0):
        mapped = tm.to_companion(boot)
        assert mapped is not None and abs(mapped - (boot * (1 + drift) + offset)) < 0.002
    assert tm.source == "arrival"
    tm.observe(1.0, 5000.0)  # reboot: boot time went back
    assert tm.resets == 1 and tm.to_companion(1.0) == pytest.approx(5000.0)


def test_time_mapper_prefers_min_rtt_timesync() -> None:
    tm = TimeMapper()
    tm.observe(10.0, 110.5)
    tm.observe_timesync(sent_s=200.0, autopilot_s=99.99, received_s=200.02)  # rtt 20 ms
    tm.observe_timesync(sent_s=201.0, autopilot_s=101.0, received_s=201.002)  # rtt 2 ms
    assert tm.offset_s() == pytest.approx(100.001) and tm.source == "timesync"


def _msg(name: str, *args: Any, src: int = 1) -> Any:
    mav = mavlink.MAVLink(None, srcSystem=src, srcComponent=1)
    m = getattr(mav, f"{name.lower()}_encode")(*args)
    m.pack(mav)
    return mavlink.MAVLink(None).parse_buffer(m.get_msgbuf())[0]


def test_nan_and_out_of_range_values_are_guarded() -> None:
    tr = StateTracker()
    hb = _msg("HEARTBEAT", 2, 3, 0x81 | 0x10, 4, 4)
    tr.update(hb, 1.0)
    tr.update(_msg("ATTITUDE", 1000, 0.1, 0.2, 0.3, 0, 0, 0), 1.0)
    tr.update(_msg("ATTITUDE", 1100, math.nan, 0.2, math.inf, 0, 0, 0), 1.1)
    tr.update(_msg("ATTITUDE_QUATERNION", 1200, 0, 0, 0, 0, 0, 0, 0, [0, 0, 0, 0]), 1.2)
    tr.update(_msg("GLOBAL_POSITION_INT", 1300, 95 * 10**7, 0, 0, 0, 0, 0, 0, 0), 1.3)
    tr.update(_msg("VFR_HUD", math.nan, 3.0, 90, 40, 500.0, math.inf), 1.4)
    st = tr.state
    assert st.attitude is not None and st.attitude.roll_rad == pytest.approx(0.1)
    assert st.position is None and tr.invalid_values == 3
    assert st.airspeed_mps is None and st.climb_mps is None and st.groundspeed_mps == 3.0
    assert st.armed and st.mode is FlightMode.GUIDED and st.mode_name == "GUIDED"
    # a foreign system's telemetry is ignored once the vehicle is known
    tr.update(_msg("ATTITUDE", 1500, 1.0, 1.0, 1.0, 0, 0, 0, src=9), 1.5)
    assert tr.state.attitude is not None and tr.state.attitude.roll_rad == pytest.approx(0.1)


def test_statustext_chunks_reassembled() -> None:
    tr = StateTracker()
    tr.update(_msg("HEARTBEAT", 2, 12, 0x81, 0x03040000, 4), 0.0)
    part1 = "x" * 50
    tr.update(_msg("STATUSTEXT", 2, part1.encode(), 7, 0), 1.0)
    assert tr.state.last_statustext is None
    tr.update(_msg("STATUSTEXT", 2, b"tail\t", 7, 1), 1.01)
    assert tr.state.last_statustext is not None
    assert tr.state.last_statustext.text == part1 + "tail" and tr.state.last_statustext.severity == 2


def test_cli_state_jsonl_from_tlog(sitl_data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from companion.cli import main

    assert main(["state", "--tlog", str(_path(sitl_data, "battery_failsafe")), "--jsonl"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    keys = {"t_s", "mode", "armed", "lat_deg", "lon_deg", "alt_rel_m", "battery_remaining_pct",
            "battery_charge_state", "gps_fix", "ekf_ok"}
    assert all(keys <= set(r) for r in rows)
    rtl = next(r for r in rows if r["mode"] == "RTL")
    assert rtl["t_s"] == pytest.approx(57.08, abs=0.06)
    texts = [r for r in rows if r.get("statustext") == "Battery Failsafe"]
    assert len(texts) == 2 and texts[0]["t_s"] == pytest.approx(57.08, abs=0.06)
    assert rows[-1]["battery_charge_state"] == "CRITICAL" and rows[-1]["armed"] is False
