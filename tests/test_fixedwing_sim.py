"""sitl.fixedwing + the ArduPlane flavour: glide figures against the real recordings (every
expected number read from the files), the firmware's mission protocol (MISSION_REQUEST id 40),
and the closed-loop engine-out landing (app vs the naive straight-in of the recordings)."""

from __future__ import annotations

import math
import statistics
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import all as M

from companion.glide_scenario import GlideScenario, run_scenario
from sitl.fixedwing import FixedWingParams
from sitl.harness import DirectLink
from sitl.sim import SimConfig, Simulator
from tests.sitl_recordings import load, param_set_time


def real_glide(path: Path, t0: float, t1: float) -> tuple[float, float]:
    """Median airspeed and sink (m/s) of VFR_HUD from ``t0`` to ``t1`` s after the failure."""
    rec = load(path)
    tf = param_set_time(rec, "SIM_ENGINE_FAIL", 4)
    hud = [r.msg for r in rec if r.src == 1 and r.type == "VFR_HUD" and tf + t0 <= r.t_s <= tf + t1]
    return (statistics.median(m.airspeed for m in hud),
            statistics.median(-m.climb for m in hud))


def sim_glide(thr_max_0: bool, t0: float, t1: float) -> tuple[float, float]:
    sim = Simulator(SimConfig(vehicle="plane", plane_model="tecs"))
    link = DirectLink(sim)
    link.hb_period_s = 1.0
    link.run(1.0)
    link.send(link.mav.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_ALL, 10, 1))
    link.param_set("TKOFF_ALT", 150)
    link.command_long(M.MAV_CMD_DO_SET_MODE, 1, 13)
    link.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    link.run(120.0, until=lambda: sim.truth.mode_name == "LOITER")
    link.run(15.0)
    link.param_set("SIM_ENGINE_MUL", 0)
    link.param_set("SIM_ENGINE_FAIL", 4)
    tf = sim.t_s
    if thr_max_0:
        link.run(1.06)
        link.param_set("THR_MAX", 0)
    link.run(t1 - (sim.t_s - tf))
    hud = [r.msg for r in link.log if r.msg.get_type() == "VFR_HUD" and tf + t0 <= r.t_s]
    return (statistics.median(m.airspeed for m in hud),
            statistics.median(-m.climb for m in hud))


def test_polar_through_the_fitted_points() -> None:
    p = FixedWingParams()
    assert p.sink_mps(14.5) == pytest.approx(4.8, abs=0.05)
    assert p.glide_ratio(9.3) == pytest.approx(5.7, abs=0.1)


def test_thr_max_0_glide_matches_the_real_ardupilot(sitl_data: Path) -> None:
    real_v, real_sink = real_glide(sitl_data / "plane" / "glide_thr_max_0.tlog", 8.0, 25.0)
    v, sink = sim_glide(True, 8.0, 25.0)
    # real: 14.5 m/s at the -20 deg pitch limit, 4.8 m/s down (3 m per m)
    assert abs(v - real_v) < 1.0 and abs(sink - real_sink) < 0.6, (v, sink, real_v, real_sink)


def test_dead_engine_without_glide_setting_matches_guided_recording(sitl_data: Path) -> None:
    real_v, real_sink = real_glide(sitl_data / "plane" / "guided_engine_out.tlog", 25.0, 60.0)
    v, sink = sim_glide(False, 25.0, 60.0)
    # real: full throttle on a dead engine, 8-10 m/s (below AIRSPEED_MIN), sinking ~1.5 m/s
    assert abs(v - real_v) < 1.5 and abs(sink - real_sink) < 0.7, (v, sink, real_v, real_sink)


def test_plane_asks_for_items_with_mission_request_40() -> None:
    sim = Simulator(SimConfig(vehicle="plane", plane_model="tecs"))
    link = DirectLink(sim)
    link.run(1.0)
    link.send(link.mav.mission_count_encode(1, 1, 2, 0))
    got = [r.msg.get_type() for r in link.run(0.2) if r.msg.get_type().startswith("MISSION_R")]
    assert got == ["MISSION_REQUEST"]


@pytest.mark.slow
def test_engine_out_glide_landing_closed_loop_app_vs_naive() -> None:
    app = run_scenario(GlideScenario(seed=1, height_m=150.0))
    naive = run_scenario(GlideScenario(seed=1, height_m=150.0, strategy="naive"))
    assert app.detect_latency_s is not None and app.detect_latency_s <= 2.0
    assert app.safe and app.stopped_on_strip, app.detail
    # on the 120 m strip (asserted above), at most 20 m short: the exit rule prefers long to
    # short (companion.glide_exit.exit_score): this stand-alone flow (no re-plans) left at
    # +6.6 m over a -1.5 m exit a moment later and touched down +26 m (the app re-plans a
    # plan that would land long: fixed_wing.long_margin_m; medians: bench/glide.py)
    assert -20.0 <= (app.touchdown_along_err_m or math.inf) <= 40.0
    assert abs(app.touchdown_cross_err_m or math.inf) <= 12.5  # on the 25-m strip (the
    # issue's 5 m is a median over the bench's runs: bench/glide.py)
    assert abs(app.touchdown_heading_err_deg or math.inf) <= 15.0
    assert app.mission_items == 7  # home, land start, speed, entry, loiter, final wp, land
    # what the recordings' GCS did (THR_MAX 100, straight-in NAV_LAND) misses the strip
    assert not naive.safe and abs(naive.touchdown_along_err_m or 0.0) > 50.0, naive.detail
