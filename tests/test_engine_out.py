"""companion.engine_out: exact firing times on hand-built states, no trigger on descents,
idle glides and landings, and the real ArduPlane recordings (fire ≤ 2 s after the README's
failure time = the SIM_ENGINE_FAIL PARAM_SET, never before it; nothing on the nominal copter /
PX4 recordings)."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.engine_out import (
    MESSAGE_IDS,
    EngineOutDetector,
    EngineOutParams,
    slope,
    specific_energy_m,
)
from flight.state import StateTracker, tlog_messages
from flight.telemetry import (
    Home,
    LandedState,
    Position,
    Rpm,
    ServoOutputs,
    VehicleState,
)
from flight.tlog import iter_tlog

HOME = Home(0.0, -35.363261, 149.165230, 584.0)
PLANE_FILES = ["plane_engine_out.tlog", "plane/glide_naive_mission.tlog",
               "plane/glide_thr_max_0.tlog", "plane/guided_engine_out.tlog",
               "plane/glide_wind.tlog"]
NOMINAL_FILES = ["nominal.tlog", "battery_failsafe.tlog", "companion_takeover.tlog",
                 "gcs_loss.tlog", "gps_loss.tlog", "pilot_override.tlog",
                 "px4/px4_nominal.tlog", "px4/px4_battery_failure.tlog",
                 "px4/px4_companion_takeover.tlog", "px4/px4_offboard.tlog",
                 "px4/px4_pilot_override.tlog"]


def plane(t: float, alt_m: float, aspd: float, thr: float, *, vtype: int = 1,
          rpm: float | None = None, landed: LandedState = LandedState.IN_AIR,
          armed: bool = True) -> VehicleState:
    return VehicleState(
        t_s=t, armed=armed, vehicle_type=vtype, landed_state=landed, home=HOME,
        position=Position(t, HOME.lat_deg, HOME.lon_deg, alt_m, alt_m - 584.0, (20.0, 0, 0)),
        airspeed_mps=aspd, groundspeed_mps=aspd, throttle_pct=thr,
        servo=ServoOutputs(t, (1500, 1500, int(1000 + 10 * thr), 1500)),
        esc_rpm=None if rpm is None else Rpm(t, (0.0, 0.0, rpm, 0.0), "ESC_TELEMETRY"),
    )


def ticks(t0: float, t1: float, dt: float = 0.1) -> list[float]:
    return [round(t0 + i * dt, 6) for i in range(int(round((t1 - t0) / dt)) + 1)]


def run(det: EngineOutDetector, states: list[VehicleState]) -> list:
    return [ev for st in states if (ev := det.update(st)) is not None]


def test_energy_and_slope_exact() -> None:
    assert specific_energy_m(100.0, 9.80665 * 2) == pytest.approx(100.0 + 19.6133)
    assert slope([(0.0, 1.0), (1.0, 3.0), (2.0, 5.0)]) == pytest.approx(2.0)
    assert slope([(1.0, 1.0)]) is None


def test_energy_signature_fires_at_exact_time() -> None:
    # cruise 2 s at 50 %, then from t=2.0 the height falls 5 m/s with 80 % throttle
    sts = [plane(t, 700.0, 22.0, 50.0) for t in ticks(0, 2.0)]
    sts += [plane(t, 700.0 - 5.0 * (t - 2.0), 22.0, 80.0) for t in ticks(2.1, 5.0)]
    ev = run(EngineOutDetector(EngineOutParams(energy_window_s=0.5, energy_hold_s=0.3)), sts)
    assert len(ev) == 1
    # the 0.5-s window holds 6 samples; its slope is -0.71 at 2.1, -1.86 at 2.2, -3.14 at 2.3
    # (first <= -2 m/s), held 0.3 s -> fires at 2.6, when the window is all descent (-5 m/s)
    assert ev[0].t_s == pytest.approx(2.6)
    assert ev[0].source == "energy"
    assert ev[0].energy_rate_mps == pytest.approx(-5.0)


def test_no_trigger_on_idle_glide_descent_climb_or_landing() -> None:
    det = EngineOutDetector()
    # commanded idle glide: throttle 0, sinking 4.8 m/s, speed bleeding
    sts = [plane(t, 700 - 4.8 * t, 22 - 0.5 * t, 0.0, rpm=0.0) for t in ticks(0, 10)]
    # powered descent at 30 % throttle, 3 m/s down
    sts += [plane(t, 652 - 3 * (t - 10), 20, 30.0, rpm=2100.0) for t in ticks(10.1, 20)]
    # full-throttle climb
    sts += [plane(t, 622 + 5 * (t - 20), 20, 100.0, rpm=7000.0) for t in ticks(20.1, 30)]
    # landing: flare at idle, then on the ground with the throttle up (taxi) and speed falling
    sts += [plane(t, 672 - 2 * (t - 30), 14 - (t - 30), 0.0, rpm=0.0) for t in ticks(30.1, 34)]
    sts += [plane(t, 584, max(0.0, 10 - 3 * (t - 34)), 90.0, rpm=0.0,
                  landed=LandedState.ON_GROUND) for t in ticks(34.1, 40)]
    assert run(det, sts) == []


def test_throttle_from_servo_when_vfr_hud_is_low() -> None:
    det = EngineOutDetector()
    st = plane(0.0, 700, 22, 0.0)
    st = VehicleState(**{**{f: getattr(st, f) for f in st.__dataclass_fields__},
                         "servo": ServoOutputs(0.0, (1500, 1500, 1900))})
    assert det.throttle_pct(st) == pytest.approx(90.0)


def test_rpm_signature_learns_ratio_and_fires_exactly() -> None:
    det = EngineOutDetector(EngineOutParams(energy_loss_mps=20.0, rpm_hold_s=0.2))
    sts = [plane(t, 700.0, 22.0, 50.0, rpm=3500.0) for t in ticks(0, 2.0)]
    # the engine stops at 2.0; throttle creeps to 60 %, energy still flat
    sts += [plane(t, 700.0, 22.0, 60.0, rpm=100.0) for t in ticks(2.1, 4.0)]
    ev = run(det, sts)
    assert [(e.t_s, e.source) for e in ev] == [(pytest.approx(2.3), "rpm")]
    assert ev[0].rpm == 100.0


def test_rpm_never_alive_is_ignored_and_low_throttle_is_not_dead() -> None:
    # zeros from a vehicle without ESC telemetry, throttle 60 %: no rpm trigger
    det = EngineOutDetector(EngineOutParams(energy_loss_mps=20.0))
    assert run(det, [plane(t, 700, 22, 60, rpm=0.0) for t in ticks(0, 5)]) == []
    # learned, then the pilot pulls the throttle to idle: rpm drops with it, no trigger
    det = EngineOutDetector(EngineOutParams(energy_loss_mps=20.0))
    sts = [plane(t, 700, 22, 50, rpm=3500.0) for t in ticks(0, 2)]
    sts += [plane(t, 700, 22, 10, rpm=300.0) for t in ticks(2.1, 5)]
    assert run(det, sts) == []


def test_copter_is_not_watched_unless_asked() -> None:
    sts = [plane(t, 700.0 - 5.0 * t, 22.0, 90.0, vtype=2) for t in ticks(0, 5)]
    assert run(EngineOutDetector(), sts) == []
    ev = run(EngineOutDetector(EngineOutParams(require_fixed_wing=False)), sts)
    assert len(ev) == 1 and ev[0].source == "energy"


def test_fires_once_and_reset_rearms() -> None:
    det = EngineOutDetector()
    sts = [plane(t, 700.0 - 5.0 * t, 22.0, 90.0) for t in ticks(0, 3)]
    assert len(run(det, sts)) == 1
    assert run(det, [plane(t, 685 - 5 * (t - 3), 22, 90) for t in ticks(3.1, 5)]) == []
    det.reset()
    assert len(run(det, [plane(t, 675 - 5 * (t - 5), 22, 90) for t in ticks(5.1, 8)])) == 1


@pytest.mark.parametrize(("field", "value"), [
    ("throttle_high_pct", 5.0), ("energy_loss_mps", float("nan")), ("pwm_max_us", 900.0),
    ("min_samples", 2), ("rpm_dead_frac", 1.5)])
def test_params_refuse_out_of_range(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=f"EngineOutParams.{field}"):
        EngineOutParams(**{field: value})


# -- the real recordings --------------------------------------------------------------------

_STATES: dict[str, tuple[float, float | None, list[VehicleState]]] = {}


def states_of(path: Path) -> tuple[float, float | None, list[VehicleState]]:
    """(first record time, SIM_ENGINE_FAIL=4 time in s from it or None, every snapshot) of a
    recording, decoded once per session (only the messages the detector reads + PARAM_SET)."""
    key = str(path)
    if key not in _STATES:
        tr = StateTracker()
        t0 = next(iter_tlog(path)).t_s
        t_fail: float | None = None
        sts: list[VehicleState] = []
        for t, m in tlog_messages(path, MESSAGE_IDS | {23}):
            if m.get_type() == "PARAM_SET":
                if m.param_id == "SIM_ENGINE_FAIL" and m.param_value == 4 and t_fail is None:
                    t_fail = t - t0
            elif tr.update(m, t):
                sts.append(tr.state)
        _STATES[key] = (t0, t_fail, sts)
    return _STATES[key]


@pytest.mark.parametrize("name", PLANE_FILES)
@pytest.mark.parametrize("use_rpm", [True, False])
def test_real_engine_failures_detected_within_2s(sitl_data: Path, name: str,
                                                 use_rpm: bool) -> None:
    path = sitl_data / name
    t0, t_fail, sts = states_of(path)
    assert t_fail is not None, f"{name}: no SIM_ENGINE_FAIL=4 PARAM_SET"
    det = EngineOutDetector(EngineOutParams(use_rpm=use_rpm))
    ev = run(det, sts)
    assert len(ev) == 1, f"{name}: {len(ev)} detections"
    latency = ev[0].t_s - t0 - t_fail
    assert 0.0 < latency <= 2.0, f"{name}: latency {latency:.2f} s ({ev[0].detail})"
    assert ev[0].source == ("rpm" if use_rpm else "energy")


@pytest.mark.parametrize("name", NOMINAL_FILES)
def test_no_trigger_on_nominal_recordings(sitl_data: Path, name: str) -> None:
    _t0, t_fail, sts = states_of(sitl_data / name)
    assert t_fail is None
    assert len(sts) > 1000
    # gated (these are multicopters) and ungated: the energy rule alone must stay quiet too
    assert run(EngineOutDetector(), sts) == []
    assert run(EngineOutDetector(EngineOutParams(require_fixed_wing=False)), sts) == []
