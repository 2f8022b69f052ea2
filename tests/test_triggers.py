"""companion.triggers: hand-built VehicleState sequences with exact firing times, and the real
ArduPilot / PX4 recordings (fire at the times their READMEs give)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from companion.config import TriggerConfig
from companion.triggers import (
    Cause,
    Severity,
    TriggerInputs,
    TriggerMonitor,
    infer_cells,
)
from flight.modes import ModeAttribution, ModeAttributor, ModeCause
from flight.state import ModeChange
from flight.telemetry import (
    Autopilot,
    Battery,
    BatteryChargeState,
    EstimatorHealth,
    FlightMode,
    GpsInfo,
    Home,
    LandedState,
    Position,
    ServoOutputs,
    StatusText,
    VehicleState,
)

HOME = Home(0.0, -35.363261, 149.165230, 584.0)


def flying(t: float, **kw) -> VehicleState:
    base = dict(
        t_s=t, armed=True, mode=FlightMode.GUIDED, landed_state=LandedState.IN_AIR,
        heartbeat_t_s=t, home=HOME, system_status=4,
        position=Position(t, HOME.lat_deg, HOME.lon_deg, 614.0, 30.0, (0.0, 0.0, 0.0)),
        battery=Battery(t, 12.6, 10.0, 80.0, BatteryChargeState.OK, (12.6,)),
        gps=GpsInfo(t, 6, 10, 0.7, 1.0),
        estimator=EstimatorHealth(t, True, 0x33F, True, True, True),
        servo=ServoOutputs(t, (1500, 1500, 1500, 1500)), climb_mps=0.0,
    )
    base.update(kw)
    return VehicleState(**base)


def run(mon: TriggerMonitor, states, gcs=None):
    out = []
    for st in states:
        out += mon.update(TriggerInputs(st.t_s, st, gcs_heartbeat_t_s=gcs(st.t_s) if gcs else None))
    return out


def ticks(t0: float, t1: float, dt: float = 0.1):
    n = int(round((t1 - t0) / dt))
    return [round(t0 + i * dt, 6) for i in range(n + 1)]


def test_infer_cells() -> None:
    assert [infer_cells(v) for v in (4.2, 12.6, 16.2, 14.4, 25.2)] == [1, 3, 4, 4, 6]


def test_battery_voltage_debounced_exact_time() -> None:
    mon = TriggerMonitor(TriggerConfig(battery_debounce_s=2.0))
    sts = [flying(t) for t in ticks(0, 5)]  # 12.6 V: 3 cells inferred
    sts += [flying(t, battery=Battery(t, 10.2, 10.0, 70.0)) for t in ticks(5.1, 10)]
    ev = run(mon, sts)
    assert [(e.t_s, e.cause, e.severity) for e in ev] == [(7.1, Cause.BATTERY, Severity.CRITICAL)]
    assert "3.40 V/cell" in ev[0].detail


def test_battery_glitch_shorter_than_debounce_does_not_fire() -> None:
    mon = TriggerMonitor(TriggerConfig(battery_debounce_s=2.0))
    sts = [flying(t) for t in ticks(0, 1)]
    sts += [flying(t, battery=Battery(t, 10.0, 30.0, 70.0)) for t in ticks(1.1, 2.5)]
    sts += [flying(t) for t in ticks(2.6, 6)]
    assert run(mon, sts) == []


def test_battery_low_then_critical_escalates() -> None:
    mon = TriggerMonitor(TriggerConfig(), battery_cells=4)
    sts = [flying(t, battery=Battery(t, 14.2, 5.0, 40.0)) for t in ticks(0, 3)]  # 3.55 V/cell
    sts += [flying(t, battery=Battery(t, 14.2, 5.0, 10.0)) for t in ticks(3.1, 6)]  # 10 %
    ev = run(mon, sts)
    assert [(e.t_s, e.severity) for e in ev] == [(2.0, Severity.WARNING), (5.1, Severity.CRITICAL)]


def test_charge_state_critical_is_immediate() -> None:
    mon = TriggerMonitor(TriggerConfig())
    sts = [flying(0.0), flying(0.1, battery=Battery(0.1, 12.0, 5.0, 50.0,
                                                    BatteryChargeState.CRITICAL))]
    ev = run(mon, sts)
    assert [(e.t_s, e.severity) for e in ev] == [(0.1, Severity.CRITICAL)]


def test_no_trigger_on_the_ground() -> None:
    mon = TriggerMonitor(TriggerConfig())
    sts = [flying(t, armed=False, landed_state=LandedState.ON_GROUND,
                  battery=Battery(t, 9.0, 0.0, 0.0, BatteryChargeState.CRITICAL),
                  gps=GpsInfo(t, 0, 0, None, None)) for t in ticks(0, 5)]
    assert run(mon, sts) == []


def test_thrust_loss_saturation_while_sinking() -> None:
    mon = TriggerMonitor(TriggerConfig(thrust_debounce_s=0.4))
    sts = [flying(t) for t in ticks(0, 1)]
    # saturated but climbing (takeoff punch): no trigger
    sts += [flying(t, servo=ServoOutputs(t, (1950, 1950, 1950, 1950)), climb_mps=2.0)
            for t in ticks(1.1, 2)]
    sts += [flying(t, servo=ServoOutputs(t, (1475, 1950, 1475, 1600)), climb_mps=-1.0)
            for t in ticks(2.1, 3)]
    ev = run(mon, sts)
    assert [(e.t_s, e.cause, e.severity) for e in ev] == [
        (2.5, Cause.THRUST_LOSS, Severity.EMERGENCY)]
    assert "motor 2" in ev[0].detail


def test_thrust_loss_text() -> None:
    mon = TriggerMonitor(TriggerConfig())
    txt = (StatusText(1.0, 0, "Potential Thrust Loss (2)"),)
    ev = run(mon, [flying(0.9), flying(1.0, statustexts=txt), flying(1.1, statustexts=txt)])
    assert [(e.t_s, e.cause) for e in ev] == [(1.0, Cause.THRUST_LOSS)]


def test_gps_loss_debounced() -> None:
    mon = TriggerMonitor(TriggerConfig(gps_debounce_s=1.0))
    sts = [flying(t) for t in ticks(0, 1)]
    sts += [flying(t, gps=GpsInfo(t, 1, 3, None, None)) for t in ticks(1.1, 3)]
    ev = run(mon, sts)
    assert [(e.t_s, e.cause) for e in ev] == [(2.1, Cause.GPS_LOSS)]


def test_ekf_unhealthy() -> None:
    mon = TriggerMonitor(TriggerConfig(gps_debounce_s=1.0))
    bad = EstimatorHealth(0, False, 0x25, False, False, True)
    sts = [flying(t, estimator=replace(bad, t_s=t)) for t in ticks(0, 2)]
    assert [(e.t_s, e.cause) for e in run(mon, sts)] == [(1.0, Cause.EKF_UNHEALTHY)]


def test_gcs_and_link_lost() -> None:
    mon = TriggerMonitor(TriggerConfig(gcs_timeout_s=5.0, link_timeout_s=2.0))
    sts = [flying(t) for t in ticks(0, 10)]
    ev = run(mon, sts, gcs=lambda t: min(t, 3.0))  # GCS heartbeat stops at 3 s
    assert [(e.t_s, e.cause, e.severity) for e in ev] == [(8.1, Cause.GCS_LOST, Severity.WARNING)]
    mon = TriggerMonitor(TriggerConfig(link_timeout_s=2.0))
    sts = [flying(t, heartbeat_t_s=min(t, 1.0)) for t in ticks(0, 4)]
    assert [(e.t_s, e.cause) for e in run(mon, sts)] == [(3.1, Cause.LINK_LOST)]


def test_geofence_radius_and_altitude() -> None:
    mon = TriggerMonitor(TriggerConfig(fence_radius_m=50.0, fence_max_alt_m=40.0))
    far = Position(0, HOME.lat_deg + 60 / 111_000, HOME.lon_deg, 614.0, 30.0, (0, 0, 0))
    sts = [flying(t, position=replace(far, t_s=t)) for t in ticks(0, 1)]
    ev = run(mon, sts)
    assert [(e.t_s, e.cause) for e in ev] == [(0.5, Cause.GEOFENCE)]
    assert "from home" in ev[0].detail


def test_operator_request() -> None:
    mon = TriggerMonitor(TriggerConfig())
    st = flying(1.0)
    ev = mon.update(TriggerInputs(1.0, st, operator_request="forcedland trigger"))
    assert [(e.cause, e.severity, e.detail) for e in ev] == [
        (Cause.OPERATOR, Severity.CRITICAL, "forcedland trigger")]


def _fs(t: float, mode: FlightMode) -> ModeAttribution:
    ch = ModeChange(t, FlightMode.GUIDED, mode, 4, 0, mode.value, 5, True, 4,
                    Autopilot.ARDUPILOT, 2)
    return ModeAttribution(t, ch, ModeCause.FAILSAFE, "system_status rose to CRITICAL")


def test_autopilot_failsafe_land_vs_rtl() -> None:
    """The monitor takes the one attribution's failsafe verdict: RTL warns, LAND is critical;
    a change without one (a pilot's LAND by switch) fires nothing."""
    mon = TriggerMonitor(TriggerConfig())
    st = flying(0.1, mode=FlightMode.RTL, system_status=5)
    ev = mon.update(TriggerInputs(0.1, st, autopilot_failsafe=_fs(0.1, FlightMode.RTL)))
    assert [(e.cause, e.severity, e.detail) for e in ev] == [
        (Cause.AUTOPILOT_FAILSAFE, Severity.WARNING,
         "autopilot switched to RTL (system_status rose to CRITICAL)")]
    st = flying(0.2, mode=FlightMode.LAND, system_status=5)
    ev = mon.update(TriggerInputs(0.2, st, autopilot_failsafe=_fs(0.2, FlightMode.LAND)))
    assert [(e.cause, e.severity) for e in ev] == [(Cause.AUTOPILOT_FAILSAFE, Severity.CRITICAL)]
    mon = TriggerMonitor(TriggerConfig())
    assert run(mon, [flying(0.0), flying(0.1, mode=FlightMode.LAND)]) == []


# ---------------------------------------------------------------- the real recordings
def _replay(path):
    from flight.state import replay_tlog
    from flight.tlog import iter_tlog

    t0 = next(iter(iter_tlog(path))).t_s
    from flight.state import StateTracker

    mon = TriggerMonitor(TriggerConfig())
    tracker = StateTracker()
    fs: list[ModeAttribution] = []
    ModeAttributor().attach(tracker).add_listener(
        lambda a: fs.append(a) if a.cause is ModeCause.FAILSAFE else None)
    gcs_t = None
    out = []
    for t, m, st in replay_tlog(path, tracker):
        if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 255 and m.get_srcComponent() == 190:
            gcs_t = t
        att = fs.pop() if fs else None
        for e in mon.update(TriggerInputs(t, st, gcs_heartbeat_t_s=gcs_t, autopilot_failsafe=att)):
            out.append((round(e.t_s - t0, 2), e.cause, e.severity, e.detail))
    return out


def _first(events, cause, sev=None):
    for t, c, s, _d in events:
        if c == cause and (sev is None or s == sev):
            return t
    raise AssertionError(f"{cause} {sev} never fired: {events}")


@pytest.fixture(scope="module")
def recordings(sitl_data):
    names = ["battery_failsafe", "thrust_loss", "gps_loss", "gcs_loss", "pilot_override",
             "nominal", "px4/px4_battery_failure", "px4/px4_nominal", "px4/px4_pilot_override"]
    return {n: _replay(sitl_data / f"{n}.tlog") for n in names}


def test_recording_battery_failsafe(recordings) -> None:
    ev = recordings["battery_failsafe"]
    # README: "Battery 1 is low" + RTL at 57.08; 10.2 V (3.40 V/cell) from 65.17; LAND at 75.28
    assert _first(ev, Cause.BATTERY, Severity.WARNING) == pytest.approx(57.08, abs=0.3)
    assert 65.17 + 2.0 <= _first(ev, Cause.BATTERY, Severity.CRITICAL) <= 65.17 + 2.7
    t_land = _first(ev, Cause.AUTOPILOT_FAILSAFE, Severity.CRITICAL)
    assert t_land == pytest.approx(75.28, abs=0.3)
    assert _first(ev, Cause.AUTOPILOT_FAILSAFE, Severity.WARNING) == pytest.approx(57.08, abs=0.3)


def test_recording_thrust_loss(recordings) -> None:
    ev = recordings["thrust_loss"]
    # SIM_ENGINE_FAIL at 40.88; outputs saturate and it sinks within 1 s; text at 43.74
    t = _first(ev, Cause.THRUST_LOSS)
    assert 40.88 < t <= 40.88 + 1.2
    texts = [x for x in ev if "Potential Thrust Loss (2)" in x[3]]
    assert texts and texts[0][0] == pytest.approx(43.74, abs=0.3)


def test_recording_gps_loss(recordings) -> None:
    ev = recordings["gps_loss"]
    # NO_FIX from 40.01 (+1 s debounce); EKF failsafe LAND at 47.68
    assert _first(ev, Cause.GPS_LOSS) == pytest.approx(41.01, abs=0.3)
    assert _first(ev, Cause.EKF_UNHEALTHY) == pytest.approx(47.68, abs=0.3)
    assert _first(ev, Cause.AUTOPILOT_FAILSAFE, Severity.CRITICAL) == pytest.approx(47.68, abs=0.3)


def test_recording_gcs_loss(recordings) -> None:
    ev = recordings["gcs_loss"]
    # last GCS heartbeat 39.20 (+5 s), "GCS Failsafe" RTL at 44.49
    assert _first(ev, Cause.GCS_LOST) == pytest.approx(44.20, abs=0.3)
    assert _first(ev, Cause.AUTOPILOT_FAILSAFE, Severity.WARNING) == pytest.approx(44.49, abs=0.3)
    assert all(s < Severity.CRITICAL for _, _, s, _ in ev)


def test_recording_px4_battery(recordings) -> None:
    ev = recordings["px4/px4_battery_failure"]
    # INJECT_FAILURE at 45.60: "Low battery" +1.31, CRITICAL +2.18, AUTO.LAND +7.25
    assert _first(ev, Cause.BATTERY, Severity.WARNING) == pytest.approx(45.60 + 1.31, abs=0.3)
    assert _first(ev, Cause.BATTERY, Severity.CRITICAL) == pytest.approx(45.60 + 2.18, abs=0.3)
    assert _first(ev, Cause.AUTOPILOT_FAILSAFE, Severity.CRITICAL) == pytest.approx(
        45.60 + 7.25, abs=0.3)


@pytest.mark.parametrize("name", ["nominal", "pilot_override", "px4/px4_nominal",
                                  "px4/px4_pilot_override"])
def test_recordings_without_failure_fire_nothing(recordings, name) -> None:
    assert recordings[name] == []
